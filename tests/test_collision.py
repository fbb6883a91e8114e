"""Collision stage: analytic pieces, python-fcl reference, first contact, jit/vmap.

The reference tests label 1,000 near-surface states per (hand, object) combination for
the mug, the knot and the porous sphere with both built-in hands (6,000 in all; the
2,000-per-combination run is ``benchmarks/collision.py``), and compare with exact
python-fcl tests of the same primitives against the object mesh.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genusgrasp import collision as C

fcl = pytest.importorskip("fcl")

from genusgrasp import hands, objects  # noqa: E402
from genusgrasp._fcl_reference import FclScene, _np_sdf  # noqa: E402

HANDS = ("barrett", "five_finger")
OBJECTS = ("mug", "knot", "porous_sphere")
N_REF = 1000  # per combination here; benchmarks/collision.py runs 2,000
TOL = C.CollisionConfig().tolerance


# ----------------------------------------------------------------------------- analytic


@pytest.mark.parametrize("geom_type,size", [(C.GEOM_SPHERE, (0.02, 0, 0)),
                                            (C.GEOM_CAPSULE, (0.01, 0.03, 0)),
                                            (C.GEOM_CYLINDER, (0.015, 0.02, 0)),
                                            (C.GEOM_BOX, (0.02, 0.01, 0.03))])
def test_primitive_sdf_matches_numpy(geom_type, size):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.06, 0.06, (2000, 3))
    ours = np.asarray(C.sdf_primitive(jnp.asarray(pts, jnp.float32), geom_type,
                                      jnp.asarray(size, jnp.float32)))
    ref = _np_sdf(geom_type, np.asarray(size, np.float64), pts)
    np.testing.assert_allclose(ours, ref, atol=2e-6)


@pytest.mark.parametrize("geom_type,size", [(C.GEOM_SPHERE, (0.02, 0, 0)),
                                            (C.GEOM_CAPSULE, (0.01, 0.03, 0)),
                                            (C.GEOM_BOX, (0.02, 0.01, 0.03))])
def test_rounded_box_sdf_equals_each_primitive(geom_type, size):
    """The one-formula distance the check uses equals the per-type reference."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.06, 0.06, (2000, 3))
    half, radius = C.rounded_box_params([geom_type], [size])
    ours = np.asarray(C.sdf_rounded_box(jnp.asarray(pts, jnp.float32),
                                        jnp.asarray(half[0], jnp.float32),
                                        jnp.float32(radius[0])))
    ref = _np_sdf(geom_type, np.asarray(size, np.float64), pts)
    np.testing.assert_allclose(ours, ref, atol=2e-6)
    with pytest.raises(ValueError, match="not a sphere, capsule or box"):
        C.rounded_box_params([C.GEOM_CYLINDER], [size])


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(1)
    seg = rng.normal(size=(100, 4, 3)) * 0.05
    seg[:10, 1] = seg[:10, 0]  # degenerate first segments
    seg[10:20, 3] = seg[10:20, 2]  # degenerate second segments
    seg[20:30, 3] = seg[20:30, 2] + (seg[20:30, 1] - seg[20:30, 0])  # parallel
    ours = np.asarray(C.segment_distance(*[jnp.asarray(seg[:, k]) for k in range(4)]))
    s = np.linspace(0, 1, 301)
    a = seg[:, None, 0] + s[None, :, None] * (seg[:, None, 1] - seg[:, None, 0])
    b = seg[:, None, 2] + s[None, :, None] * (seg[:, None, 3] - seg[:, None, 2])
    brute = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(ours <= brute + 1e-6)
    np.testing.assert_allclose(ours, brute, atol=3e-4)


def test_surface_leaves_partition_and_bound():
    pts = np.random.default_rng(2).normal(size=(1000, 3))
    leaves = C.surface_leaves(pts, 32)
    assert leaves.points.shape == (32, 32, 3)
    flat = {tuple(p) for p in leaves.points.reshape(-1, 3)}
    assert flat == {tuple(p) for p in pts}
    d = np.linalg.norm(leaves.points - leaves.centre[:, None], axis=-1)
    assert np.all(d <= leaves.radius[:, None] + 1e-12)


def test_config_validation():
    with pytest.raises(ValueError, match="tolerance"):
        C.CollisionConfig(tolerance=0.0)
    with pytest.raises(ValueError, match="max_pairs"):
        C.CollisionConfig(max_pairs=0)


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def hand_map():
    return {name: hands.load_hand(name) for name in HANDS}


@pytest.fixture(scope="module")
def obj_map():
    return {name: objects.load_object(name) for name in OBJECTS}


@pytest.fixture(scope="module")
def reference_runs(hand_map, obj_map):
    """Ours vs fcl on N_REF near-surface states for every (hand, object)."""
    out = {}
    for h in HANDS:
        for o in OBJECTS:
            hand, obj = hand_map[h], obj_map[o]
            fns = C.make_collision(hand, obj)
            poses = C.sample_states(hand, obj, N_REF, seed=7, near_surface=True,
                                    surface_offset=(-0.004, 0.004), max_tilt=np.pi / 2)
            res = C.batched_check(fns)(jnp.asarray(poses, jnp.float32))
            scene = FclScene(hand, obj)
            ref = scene.label(poses, TOL)
            out[(h, o)] = (fns, poses, jax.tree_util.tree_map(np.asarray, res), ref, scene)
    return out


