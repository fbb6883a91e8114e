"""Geometry under every stage: primitive codes and signed distances, points on primitives,
and rotations.

Primitives follow MuJoCo's conventions: a capsule or cylinder runs along its local z with
``size = (radius, half_length, -)``, a box has ``size = half extents``, a sphere
``size = (radius, -, -)``; the codes are ``mujoco.mjtGeom``'s.

Batched kernels take points as coordinate triples ``(x, y, z)`` of equal-shape arrays
(``*_xyz`` functions), not ``(..., 3)`` arrays: XLA's CPU backend vectorises the former
and handles a trailing axis of 3 poorly (4x slower on the collision test's distances).

Rotations: a pose's wrist rotation is a rotation vector (axis * angle, radians);
quaternions are ``(w, x, y, z)``, as in MuJoCo. The functions take ``xp`` (``jax.numpy``
or ``numpy``) where both the jitted search and host code use them, so that host-side
references keep float64. The geodesic angle between two rotations is
``quat_angle(q0, q1)``; :func:`rotations_within` is the same test as a threshold, in the
cheap dot-product form ``|q0 . q1| > cos(angle / 2)``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from genusgrasp import _jax  # noqa: F401  (JAX settings, before any computation)

__all__ = [
    "GEOM_BOX",
    "GEOM_CAPSULE",
    "GEOM_CYLINDER",
    "GEOM_NAMES",
    "GEOM_SPHERE",
    "SUPPORTED_TYPES",
    "axis_and_face_samples",
    "primitive_params",
    "quat_angle",
    "quat_multiply",
    "quat_to_rotvec",
    "rotations_within",
    "rotvec_to_matrix",
    "rotvec_to_quat",
    "rounded_box_params",
    "sdf_box",
    "sdf_capsule",
    "sdf_cylinder",
    "sdf_primitive",
    "sdf_primitive_xyz",
    "sdf_rounded_box",
    "sdf_sphere",
    "segment_distance",
    "segment_distance_xyz",
    "solid_blocks",
    "solid_samples",
]

# MuJoCo mjtGeom codes of the primitives a hand's collision geometry may use
GEOM_SPHERE = 2
GEOM_CAPSULE = 3
GEOM_CYLINDER = 5
GEOM_BOX = 6
SUPPORTED_TYPES = (GEOM_SPHERE, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_BOX)
GEOM_NAMES = {GEOM_SPHERE: "sphere", GEOM_CAPSULE: "capsule", GEOM_CYLINDER: "cylinder",
              GEOM_BOX: "box"}


# ----------------------------------------------------------------------------------------
# Signed distances of the primitives, points in the primitive's own frame (jnp).


def sdf_sphere(points, radius):
    """Signed distance to a sphere at the origin. ``points: (..., 3)`` -> ``(...)``."""
    return jnp.linalg.norm(points, axis=-1) - radius


def sdf_capsule(points, radius, half_length):
    """Signed distance to a capsule along local z (MuJoCo ``size = (r, half_length)``)."""
    z = jnp.clip(points[..., 2], -half_length, half_length)
    q = points - jnp.stack([jnp.zeros_like(z), jnp.zeros_like(z), z], axis=-1)
    return jnp.linalg.norm(q, axis=-1) - radius


def sdf_cylinder(points, radius, half_length):
    """Signed distance to a cylinder along local z (MuJoCo ``size = (r, half_length)``)."""
    dr = jnp.linalg.norm(points[..., :2], axis=-1) - radius
    dz = jnp.abs(points[..., 2]) - half_length
    outside = jnp.sqrt(jnp.maximum(dr, 0.0) ** 2 + jnp.maximum(dz, 0.0) ** 2)
    return outside + jnp.minimum(jnp.maximum(dr, dz), 0.0)


def sdf_box(points, half_extents):
    """Signed distance to an axis-aligned box centred at the origin (half extents)."""
    q = jnp.abs(points) - half_extents
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    return outside + jnp.minimum(jnp.max(q, axis=-1), 0.0)


def sdf_rounded_box(points, half_extents, radius):
    """Signed distance to a box of ``half_extents`` rounded by ``radius`` (Minkowski sum
    with a ball), centred at the origin. ``points (..., 3)``, ``half_extents (3,)``,
    ``radius ()`` -> ``(...)``.

    Exact for the three primitives it covers: a sphere (``half_extents = 0``), a capsule
    along z (``half_extents = (0, 0, half_length)``) and a box (``radius = 0``). One formula
    for all three lets a batch of mixed primitives be evaluated without computing every
    type's distance and selecting (:func:`sdf_primitive`).
    """
    half = jnp.asarray(half_extents)
    zero = jnp.zeros((), half.dtype)
    x, y, z = jnp.moveaxis(jnp.asarray(points), -1, 0)
    return sdf_primitive_xyz(x, y, z, (half[0], half[1], half[2], radius, zero, zero - 1.0),
                             cylinders=False)


def rounded_box_params(types, sizes) -> tuple[np.ndarray, np.ndarray]:
    """``(half_extents (g, 3), radius (g,))`` of spheres, capsules and boxes for
    :func:`sdf_rounded_box` (host side; cylinders are not rounded boxes: ValueError)."""
    types = np.asarray(types)
    sizes = np.asarray(sizes, np.float64)
    half = np.zeros((len(types), 3))
    radius = np.zeros(len(types))
    for i, (t, s) in enumerate(zip(types, sizes, strict=True)):
        if t == GEOM_SPHERE:
            radius[i] = s[0]
        elif t == GEOM_CAPSULE:
            half[i, 2], radius[i] = s[1], s[0]
        elif t == GEOM_BOX:
            half[i] = s[:3]
        else:
            raise ValueError(f"geom type {int(t)} is not a sphere, capsule or box")
    return half, radius


def primitive_params(types, sizes) -> np.ndarray:
    """Per-primitive constants of :func:`sdf_primitive_xyz` (host side): ``(g, 6)`` rows
    ``(hx, hy, hz, radius, cylinder_radius, cylinder_half_length)``.

    Spheres, capsules and boxes are rounded boxes (:func:`rounded_box_params`) with
    ``cylinder_half_length = -1``; a cylinder has zero rounded-box entries and its own
    radius and half length.
    """
    types = np.asarray(types)
    sizes = np.asarray(sizes, np.float64).reshape(len(types), -1)
    out = np.zeros((len(types), 6))
    out[:, 5] = -1.0
    for i, (t, s) in enumerate(zip(types, sizes, strict=True)):
        if t == GEOM_CYLINDER:
            out[i, 4:] = s[0], s[1]
        else:
            half, radius = rounded_box_params([t], [s])
            out[i, :3], out[i, 3] = half[0], radius[0]
    return out


def sdf_primitive_xyz(x, y, z, params, cylinders: bool = True):
    """Signed distance to primitives in their own frames, on coordinate arrays.

    Args:
        x, y, z: broadcastable arrays, the points in each primitive's frame.
        params: the six columns of :func:`primitive_params`, each broadcastable with the
            points (a sequence of arrays, or an array whose first axis has length 6).
        cylinders: static; False when no primitive is a cylinder (skips that formula).

    Returns:
        the broadcast shape, signed distance (negative inside).
    """
    hx, hy, hz, rad, cr, ch = (params[i] for i in range(6))
    qx, qy, qz = jnp.abs(x) - hx, jnp.abs(y) - hy, jnp.abs(z) - hz
    mx, my, mz = jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0), jnp.maximum(qz, 0.0)
    d = (jnp.sqrt(mx * mx + my * my + mz * mz)
         + jnp.minimum(jnp.maximum(jnp.maximum(qx, qy), qz), 0.0) - rad)
    if not cylinders:
        return d
    dr = jnp.sqrt(x * x + y * y) - cr
    dz = jnp.abs(z) - ch
    er, ez = jnp.maximum(dr, 0.0), jnp.maximum(dz, 0.0)
    d_cyl = jnp.sqrt(er * er + ez * ez) + jnp.minimum(jnp.maximum(dr, dz), 0.0)
    return jnp.where(ch >= 0.0, d_cyl, d)


def sdf_primitive(points, geom_type, size):
    """Signed distance to a primitive of (traced) type ``geom_type`` in its own frame.

    Args:
        points: (..., 3) float, points in the primitive's frame.
        geom_type: () int, MuJoCo geom type (sphere, capsule, cylinder or box).
        size: (3,) float, MuJoCo geom size.

    Returns:
        (...) float, signed distance (negative inside).
    """
    d_sphere = sdf_sphere(points, size[0])
    d_capsule = sdf_capsule(points, size[0], size[1])
    d_cylinder = sdf_cylinder(points, size[0], size[1])
    d_box = sdf_box(points, size)
    return jnp.select(
        [geom_type == GEOM_SPHERE, geom_type == GEOM_CAPSULE, geom_type == GEOM_CYLINDER],
        [d_sphere, d_capsule, d_cylinder],
        d_box,
    )


def segment_distance(p0, p1, q0, q1):
    """Exact distance between segments ``[p0, p1]`` and ``[q0, q1]`` (each ``(..., 3)``).

    Ericson, *Real-Time Collision Detection*, 5.1.9, with degenerate segments handled
    (:func:`segment_distance_xyz` on the coordinates).
    """
    split = [tuple(jnp.moveaxis(jnp.asarray(v), -1, 0)) for v in (p0, p1, q0, q1)]
    return segment_distance_xyz(*split)


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def segment_distance_xyz(p0, p1, q0, q1):
    """:func:`segment_distance` on coordinate triples: each argument is ``(x, y, z)`` of
    broadcastable arrays; returns their broadcast shape."""
    d1 = tuple(b - a for a, b in zip(p0, p1, strict=True))
    d2 = tuple(b - a for a, b in zip(q0, q1, strict=True))
    r = tuple(a - b for a, b in zip(p0, q0, strict=True))
    a = _dot3(d1, d1)
    e = _dot3(d2, d2)
    f = _dot3(d2, r)
    c = _dot3(d1, r)
    b = _dot3(d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    s = jnp.where(denom > eps, jnp.clip((b * f - c * e) / jnp.maximum(denom, eps), 0.0, 1.0), 0.0)
    t = (b * s + f) / jnp.maximum(e, eps)
    # clamp t, recompute s
    t_c = jnp.clip(t, 0.0, 1.0)
    s = jnp.where(
        t < 0.0,
        jnp.clip(-c / jnp.maximum(a, eps), 0.0, 1.0),
        jnp.where(t > 1.0, jnp.clip((b - c) / jnp.maximum(a, eps), 0.0, 1.0), s),
    )
    t = jnp.where(e > eps, t_c, 0.0)
    s = jnp.where(a > eps, s, 0.0)
    s = jnp.where((a <= eps) & (e > eps), 0.0, s)
    t = jnp.where((a <= eps) & (e > eps), jnp.clip(f / jnp.maximum(e, eps), 0.0, 1.0), t)
    s = jnp.where((a > eps) & (e <= eps), jnp.clip(-c / jnp.maximum(a, eps), 0.0, 1.0), s)
    gap = [p + dp * s - (q + dq * t) for p, dp, q, dq in zip(p0, d1, q0, d2, strict=True)]
    return jnp.sqrt(_dot3(gap, gap))


# ----------------------------------------------------------------------------------------
# Points on primitives (host side, NumPy float64).


def axis_and_face_samples(geom_type: int, size, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample balls whose union covers a primitive's surface, in its own frame.

    A box is a grid of points on each of its six faces (radius 0); a sphere is its centre,
    a capsule or cylinder points on its axis segment (radius = its radius; a cylinder is
    covered as the capsule that contains it). Grid and axis points are ``linspace`` with
    at most ``spacing`` between neighbours, ends included.

    Args:
        geom_type: mjtGeom code; size: (3,) MuJoCo geom size; spacing: metres.

    Returns:
        ``(points (m, 3), radius (m,))``.
    """
    s = np.asarray(size, np.float64)
    r, h = float(s[0]), float(s[1])
    if geom_type == GEOM_BOX:
        pts = []
        for axis in range(3):
            a1, a2 = [k for k in range(3) if k != axis]
            n1 = max(2, int(np.ceil(2 * s[a1] / spacing)) + 1)
            n2 = max(2, int(np.ceil(2 * s[a2] / spacing)) + 1)
            g1, g2 = np.meshgrid(np.linspace(-s[a1], s[a1], n1), np.linspace(-s[a2], s[a2], n2))
            for sign in (-1.0, 1.0):
                q = np.zeros((g1.size, 3))
                q[:, axis] = sign * s[axis]
                q[:, a1] = g1.ravel()
                q[:, a2] = g2.ravel()
                pts.append(q)
        pts = np.concatenate(pts)
        return pts, np.zeros(len(pts))
    hh = 0.0 if geom_type == GEOM_SPHERE else h
    n = max(2, int(np.ceil(2 * hh / spacing)) + 1)
    pts = np.zeros((n, 3))
    pts[:, 2] = np.linspace(-hh, hh, n)
    return pts, np.full(n, r)


