"""Discrete and continuous collision tests of a hand against an object (and itself).

Everything here is pure JAX closed over fixed-size arrays built once by
:func:`make_collision`, so the returned functions jit and vmap.

Geometry
--------
The hand is its collision primitives (``Hand.primitives``: spheres, capsules, boxes,
cylinders, in MuJoCo conventions: capsule/cylinder axis along the geom's local z,
``size = (radius, half_length)``; box ``size = half extents``). The object is its signed
distance grid (``ObjectField``, negative inside) and its surface samples.

Hand-object test (two directions, so neither a thin object part nor a thin finger slips
between samples):

A. *Hand samples against the object field.* Each primitive is covered by balls
   ``B(p_i, rho_i)`` that lie inside it, such that every point of the primitive is within
   ``rho_i + delta`` of some ``p_i``. With the field ``f`` 1-Lipschitz,
   ``min_i f(p_i) - rho_i`` is an upper bound on the smallest field value over the
   primitive that errs by at most ``delta`` (the *cover error*):

   - sphere: its centre, ``rho = r``, ``delta = 0``;
   - capsule: points on its axis segment with spacing ``s``, ``rho = r``;
     ``delta = sqrt(r^2 + (s/2)^2) - r``; ``s`` is chosen so that ``delta <=
     CollisionConfig.cover_error``;
   - box and cylinder: their surface is split into patches (box faces; cylinder side and
     caps) that are refined coarse-to-fine on the Lipschitz lower bound
     ``f(centre) - patch_radius``: at every level the ``box_keep`` most promising patches are
     split in four, the rest are dropped (their bound is kept). After
     ``box_levels`` levels the patch radius is below ``cover_error`` (see
     :func:`box_cover_error`). Penetrating a convex primitive means crossing its surface
     unless the object lies wholly inside it, which direction B catches.

B. *Object surface samples against the primitives' analytic signed distances.* The
   samples are grouped in equal-size leaves with bounding spheres; per state, only the
   ``max_pairs`` (primitive, leaf) pairs with the smallest bounding-sphere gap are
   evaluated (fixed shape, ``lax.top_k``). If more pairs overlap, the nearest ones win;
   :attr:`CollisionResult.overflow` says so.

The penetration depth is the largest of ``rho_i - f(p_i)`` (A), ``-sdf_primitive(q)`` (B)
and the self-collision depths, clipped at 0. A state is colliding when that depth exceeds
``CollisionConfig.tolerance`` (0.2 mm by default): below it, the hand only touches.
Error budget: the depth from A is low by at most ``cover_error`` plus the field's own
interpolation error (see ``objects``); B is exact per sample but only sees the samples.

Self collision (``Primitives.self_pairs``): capsules, spheres and cylinders are swept
segments (a cylinder is tested as the capsule that contains it: conservative by at most
its radius beyond its flat ends); capsule-capsule distance is exact (segment-segment).
A pair with a box is tested by sampled points of each member against the other's exact
signed distance (capsule: axis points with its radius; box: a grid of surface points
with spacing ``self_spacing``): the distance errs high by at most
``self_spacing / sqrt(2)``.

First contact (continuous test)
-------------------------------
Conservative advancement on the straight move ``x(t) = x0 + t (x1 - x0)``: no point of
the hand moves faster (per unit ``t``) than

``mu = |dp| + |drotvec| * reach + sum_j |dq_j| * lever_j``

(wrist translation, rotation vector change times the hand's reach from the wrist — the
angular speed of ``exp(rotvec(t))`` is at most ``|drotvec|`` — and each finger joint's
speed times its lever arm, from the kinematic tree). Every step advances
``t += d_lb(t) / mu`` with ``d_lb`` a lower bound on the hand-object clearance (sampled
clearance minus the cover error), so the path up to the returned ``t`` is free of the
object; the loop stops when ``d_lb`` is below ``ccd_stop`` or after ``ccd_iterations``
steps. Self collision along the move is found by 16 equal sub-steps and 10 bisection
steps on the self-collision test (the first sub-step whose self depth exceeds half the
tolerance brackets the contact): not guaranteed against a self-collision interval
shorter than a sub-step (1/16 of the move). A move that starts in
collision returns 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# MuJoCo mjtGeom codes
GEOM_SPHERE = 2
GEOM_CAPSULE = 3
GEOM_CYLINDER = 5
GEOM_BOX = 6
SUPPORTED_TYPES = (GEOM_SPHERE, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_BOX)

_BIG = 1e3  # metres; "far away"


@dataclass(frozen=True)
class CollisionConfig:
    """Static settings of the collision stage (all lengths in metres).

    Attributes:
        tolerance: penetration depth up to which the hand only *touches* the object (or
            itself); deeper counts as colliding.
        cover_error: largest cover error ``delta`` of the hand samples (direction A).
        box_cell: edge length of the coarsest box/cylinder surface patches.
        box_keep: patches refined per level (all boxes and cylinders together).
        box_levels: refinement levels (each halves the patch size).
        leaf_size: object surface samples per leaf (direction B).
        max_pairs: (primitive, leaf) pairs evaluated per state (direction B).
        self_collision: test ``Primitives.self_pairs`` too.
        self_spacing: sample spacing on boxes in self-collision pairs.
        ccd_iterations: most conservative-advancement steps.
        ccd_stop: advancement stops when the clearance lower bound is below this.
    """

    tolerance: float = 2e-4
    cover_error: float = 1e-4
    box_cell: float = 0.016
    box_keep: int = 24
    box_levels: int = 5
    leaf_size: int = 32
    max_pairs: int = 48
    self_collision: bool = True
    self_spacing: float = 0.002
    ccd_iterations: int = 100
    ccd_stop: float = 1e-4

    def __post_init__(self):
        for name in ("tolerance", "cover_error", "box_cell", "self_spacing", "ccd_stop"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"CollisionConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("box_keep", "box_levels", "leaf_size", "max_pairs", "ccd_iterations"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CollisionConfig.{name} must be >= 1, got {getattr(self, name)}")


class CollisionResult(NamedTuple):
    """Outcome of the discrete test of one hand state (all scalars).

    Attributes:
        colliding: () bool, hand-object or self penetration deeper than the tolerance.
        depth: () float, largest penetration depth in metres (0 when free).
        clearance: () float, signed smallest hand-object distance (negative: penetration).
        self_depth: () float, largest self-collision penetration depth (0 when free).
        overflow: () bool, more (primitive, leaf) pairs overlapped than were evaluated.
    """

    colliding: jax.Array
    depth: jax.Array
    clearance: jax.Array
    self_depth: jax.Array
    overflow: jax.Array


class CollisionFns(NamedTuple):
    """Pure functions closed over one hand and one object (jit/vmap-able).

    Attributes:
        check: ``pose (size,) -> CollisionResult``.
        first_contact: ``(x0 (size,), x1 (size,)) -> t ()``, the largest fraction of the
            straight move found collision-free (0 when ``x0`` collides).
        clearance_bound: ``pose (size,) -> ()``, a lower bound on the clearance (hand-object
            and half the self distances), used by ``first_contact``.
        motion_bound: ``(x0, x1) -> ()``, the largest speed of any hand point per unit t.
        geometry: the host-side arrays (:class:`HandGeometry`), for references and tests.
        params: :class:`CollisionParams`, the object's arrays (a pytree).
        check_p: ``(params, pose) -> CollisionResult``: ``check`` with the object's arrays
            passed in rather than closed over (large closed-over arrays become compile-time
            constants and slow compilation; the batched helpers use this form).
        first_contact_p: ``(params, x0, x1) -> t``.
        check_frames_p: ``(params, geom_pos (g,3), geom_mat (g,3,3)) -> CollisionResult``,
            the test on given primitive frames (the kinematics is compiled separately).
        batched_fk: jitted ``poses (b, size) -> HandFrames``.
    """

    check: Any
    first_contact: Any
    clearance_bound: Any
    motion_bound: Any
    geometry: Any
    params: Any
    check_p: Any
    first_contact_p: Any
    check_frames_p: Any
    batched_fk: Any


class CollisionParams(NamedTuple):
    """The object's arrays used by the collision functions (a jittable pytree)."""

    field: Any              # objects.ObjectField
    leaf_points: jax.Array  # (K, L, 3) float32, surface samples by leaf
    leaf_centre: jax.Array  # (K, 3) float32
    leaf_radius: jax.Array  # (K,) float32


