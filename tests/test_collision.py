"""Collision stage: python-fcl reference, the first-contact clamp, jit/vmap.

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
from genusgrasp.cspace import sample_states

fcl = pytest.importorskip("fcl")

from fcl_reference import FclScene  # noqa: E402
from genusgrasp import hands, objects  # noqa: E402

# one worker runs this module: its module fixtures (the python-fcl references of every hand
# and object, the clamp run) are built once
pytestmark = pytest.mark.xdist_group("collision")

HANDS = ("barrett", "five_finger")
OBJECTS = ("mug", "knot", "porous_sphere")
# per combination here (benchmarks/collision.py runs 2,000): the sampler's kinematics
# batch, so the check's kinematics reuses the sampler's compile
N_REF = hands.KINEMATICS_BATCH
TOL = C.CollisionConfig().tolerance


def test_surface_leaves_partition_and_bound():
    pts = np.random.default_rng(2).normal(size=(1000, 3))
    leaves = objects.surface_leaves(pts, 32)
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
    with pytest.raises(ValueError, match="clamp_step_fraction"):
        C.CollisionConfig(clamp_step_fraction=0.6)


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def hand_map():
    return {name: hands.load_hand(name) for name in HANDS}


@pytest.fixture(scope="module")
def obj_map():
    return {name: objects.load_object(name) for name in OBJECTS}


@pytest.fixture(scope="module")
def fns_map(hand_map):
    """One set of collision functions per hand, shared by every object."""
    return {name: C.make_collision(hand) for name, hand in hand_map.items()}


@pytest.fixture(scope="module")
def arrays_map(obj_map):
    return {name: objects.object_arrays(obj) for name, obj in obj_map.items()}


@pytest.fixture(scope="module")
def reference_runs(hand_map, obj_map, fns_map, arrays_map):
    """Ours vs fcl on N_REF near-surface states for every (hand, object)."""
    out = {}
    for h in HANDS:
        for o in OBJECTS:
            hand, obj = hand_map[h], obj_map[o]
            poses = sample_states(hand, obj, N_REF, seed=7, near_surface=True,
                                  surface_offset=(-0.004, 0.004), max_tilt=np.pi / 2)
            res = fns_map[h].check_batch(arrays_map[o], jnp.asarray(poses, jnp.float32))
            scene = FclScene(hand, obj)
            ref = scene.label(poses, TOL)
            out[(h, o)] = (fns_map[h], poses, jax.tree_util.tree_map(np.asarray, res), ref,
                           scene)
    return out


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


# ----------------------------------------------------------------------------- contacts


@pytest.mark.parametrize("h", HANDS)
def test_geometry_contacts_match_fcl_and_the_mesh(h, hand_map, obj_map, fns_map, arrays_map):
    """The contact finder against independent references on 200 near-surface states: every
    contact is a mesh surface point within the threshold of its primitive (NumPy distance,
    C MuJoCo placement), its normal is the mesh's face normal there (trimesh), and a
    primitive that python-fcl finds within 0.3 mm of the mesh has a contact (>= 98 %)."""
    import trimesh

    from fcl_reference import _np_sdf
    from genusgrasp.quality import QualityConfig

    hand, obj, fns, arrays = hand_map[h], obj_map["mug"], fns_map[h], arrays_map["mug"]
    qc = QualityConfig()
    poses = sample_states(hand, obj, 200, seed=7, near_surface=True,
                          surface_offset=(-0.002, 0.003), max_tilt=np.pi / 2)
    find = jax.jit(jax.vmap(lambda o, p: fns.contacts(o, p, qc.contact_threshold,
                                                      qc.contacts_per_primitive,
                                                      qc.max_contacts), in_axes=(None, 0)))
    con = jax.tree_util.tree_map(np.asarray, find(arrays, jnp.asarray(poses, jnp.float32)))
    scene = FclScene(hand, obj)
    request = fcl.DistanceRequest()
    hit = miss = 0
    for i in range(len(poses)):
        pos, mat = scene.place(poses[i])
        m = con.mask[i]
        for p, g in zip(con.points[i][m], con.geom[i][m], strict=True):
            d = _np_sdf(scene.types[g], scene.sizes[g], ((p - pos[g]) @ mat[g])[None])[0]
            assert d <= qc.contact_threshold + 1e-6
        touched = set(con.geom[i][m].tolist())
        for g, geom in enumerate(scene.geoms):
            if fcl.distance(geom, scene.mesh_obj, request, fcl.DistanceResult()) <= 3e-4:
                hit, miss = hit + (g in touched), miss + (g not in touched)
    assert hit + miss > 200 and hit / (hit + miss) >= 0.98, (hit, miss)
    pts, nrm = con.points[con.mask], con.normals[con.mask]
    _, dist, tri = trimesh.proximity.closest_point(obj.mesh, pts)
    assert dist.max() < 1e-6  # on the surface
    assert np.mean(np.sum(-nrm * obj.mesh.face_normals[tri], axis=1) > 0.99) > 0.98


@pytest.mark.parametrize("h", HANDS)
def test_batched_contacts_equal_the_per_state_finder(h, hand_map, obj_map, fns_map,
                                                     arrays_map):
    """``contacts_batch`` (the finder on 32 pairs where at most 32 are within reach, on 128
    for the other states) gives every output of the per-state finder on 128 pairs, bit for
    bit, on 256 states from touching to 2 cm off the mug; so does the batched finder with
    only 2 fast pairs, where most states take the second path."""
    hand, obj, fns, arrays = hand_map[h], obj_map["mug"], fns_map[h], arrays_map["mug"]
    poses = jnp.asarray(sample_states(hand, obj, 256, seed=9, near_surface=True,
                                      surface_offset=(-0.004, 0.02), max_tilt=np.pi / 2),
                        jnp.float32)
    threshold = 0.005
    ref = jax.jit(jax.vmap(lambda o, p: fns.contacts(o, p, threshold, 3, 16),
                           in_axes=(None, 0)))(arrays, poses)
    got = jax.jit(lambda o, p: fns.contacts_batch(o, p, threshold, 3, 16))(arrays, poses)
    k = C._kernel(fns.geometry, C.CollisionConfig())
    frames = hands.batched_kinematics(hand)(poses)
    few = jax.jit(lambda o, p, m: C.geometry_contacts_batch(k, o, p, m, threshold, 3, 16,
                                                            fast_pairs=2))(
        arrays, frames.geom_pos, frames.geom_mat)
    reach = jax.jit(jax.vmap(lambda o, p, m: C._contacts_and_reach(
        k, o, p, m, threshold, 3, 16, 128)[1], in_axes=(None, 0, 0)))(
        arrays, frames.geom_pos, frames.geom_mat)
    reach = np.asarray(reach)
    assert 0.2 < np.mean(reach > 2) < 0.95 and reach.max() > 0  # both paths are taken
    assert 0.3 < np.asarray(ref.mask).any(axis=1).mean() < 1.0
    for name, r, g, f in zip(ref._fields, ref, got, few, strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(r), err_msg=name)
        np.testing.assert_array_equal(np.asarray(f), np.asarray(r), err_msg=name)


# ----------------------------------------------------------------------------- first contact


@pytest.fixture(scope="module")
def clamp_run(hand_map, obj_map, fns_map, arrays_map):
    """500 moves towards near-surface states, cut by the swarm's clamp."""
    hand, obj, fns, arrays = hand_map["barrett"], obj_map["mug"], fns_map["barrett"], \
        arrays_map["mug"]
    rng = np.random.default_rng(11)
    n = 500
    # short moves (about one clamp reach) ending 0-1 cm inside the object
    x1 = sample_states(hand, obj, n, seed=12, near_surface=True, surface_offset=(-0.01, 0.0),
                       max_tilt=np.pi / 2)
    lay = hand.layout
    x0 = x1.copy()
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x0[:, lay.translation] += d * rng.uniform(0.005, 0.02, (n, 1))
    x0[:, lay.rotation] += rng.normal(scale=0.03, size=(n, 3))
    jitter = rng.normal(scale=0.05, size=(n, len(hand.dof_lower)))
    x0[:, lay.dofs] = np.clip(x0[:, lay.dofs] + jitter, hand.dof_lower, hand.dof_upper)
    # the last move is far from the object with the fingers still: t must be 1
    x0[-1] = 0.0
    x0[-1, lay.translation] = obj.center_of_mass + [0.6, 0.0, 0.0]
    x1[-1] = x0[-1]
    x1[-1, lay.translation] += [0.01, 0.005, 0.0]
    clamp = jax.jit(jax.vmap(C.make_clamp(fns), in_axes=(None, 0, 0)))
    t = np.asarray(clamp(arrays, jnp.asarray(x0, jnp.float32), jnp.asarray(x1, jnp.float32)))
    return hand, obj, fns, arrays, clamp, x0, x1, t