def test_sample_states_shell_and_bounds(hand_map, obj_map):
    hand, obj = hand_map["barrett"], obj_map["mug"]
    poses = C.sample_states(hand, obj, 500, seed=3, shell=(0.1, 0.2), max_tilt=0.5)
    lay = hand.layout
    assert poses.shape == (500, lay.size)
    r = np.linalg.norm(poses[:, lay.translation] - obj.center_of_mass, axis=1)
    assert np.all((r >= 0.1 - 1e-9) & (r <= 0.2 + 1e-9))
    d = poses[:, lay.dofs]
    assert np.all((d >= hand.dof_lower) & (d <= hand.dof_upper))
    from scipy.spatial.transform import Rotation

    z = Rotation.from_rotvec(poses[:, lay.rotation]).as_matrix()[:, :, 2]
    to_obj = obj.center_of_mass - poses[:, lay.translation]
    cos = np.sum(z * to_obj, 1) / np.linalg.norm(to_obj, axis=1)
    assert np.all(cos >= np.cos(0.5) - 1e-6)
    again = C.sample_states(hand, obj, 500, seed=3, shell=(0.1, 0.2), max_tilt=0.5)
    np.testing.assert_array_equal(poses, again)
    with pytest.raises(ValueError, match="orientation"):
        C.sample_states(hand, obj, 5, seed=0, orientation="sideways")


# ----------------------------------------------------------------------------- reference


@pytest.mark.parametrize("h", HANDS)
@pytest.mark.parametrize("o", OBJECTS)
def test_labels_agree_with_fcl(reference_runs, h, o):
    fns, poses, res, ref, _ = reference_runs[(h, o)]
    ours = res.colliding
    # near-surface sampler: roughly half the states touch the object (self collisions of
    # uniformly random finger joints come on top; the five-finger hand's fingers often do)
    frac = (ref["object_hit"] & (ref["object_depth"] > TOL)).mean()
    assert 0.25 < frac < 0.85, f"sampler gave {frac:.2f} object collisions"
    agree = (ours == ref["colliding"]).mean()
    assert agree >= 0.99, f"{h}/{o}: agreement {agree:.4f}"
    deep = (ref["object_hit"] & (ref["object_depth"] > 1e-3)) | (ref["self_depth"] > 1e-3)
    assert not np.any(deep & ~ours), f"{h}/{o}: fcl-deep states labelled free"


@pytest.mark.parametrize("h", HANDS)
@pytest.mark.parametrize("o", OBJECTS)
def test_depth_agrees_with_references(reference_runs, h, o):
    """Depths where both collide: vs fcl for shallow contacts, vs an exact dense reference.

    fcl's depth for a mesh against a primitive is per triangle contact: it matches the
    penetration for shallow contacts with a locally smooth surface only (< 2 mm here).
    The exact reference computes the fast path's own definition (deepest primitive point
    or surface sample) with libigl's exact mesh distance and 100k surface samples.
    """
    fns, poses, res, ref, scene = reference_runs[(h, o)]
    both = (res.colliding & ref["object_hit"] & (ref["self_depth"] <= TOL)
            & (res.self_depth <= TOL))
    shallow = both & (ref["object_depth"] < 2e-3) & (res.depth < 2e-3)
    if shallow.sum() >= 5:
        diff = np.abs(res.depth[shallow] - ref["object_depth"][shallow])
        p95 = np.quantile(diff, 0.95)
        assert p95 < 1e-3, f"{h}/{o}: shallow depth vs fcl, p95 {p95:.4f}"
    idx = np.where(both)[0][:12]
    exact = np.array([scene.exact_depth(poses[i]) for i in idx])
    diff = np.abs(res.depth[idx] - exact)
    assert np.all(diff < 1.5e-3), f"{h}/{o}: depth vs exact {diff.max():.4f}"
    assert np.median(diff) < 1e-3


# ----------------------------------------------------------------------------- first contact


@pytest.fixture(scope="module")
def ccd_run(hand_map, obj_map):
    hand, obj = hand_map["barrett"], obj_map["mug"]
    fns = C.make_collision(hand, obj)
    rng = np.random.default_rng(11)
    n = 500
    x1 = C.sample_states(hand, obj, n, seed=12, near_surface=True,
                         surface_offset=(-0.01, 0.0), max_tilt=np.pi / 2)
    lay = hand.layout
    x0 = x1.copy()
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x0[:, lay.translation] += d * rng.uniform(0.03, 0.08, (n, 1))
    x0[:, lay.rotation] += rng.normal(scale=0.15, size=(n, 3))
    jitter = rng.normal(scale=0.2, size=(n, len(hand.dof_lower)))
    x0[:, lay.dofs] = np.clip(x0[:, lay.dofs] + jitter, hand.dof_lower, hand.dof_upper)
    # the last move is far from the object with the fingers still: t must be 1
    x0[-1] = 0.0
    x0[-1, lay.translation] = obj.center_of_mass + [0.6, 0.0, 0.0]
    x1[-1] = x0[-1]
    x1[-1, lay.translation] += [0.1, 0.05, 0.0]
    t = np.asarray(C.batched_first_contact(fns)(jnp.asarray(x0, jnp.float32),
                                                jnp.asarray(x1, jnp.float32)))
    return hand, obj, fns, x0, x1, t