def solid_samples(types, sizes, pos, mat, spacing: float) -> np.ndarray:
    """Points filling each primitive's solid on a grid of ``spacing``, in world frame.

    Args:
        types: (g,) mjtGeom codes (sphere, capsule, cylinder, box).
        sizes: (g, 3) MuJoCo geom sizes.
        pos: (g, 3) world positions.
        mat: (g, 3, 3) world orientations.
        spacing: grid spacing in metres.

    Returns:
        (m, 3) points inside (or on) the primitives.
    """
    out = [_local_solid(int(t), tuple(float(v) for v in s), float(spacing)) @ np.asarray(m).T
           + np.asarray(p) for t, s, p, m in zip(types, sizes, pos, mat, strict=True)]
    return np.concatenate(out) if out else np.zeros((0, 3))


def solid_radii(types, sizes, spacing: float) -> np.ndarray:
    """``(g,)``: the distance from each primitive's centre to its farthest
    :func:`solid_samples` point (arguments as there)."""
    return np.asarray([_solid_radius(int(t), tuple(float(v) for v in s), float(spacing))
                       for t, s in zip(types, sizes, strict=True)])


class SolidBlocks(NamedTuple):
    """One primitive's :func:`solid_samples` grid in its own frame, cut into cubic blocks.

    ``points (m, 3)`` are the grid points ordered block by block; block ``b`` holds
    ``points[offsets[b]:offsets[b + 1]]``, every one within ``radius[b]`` of ``centre[b]``.
    """

    points: np.ndarray  # (m, 3)
    centre: np.ndarray  # (b, 3)
    radius: np.ndarray  # (b,)
    offsets: np.ndarray  # (b + 1,) int