def test_batch_clamp_equals_the_per_particle_clamp(clamp_run):
    """The swarm's batched clamp (every move's sub-steps through the labeller at once)
    cuts each of the 500 moves where the vmapped per-particle clamp does."""
    hand, obj, fns, arrays, clamp, x0, x1, t = clamp_run
    batch = jax.jit(C.make_batch_clamp(fns))
    got = np.asarray(batch(arrays, jnp.asarray(x0, jnp.float32), jnp.asarray(x1, jnp.float32)))
    assert 0.2 < np.mean(t < 1.0) < 1.0  # moves cut short and moves made in full
    np.testing.assert_array_equal(got, t)


def test_clamp_stops_before_the_object(clamp_run):
    """Every clamped move from a free start ends free (fcl); a move that was cut short
    has a colliding sub-step right after its end (the clamp stops at first contact)."""
    hand, obj, fns, arrays, clamp, x0, x1, t = clamp_run
    scene = FclScene(hand, obj)
    starts_free = ~scene.label(x0, TOL)["colliding"]
    assert starts_free.sum() >= 100
    at_t = x0 + t[:, None] * (x1 - x0)
    assert not np.any(scene.label(at_t[starts_free], 1e-3)["colliding"]), "clamped state collides"
    cfg = C.CollisionConfig()
    mu = np.array([float(fns.motion_bound(jnp.asarray(a), jnp.asarray(b)))
                   for a, b in zip(x0, x1, strict=True)])
    sub = np.minimum(1.0, cfg.clamp_substeps * cfg.clamp_step_fraction * fns.min_thickness
                     / mu) / cfg.clamp_substeps  # one sub-step, as a fraction of the move
    cut = starts_free & (t < cfg.clamp_substeps * sub - 1e-6)
    assert cut.sum() >= 20
    nxt = x0[cut] + np.minimum(t[cut] + sub[cut], 1.0)[:, None] * (x1[cut] - x0[cut])
    res = fns.check_batch(arrays, jnp.asarray(nxt, jnp.float32))
    assert np.asarray(res.colliding).all()