# ----------------------------------------------------------------------------------------
# Analytic signed distances of the primitives, points in the primitive's own frame.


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
    q = jnp.abs(points) - half_extents
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    return outside + jnp.minimum(jnp.max(q, axis=-1), 0.0) - radius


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

    Ericson, *Real-Time Collision Detection*, 5.1.9, with degenerate segments handled.
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = jnp.sum(d1 * d1, -1)
    e = jnp.sum(d2 * d2, -1)
    f = jnp.sum(d2 * r, -1)
    c = jnp.sum(d1 * r, -1)
    b = jnp.sum(d1 * d2, -1)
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
    c1 = p0 + d1 * s[..., None]
    c2 = q0 + d2 * t[..., None]
    return jnp.linalg.norm(c1 - c2, axis=-1)


# ----------------------------------------------------------------------------------------
# Host-side geometry of the hand.


class HandGeometry(NamedTuple):
    """Fixed-size arrays describing the hand's primitives for the collision test.

    Shapes: g primitives, a axis samples, c level-0 surface patches, k self pairs.
    """

    types: np.ndarray        # (g,) int
    sizes: np.ndarray        # (g, 3) float
    bound_radius: np.ndarray  # (g,) float, bounding sphere about the geom origin
    axis_points: np.ndarray  # (a, 3) float, local points of sphere/capsule covers
    axis_radius: np.ndarray  # (a,) float
    axis_geom: np.ndarray    # (a,) int
    cell_centre: np.ndarray  # (c, 3) float, local patch centres (boxes, cylinders)
    cell_u: np.ndarray       # (c, 3) float, local half edge vectors
    cell_v: np.ndarray       # (c, 3) float
    cell_geom: np.ndarray    # (c,) int
    cell_kind: np.ndarray    # (c,) int, 0 flat patch, 1 cylinder side (u = angle, v = z)
    cover_error: float       # guaranteed cover error of direction A (metres)
    seg_pairs: np.ndarray    # (k1, 2) int, self pairs of swept segments
    box_pairs: np.ndarray    # (k2, 2) int, directed (target, source) pairs with a box
    self_points: np.ndarray  # (n_src, s, 3) float, local samples of box-pair sources
    self_radius: np.ndarray  # (n_src, s) float
    box_src_slot: np.ndarray  # (k2,) int, row of self_points for each box pair's source
    self_error: float        # sampled self-distance error bound (metres)


def _capsule_spacing(radius: float, error: float) -> float:
    return 2.0 * np.sqrt(max((radius + error) ** 2 - radius**2, 1e-12))


def _grid(n: int) -> np.ndarray:
    """Centres of n equal cells of [-1, 1]."""
    return (np.arange(n) + 0.5) / n * 2.0 - 1.0


def box_cover_error(config: CollisionConfig) -> float:
    """Radius of the finest box/cylinder patch: the cover error of the refined patches.

    A level-0 patch has edges at most ``box_cell``; after ``box_levels`` halvings its
    half-diagonal is ``box_cell / 2**box_levels / sqrt(2)``.
    """
    return float(config.box_cell / 2**config.box_levels / np.sqrt(2.0))