def test_first_contact_is_free_and_tight(ccd_run):
    hand, obj, fns, x0, x1, t = ccd_run
    scene = FclScene(hand, obj)
    start = scene.label(x0, TOL)
    at_t = x0 + t[:, None] * (x1 - x0)
    ref_t = scene.label(at_t, TOL)
    starts_free = ~start["colliding"]
    assert np.all(t[start["colliding"] & (start["object_depth"] > 1e-3)] == 0.0)
    assert not np.any(ref_t["colliding"][starts_free]), "state at t collides (fcl)"
    later = np.minimum(t + 0.02, 1.0)
    check = starts_free & (t < 0.98) & (t > 0.0)
    assert check.sum() > 100
    x_later = x0[check] + later[check, None] * (x1[check] - x0[check])
    ref_l = scene.label(x_later, TOL, distance=True)
    near = (ref_l["object_hit"] | (ref_l["self_depth"] >= 0) | (ref_l["distance"] <= 1e-3)
            | (ref_l["self_distance"] <= 1e-3))
    assert near.mean() >= 0.99, f"only {near.mean():.3f} within 1 mm of contact at t + 0.02"
    assert np.all(t[~starts_free & (t > 0)] >= 0)


def test_first_contact_free_move_is_one(ccd_run):
    t = ccd_run[-1]
    assert t[-1] == 1.0


def test_motion_bound_dominates_point_speed(ccd_run):
    hand, obj, fns, x0, x1, _ = ccd_run
    fk = hands.batched_kinematics(hand)
    geo = fns.geometry
    ts = np.linspace(0, 1, 21)
    for i in range(5):
        path = np.stack([x0[i] + s * (x1[i] - x0[i]) for s in ts]).astype(np.float32)
        fr = fk(jnp.asarray(path))
        pos, mat = np.asarray(fr.geom_pos), np.asarray(fr.geom_mat)
        g = geo.axis_geom
        pts = np.einsum("tnij,nj->tni", mat[:, g], geo.axis_points) + pos[:, g]
        speed = np.linalg.norm(np.diff(pts, axis=0), axis=-1).max() / (ts[1] - ts[0])
        assert speed <= float(fns.motion_bound(jnp.asarray(x0[i]), jnp.asarray(x1[i]))) * 1.01


# ----------------------------------------------------------------------------- jit / vmap


def test_vmap_equals_loop_and_jit_equals_eager(reference_runs, ccd_run):
    """Jitted vmapped check equals a loop of eager (unjitted) single-state checks."""
    fns, poses, res, *_ = reference_runs[("barrett", "mug")]
    sub = poses[:1].astype(np.float32)  # eager MJX kinematics is slow: one state
    batched = C.batched_check(fns)(jnp.asarray(sub))
    for i, p in enumerate(sub):  # eager (unjitted) single states vs jitted vmap
        eager = fns.check(jnp.asarray(p))
        assert bool(eager.colliding) == bool(batched.colliding[i])
        np.testing.assert_allclose(float(eager.depth), float(batched.depth[i]), atol=1e-5)
        np.testing.assert_allclose(float(eager.clearance), float(batched.clearance[i]), atol=1e-5)
    # label_states pads the last batch (default batch size: shapes already compiled)
    col, dep = C.label_states(fns, poses[:700])
    np.testing.assert_array_equal(col, res.colliding[:700])
    np.testing.assert_allclose(dep, res.depth[:700], atol=1e-5)
    # first contact: the vmapped result does not depend on the batch's other rows
    _, _, fns_c, x0, x1, t = ccd_run
    perm = np.random.default_rng(0).permutation(len(x0))
    t_perm = np.asarray(C.batched_first_contact(fns_c)(jnp.asarray(x0[perm], jnp.float32),
                                                       jnp.asarray(x1[perm], jnp.float32)))
    np.testing.assert_allclose(t_perm, t[perm], atol=1e-5)


def test_bad_inputs(reference_runs):
    fns = reference_runs[("barrett", "mug")][0]
    with pytest.raises(ValueError, match="finite"):
        C.label_states(fns, np.full((3, 10), np.nan))
    with pytest.raises(ValueError, match="CollisionFns"):
        C.label_states("mug", np.zeros((3, 10)))
    with pytest.raises(ValueError, match="hands.Hand"):
        C.make_collision("barrett", "mug")