def test_clamp_free_move_is_one(clamp_run):
    assert clamp_run[-1][-1] == 1.0


def test_motion_bound_dominates_point_speed(clamp_run):
    hand, obj, fns, _, _, x0, x1, _ = clamp_run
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


def test_vmap_equals_a_loop_of_single_states(reference_runs, clamp_run, arrays_map):
    """Jitted vmapped check equals a loop of single-state checks, each jitted on its own
    (the loop reference; an eager, unjitted first call compiles every operation one by one
    and takes a minute, a jitted one six seconds, and both are the same function)."""
    fns, poses, res, *_ = reference_runs[("barrett", "mug")]
    arrays = arrays_map["mug"]
    sub = poses[:8].astype(np.float32)
    batched = fns.check_batch(arrays, jnp.asarray(sub))
    one = jax.jit(fns.check)
    assert np.asarray(batched.colliding).any() and not np.asarray(batched.colliding).all()
    for i, p in enumerate(sub):
        single = one(arrays, jnp.asarray(p))
        assert bool(single.colliding) == bool(batched.colliding[i])
        np.testing.assert_allclose(float(single.depth), float(batched.depth[i]), atol=1e-5)
        np.testing.assert_allclose(float(single.clearance), float(batched.clearance[i]),
                                   atol=1e-5)
    # label_states pads the last batch (default batch size: shapes already compiled); its
    # depth is the full test's except where the broad phase certified a collision (a bound)
    col, dep = C.label_states(fns, arrays, poses[:700])
    np.testing.assert_array_equal(col, res.colliding[:700])
    same = np.isclose(dep, res.depth[:700], atol=1e-5)
    assert same.mean() > 0.3
    assert np.all(col[~same]) and np.all(dep[~same] > TOL)
    assert np.all(dep[~same] <= res.depth[:700][~same] + 1e-5)
    # the clamp: the vmapped result does not depend on the batch's other rows
    *_, clamp, x0, x1, t = clamp_run
    perm = np.random.default_rng(0).permutation(len(x0))
    t_perm = np.asarray(clamp(arrays, jnp.asarray(x0[perm], jnp.float32),
                              jnp.asarray(x1[perm], jnp.float32)))
    np.testing.assert_allclose(t_perm, t[perm], atol=1e-5)