def hand_geometry(primitives, config: CollisionConfig = CollisionConfig()) -> HandGeometry:
    """Build the fixed-size sample sets of a hand's primitives (host side).

    Args:
        primitives: ``hands.Primitives`` (types, sizes, self_pairs are used).
        config: collision settings.

    Raises:
        ValueError: for a primitive type other than sphere, capsule, cylinder or box.
    """
    types = np.asarray(primitives.type, dtype=np.int32)
    sizes = np.asarray(primitives.size, dtype=np.float64)
    g = len(types)
    if g == 0:
        raise ValueError("the hand has no collision primitives; give its geoms contype/conaffinity")
    bad = [str(primitives.names[i]) for i in range(g) if types[i] not in SUPPORTED_TYPES]
    if bad:
        raise ValueError(
            f"collision primitives {bad} have unsupported geom types (only sphere, capsule, "
            "cylinder and box are supported); replace them in the hand MJCF"
        )
    bound = np.zeros(g)
    axis_pts, axis_rad, axis_geom = [], [], []
    cc, cu, cv, cg, ck = [], [], [], [], []
    cell = float(config.box_cell)
    for i, (t, s) in enumerate(zip(types, sizes, strict=True)):
        r, h = float(s[0]), float(s[1])
        if t == GEOM_SPHERE:
            bound[i] = r
            axis_pts.append([0.0, 0.0, 0.0])
            axis_rad.append(r)
            axis_geom.append(i)
        elif t == GEOM_CAPSULE:
            bound[i] = r + h
            n = int(np.ceil(2 * h / _capsule_spacing(r, config.cover_error))) + 1
            for z in np.linspace(-h, h, max(n, 2)):
                axis_pts.append([0.0, 0.0, z])
                axis_rad.append(r)
                axis_geom.append(i)
        elif t == GEOM_BOX:
            bound[i] = float(np.linalg.norm(s))
            for axis in range(3):
                a1, a2 = [k for k in range(3) if k != axis]
                n1 = max(1, int(np.ceil(2 * s[a1] / cell)))
                n2 = max(1, int(np.ceil(2 * s[a2] / cell)))
                for sign in (-1.0, 1.0):
                    for x1 in _grid(n1):
                        for x2 in _grid(n2):
                            c = np.zeros(3)
                            c[axis] = sign * s[axis]
                            c[a1] = x1 * s[a1]
                            c[a2] = x2 * s[a2]
                            u = np.zeros(3)
                            u[a1] = s[a1] / n1
                            v = np.zeros(3)
                            v[a2] = s[a2] / n2
                            cc.append(c)
                            cu.append(u)
                            cv.append(v)
                            cg.append(i)
                            ck.append(0)
        else:  # cylinder: side patches in (angle, z) and square cap patches clipped to the disk
            bound[i] = float(np.hypot(r, h))
            na = max(4, int(np.ceil(2 * np.pi * r / cell)))
            nz = max(1, int(np.ceil(2 * h / cell)))
            for a in _grid(na):
                for z in _grid(nz):
                    cc.append([np.pi * a, 0.0, z * h])  # (angle, unused, z)
                    cu.append([np.pi / na, 0.0, 0.0])
                    cv.append([0.0, 0.0, h / nz])
                    cg.append(i)
                    ck.append(1)
            n1 = max(1, int(np.ceil(2 * r / cell)))
            for sign in (-1.0, 1.0):
                for x1 in _grid(n1):
                    for x2 in _grid(n1):
                        cc.append([x1 * r, x2 * r, sign * h])
                        cu.append([r / n1, 0.0, 0.0])
                        cv.append([0.0, r / n1, 0.0])
                        cg.append(i)
                        ck.append(2)
    has_cells = len(cc) > 0
    if not has_cells:  # keep fixed non-empty shapes
        cc, cu, cv, cg, ck = [[0.0, 0.0, 0.0]], [[0.0] * 3], [[0.0] * 3], [0], [-1]
    if not axis_pts:
        axis_pts, axis_rad, axis_geom = [[0.0, 0.0, 0.0]], [-_BIG], [0]
    capsule_like = np.isin(types, (GEOM_SPHERE, GEOM_CAPSULE))
    cap_err = float(config.cover_error) if capsule_like.any() else 0.0
    cover = max(cap_err, box_cover_error(config) if has_cells else 0.0)

    # self collision
    pairs = np.asarray(getattr(primitives, "self_pairs", np.zeros((0, 2))), dtype=np.int32)
    pairs = pairs.reshape(-1, 2)
    is_box = types == GEOM_BOX
    seg = [p for p in pairs if not (is_box[p[0]] or is_box[p[1]])]
    boxp = []
    for a, b in pairs:
        if is_box[a]:
            boxp.append((a, b))
        if is_box[b]:
            boxp.append((b, a))
    sp = float(config.self_spacing)
    sources = sorted({int(b) for _, b in boxp})
    spts, srad = [], []
    for i in sources:
        t, s = types[i], sizes[i]
        r, h = float(s[0]), float(s[1])
        if t == GEOM_BOX:
            pts = []
            for axis in range(3):
                a1, a2 = [k for k in range(3) if k != axis]
                n1 = max(2, int(np.ceil(2 * s[a1] / sp)) + 1)
                n2 = max(2, int(np.ceil(2 * s[a2] / sp)) + 1)
                g1, g2 = np.meshgrid(np.linspace(-s[a1], s[a1], n1), np.linspace(-s[a2], s[a2], n2))
                for sign in (-1.0, 1.0):
                    q = np.zeros((g1.size, 3))
                    q[:, axis] = sign * s[axis]
                    q[:, a1] = g1.ravel()
                    q[:, a2] = g2.ravel()
                    pts.append(q)
            pts = np.concatenate(pts)
            rad = np.zeros(len(pts))
        else:  # swept segment: axis points, spacing below self_spacing
            hh = 0.0 if t == GEOM_SPHERE else h
            n = max(2, int(np.ceil(2 * hh / sp)) + 1)
            pts = np.zeros((n, 3))
            pts[:, 2] = np.linspace(-hh, hh, n)
            rad = np.full(n, r)
        spts.append(pts)
        srad.append(rad)
    smax = max([len(p) for p in spts] + [1])
    self_points = np.zeros((len(sources), smax, 3))
    self_radius = np.zeros((len(sources), smax))
    for k in range(len(sources)):
        n = len(spts[k])
        self_points[k, :n] = spts[k]
        self_points[k, n:] = spts[k][0]
        self_radius[k, :n] = srad[k]
        self_radius[k, n:] = srad[k][0]
    slot = {i: k for k, i in enumerate(sources)}
    box_src_slot = np.asarray([slot[int(b)] for _, b in boxp], dtype=np.int32)
    return HandGeometry(
        types=types,
        sizes=sizes,
        bound_radius=bound,
        axis_points=np.asarray(axis_pts, dtype=np.float64),
        axis_radius=np.asarray(axis_rad, dtype=np.float64),
        axis_geom=np.asarray(axis_geom, dtype=np.int32),
        cell_centre=np.asarray(cc, dtype=np.float64),
        cell_u=np.asarray(cu, dtype=np.float64),
        cell_v=np.asarray(cv, dtype=np.float64),
        cell_geom=np.asarray(cg, dtype=np.int32),
        cell_kind=np.asarray(ck, dtype=np.int32),
        cover_error=cover,
        seg_pairs=np.asarray(seg, dtype=np.int32).reshape(-1, 2),
        box_pairs=np.asarray(boxp, dtype=np.int32).reshape(-1, 2),
        self_points=self_points,
        self_radius=self_radius,
        box_src_slot=box_src_slot,
        self_error=sp / np.sqrt(2.0),
    )