@lru_cache(maxsize=256)
def solid_blocks(geom_type: int, size: tuple, spacing: float,
                 block: float = 8e-3) -> SolidBlocks:
    """The grid points of :func:`solid_samples` for one primitive (``geom_type``, ``size``
    a tuple of 3 floats, ``spacing`` m), grouped into cubes of edge ``block`` (m), each
    with the ball that holds its points (cached per primitive).

    A caller that can prove a ball free of interest (far from a surface) skips its points
    without placing them: the samples kept are those of testing every point.
    """
    pts = _local_solid(int(geom_type), tuple(float(v) for v in size), float(spacing))
    cell = np.floor((pts - pts.min(axis=0)) / block).astype(np.int64)
    key = (cell[:, 0] * (cell[:, 1].max() + 1) + cell[:, 1]) * (cell[:, 2].max() + 1) + cell[:, 2]
    order = np.argsort(key, kind="stable")
    pts, key = pts[order], key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    offsets = np.r_[starts, len(pts)]
    lo = np.minimum.reduceat(pts, starts, axis=0)
    hi = np.maximum.reduceat(pts, starts, axis=0)
    centre = 0.5 * (lo + hi)
    gap = np.linalg.norm(pts - np.repeat(centre, np.diff(offsets), axis=0), axis=1)
    radius = np.maximum.reduceat(gap, starts)
    for a in (pts, centre, radius, offsets):
        a.setflags(write=False)
    return SolidBlocks(pts, centre, radius, offsets)


