"""Geometry: primitive signed distances, points on primitives, rotations against scipy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from genusgrasp import geometry as G

PRIMITIVES = [(G.GEOM_SPHERE, (0.02, 0, 0)), (G.GEOM_CAPSULE, (0.01, 0.03, 0)),
              (G.GEOM_CYLINDER, (0.015, 0.02, 0)), (G.GEOM_BOX, (0.02, 0.01, 0.03))]


def np_sdf(t: int, s, p: np.ndarray) -> np.ndarray:
    """Exact signed distance of a primitive (NumPy, float64), points in its frame."""
    r, h = float(s[0]), float(s[1])
    if t == G.GEOM_SPHERE:
        return np.linalg.norm(p, axis=-1) - r
    if t == G.GEOM_CAPSULE:
        q = p.copy()
        q[:, 2] -= np.clip(p[:, 2], -h, h)
        return np.linalg.norm(q, axis=-1) - r
    if t == G.GEOM_CYLINDER:
        dr = np.hypot(p[:, 0], p[:, 1]) - r
        dz = np.abs(p[:, 2]) - h
        return np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)) + np.minimum(np.maximum(dr, dz), 0)
    q = np.abs(p) - np.asarray(s, dtype=np.float64)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


# ----------------------------------------------------------------------------- distances


@pytest.mark.parametrize("geom_type,size", PRIMITIVES)
def test_primitive_sdf_matches_numpy(geom_type, size):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.06, 0.06, (2000, 3))
    ours = np.asarray(G.sdf_primitive(jnp.asarray(pts, jnp.float32), geom_type,
                                      jnp.asarray(size, jnp.float32)))
    np.testing.assert_allclose(ours, np_sdf(geom_type, np.asarray(size, np.float64), pts),
                               atol=2e-6)


@pytest.mark.parametrize("geom_type,size", [p for p in PRIMITIVES if p[0] != G.GEOM_CYLINDER])
def test_rounded_box_sdf_equals_each_primitive(geom_type, size):
    """The one-formula distance the check uses equals the per-type reference."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.06, 0.06, (2000, 3))
    half, radius = G.rounded_box_params([geom_type], [size])
    ours = np.asarray(G.sdf_rounded_box(jnp.asarray(pts, jnp.float32),
                                        jnp.asarray(half[0], jnp.float32),
                                        jnp.float32(radius[0])))
    np.testing.assert_allclose(ours, np_sdf(geom_type, np.asarray(size, np.float64), pts),
                               atol=2e-6)
    with pytest.raises(ValueError, match="not a sphere, capsule or box"):
        G.rounded_box_params([G.GEOM_CYLINDER], [size])