class SurfaceLeaves(NamedTuple):
    """Object surface samples grouped in equal-size leaves with bounding spheres."""

    points: np.ndarray   # (K, L, 3)
    centre: np.ndarray   # (K, 3)
    radius: np.ndarray   # (K,)


def surface_leaves(points: np.ndarray, leaf_size: int = 32) -> SurfaceLeaves:
    """Split surface samples into equal-size leaves by recursive median splits (host side).

    Args:
        points: (m, 3) float, surface samples.
        leaf_size: samples per leaf; the sample set is padded by repeating samples.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("the object has no surface samples; reload it with load_object")
    n_leaves = 1
    while n_leaves * leaf_size < len(pts):
        n_leaves *= 2
    total = n_leaves * leaf_size
    idx = np.concatenate([np.arange(len(pts)), np.arange(total - len(pts)) % len(pts)])

    def split(ids: np.ndarray, k: int) -> list[np.ndarray]:
        if k == 1:
            return [ids]
        p = pts[ids]
        axis = int(np.argmax(p.max(0) - p.min(0)))
        order = ids[np.argsort(p[:, axis], kind="stable")]
        half = len(order) // 2
        return split(order[:half], k // 2) + split(order[half:], k // 2)

    leaves = np.stack([pts[i] for i in split(idx, n_leaves)])
    lo, hi = leaves.min(1), leaves.max(1)
    centre = (lo + hi) / 2
    radius = np.linalg.norm(leaves - centre[:, None], axis=-1).max(1)
    return SurfaceLeaves(points=leaves, centre=centre, radius=radius)


# ----------------------------------------------------------------------------------------
# Motion bound from the kinematic tree.


def motion_levers(mj_model, geom_ids) -> tuple[float, np.ndarray]:
    """Reach of the hand from its wrist and the lever arm of every finger qpos (host side).

    Every point of the collision geoms ``geom_ids`` lies within ``reach`` of the wrist
    body's origin in every configuration, and within ``lever[j]`` of the axis of finger
    qpos ``j`` (hinge; for a slide joint ``lever[j] = 1``: a point moves as far as the
    joint). Bounds add the chain of body offsets, joint anchors and geom bounding radii.

    Returns:
        reach: float (metres).
        lever: (nq - 7,) float (metres, or 1 for slide joints).
    """
    m = mj_model
    nb = m.nbody
    geom_ids = set(int(i) for i in np.asarray(geom_ids).ravel())
    rad = np.zeros(nb)
    for b in range(nb - 1, -1, -1):
        r = 0.0
        for gi in range(m.ngeom):
            if gi in geom_ids and m.geom_bodyid[gi] == b:
                r = max(r, float(np.linalg.norm(m.geom_pos[gi]) + m.geom_rbound[gi]))
        for c in range(b + 1, nb):
            if m.body_parentid[c] != b or c == b:
                continue
            extra = 0.0
            for j in range(m.body_jntadr[c], m.body_jntadr[c] + m.body_jntnum[c]):
                if m.jnt_type[j] == 2:  # slide
                    extra += float(np.max(np.abs(m.jnt_range[j]))) if m.jnt_limited[j] else 1.0
                elif m.jnt_type[j] == 3:  # hinge
                    extra += 2 * float(np.linalg.norm(m.jnt_pos[j]))
            r = max(r, float(np.linalg.norm(m.body_pos[c])) + extra + rad[c])
        rad[b] = r
    free = [j for j in range(m.njnt) if m.jnt_type[j] == 0]
    root = int(m.jnt_bodyid[free[0]]) if free else 1
    reach = float(rad[root])
    lever = np.zeros(max(m.nq - 7, 0))
    for j in range(m.njnt):
        adr = int(m.jnt_qposadr[j]) - 7
        if m.jnt_type[j] == 0 or adr < 0 or adr >= len(lever):
            continue
        b = int(m.jnt_bodyid[j])
        lever[adr] = 1.0 if m.jnt_type[j] == 2 else float(np.linalg.norm(m.jnt_pos[j]) + rad[b])
    return reach, lever


# ----------------------------------------------------------------------------------------
# The collision functions.


def _to_array(x, dtype=jnp.float32):
    return jnp.asarray(np.asarray(x), dtype=dtype)


def _check_hand_object(hand, obj) -> None:
    for attr in ("layout", "primitives", "mj_model"):
        if not hasattr(hand, attr):
            raise ValueError(f"hand must be a hands.Hand (from load_hand), got {type(hand)!r}")
    for attr in ("field", "surface_points"):
        if not hasattr(obj, attr):
            raise ValueError(
                f"obj must be an objects.GraspObject (from load_object), got {type(obj)!r}"
            )


def make_collision(hand, obj, config: CollisionConfig = CollisionConfig(), *, fk=None,
                   field_sdf=None) -> CollisionFns:
    """Build the pure collision functions of ``hand`` against ``obj``.

    Args:
        hand: ``hands.Hand``.
        obj: ``objects.GraspObject``.
        config: collision settings.
        fk: optional kinematics ``pose (size,) -> HandFrames`` (default
            ``hands.make_kinematics(hand)``).
        field_sdf: optional ``(field, points (n,3)) -> (n,)`` (default ``objects.sdf``).

    Returns:
        :class:`CollisionFns`.
    """
    _check_hand_object(hand, obj)
    if not isinstance(config, CollisionConfig):
        raise ValueError(f"config must be a CollisionConfig, got {type(config)!r}")
    if fk is None:
        from genusgrasp import hands

        fk = hands.make_kinematics(hand)
        batched_fk = hands.batched_kinematics(hand)
    else:
        batched_fk = jax.jit(jax.vmap(fk))
    if field_sdf is None:
        from genusgrasp import objects

        field_sdf = objects.sdf
    geo = hand_geometry(hand.primitives, config)
    leaves = surface_leaves(obj.surface_points, config.leaf_size)
    reach, lever = motion_levers(hand.mj_model, hand.primitives.geom_id)
    coupling = np.asarray(hand.coupling, dtype=np.float64)
    layout = hand.layout
    field = obj.field
    tol = float(config.tolerance)

    types = _to_array(geo.types, jnp.int32)
    sizes = _to_array(geo.sizes)
    ax_p, ax_r, ax_g = _to_array(geo.axis_points), _to_array(geo.axis_radius), geo.axis_geom
    c_c, c_u, c_v = _to_array(geo.cell_centre), _to_array(geo.cell_u), _to_array(geo.cell_v)
    c_g, c_k = geo.cell_geom, _to_array(geo.cell_kind, jnp.int32)
    has_cells = bool((geo.cell_kind >= 0).any())
    n_cells = len(geo.cell_kind)
    keep = min(int(config.box_keep), n_cells)
    params = CollisionParams(
        field=jax.tree_util.tree_map(jnp.asarray, field),
        leaf_points=_to_array(leaves.points),
        leaf_centre=_to_array(leaves.centre),
        leaf_radius=_to_array(leaves.radius),
    )
    n_leaves = leaves.points.shape[0]
    n_prim = len(geo.types)
    n_pairs = min(int(config.max_pairs), n_leaves * n_prim)
    seg_pairs = geo.seg_pairs
    box_pairs = geo.box_pairs
    s_pts, s_rad = _to_array(geo.self_points), _to_array(geo.self_radius)
    do_self = bool(config.self_collision) and (len(seg_pairs) + len(box_pairs) > 0)
    lever_j = _to_array(lever)
    coupling_j = _to_array(coupling)
    # spheres, capsules and boxes share one exact formula (cheaper than a select of four)
    rounded = not bool(np.any(geo.types == GEOM_CYLINDER))
    if rounded:
        rb_half, rb_rad = (_to_array(a) for a in rounded_box_params(geo.types, geo.sizes))

        def prim_sdf(points, g):  # points (g', ..., 3) in the frames of primitives g (g',)
            return jax.vmap(sdf_rounded_box)(points, rb_half[g], rb_rad[g])
    else:
        def prim_sdf(points, g):
            return jax.vmap(sdf_primitive)(points, types[g], sizes[g])

    def world(points, gidx, pos, mat):
        return jnp.einsum("nij,nj->ni", mat[gidx], points) + pos[gidx]

    def patch_points(centre, u, v, kind, gidx):
        """Local patch centre and radius for flat patches and cylinder side patches."""
        r = sizes[gidx, 0]
        ang = centre[:, 0]
        side = jnp.stack([r * jnp.cos(ang), r * jnp.sin(ang), centre[:, 2]], axis=-1)
        cap = centre * jnp.array([1.0, 1.0, 1.0])
        # clip cap centres into the disk; such a centre stays within the cell's diagonal
        rr = jnp.linalg.norm(cap[:, :2], axis=-1, keepdims=True)
        cap_xy = cap[:, :2] * jnp.minimum(1.0, r[:, None] / jnp.maximum(rr, 1e-12))
        cap = jnp.concatenate([cap_xy, cap[:, 2:]], axis=-1)
        pts = jnp.where((kind == 1)[:, None], side, jnp.where((kind == 2)[:, None], cap, centre))
        hu = jnp.linalg.norm(u, axis=-1)
        hv = jnp.linalg.norm(v, axis=-1)
        rad_flat = jnp.sqrt(hu**2 + hv**2)
        rad_side = jnp.sqrt((r * hu) ** 2 + hv**2)  # arc length bounds the chord
        rad = jnp.where(kind == 1, rad_side, jnp.where(kind == 2, 2 * rad_flat, rad_flat))
        return pts, rad

    def cells_min(field, pos, mat):
        """Coarse-to-fine minimum of the field over box/cylinder surfaces.

        Returns (upper value, lower bound) of the smallest field value on those surfaces.
        """
        centre, u, v, kind, gidx = c_c, c_u, c_v, c_k, jnp.asarray(c_g)
        best = jnp.array(_BIG, jnp.float32)
        dropped_lb = jnp.array(_BIG, jnp.float32)
        lb = None
        for level in range(int(config.box_levels) + 1):
            pts, rad = patch_points(centre, u, v, kind, gidx)
            f = field_sdf(field, world(pts, gidx, pos, mat))
            f = jnp.where(kind >= 0, f, _BIG)
            best = jnp.minimum(best, jnp.min(f))
            lb = f - rad
            if level == int(config.box_levels):
                break
            n = lb.shape[0]
            k = min(keep, n)
            if k < n:
                neg, order = jax.lax.top_k(-lb, k + 1)
                dropped_lb = jnp.minimum(dropped_lb, -neg[k])
                order = order[:k]
            else:
                order = jnp.arange(n)
            centre, u, v, kind, gidx = centre[order], u[order], v[order], kind[order], gidx[order]
            hu, hv = u / 2, v / 2
            signs = jnp.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], jnp.float32)
            centre = (centre[None] + signs[:, 0, None, None] * hu[None]
                      + signs[:, 1, None, None] * hv[None]).reshape(-1, 3)
            u = jnp.tile(hu, (4, 1))
            v = jnp.tile(hv, (4, 1))
            kind = jnp.tile(kind, 4)
            gidx = jnp.tile(gidx, 4)
        lower = jnp.minimum(dropped_lb, jnp.min(lb))
        return best, lower

    def self_distance(pos, mat):
        d = jnp.array(_BIG, jnp.float32)
        if len(seg_pairs):
            a, b = seg_pairs[:, 0], seg_pairs[:, 1]
            ha = jnp.where(types[a] == GEOM_SPHERE, 0.0, sizes[a, 1])
            hb = jnp.where(types[b] == GEOM_SPHERE, 0.0, sizes[b, 1])
            za, zb = mat[a][:, :, 2], mat[b][:, :, 2]
            dist = segment_distance(pos[a] - ha[:, None] * za, pos[a] + ha[:, None] * za,
                                    pos[b] - hb[:, None] * zb, pos[b] + hb[:, None] * zb)
            d = jnp.minimum(d, jnp.min(dist - sizes[a, 0] - sizes[b, 0]))
        if len(box_pairs):
            tgt, src = box_pairs[:, 0], box_pairs[:, 1]
            slot = geo.box_src_slot
            wp = jnp.einsum("kij,ksj->ksi", mat[src], s_pts[slot]) + pos[src][:, None]
            lp = jnp.einsum("kji,ksj->ksi", mat[tgt], wp - pos[tgt][:, None])
            dist = sdf_box(lp, sizes[tgt][:, None]) - s_rad[slot]
            d = jnp.minimum(d, jnp.min(dist))
        return d

    def evaluate(prm, pose):
        frames = fk(pose)
        return evaluate_frames(prm, frames.geom_pos, frames.geom_mat)

    def evaluate_frames(prm, pos, mat):
        field = prm.field
        lf_p, lf_c, lf_r = prm.leaf_points, prm.leaf_centre, prm.leaf_radius
        pos = pos.astype(jnp.float32)
        mat = mat.astype(jnp.float32)
        # A: hand samples against the object field
        fa = field_sdf(field, world(ax_p, ax_g, pos, mat)) - ax_r
        a_val = jnp.min(fa)
        a_low = a_val - float(config.cover_error)
        if has_cells:
            c_val, c_low = cells_min(field, pos, mat)
            a_val = jnp.minimum(a_val, c_val)
            a_low = jnp.minimum(a_low, c_low)
        # B: object surface samples against the primitives
        # leaf-centre distance to each primitive, less the leaf radius: a lower bound on
        # the distance of every sample of the leaf (the primitive sdf is 1-Lipschitz)
        lc = jnp.einsum("gji,gkj->gki", mat, lf_c[None] - pos[:, None])
        gap = (prim_sdf(lc, jnp.arange(n_prim)) - lf_r[None]).reshape(-1)
        _, order = jax.lax.top_k(-gap, n_pairs)
        gi, li = order // n_leaves, order % n_leaves
        pts = lf_p[li]  # (P, L, 3)
        local = jnp.einsum("pji,plj->pli", mat[gi], pts - pos[gi][:, None])
        db = prim_sdf(local, gi)
        b_val = jnp.min(db)
        overflow = jnp.sum(gap < 0) > n_pairs
        clearance = jnp.minimum(a_val, b_val)
        depth = jnp.maximum(-clearance, 0.0)
        if do_self:
            sd = self_distance(pos, mat)
        else:
            sd = jnp.array(_BIG, jnp.float32)
        self_depth = jnp.maximum(-sd, 0.0)
        total = jnp.maximum(depth, self_depth)
        res = CollisionResult(
            colliding=total > tol,
            depth=total,
            clearance=clearance,
            self_depth=self_depth,
            overflow=overflow,
        )
        lower = jnp.minimum(a_low, b_val)
        self_lower = sd - (geo.self_error if len(box_pairs) else 0.0)
        return res, lower, self_lower

    def check_p(prm, pose):
        return evaluate(prm, pose)[0]

    def check_frames_p(prm, geom_pos, geom_mat):
        return evaluate_frames(prm, geom_pos, geom_mat)[0]

    def clearance_bound_p(prm, pose):
        _, lower, self_lower = evaluate(prm, pose)
        return jnp.minimum(lower, 0.5 * self_lower) if do_self else lower

    def motion_bound(x0, x1):
        dx = jnp.asarray(x1, jnp.float32) - jnp.asarray(x0, jnp.float32)
        dq = coupling_j @ dx[layout.dofs] if coupling.size else jnp.zeros(0)
        return (jnp.linalg.norm(dx[layout.translation])
                + jnp.linalg.norm(dx[layout.rotation]) * reach
                + jnp.sum(jnp.abs(dq) * lever_j))

    stop = float(config.ccd_stop)

    def joint_motion_bound(x0, x1):
        dx = jnp.asarray(x1, jnp.float32) - jnp.asarray(x0, jnp.float32)
        dq = coupling_j @ dx[layout.dofs] if coupling.size else jnp.zeros(0)
        return jnp.sum(jnp.abs(dq) * lever_j)

    n_sub = 16
    n_bisect = 10

    def self_depth_at(x):
        frames = fk(x)
        return jnp.maximum(-self_distance(frames.geom_pos.astype(jnp.float32),
                                          frames.geom_mat.astype(jnp.float32)), 0.0)

    def first_self_contact(x0, x1):
        """Sub-steps then bisection on the self-collision depth (sampled, see module doc)."""
        ts = jnp.linspace(0.0, 1.0, n_sub + 1)[1:]
        hit = jax.vmap(lambda t: self_depth_at(x0 + t * (x1 - x0)) > 0.5 * tol)(ts)
        first = jnp.argmax(hit)
        any_hit = jnp.any(hit)
        hi = jnp.where(any_hit, ts[first], 1.0)
        lo = jnp.where(first > 0, hi - 1.0 / n_sub, 0.0)

        def bis(_, c):
            lo, hi = c
            mid = 0.5 * (lo + hi)
            bad = self_depth_at(x0 + mid * (x1 - x0)) > 0.5 * tol
            return jnp.where(bad, lo, mid), jnp.where(bad, mid, hi)

        lo, _ = jax.lax.fori_loop(0, n_bisect, bis, (lo, hi))
        return jnp.where(any_hit, lo, 1.0)

    def first_contact_p(prm, x0, x1):
        x0 = jnp.asarray(x0, jnp.float32)
        x1 = jnp.asarray(x1, jnp.float32)
        mu = jnp.maximum(motion_bound(x0, x1), 1e-12)
        start = check_p(prm, x0)

        def step_at(t):
            _, lower, _ = evaluate(prm, x0 + t * (x1 - x0))
            return jnp.where(lower <= stop, 0.0, jnp.maximum(lower / mu, 0.0))

        def cond(c):
            i, t, dt = c
            return (i < config.ccd_iterations) & (t < 1.0) & (dt > 0.0)

        def body(c):
            i, t, dt = c
            t = jnp.minimum(1.0, t + dt)
            return i + 1, t, step_at(t)

        init = (jnp.int32(0), jnp.float32(0.0), step_at(jnp.float32(0.0)))
        _, t, _ = jax.lax.while_loop(cond, body, init)
        if do_self:
            t = jnp.minimum(t, first_self_contact(x0, x1))
        return jnp.where(start.colliding, 0.0, t)

    return CollisionFns(
        check=lambda pose: check_p(params, pose),
        first_contact=lambda x0, x1: first_contact_p(params, x0, x1),
        clearance_bound=lambda pose: clearance_bound_p(params, pose),
        motion_bound=motion_bound,
        geometry=geo,
        params=params,
        check_p=check_p,
        first_contact_p=first_contact_p,
        check_frames_p=check_frames_p,
        batched_fk=batched_fk,
    )


# ----------------------------------------------------------------------------------------
# Sampling and batched labelling.

_BATCHED: dict[int, tuple[Any, Any]] = {}


def _cached(fn, in_axes):
    key = id(fn)
    hit = _BATCHED.get(key)
    if hit is None or hit[0] is not fn:
        hit = (fn, jax.jit(jax.vmap(fn, in_axes=in_axes)))
        _BATCHED[key] = hit
    return hit[1]


def batched_check(fns: CollisionFns):
    """Jitted, vmapped ``check``: ``poses (b, size) -> CollisionResult`` of ``(b,)`` arrays.

    Compiled once per batch shape and cached per ``fns``; the object's arrays are passed
    as arguments, not compile-time constants.
    """
    fn = _cached(fns.check_frames_p, (None, 0, 0))

    def run(poses):
        frames = fns.batched_fk(jnp.asarray(poses, jnp.float32))
        return fn(fns.params, frames.geom_pos, frames.geom_mat)

    return run


def batched_first_contact(fns: CollisionFns):
    """Jitted, vmapped ``first_contact``: ``(x0 (b, size), x1 (b, size)) -> t (b,)``."""
    fn = _cached(fns.first_contact_p, (None, 0, 0))
    return lambda x0, x1: fn(fns.params, x0, x1)


def label_states(fns_or_hand_obj, poses, batch: int = 2048, *,
                 config: CollisionConfig = CollisionConfig()):
    """Collision labels of many hand states, in fixed-size jitted batches.

    Args:
        fns_or_hand_obj: :class:`CollisionFns`, or a ``(hand, obj)`` pair.
        poses: (n, size) float, hand poses.
        batch: states per jitted call (the last batch is padded; one compile per size).
        config: used only when a ``(hand, obj)`` pair is given.

    Returns:
        colliding: (n,) bool.
        depth: (n,) float64, penetration depth in metres (0 when free).
    """
    if isinstance(fns_or_hand_obj, CollisionFns):
        fns = fns_or_hand_obj
    elif isinstance(fns_or_hand_obj, tuple) and len(fns_or_hand_obj) == 2:
        fns = make_collision(*fns_or_hand_obj, config)
    else:
        raise ValueError(
            "label_states needs CollisionFns (from make_collision) or a (hand, obj) pair"
        )
    poses = np.asarray(poses, dtype=np.float32)
    if poses.ndim != 2 or not np.all(np.isfinite(poses)):
        raise ValueError(f"poses must be a finite (n, size) array, got shape {poses.shape}")
    if int(batch) < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    n = len(poses)
    if n == 0:
        return np.zeros(0, bool), np.zeros(0)
    fn = batched_check(fns)
    b = min(int(batch), n)
    col, dep = [], []
    for start in range(0, n, b):
        chunk = poses[start:start + b]
        pad = b - len(chunk)
        if pad:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], pad, axis=0)])
        res = fn(jnp.asarray(chunk))
        col.append(np.asarray(res.colliding)[:b - pad])
        dep.append(np.asarray(res.depth, dtype=np.float64)[:b - pad])
    return np.concatenate(col), np.concatenate(dep)


def _support_extent(types, sizes, mats, direction):
    """Extent of each primitive from its centre along ``direction`` (b, 3): (b, g)."""
    z = np.einsum("bgi,bi->bg", mats[..., :, 2], direction)  # axis z in world . direction
    r, h = sizes[:, 0], sizes[:, 1]
    proj = np.abs(np.einsum("bgik,bi->bgk", mats, direction))  # |R_k . d|
    ext_box = np.einsum("bgk,gk->bg", proj, sizes)
    ext = np.where(types == GEOM_SPHERE, r, 0.0)
    ext = np.where(types == GEOM_CAPSULE, r + h * np.abs(z), ext)
    side = r * np.sqrt(np.clip(1 - z**2, 0, 1))
    ext = np.where(types == GEOM_CYLINDER, side + h * np.abs(z), ext)
    return np.where(types == GEOM_BOX, ext_box, ext)


def _facing_rotations(rng, approach: np.ndarray, max_tilt: float):
    """Rotations whose +z axis is within ``max_tilt`` of ``approach`` (b, 3), random roll."""
    from scipy.spatial.transform import Rotation

    b = len(approach)
    cos_t = 1 - rng.uniform(0, 1, b) * (1 - np.cos(max_tilt))  # uniform on the spherical cap
    sin_t = np.sqrt(np.clip(1 - cos_t**2, 0, 1))
    phi = rng.uniform(0, 2 * np.pi, b)
    local = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1)
    z = approach / np.linalg.norm(approach, axis=-1, keepdims=True)
    helper = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    frame = np.stack([x, y, z], axis=-1)  # columns
    new_z = np.einsum("bij,bj->bi", frame, local)
    helper = np.where(np.abs(new_z[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    x = np.cross(helper, new_z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(new_z, x)
    roll = rng.uniform(0, 2 * np.pi, b)[:, None]
    x2 = np.cos(roll) * x + np.sin(roll) * y
    y2 = np.cross(new_z, x2)
    return Rotation.from_matrix(np.stack([x2, y2, new_z], axis=-1))


def sample_states(hand, obj, n: int, seed: int, *, orientation: str = "facing",
                  shell: tuple[float, float] | None = None, max_tilt: float = np.pi / 3,
                  near_surface: bool = False, surface_offset: tuple[float, float] = (-0.01, 0.01),
                  fk=None) -> np.ndarray:
    """Random hand states around an object.

    Wrist positions are uniform (by volume) in a shell about the object's centre of mass,
    radii ``shell = (r_min, r_max)`` (default ``(0.5 * max_radius, max_radius + reach)``,
    ``reach`` the hand's largest distance from the wrist to a collision geom, so every
    state can touch the object). Orientation ``"facing"`` points the palm (+z of the hand's
    base frame) at the centre of mass within ``max_tilt`` radians, with a uniform roll;
    ``"uniform"`` is uniform on SO(3). DoFs are uniform within ``hand.dof_lower/upper``.

    With ``near_surface=True`` the states are placed against the surface instead: a random
    surface sample ``q`` (normal ``n``) is chosen, the palm faces ``-n`` (within
    ``max_tilt``), and the wrist is moved so that the hand's extreme point along ``-n``
    (over its primitives) lies at ``q + s n`` with ``s`` uniform in ``surface_offset``
    (metres; negative = pushed in): about half such states collide.

    Args:
        hand: ``hands.Hand``; obj: ``objects.GraspObject``; n: number of states;
        seed: random seed.

    Returns:
        (n, size) float64 poses (``hand.layout``).
    """
    from scipy.spatial.transform import Rotation

    _check_hand_object(hand, obj)
    if int(n) < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if orientation not in ("facing", "uniform"):
        raise ValueError(f"orientation must be 'facing' or 'uniform', got {orientation!r}")
    n = int(n)
    rng = np.random.default_rng(seed)
    layout = hand.layout
    lo = np.asarray(hand.dof_lower, dtype=np.float64)
    hi = np.asarray(hand.dof_upper, dtype=np.float64)
    com = np.asarray(obj.center_of_mass, dtype=np.float64)
    poses = np.zeros((n, layout.size))
    if n == 0:
        return poses
    poses[:, layout.dofs] = rng.uniform(lo, hi, (n, len(lo)))
    if not near_surface:
        reach, _ = motion_levers(hand.mj_model, hand.primitives.geom_id)
        r_min, r_max = shell if shell is not None else (0.5 * obj.max_radius,
                                                        obj.max_radius + reach)
        if not 0 <= r_min <= r_max:
            raise ValueError(f"shell must satisfy 0 <= r_min <= r_max, got {(r_min, r_max)}")
        u = rng.uniform(r_min**3, r_max**3, n) ** (1 / 3)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        wrist = com + u[:, None] * d
        if orientation == "facing":
            rot = _facing_rotations(rng, -d, max_tilt)
        else:
            rot = Rotation.random(n, random_state=rng.integers(2**31))
        poses[:, layout.translation] = wrist
        poses[:, layout.rotation] = rot.as_rotvec()
        return poses
    pts = np.asarray(obj.surface_points, dtype=np.float64)
    nrm = np.asarray(obj.surface_normals, dtype=np.float64)
    pick = rng.integers(len(pts), size=n)
    q, nq = pts[pick], nrm[pick]
    if orientation == "facing":
        rot = _facing_rotations(rng, -nq, max_tilt)
    else:
        rot = Rotation.random(n, random_state=rng.integers(2**31))
    poses[:, layout.rotation] = rot.as_rotvec()
    if fk is None:
        from genusgrasp import hands

        batched = hands.batched_kinematics(hand)
    else:
        batched = jax.jit(jax.vmap(fk))
    frames = batched(jnp.asarray(poses, jnp.float32))
    gpos = np.asarray(frames.geom_pos, dtype=np.float64)
    gmat = np.asarray(frames.geom_mat, dtype=np.float64)
    types = np.asarray(hand.primitives.type)
    sizes = np.asarray(hand.primitives.size, dtype=np.float64)
    ext = _support_extent(types, sizes, gmat, nq)  # (n, g)
    front = np.einsum("bgi,bi->bg", gpos, -nq) + ext  # reach of each primitive along -n
    gi = np.argmax(front, axis=1)  # the hand's frontmost primitive meets the surface
    rows = np.arange(n)
    s = rng.uniform(surface_offset[0], surface_offset[1], n)
    poses[:, layout.translation] = q + nq * (s + ext[rows, gi])[:, None] - gpos[rows, gi]
    return poses