@lru_cache(maxsize=256)
def _solid_radius(t: int, s: tuple, spacing: float) -> float:
    """The farthest :func:`_local_solid` point's distance from the centre (cached with it)."""
    return float(np.linalg.norm(_local_solid(t, s, spacing), axis=1).max())


@lru_cache(maxsize=256)
def _local_solid(t: int, s: tuple, spacing: float) -> np.ndarray:
    """The grid points of one primitive's solid in its own frame (cached: a hand's
    primitives are sampled once, not once per grasp)."""
    r, h = s[0], s[1]
    if t == GEOM_BOX:
        ax = [np.linspace(-e, e, max(2, int(np.ceil(2 * e / spacing)) + 1)) for e in s]
    else:
        hz = 0.0 if t == GEOM_SPHERE else h
        n_r = max(3, int(np.ceil(2 * r / spacing)) + 1)
        ax = [np.linspace(-r, r, n_r), np.linspace(-r, r, n_r),
              np.linspace(-hz - (r if t != GEOM_CYLINDER else 0.0),
                          hz + (r if t != GEOM_CYLINDER else 0.0),
                          max(3, int(np.ceil(2 * (hz + r) / spacing)) + 1))]
    g = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    if t == GEOM_SPHERE:
        g = g[np.linalg.norm(g, axis=-1) <= r + 1e-12]
    elif t == GEOM_CAPSULE:
        zc = np.clip(g[:, 2], -h, h)
        g = g[np.hypot(np.hypot(g[:, 0], g[:, 1]), g[:, 2] - zc) <= r + 1e-12]
    elif t == GEOM_CYLINDER:
        g = g[np.hypot(g[:, 0], g[:, 1]) <= r + 1e-12]
    g.setflags(write=False)
    return g