def test_sdf_primitive_xyz_on_a_mixed_batch():
    """The coordinate-array distance the collision kernel uses, with every primitive type
    in one batch, equals the per-type reference (and the no-cylinder fast form too)."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.06, 0.06, (2000, 3))
    types = [t for t, _ in PRIMITIVES]
    params = G.primitive_params(types, [s for _, s in PRIMITIVES])
    cols = jnp.asarray(params.T[:, :, None], jnp.float32)  # (6, g, 1)
    x, y, z = (jnp.asarray(pts[:, k], jnp.float32)[None] for k in range(3))
    ours = np.asarray(G.sdf_primitive_xyz(x, y, z, cols))
    for i, (t, s) in enumerate(PRIMITIVES):
        np.testing.assert_allclose(ours[i], np_sdf(t, np.asarray(s, np.float64), pts),
                                   atol=2e-6)
    plain = [i for i, t in enumerate(types) if t != G.GEOM_CYLINDER]
    fast = np.asarray(G.sdf_primitive_xyz(x, y, z, cols[:, plain], cylinders=False))
    np.testing.assert_allclose(fast, ours[plain], atol=1e-7)


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(1)
    seg = rng.normal(size=(100, 4, 3)) * 0.05
    seg[:10, 1] = seg[:10, 0]  # degenerate first segments
    seg[10:20, 3] = seg[10:20, 2]  # degenerate second segments
    seg[20:30, 3] = seg[20:30, 2] + (seg[20:30, 1] - seg[20:30, 0])  # parallel
    ours = np.asarray(G.segment_distance(*[jnp.asarray(seg[:, k]) for k in range(4)]))
    s = np.linspace(0, 1, 301)
    a = seg[:, None, 0] + s[None, :, None] * (seg[:, None, 1] - seg[:, None, 0])
    b = seg[:, None, 2] + s[None, :, None] * (seg[:, None, 3] - seg[:, None, 2])
    brute = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(ours <= brute + 1e-6)
    np.testing.assert_allclose(ours, brute, atol=3e-4)


# ----------------------------------------------------------------------------- samples


@pytest.mark.parametrize("geom_type,size", PRIMITIVES)
def test_surface_samples_cover_the_primitive(geom_type, size):
    """Every surface point of the primitive is within ``radius + spacing`` of a sample
    ball, and no ball reaches outside the primitive (a cylinder: the capsule that
    contains it)."""
    spacing = 0.004
    pts, rad = G.axis_and_face_samples(geom_type, size, spacing)
    assert pts.shape == (len(rad), 3)
    hull = G.GEOM_CAPSULE if geom_type == G.GEOM_CYLINDER else geom_type
    assert np.all(np_sdf(hull, size, pts) + rad <= 1e-9)
    rng = np.random.default_rng(4)
    probe = rng.uniform(-0.06, 0.06, (20000, 3))
    probe = probe[np.abs(np_sdf(geom_type, size, probe)) < 5e-4]  # near the surface
    gap = (np.linalg.norm(probe[:, None] - pts[None], axis=-1) - rad[None]).min(axis=1)
    assert gap.max() <= spacing + 1e-3


def test_solid_samples_fill_the_primitives():
    eye = np.eye(3)[None]
    cap = G.solid_samples([G.GEOM_CAPSULE], [[0.01, 0.02, 0]], [[0, 0, 0]], eye, 1e-3)
    assert np.all(np_sdf(G.GEOM_CAPSULE, (0.01, 0.02, 0), cap) <= 1e-12)
    assert cap[:, 2].max() == pytest.approx(0.03, abs=1e-3)
    box = G.solid_samples([G.GEOM_BOX], [[0.01, 0.02, 0.03]], [[1, 2, 3]], eye, 1e-3)
    np.testing.assert_allclose(box.min(0), [0.99, 1.98, 2.97])
    np.testing.assert_allclose(box.max(0), [1.01, 2.02, 3.03])


@pytest.mark.parametrize("geom_type,size", [
    (G.GEOM_BOX, (0.05, 0.03, 0.012)),
    (G.GEOM_CAPSULE, (0.008, 0.025, 0.0)),
    (G.GEOM_CYLINDER, (0.01, 0.02, 0.0)),
    (G.GEOM_SPHERE, (0.011, 0.0, 0.0)),
])
def test_solid_blocks_hold_every_sample_once_within_their_balls(geom_type, size):
    blocks = G.solid_blocks(geom_type, size, 1e-3)
    pts = G.solid_samples([geom_type], [size], [[0, 0, 0]], np.eye(3)[None], 1e-3)
    assert blocks.offsets[0] == 0 and blocks.offsets[-1] == len(pts)
    assert len(blocks.centre) == len(blocks.radius) == len(blocks.offsets) - 1 > 1
    # the same points, each once
    key = lambda a: a[np.lexsort(a.T)]  # noqa: E731
    np.testing.assert_array_equal(key(blocks.points), key(pts))
    owner = np.repeat(np.arange(len(blocks.radius)), np.diff(blocks.offsets))
    gap = np.linalg.norm(blocks.points - blocks.centre[owner], axis=1)
    assert np.all(gap <= blocks.radius[owner] + 1e-15)
    assert blocks.radius.max() <= np.sqrt(3) * 8e-3 / 2 + 1e-9  # an 8 mm cube's ball
    assert G.solid_blocks(geom_type, size, 1e-3) is blocks  # cached


# ----------------------------------------------------------------------------- rotations


def _rotvecs(n=500, seed=0):
    """Random rotation vectors, with some near the identity, near pi and longer than pi."""
    rng = np.random.default_rng(seed)
    r = Rotation.random(n, random_state=seed).as_rotvec()
    unit = r / np.linalg.norm(r, axis=1, keepdims=True)
    r[:10] = unit[:10] * 1e-9
    r[10:20] = unit[10:20] * (np.pi - 1e-6)
    r[20:30] = unit[20:30] * rng.uniform(np.pi, 1.9 * np.pi, (10, 1))
    return r


@pytest.mark.parametrize("xp", [np, jnp])
def test_rotvec_quat_matrix_match_scipy(xp):
    r = _rotvecs()
    ref = Rotation.from_rotvec(r)
    # the jax.numpy path jitted: one compilation instead of one per eager operation
    to_quat = (G.rotvec_to_quat if xp is np else
               jax.jit(G.rotvec_to_quat, static_argnums=1, static_argnames="positive_w"))
    to_rotvec = G.quat_to_rotvec if xp is np else jax.jit(G.quat_to_rotvec, static_argnums=1)
    q = np.asarray(to_quat(xp.asarray(r), xp), np.float64)
    ref_q = ref.as_quat()[:, [3, 0, 1, 2]]  # scipy is (x, y, z, w)
    sign = np.sign(np.sum(q * ref_q, axis=1, keepdims=True))
    tol = 1e-12 if xp is np else 2e-6
    np.testing.assert_allclose(q, sign * ref_q, atol=tol)
    pos = np.asarray(to_quat(xp.asarray(r), xp, positive_w=True))
    assert np.all(pos[:, 0] >= 0)
    back = np.asarray(to_rotvec(xp.asarray(q), xp), np.float64)
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), ref.as_matrix(),
                               atol=10 * tol + 1e-6 * (xp is jnp))
    assert np.all(np.linalg.norm(back, axis=1) <= np.pi + 1e-6)
    mats = np.asarray(jax.jit(jax.vmap(G.rotvec_to_matrix))(jnp.asarray(r, jnp.float32)))
    np.testing.assert_allclose(mats, ref.as_matrix(), atol=2e-6)


def test_quat_multiply_and_angle_match_scipy():
    a, b = Rotation.random(300, random_state=1), Rotation.random(300, random_state=2)
    qa, qb = a.as_quat()[:, [3, 0, 1, 2]], b.as_quat()[:, [3, 0, 1, 2]]
    prod = G.quat_multiply(qa, qb, np)
    ref = (a * b).as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(prod * np.sign(np.sum(prod * ref, 1, keepdims=True)), ref,
                               atol=1e-12)
    angle = G.quat_angle(qa, qb)
    np.testing.assert_allclose(angle, (a.inv() * b).magnitude(), atol=1e-9)
    np.testing.assert_allclose(G.quat_angle(qa, -qb), angle, atol=1e-12)  # q and -q
    np.testing.assert_allclose(np.asarray(G.quat_angle(jnp.asarray(qa), jnp.asarray(qb), jnp)),
                               angle, atol=1e-5)
    np.testing.assert_allclose(G.quat_angle(qa.T, qb.T, axis=0), angle, atol=1e-12)  # (4, n)
    for limit in (0.05, 1.0, 2.5):
        within = G.rotations_within(qa, qb, limit)
        np.testing.assert_array_equal(np.diag(within), angle < limit)