@pytest.mark.parametrize("h", HANDS)
def test_labeller_gives_the_full_tests_verdict(reference_runs, hand_map, obj_map, arrays_map,
                                               h):
    """The batched labeller (broad-phase certificates, the full test on the rest) labels
    every state as the full test does: near-surface states of all three objects and states
    all around the mug, where most are certified and the narrow phase runs in several
    chunks."""
    fns = reference_runs[(h, "mug")][0]
    around = sample_states(hand_map[h], obj_map["mug"], N_REF, seed=3)
    cases = [(o, *reference_runs[(h, o)][1:3]) for o in OBJECTS]
    full_res = fns.check_batch(arrays_map["mug"], jnp.asarray(around, jnp.float32))
    cases.append(("mug", around, jax.tree_util.tree_map(np.asarray, full_res)))
    shares = []
    for o, poses, res in cases:
        col, dep, full = (np.asarray(a) for a in fns.label_batch(
            arrays_map[o], jnp.asarray(poses, jnp.float32)))
        np.testing.assert_array_equal(col, res.colliding)
        exact = full | ~col
        np.testing.assert_allclose(dep[exact], res.depth[exact], atol=1e-6)
        assert np.all(dep[~exact] > TOL) and np.all(dep[~exact] <= res.depth[~exact] + 1e-6)
        shares.append(full.mean())
    # the certificates decide most states around the object, and the near-surface states
    # leave more than one chunk to the full test
    assert shares[-1] < 0.5
    assert max(shares[:-1]) * N_REF > C.LABEL_CHUNK


def test_labeller_on_a_hand_of_boxes_only(obj_map, arrays_map, tmp_path):
    """A hand without capsules or spheres (the example gripper with box links): the broad
    phase has no axis balls and covers every primitive by its bounding sphere; the labels
    still equal the full test's."""
    from genusgrasp._assets import assets_dir
    from genusgrasp.geometry import GEOM_BOX

    src = assets_dir() / "hands" / "example.xml"
    link = '<default class="link"><geom type="capsule" size="0.008"/></default>'
    text = src.read_text()
    assert link in text
    path = tmp_path / "box_gripper.xml"
    path.write_text(text.replace(link, link.replace('type="capsule" size="0.008"',
                                                    'type="box" size="0.008 0.008"')))
    hand = hands.load_hand(path)
    assert set(np.asarray(hand.primitives.type)) == {GEOM_BOX}
    fns = C.make_collision(hand)
    poses = sample_states(hand, obj_map["mug"], 256, seed=0, near_surface=True,
                          surface_offset=(-0.004, 0.004), max_tilt=np.pi / 2)
    batch = jnp.asarray(poses, jnp.float32)
    full = np.asarray(fns.check_batch(arrays_map["mug"], batch).colliding)
    col, _, narrow = (np.asarray(a) for a in fns.label_batch(arrays_map["mug"], batch))
    assert 0.0 < narrow.mean() < 1.0
    np.testing.assert_array_equal(col, full)


def test_distance_lower_bound_is_below_the_exact_distance(obj_map, arrays_map):
    """``objects.distance_lower_bound_xyz`` never exceeds libigl's exact signed distance,
    inside the grid (near and far from the surface) and outside it."""
    obj = obj_map["knot"]
    field = arrays_map["knot"].field
    rng = np.random.default_rng(5)
    lo = np.asarray(field.origin)
    hi = lo + (np.asarray(field.shape) - 1) * float(field.spacing)
    span = hi - lo
    pts = np.concatenate([rng.uniform(lo, hi, size=(3000, 3)),
                          rng.uniform(lo - span, hi + span, size=(3000, 3)),
                          obj.mesh.sample(2000) + rng.normal(scale=0.002, size=(2000, 3))])
    lb = np.asarray(objects.distance_lower_bound_xyz(field, *jnp.asarray(pts.T, jnp.float32)))
    exact = objects.exact_signed_distance(obj.mesh, pts)
    assert np.all(lb <= exact + 1e-6)
    assert np.median(exact - lb) < 0.01  # a bound, not a give-away


def test_bad_inputs(reference_runs, arrays_map):
    fns = reference_runs[("barrett", "mug")][0]
    with pytest.raises(ValueError, match="finite"):
        C.label_states(fns, arrays_map["mug"], np.full((3, 10), np.nan))
    with pytest.raises(ValueError, match="CollisionFns"):
        C.label_states("mug", arrays_map["mug"], np.zeros((3, 10)))
    with pytest.raises(ValueError, match="object's arrays"):
        C.label_states(fns, "mug", np.zeros((3, 10)))
    with pytest.raises(ValueError, match="hands.Hand"):
        C.make_collision("barrett")