# ----------------------------------------------------------------------------------------
# Rotations.


def rotvec_to_quat(r, xp=jnp, *, positive_w: bool = False):
    """Rotation vectors ``(..., 3)`` -> unit quaternions ``(..., 4)`` wxyz; smooth at zero.

    With ``positive_w`` the sign is chosen so that ``w >= 0`` (one quaternion per
    rotation; a rotation vector longer than pi otherwise gives ``w < 0``).
    """
    a2 = xp.sum(r * r, axis=-1, keepdims=True)
    small = a2 < 1e-12
    a = xp.sqrt(xp.where(small, 1.0, a2))
    s = xp.where(small, 0.5 - a2 / 48.0, xp.sin(0.5 * a) / a)
    c = xp.where(small, 1.0 - a2 / 8.0, xp.cos(0.5 * a))
    q = xp.concatenate([c, s * r], axis=-1)
    if positive_w:
        q = q * xp.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def quat_to_rotvec(q, xp=jnp):
    """Quaternions ``(..., 4)`` wxyz -> rotation vectors ``(..., 3)``, angle in [0, pi]."""
    q = q / xp.linalg.norm(q, axis=-1, keepdims=True)
    q = xp.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    n = xp.linalg.norm(v, axis=-1, keepdims=True)
    small = n < 1e-9
    angle = 2.0 * xp.arctan2(n, w)
    scale = xp.where(small, 2.0 / xp.maximum(w, 1e-12), angle / xp.where(small, 1.0, n))
    return scale * v


def rotvec_to_matrix(r):
    """Rodrigues: one rotation vector ``(3,)`` -> matrix ``(3, 3)`` (jnp), safe at zero."""
    theta2 = jnp.sum(r * r)
    theta = jnp.sqrt(jnp.maximum(theta2, 1e-24))
    k = r / theta
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot = jnp.eye(3) + jnp.sin(theta) * kx + (1.0 - jnp.cos(theta)) * (kx @ kx)
    return jnp.where(theta2 < 1e-16, jnp.eye(3), rot)


def quat_multiply(a, b, xp=jnp):
    """Hamilton product ``a * b`` of quaternions ``(..., 4)`` wxyz (``a`` applied last)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_angle(q0, q1, xp=np, axis: int = -1):
    """Geodesic angle (radians, in [0, pi]) between the rotations of unit quaternions
    ``q0`` and ``q1`` (``(..., 4)``, broadcast; ``axis`` is the quaternion's axis, 0 for
    coordinate-major ``(4, ...)`` arrays).

    ``q`` and ``-q`` are one rotation, and a rotation's angle is twice the angle between
    its quaternion and the identity's, so the angle is ``4 atan2(|q0 - s q1|, |q0 + s q1|)``
    with ``s = sign(q0 . q1)``: accurate near 0 and pi, unlike ``2 arccos |q0 . q1|``.
    """
    sign = xp.where(xp.sum(q0 * q1, axis=axis, keepdims=True) < 0, -1.0, 1.0)
    return 4.0 * xp.arctan2(xp.sqrt(xp.sum((q0 - sign * q1) ** 2, axis=axis)),
                            xp.sqrt(xp.sum((q0 + sign * q1) ** 2, axis=axis)))


def rotations_within(qa, qb, angle: float) -> np.ndarray:
    """``(n, m)`` bool: rotation ``qa[i]`` within ``angle`` (geodesic) of ``qb[j]``.

    The threshold form of :func:`quat_angle`: ``quat_angle < angle`` exactly when
    ``|qa . qb| > cos(angle / 2)``, one matrix product for all pairs. ``qa (n, 4)``,
    ``qb (m, 4)`` unit quaternions (NumPy).
    """
    return np.abs(np.asarray(qa) @ np.asarray(qb).T) > np.cos(0.5 * float(angle))
