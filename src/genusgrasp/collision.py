"""Collision tests of a hand against an object (and itself), and the swarm's first-contact
clamp.

:func:`make_collision` builds pure functions of one hand; the object enters every call as
an argument (``objects.ObjectArrays``), so the functions jit and vmap once per hand and
serve every object whose arrays have the same shapes.

Geometry
--------
The hand is its collision primitives (``Hand.primitives``: spheres, capsules, boxes,
cylinders, in MuJoCo conventions, see :mod:`genusgrasp.geometry`). The object is its
signed distance grid (``ObjectField``, negative inside) and its surface samples, grouped
in leaves.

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
     split in four, the rest are dropped. After ``box_levels`` levels the patch radius is
     below ``cover_error`` (see :func:`box_cover_error`). Penetrating a convex primitive
     means crossing its surface unless the object lies wholly inside it, which direction B
     catches.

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

First contact (the swarm's clamp)
---------------------------------
:func:`make_clamp` cuts a straight move ``x(t) = x0 + t (x1 - x0)`` in pose space at the
end of its collision-free prefix, sampled at sub-steps short enough that no primitive can
cross an object wall between two of them. The sub-step length is set from the motion
bound :func:`motion_levers`: no point of the hand moves faster (per unit ``t``) than

``mu = |dp| + |drotvec| * reach + sum_j |dq_j| * lever_j``

(wrist translation, rotation vector change times the hand's reach from the wrist — the
angular speed of ``exp(rotvec(t))`` is at most ``|drotvec|`` — and each finger joint's
speed times its lever arm, from the kinematic tree).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from genusgrasp.errors import UserError
from genusgrasp.geometry import (
    GEOM_BOX,
    GEOM_CAPSULE,
    GEOM_CYLINDER,
    GEOM_SPHERE,
    SUPPORTED_TYPES,
    axis_and_face_samples,
    primitive_params,
    sdf_primitive_xyz,
    segment_distance_xyz,
)
from genusgrasp.hands import (
    KINEMATICS_BATCH,
    Hand,
    batched_kinematics,
    make_kinematics,
    pad_rows,
)
from genusgrasp.objects import ObjectArrays, distance_lower_bound_xyz, interpolation_error
from genusgrasp.objects import sdf_xyz as field_sdf_xyz

__all__ = [
    "CollisionConfig",
    "CollisionFns",
    "CollisionResult",
    "GeomContacts",
    "HandGeometry",
    "box_cover_error",
    "free_prefix",
    "free_prefixes",
    "geometry_contacts",
    "geometry_contacts_batch",
    "hand_geometry",
    "label_states",
    "make_batch_clamp",
    "make_clamp",
    "make_collision",
    "map_rows_where",
    "min_primitive_thickness",
    "motion_levers",
    "pad_rows",
    "verdicts",
]

_BIG = 1e3  # metres; "far away"
_CERT_STRIDE = 4  # the labeller's certificates read every 4th axis ball and level-0 patch
LABEL_CHUNK = 64  # states per narrow-phase call of the batched labeller (32-256 measured)
CONTACT_PAIRS = 128  # (primitive, leaf) pairs the contact finder reads (64 would change 0.3-3.6 %)
FAST_CONTACT_PAIRS = 32  # ... for a state of a batch with at most this many within reach
CONTACT_CHUNK = 8  # states per call of the finder on CONTACT_PAIRS, for the others
_REACH_MARGIN = 1e-4  # metres; float32 rounding of a gap against its samples' distances


@dataclass(frozen=True)
class CollisionConfig:
    """Static settings of the collision stage (all lengths in metres).

    Attributes:
        tolerance: penetration depth up to which the hand only *touches* the object (or
            itself); deeper counts as colliding.
        cover_error: largest cover error ``delta`` of the hand samples (direction A).
        box_cell: edge length of the coarsest box/cylinder surface patches.
        box_keep: patches refined per level (all boxes and cylinders together). 12 and
            ``max_pairs`` 24 label every one of 16,384 near-surface states (both hands, mug
            and knot) as 24 and 48 do, at 1.4x the speed; python-fcl agreement is the same.
        box_levels: refinement levels (each halves the patch size).
        leaf_size: object surface samples per leaf (direction B).
        max_pairs: (primitive, leaf) pairs evaluated per state (direction B).
        self_collision: test ``Primitives.self_pairs`` too.
        self_spacing: sample spacing on boxes in self-collision pairs.
        clamp_substeps: checked sub-steps per swarm move (:func:`make_clamp`).
        clamp_step_fraction: a sub-step moves every hand point by at most this fraction
            of the thinnest primitive (:func:`min_primitive_thickness`).
    """

    tolerance: float = 2e-4
    cover_error: float = 1e-4
    box_cell: float = 0.016
    box_keep: int = 12
    box_levels: int = 5
    leaf_size: int = 32
    max_pairs: int = 24
    self_collision: bool = True
    self_spacing: float = 0.002
    clamp_substeps: int = 3
    clamp_step_fraction: float = 0.4

    def __post_init__(self):
        for name in ("tolerance", "cover_error", "box_cell", "self_spacing"):
            if not float(getattr(self, name)) > 0:
                raise UserError(f"CollisionConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("box_keep", "box_levels", "leaf_size", "max_pairs", "clamp_substeps"):
            if int(getattr(self, name)) < 1:
                raise UserError(f"CollisionConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < float(self.clamp_step_fraction) <= 0.5:
            raise UserError("CollisionConfig.clamp_step_fraction must be in (0, 0.5] (a "
                             "primitive must not cross a wall between two sub-steps), got "
                             f"{self.clamp_step_fraction}")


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


class GeomContacts(NamedTuple):
    """Contacts of one hand state where its collision geometry meets the object (fixed
    shape ``c``; GraspIt's contact model).

    Attributes:
        points: (c, 3) float, object surface samples within the contact threshold of a
            primitive, metres.
        normals: (c, 3) float, the mesh's INWARD unit face normal at each.
        mask: (c,) bool, a real contact (the rest are padding).
        geom: (c,) int, the primitive (index into ``Hand.primitives``) it touches.
    """

    points: jax.Array
    normals: jax.Array
    mask: jax.Array
    geom: jax.Array


class CollisionFns(NamedTuple):
    """Pure collision functions of one hand; the object is an argument.

    Attributes:
        check: ``(obj: ObjectArrays, pose (size,)) -> CollisionResult``.
        check_frames: ``(obj, geom_pos (g, 3), geom_mat (g, 3, 3)) -> CollisionResult``,
            the test on given primitive frames.
        check_batch: jitted ``(obj, poses (b, size)) -> CollisionResult`` of ``(b,)``
            arrays (the kinematics is compiled separately, so that each compiles once per
            batch shape): the full test on every state, the labeller's reference.
        label_batch: jitted ``(obj, poses (b, size)) -> (colliding (b,), depth (b,),
            full (b,))``, the batched labeller (:func:`label_states`): ``check_batch``'s
            verdict on every state, the full test run only where the broad phase's
            certificates decide nothing (``full``); ``depth`` is exact there and for free
            states, a lower bound above the tolerance elsewhere.
        motion_bound: ``(x0 (size,), x1 (size,)) -> ()``, the largest speed of any hand
            point per unit t along the straight move.
        contacts: ``(obj, pose, threshold, per_primitive, count) -> GeomContacts``
            (:func:`geometry_contacts`; the last three static).
        contacts_batch: ``(obj, poses (b, size), threshold, per_primitive, count) ->
            GeomContacts`` of ``(b, ...)`` arrays, ``contacts`` of every state bit for bit
            (:func:`geometry_contacts_batch`; the last three static; trace it in a jit).
        geometry: the host-side arrays (:class:`HandGeometry`), for references and tests.
        min_thickness: the thinnest primitive (metres, :func:`min_primitive_thickness`).
    """

    check: Any
    check_frames: Any
    check_batch: Any
    label_batch: Any
    motion_bound: Any
    contacts: Any
    contacts_batch: Any
    geometry: Any
    min_thickness: float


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
    self_count: np.ndarray   # (n_src,) int, samples of each source (the rest repeat the first)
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


class _Patches(NamedTuple):
    """Level-0 surface patches of boxes and cylinders (lists, one row per patch)."""

    centre: list
    u: list
    v: list
    geom: list
    kind: list


def _box_patches(i: int, s: np.ndarray, cell: float, out: _Patches) -> None:
    """Face patches of box ``i`` (half extents ``s``), edges at most ``cell``."""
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
                    out.centre.append(c)
                    out.u.append(u)
                    out.v.append(v)
                    out.geom.append(i)
                    out.kind.append(0)


def _cylinder_patches(i: int, r: float, h: float, cell: float, out: _Patches) -> None:
    """Side patches in (angle, z) and square cap patches clipped to the disk."""
    na = max(4, int(np.ceil(2 * np.pi * r / cell)))
    nz = max(1, int(np.ceil(2 * h / cell)))
    for a in _grid(na):
        for z in _grid(nz):
            out.centre.append([np.pi * a, 0.0, z * h])  # (angle, unused, z)
            out.u.append([np.pi / na, 0.0, 0.0])
            out.v.append([0.0, 0.0, h / nz])
            out.geom.append(i)
            out.kind.append(1)
    n1 = max(1, int(np.ceil(2 * r / cell)))
    for sign in (-1.0, 1.0):
        for x1 in _grid(n1):
            for x2 in _grid(n1):
                out.centre.append([x1 * r, x2 * r, sign * h])
                out.u.append([r / n1, 0.0, 0.0])
                out.v.append([0.0, r / n1, 0.0])
                out.geom.append(i)
                out.kind.append(2)


def _cover(types, sizes, config: CollisionConfig):
    """Direction A's cover: bounding radii, axis balls of spheres and capsules, patches of
    boxes and cylinders, and the cover error."""
    bound = np.zeros(len(types))
    axis_pts, axis_rad, axis_geom = [], [], []
    patches = _Patches([], [], [], [], [])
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
            _box_patches(i, s, cell, patches)
        else:
            bound[i] = float(np.hypot(r, h))
            _cylinder_patches(i, r, h, cell, patches)
    has_cells = len(patches.centre) > 0
    if not has_cells:  # keep fixed non-empty shapes
        patches = _Patches([[0.0, 0.0, 0.0]], [[0.0] * 3], [[0.0] * 3], [0], [-1])
    if not axis_pts:
        axis_pts, axis_rad, axis_geom = [[0.0, 0.0, 0.0]], [-_BIG], [0]
    capsule_like = np.isin(types, (GEOM_SPHERE, GEOM_CAPSULE))
    cap_err = float(config.cover_error) if capsule_like.any() else 0.0
    cover = max(cap_err, box_cover_error(config) if has_cells else 0.0)
    axis = (np.asarray(axis_pts, np.float64), np.asarray(axis_rad, np.float64),
            np.asarray(axis_geom, np.int32))
    return bound, axis, patches, cover


def _self_samples(pairs, types, sizes, spacing: float):
    """Self-collision pairs: swept-segment pairs, directed pairs with a box, and the
    sampled sources of the latter (:func:`geometry.axis_and_face_samples`)."""
    is_box = types == GEOM_BOX
    seg = [p for p in pairs if not (is_box[p[0]] or is_box[p[1]])]
    boxp = []
    for a, b in pairs:
        if is_box[a]:
            boxp.append((a, b))
        if is_box[b]:
            boxp.append((b, a))
    sources = sorted({int(b) for _, b in boxp})
    samples = [axis_and_face_samples(types[i], sizes[i], spacing) for i in sources]
    smax = max([len(p) for p, _ in samples] + [1])
    self_points = np.zeros((len(sources), smax, 3))
    self_radius = np.zeros((len(sources), smax))
    self_count = np.asarray([len(p) for p, _ in samples], dtype=np.int64)
    for k, (pts, rad) in enumerate(samples):
        n = len(pts)
        self_points[k, :n] = pts
        self_points[k, n:] = pts[0]
        self_radius[k, :n] = rad
        self_radius[k, n:] = rad[0]
    slot = {i: k for k, i in enumerate(sources)}
    box_src_slot = np.asarray([slot[int(b)] for _, b in boxp], dtype=np.int32)
    return (np.asarray(seg, dtype=np.int32).reshape(-1, 2),
            np.asarray(boxp, dtype=np.int32).reshape(-1, 2), self_points, self_radius,
            box_src_slot, self_count)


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
        raise UserError("the hand has no collision primitives; give its geoms contype/conaffinity")
    bad = [str(primitives.names[i]) for i in range(g) if types[i] not in SUPPORTED_TYPES]
    if bad:
        raise UserError(
            f"collision primitives {bad} have unsupported geom types (only sphere, capsule, "
            "cylinder and box are supported); replace them in the hand MJCF"
        )
    bound, (axis_pts, axis_rad, axis_geom), patches, cover = _cover(types, sizes, config)
    pairs = np.asarray(getattr(primitives, "self_pairs", np.zeros((0, 2))), dtype=np.int32)
    seg, boxp, self_points, self_radius, box_src_slot, self_count = _self_samples(
        pairs.reshape(-1, 2), types, sizes, float(config.self_spacing))
    return HandGeometry(
        types=types,
        sizes=sizes,
        bound_radius=bound,
        axis_points=axis_pts,
        axis_radius=axis_rad,
        axis_geom=axis_geom,
        cell_centre=np.asarray(patches.centre, dtype=np.float64),
        cell_u=np.asarray(patches.u, dtype=np.float64),
        cell_v=np.asarray(patches.v, dtype=np.float64),
        cell_geom=np.asarray(patches.geom, dtype=np.int32),
        cell_kind=np.asarray(patches.kind, dtype=np.int32),
        cover_error=cover,
        seg_pairs=seg,
        box_pairs=boxp,
        self_points=self_points,
        self_radius=self_radius,
        box_src_slot=box_src_slot,
        self_count=self_count,
        self_error=float(config.self_spacing) / np.sqrt(2.0),
    )


def min_primitive_thickness(primitives) -> float:
    """Smallest thickness (m) of any collision primitive (capsule/sphere/cylinder
    diameter, smallest box edge)."""
    t = [2.0 * float(min(size)) if int(typ) == GEOM_BOX else 2.0 * float(size[0])
         for typ, size in zip(primitives.type, primitives.size, strict=True)]
    return min(t) if t else 0.01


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
    # Each body's bound is a set of spheres (centre in the body's frame, radius) that hold
    # its subtree's geoms: a rigidly attached child's spheres are carried over exactly (a
    # chain of rigid bodies that doubles back, a mount and an arm above a palm, stays
    # tight); a jointed child becomes one sphere about its origin.
    spheres: list[list[tuple[np.ndarray, float]]] = [[] for _ in range(nb)]
    rad = np.zeros(nb)
    for b in range(nb - 1, -1, -1):
        own = [(np.asarray(m.geom_pos[gi], np.float64), float(m.geom_rbound[gi]))
               for gi in range(m.ngeom) if gi in geom_ids and m.geom_bodyid[gi] == b]
        for c in range(b + 1, nb):
            if m.body_parentid[c] != b or c == b:
                continue
            if m.body_jntnum[c] == 0:
                rot = np.zeros(9)
                mujoco.mju_quat2Mat(rot, m.body_quat[c])
                own.extend((m.body_pos[c] + rot.reshape(3, 3) @ p, r) for p, r in spheres[c])
                continue
            extra = 0.0
            for j in range(m.body_jntadr[c], m.body_jntadr[c] + m.body_jntnum[c]):
                if m.jnt_type[j] == 2:  # slide
                    extra += float(np.max(np.abs(m.jnt_range[j]))) if m.jnt_limited[j] else 1.0
                elif m.jnt_type[j] == 3:  # hinge
                    extra += 2 * float(np.linalg.norm(m.jnt_pos[j]))
            own.append((np.asarray(m.body_pos[c], np.float64), extra + rad[c]))
        spheres[b] = own
        rad[b] = max((float(np.linalg.norm(p)) + r for p, r in own), default=0.0)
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
# The collision functions: one hand's constants (a _Kernel) and pure functions of it.


class _Kernel(NamedTuple):
    """One hand's constants of the test (closed over; never traced).

    Points are coordinate triples (see :mod:`geometry`); a primitive's frame is its
    ``_frames`` column ``(px, py, pz, m00, m01, ..., m22)``.
    """

    params: jax.Array   # (6, g) float32, geometry.primitive_params columns
    cylinders: bool     # some primitive is a cylinder
    ax_z: jax.Array     # (a,) float32, axis ball centres (local z; x = y = 0)
    ax_r: jax.Array     # (a,) float32
    ax_g: np.ndarray    # (a,) int
    cells: jax.Array    # (10, c) float32: level-0 patch centre, half edges u, v, owner radius
    c_g: np.ndarray     # (c,) int
    c_k: jax.Array      # (c,) int32, patch kind (-1 none, 0 flat, 1 cylinder side, 2 cap)
    has_cells: bool
    keep: int           # patches refined per level
    levels: int
    seg_a: np.ndarray   # (k1,) int, swept-segment self pairs
    seg_b: np.ndarray
    seg_h: jax.Array    # (2, k1) float32, half lengths of the pairs' segments
    seg_r: jax.Array    # (k1,) float32, summed radii
    box: tuple[_BoxPairs, ...]  # directed self pairs with a box, by source sample count
    do_self: bool
    tolerance: float
    max_pairs: int
    cert_ax: np.ndarray  # (a',) int, the axis balls the certificates read (a subset)
    cert_cover: jax.Array  # (a',) float32, radii of balls about them that cover their primitives
    cert_bound: np.ndarray  # (b,) int, primitives without axis balls (boxes, cylinders)
    cert_bound_r: jax.Array  # (b,) float32, their bounding-sphere radii about their origins
    cert_cell: np.ndarray  # (c',) int, the level-0 patches the certificates read


class _BoxPairs(NamedTuple):
    """Directed self pairs with a box target whose sources have about as many samples:
    each source's samples are padded (repeating its first) to the largest in the group."""

    t: np.ndarray     # (k,) int, target boxes
    s: np.ndarray     # (k,) int, sources
    pts: jax.Array    # (3, k, s) float32, source samples (source frame)
    rad: jax.Array    # (k, s) float32
    half: jax.Array   # (3, k, 1) float32, target half extents


def _box_groups(geo: HandGeometry) -> tuple[_BoxPairs, ...]:
    """The box self pairs in groups of sources within 2x of each other's sample count.

    One array padded to the largest source would make every pair pay for it: the Shadow
    hand's palm box has 5,458 samples at 2 mm, its other box pairs' sources 13-24, so its
    38 pairs cost 207k point distances a state padded and 11k grouped."""
    f32 = jnp.float32
    if not len(geo.box_pairs):
        return ()
    counts = geo.self_count[geo.box_src_slot]
    key = np.ceil(np.log2(np.maximum(counts, 1))).astype(int)
    groups = []
    for k in np.unique(key):
        idx = np.flatnonzero(key == k)
        n = int(counts[idx].max())
        t, src = geo.box_pairs[idx, 0], geo.box_pairs[idx, 1]
        slot = geo.box_src_slot[idx]
        groups.append(_BoxPairs(
            t=t, s=src, pts=jnp.asarray(np.moveaxis(geo.self_points[slot, :n], -1, 0), f32),
            rad=jnp.asarray(geo.self_radius[slot, :n], f32),
            half=jnp.asarray(geo.sizes[t].T[:, :, None], f32)))
    return tuple(groups)


def _kernel(geo: HandGeometry, config: CollisionConfig) -> _Kernel:
    f32 = jnp.float32
    types, sizes = geo.types, geo.sizes
    cells = np.concatenate([geo.cell_centre.T, geo.cell_u.T, geo.cell_v.T,
                            sizes[geo.cell_geom, 0][None]], axis=0)
    seg_a, seg_b = geo.seg_pairs[:, 0], geo.seg_pairs[:, 1]
    half = np.where(types == GEOM_SPHERE, 0.0, sizes[:, 1])
    cert_ax, cert_cover, cert_bound = _certificate_cover(geo)
    return _Kernel(
        params=jnp.asarray(primitive_params(types, sizes).T, f32),
        cylinders=bool(np.any(types == GEOM_CYLINDER)),
        ax_z=jnp.asarray(geo.axis_points[:, 2], f32), ax_r=jnp.asarray(geo.axis_radius, f32),
        ax_g=geo.axis_geom, cells=jnp.asarray(cells, f32), c_g=geo.cell_geom,
        c_k=jnp.asarray(geo.cell_kind, jnp.int32), has_cells=bool((geo.cell_kind >= 0).any()),
        keep=min(int(config.box_keep), len(geo.cell_kind)), levels=int(config.box_levels),
        seg_a=seg_a, seg_b=seg_b, seg_h=jnp.asarray(np.stack([half[seg_a], half[seg_b]]), f32),
        seg_r=jnp.asarray(sizes[seg_a, 0] + sizes[seg_b, 0], f32),
        box=_box_groups(geo),
        do_self=bool(config.self_collision) and len(geo.seg_pairs) + len(geo.box_pairs) > 0,
        tolerance=float(config.tolerance), max_pairs=int(config.max_pairs),
        cert_ax=cert_ax, cert_cover=jnp.asarray(cert_cover, f32), cert_bound=cert_bound,
        cert_bound_r=jnp.asarray(geo.bound_radius[cert_bound], f32),
        cert_cell=np.flatnonzero(geo.cell_kind >= 0)[::_CERT_STRIDE],
    )


def _certificate_cover(geo: HandGeometry):
    """The broad phase's balls: every ``_CERT_STRIDE``-th axis ball of each sphere and
    capsule and its last, each with the radius ``r + a`` of a ball that covers its share of
    the primitive (``a`` the largest axial distance to the end of its share: half-way to the
    next chosen ball, or to the segment's end), and the primitives without axis balls
    (covered by their bounding spheres). Returns ``(indices (a',), cover (a',), bound (b,))``.

    Every point of a capsule is within ``r`` of its axis point ``z``, and ``z`` is within
    ``a`` of the chosen ball whose share holds it, so the balls cover the capsule.
    """
    sizes, types = geo.sizes, geo.types
    capsule_like = np.isin(types, (GEOM_SPHERE, GEOM_CAPSULE))
    idx, cover = [], []
    for g in np.flatnonzero(capsule_like):
        own = np.flatnonzero(geo.axis_geom == g)
        own = own[np.argsort(geo.axis_points[own, 2])]
        pick = np.unique(np.append(own[::_CERT_STRIDE], own[-1]))
        pick = pick[np.argsort(geo.axis_points[pick, 2])]
        z = geo.axis_points[pick, 2]
        h = 0.0 if types[g] == GEOM_SPHERE else float(sizes[g, 1])
        edges = np.concatenate([[-h], (z[1:] + z[:-1]) / 2, [h]])
        reach = np.maximum(z - edges[:-1], edges[1:] - z)
        idx.extend(pick.tolist())
        cover.extend((float(sizes[g, 0]) + reach).tolist())
    return (np.asarray(idx, np.int64), np.asarray(cover, np.float64),
            np.flatnonzero(~capsule_like))


def _frames(pos, mat):
    """``(12, g)`` frame columns of primitives at ``pos (g, 3)``, ``mat (g, 3, 3)``."""
    pos = jnp.asarray(pos, jnp.float32)
    mat = jnp.asarray(mat, jnp.float32)
    return jnp.concatenate([pos.T, mat.reshape(-1, 9).T], axis=0)


def _to_world(fr, x, y, z):
    """Local coordinates -> world, ``fr`` a ``(12, ...)`` frame broadcastable with them."""
    return (fr[0] + fr[3] * x + fr[4] * y + fr[5] * z,
            fr[1] + fr[6] * x + fr[7] * y + fr[8] * z,
            fr[2] + fr[9] * x + fr[10] * y + fr[11] * z)


def _to_local(fr, x, y, z):
    """World coordinates -> the frame ``fr`` (``(12, ...)``, broadcastable)."""
    dx, dy, dz = x - fr[0], y - fr[1], z - fr[2]
    return (fr[3] * dx + fr[6] * dy + fr[9] * dz,
            fr[4] * dx + fr[7] * dy + fr[10] * dz,
            fr[5] * dx + fr[8] * dy + fr[11] * dz)


def _axis_min(k: _Kernel, field, fr):
    """Direction A on spheres and capsules: smallest ``f(p_i) - rho_i`` over the axis
    balls (their centres are ``(0, 0, z)`` in the primitive's frame)."""
    f = fr[:, k.ax_g]
    x, y, z = f[0] + f[5] * k.ax_z, f[1] + f[8] * k.ax_z, f[2] + f[11] * k.ax_z
    return jnp.min(field_sdf_xyz(field, x, y, z) - k.ax_r)


def _patch_points(k: _Kernel, q, kind):
    """Local patch centres and radii of patches ``q (10, n)`` (centre, u, v, owner
    radius) of kinds ``kind (n,)``: flat patches, cylinder side patches in (angle, z),
    cap patches clipped into the disk (such a centre stays within the cell's diagonal)."""
    cx, cy, cz = q[0], q[1], q[2]
    hu = jnp.sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5])
    hv = jnp.sqrt(q[6] * q[6] + q[7] * q[7] + q[8] * q[8])
    rad = jnp.sqrt(hu * hu + hv * hv)
    if not k.cylinders:
        return (cx, cy, cz), rad
    r = q[9]
    side = kind == 1
    cap = kind == 2
    rr = jnp.sqrt(cx * cx + cy * cy)
    shrink = jnp.where(cap, jnp.minimum(1.0, r / jnp.maximum(rr, 1e-12)), 1.0)
    x = jnp.where(side, r * jnp.cos(cx), cx * shrink)
    y = jnp.where(side, r * jnp.sin(cx), cy * shrink)
    rad = jnp.where(side, jnp.sqrt((r * hu) ** 2 + hv * hv), jnp.where(cap, 2.0 * rad, rad))
    return (x, y, cz), rad  # arc length bounds the chord of a side patch


_CHILD = np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]], np.float32)


def _cells_min(k: _Kernel, field, fr):
    """Coarse-to-fine smallest field value over the box/cylinder surfaces (an upper bound
    of the true minimum, within the cover error)."""
    q, kind, f_of = k.cells, k.c_k, fr[:, k.c_g]
    best = jnp.array(_BIG, jnp.float32)
    for level in range(k.levels + 1):
        local, rad = _patch_points(k, q, kind)
        f = field_sdf_xyz(field, *_to_world(f_of, *local))
        f = jnp.where(kind >= 0, f, _BIG)
        best = jnp.minimum(best, jnp.min(f))
        if level == k.levels:
            break
        n = f.shape[0]
        if k.keep < n:
            order = jax.lax.top_k(-(f - rad), k.keep)[1]
            q, kind, f_of = q[:, order], kind[order], f_of[:, order]
        # split every kept patch in four: centre +- u/2 +- v/2, half edges halved
        u, v = q[3:6] / 2, q[6:9] / 2
        q = jnp.concatenate([
            jnp.concatenate([q[0:3] + su * u + sv * v, u, v, q[9:]], axis=0)
            for su, sv in _CHILD], axis=1)
        kind = jnp.tile(kind, 4)
        f_of = jnp.tile(f_of, (1, 4))
    return best


def _self_distance(k: _Kernel, fr):
    """Smallest signed distance between the primitives of the self-collision pairs."""
    d = jnp.array(_BIG, jnp.float32)
    if len(k.seg_a):
        fa, fb = fr[:, k.seg_a], fr[:, k.seg_b]
        ha, hb = k.seg_h[0], k.seg_h[1]
        za, zb = (fa[5], fa[8], fa[11]), (fb[5], fb[8], fb[11])
        a0 = tuple(fa[i] - ha * za[i] for i in range(3))
        a1 = tuple(fa[i] + ha * za[i] for i in range(3))
        b0 = tuple(fb[i] - hb * zb[i] for i in range(3))
        b1 = tuple(fb[i] + hb * zb[i] for i in range(3))
        d = jnp.minimum(d, jnp.min(segment_distance_xyz(a0, a1, b0, b1) - k.seg_r))
    zero = jnp.zeros((), jnp.float32)
    for g in k.box:
        wp = _to_world(fr[:, g.s][:, :, None], *g.pts)  # (k, s) each
        lx, ly, lz = _to_local(fr[:, g.t][:, :, None], *wp)
        box = (g.half[0], g.half[1], g.half[2], zero, zero, zero - 1.0)
        dist = sdf_primitive_xyz(lx, ly, lz, box, cylinders=False) - g.rad
        d = jnp.minimum(d, jnp.min(dist))
    return d


def _nearest_pairs(k: _Kernel, obj: ObjectArrays, fr, pairs: int):
    """Signed distances of the object samples of the ``pairs`` (primitive, leaf) pairs
    nearest by bounding-sphere gap: ``(gi (P,), li (P,), d (P, L), gap (g * K,), P)``.

    The leaf-centre distance to a primitive, less the leaf radius, is a lower bound on the
    distance of every sample of the leaf (the primitive sdf is 1-Lipschitz).
    """
    n_prim, n_leaves = fr.shape[1], obj.leaf_centre.shape[0]
    n_pairs = min(int(pairs), n_leaves * n_prim)
    centre = jnp.moveaxis(obj.leaf_centre, -1, 0)  # (3, K)
    local = _to_local(fr[:, :, None], *centre)  # (g, K) each
    gap = sdf_primitive_xyz(*local, k.params[:, :, None], k.cylinders) - obj.leaf_radius
    gap = gap.reshape(-1)
    _, order = jax.lax.top_k(-gap, n_pairs)
    gi, li = order // n_leaves, order % n_leaves
    points = jnp.moveaxis(obj.leaf_points, -1, 0)[:, li]  # (3, P, L)
    local = _to_local(fr[:, gi][:, :, None], *points)
    d = sdf_primitive_xyz(*local, k.params[:, gi][:, :, None], k.cylinders)
    return gi, li, d, gap, n_pairs


def _check_frames(k: _Kernel, obj: ObjectArrays, pos, mat) -> CollisionResult:
    """The test of one state given its primitive frames ``pos (g, 3)``, ``mat (g, 3, 3)``."""
    fr = _frames(pos, mat)
    # A: hand samples against the object field
    a_val = _axis_min(k, obj.field, fr)
    if k.has_cells:
        a_val = jnp.minimum(a_val, _cells_min(k, obj.field, fr))
    # B: object surface samples against the primitives, on the nearest (primitive, leaf)
    gi, li, d, gap, n_pairs = _nearest_pairs(k, obj, fr, k.max_pairs)
    b_val = jnp.min(d)
    clearance = jnp.minimum(a_val, b_val)
    depth = jnp.maximum(-clearance, 0.0)
    sd = _self_distance(k, fr) if k.do_self else jnp.array(_BIG, jnp.float32)
    self_depth = jnp.maximum(-sd, 0.0)
    total = jnp.maximum(depth, self_depth)
    return CollisionResult(colliding=total > k.tolerance, depth=total, clearance=clearance,
                           self_depth=self_depth, overflow=jnp.sum(gap < 0) > n_pairs)


class _Certificate(NamedTuple):
    colliding: jax.Array  # () bool, the full test would say colliding
    free: jax.Array       # () bool, the full test would say free (object clearance > 0)
    depth: jax.Array      # () float32, exact when free, a lower bound when colliding


def _certify(k: _Kernel, obj: ObjectArrays, pos, mat) -> _Certificate:
    """The labeller's broad phase on one state: cheap certificates of the full test's
    verdict (:func:`_check_frames`), from a quarter of the axis balls and of the level-0
    patches, the bounding spheres of boxes and cylinders, and the exact self test.

    - *Colliding*: the full test's depth is at least ``max_i rho_i - f(p_i)`` over its
      axis balls and ``-f`` at its level-0 patch centres; over a subset of them it is a
      lower bound, so a value beyond the tolerance (or a self-collision) is its verdict.
    - *Free*: the primitives lie in balls ``B(c, R)`` (:func:`_certificate_cover`; boxes and
      cylinders: their bounding spheres). With ``lb(c)`` the lower bound of the object's
      true distance (``objects.distance_lower_bound_xyz``) and ``e`` the field's
      interpolation error, every field value the full test reads in such a ball, less the
      radius of the full test's own ball there, is at least ``lb(c) - R - e``, and every
      surface sample's exact distance to the primitive at least ``lb(c) - R``. When
      ``lb(c) - R > e`` for every ball and the hand is clear of itself, the full test finds
      a positive clearance in both directions: depth is the self depth, below the tolerance.
    """
    fr = _frames(pos, mat)
    a_val = margin = jnp.array(_BIG, jnp.float32)
    if len(k.cert_ax):
        f = fr[:, k.ax_g[k.cert_ax]]
        z, r = k.ax_z[k.cert_ax], k.ax_r[k.cert_ax]
        x, y, zz = f[0] + f[5] * z, f[1] + f[8] * z, f[2] + f[11] * z
        f_ax = field_sdf_xyz(obj.field, x, y, zz)
        a_val = jnp.min(f_ax - r)
        margin = jnp.min(distance_lower_bound_xyz(obj.field, x, y, zz, f_ax) - k.cert_cover)
    if len(k.cert_bound):
        b = fr[:, k.cert_bound]
        margin = jnp.minimum(margin, jnp.min(
            distance_lower_bound_xyz(obj.field, b[0], b[1], b[2]) - k.cert_bound_r))
    if len(k.cert_cell):
        q, kind = k.cells[:, k.cert_cell], k.c_k[k.cert_cell]
        local, _ = _patch_points(k, q, kind)
        a_val = jnp.minimum(a_val, jnp.min(field_sdf_xyz(
            obj.field, *_to_world(fr[:, k.c_g[k.cert_cell]], *local))))
    sd = _self_distance(k, fr) if k.do_self else jnp.array(_BIG, jnp.float32)
    self_depth = jnp.maximum(-sd, 0.0)
    depth = jnp.maximum(-a_val, self_depth)
    colliding = depth > k.tolerance
    free = (margin > interpolation_error(obj.field)) & ~colliding
    # free: the object's clearance is positive, so the full test's depth is the self depth
    return _Certificate(colliding=colliding, free=free,
                        depth=jnp.where(colliding, depth, self_depth))


def map_rows_where(fn, take, xs, init, chunk: int):
    """``init`` with the rows where ``take`` replaced by ``fn``'s, computed only there.

    ``fn(*rows) -> outputs``, batched: rows ``(c, ...)`` of each of ``xs`` (a tuple of
    ``(b, ...)`` arrays) to a tuple of ``(c, ...)`` arrays shaped like ``init``'s. The
    ``take`` rows (``(b,)`` bool) are gathered first (argsort, stable), ``chunk`` at a
    time, in a ``while_loop`` over as many chunks as there are: the cost is that of the
    rows taken, rounded up to a chunk, while every shape stays fixed. A row gathered twice
    (the padding of the last chunk) gets the same value twice.
    """
    b = take.shape[0]
    c = min(int(chunk), b)
    order = jnp.argsort(~take, stable=True)  # taken rows first
    if b % c:  # pad to whole chunks with the last index
        order = jnp.concatenate([order, jnp.full(c - b % c, order[-1], order.dtype)])
    n_chunks = (jnp.sum(take) + c - 1) // c

    def body(carry):
        i, out = carry
        sel = jax.lax.dynamic_slice(order, (i * c,), (c,))
        res = fn(*(x[sel] for x in xs))
        keep = take[sel]
        out = tuple(o.at[sel].set(jnp.where(keep.reshape((c,) + (1,) * (r.ndim - 1)), r,
                                            o[sel]))
                    for o, r in zip(out, res, strict=True))
        return i + 1, out

    _, out = jax.lax.while_loop(lambda carry: carry[0] < n_chunks, body,
                                (jnp.int32(0), tuple(init)))
    return out


def _label_frames(k: _Kernel, chunk: int, obj: ObjectArrays, pos, mat):
    """Labels of a batch of states (``pos (b, g, 3)``, ``mat (b, g, 3, 3)``): the broad
    phase (:func:`_certify`) on all of them, then the full test on the undecided ones only,
    gathered ``chunk`` at a time (a ``while_loop`` over as many chunks as needed).

    Returns ``(colliding (b,) bool, depth (b,) float32, full (b,) bool)``: the verdict is
    the full test's for every state; ``depth`` is the full test's where ``full`` and for
    certified free states, a lower bound above the tolerance for certified colliding ones.
    """
    cert = jax.vmap(partial(_certify, k), in_axes=(None, 0, 0))(obj, pos, mat)
    open_ = ~(cert.free | cert.colliding)
    full_test = jax.vmap(partial(_check_frames, k), in_axes=(None, 0, 0))

    def narrow(p, m):
        res = full_test(obj, p, m)
        return res.colliding, res.depth

    col, dep = map_rows_where(narrow, open_, (pos, mat), (cert.colliding, cert.depth), chunk)
    return col, dep, open_


def geometry_contacts(k: _Kernel, obj: ObjectArrays, pos, mat, threshold: float,
                      per_primitive: int, count: int, pairs: int = CONTACT_PAIRS) -> GeomContacts:
    """Where the hand's primitives meet the object (GraspIt's contact model, fixed shape).

    Every object surface sample within ``threshold`` (metres, of the primitive's exact
    signed distance; penetrating samples count) of a primitive is a candidate, with the
    mesh's own face normal there. Candidates come from the ``pairs`` (primitive, leaf)
    pairs nearest by bounding-sphere gap (as direction B of the collision test). Each
    primitive keeps its ``per_primitive`` nearest candidates, a small patch (a flat pad on
    a face is several contacts); ``count`` are returned, every touching primitive's nearest
    first, then the second nearest of each, and so on.

    Selection is by ``top_k`` only (no sort): the ``per_primitive`` nearest of each pair,
    then of each primitive over its pairs (a primitive's nearest samples are among its
    pairs' nearest), then the ``count`` first in (rank, distance) order.
    """
    return _contacts_and_reach(k, obj, pos, mat, threshold, per_primitive, count, pairs)[0]


def _contacts_and_reach(k: _Kernel, obj: ObjectArrays, pos, mat, threshold: float,
                        per_primitive: int, count: int, pairs: int):
    """:func:`geometry_contacts` and the number of (primitive, leaf) pairs whose
    bounding-sphere gap is within ``threshold + _REACH_MARGIN``: the only pairs that can
    hold a sample within ``threshold`` of its primitive (``()`` int32)."""
    fr = _frames(pos, mat)
    n_prim = fr.shape[1]
    m = int(per_primitive)
    gi, li, d, gap, _ = _nearest_pairs(k, obj, fr, int(pairs))
    reach = jnp.sum(gap <= threshold + _REACH_MARGIN, dtype=jnp.int32)
    neg, j = jax.lax.top_k(-d, min(m, d.shape[1]))  # (P, m): each pair's nearest samples
    flat = (li[:, None] * d.shape[1] + j).reshape(-1)  # sample index into the leaves
    score = jnp.where(-neg <= threshold, -neg, jnp.inf).reshape(-1)  # (P m,)
    mine = jnp.repeat(gi, neg.shape[1])[None] == jnp.arange(n_prim)[:, None]  # (g, P m)
    neg_g, pick = jax.lax.top_k(jnp.where(mine, -score[None], -jnp.inf), m)  # (g, m)
    valid = jnp.isfinite(neg_g)
    # every touching primitive's nearest first, then the second nearest of each, ...
    rank = jnp.broadcast_to(jnp.arange(m)[None], (n_prim, m))
    key = jnp.where(valid, rank + jnp.arctan(-neg_g) / jnp.pi, jnp.inf)  # |atan/pi| < 0.5
    n_out = min(int(count), n_prim * m)
    _, order = jax.lax.top_k(-key.reshape(-1), n_out)
    sample = flat[pick.reshape(-1)[order]]
    mask = valid.reshape(-1)[order]
    geom = jnp.repeat(jnp.arange(n_prim), m)[order]
    points = obj.leaf_points.reshape(-1, 3)[sample]
    normals = -obj.leaf_normals.reshape(-1, 3)[sample]
    if n_out < int(count):  # fewer candidates than slots: pad
        extra = int(count) - n_out
        points = jnp.concatenate([points, jnp.zeros((extra, 3), points.dtype)])
        normals = jnp.concatenate([normals, jnp.zeros((extra, 3), normals.dtype)])
        mask = jnp.concatenate([mask, jnp.zeros(extra, bool)])
        geom = jnp.concatenate([geom, jnp.zeros(extra, geom.dtype)])
    return GeomContacts(points=points, normals=normals, mask=mask,
                        geom=geom.astype(jnp.int32)), reach


def geometry_contacts_batch(k: _Kernel, obj: ObjectArrays, pos, mat, threshold: float,
                            per_primitive: int, count: int, pairs: int = CONTACT_PAIRS,
                            fast_pairs: int = FAST_CONTACT_PAIRS,
                            chunk: int = CONTACT_CHUNK) -> GeomContacts:
    """:func:`geometry_contacts` of a batch of states (``pos (b, g, 3)``, ``mat (b, g, 3,
    3)``), bit for bit, at the cost of ``fast_pairs`` pairs for most states.

    A sample is a candidate only within ``threshold`` of its primitive, and no sample of
    a pair is nearer than the pair's bounding-sphere gap (the primitive's signed distance
    is 1-Lipschitz), so only the pairs with a gap within the threshold can hold a
    candidate. Where there are at most ``fast_pairs`` of them (most states: a Barrett swarm
    on the mug has a median of 6 within 5 mm, and 99 % at most 32), they are the first
    ``fast_pairs`` of the ``pairs`` nearest in ``top_k``'s order (ties: lower index
    first), so the finder run on ``fast_pairs`` gives every output of the one on
    ``pairs``: the same candidates in the same columns, and the same padding. The states
    with more are run again on ``pairs``, ``chunk`` at a time (``map_rows_where``).

    It is for batches where most states have few pairs within reach, such as a swarm's
    (the energy of 200 Barrett particles on the mug: 26 -> 12 ms). Where many states have many
    (a palm on the surface, closed grasps: a third to a half over 32 within 5 mm), the
    second run's small chunks cost more than the vmapped finder on every state, and so
    does a ``lax.cond`` between the two: the archive keeps the vmapped finder.
    """
    fast = jax.vmap(lambda p, m: _contacts_and_reach(
        k, obj, p, m, threshold, per_primitive, count, min(fast_pairs, pairs)),
        in_axes=(0, 0))
    con, reach = fast(pos, mat)
    if fast_pairs >= pairs:
        return con

    def full(p, m):
        return tuple(jax.vmap(lambda a, b: geometry_contacts(
            k, obj, a, b, threshold, per_primitive, count, pairs))(p, m))

    return GeomContacts(*map_rows_where(full, reach > fast_pairs, (pos, mat), tuple(con),
                                        chunk))


def _motion_bound(layout, reach: float, lever, coupling, x0, x1):
    dx = jnp.asarray(x1, jnp.float32) - jnp.asarray(x0, jnp.float32)
    dq = coupling @ dx[layout.dofs] if coupling.size else jnp.zeros(0)
    return (jnp.linalg.norm(dx[layout.translation])
            + jnp.linalg.norm(dx[layout.rotation]) * reach
            + jnp.sum(jnp.abs(dq) * lever))


def make_collision(hand: Hand, config: CollisionConfig = CollisionConfig()) -> CollisionFns:
    """Build the pure collision functions of ``hand`` (the object is their argument).

    Args:
        hand: ``hands.Hand``.
        config: collision settings.

    Returns:
        :class:`CollisionFns`.
    """
    if not isinstance(hand, Hand):
        raise UserError(f"hand must be a hands.Hand (from load_hand), got {type(hand)!r}")
    if not isinstance(config, CollisionConfig):
        raise UserError(f"config must be a CollisionConfig, got {type(config)!r}")
    fk = make_kinematics(hand)
    batched_fk = batched_kinematics(hand)
    geo = hand_geometry(hand.primitives, config)
    k = _kernel(geo, config)
    reach, lever = motion_levers(hand.mj_model, hand.primitives.geom_id)
    motion_bound = partial(_motion_bound, hand.layout, float(reach),
                           jnp.asarray(lever, jnp.float32),
                           jnp.asarray(np.asarray(hand.coupling), jnp.float32))
    check_frames = partial(_check_frames, k)

    def check(obj, pose):
        frames = fk(pose)
        return check_frames(obj, frames.geom_pos, frames.geom_mat)

    vmapped = jax.jit(jax.vmap(check_frames, in_axes=(None, 0, 0)))

    def contacts(obj, pose, threshold, per_primitive, count):
        frames = fk(pose)
        return geometry_contacts(k, obj, frames.geom_pos, frames.geom_mat, threshold,
                                 per_primitive, count)

    def contacts_batch(obj, poses, threshold, per_primitive, count):
        frames = jax.vmap(fk)(poses)
        return geometry_contacts_batch(k, obj, frames.geom_pos, frames.geom_mat, threshold,
                                       per_primitive, count)

    def check_batch(obj, poses):
        frames = batched_fk(jnp.asarray(poses, jnp.float32))
        return vmapped(obj, frames.geom_pos, frames.geom_mat)

    labeller = jax.jit(partial(_label_frames, k, LABEL_CHUNK))

    def label_batch(obj, poses):
        frames = batched_fk(jnp.asarray(poses, jnp.float32))
        return labeller(obj, frames.geom_pos, frames.geom_mat)

    return CollisionFns(check=check, check_frames=check_frames, check_batch=check_batch,
                        label_batch=label_batch,
                        motion_bound=motion_bound, contacts=contacts,
                        contacts_batch=contacts_batch, geometry=geo,
                        min_thickness=min_primitive_thickness(hand.primitives))


def make_clamp(fns: CollisionFns, config: CollisionConfig = CollisionConfig()):
    """First-contact clamp for the swarm: ``clamp(obj, x0, x1) -> t``.

    The move is cut to the fraction ``t_cap`` along which no hand point travels more than
    ``substeps * substep_length`` metres (``fns.motion_bound``, a bound on every hand
    point's speed along the straight move in pose space), sampled at ``substeps =
    config.clamp_substeps`` equal sub-steps; ``t`` is the end of the collision-free prefix
    of those sub-steps (``check``: penetration at most the collision tolerance), 0 when the
    first sub-step collides. ``x0`` itself is not checked: the swarm only ever stands on
    states that were checked free (its starting particles and the ends of earlier clamped
    moves).

    Guarantee: a sub-step moves every hand point by at most ``substep_length`` =
    ``config.clamp_step_fraction`` (0.4) x the thinnest hand primitive. A primitive can only
    cross an object wall of any thickness by overlapping it for at least its own thickness
    of travel, more than two sub-steps, so a crossing always shows a colliding sub-step and
    is stopped before it: particles never pass through or into the object. Unlike
    conservative advancement, which stalls at zero clearance, this lets a touching particle
    slide along or leave the surface, and it costs a fixed ``substeps`` checks per move, the
    same for every particle, which is what a vmapped step wants (a ``while_loop`` under
    ``vmap`` runs as long as its slowest particle).
    """
    fractions = _clamp_fractions(fns, config)

    def clamp(obj, x0, x1):
        return free_prefix(fns.check, obj, x0, x1, fractions(x0, x1))

    return clamp


def _clamp_fractions(fns: CollisionFns, config: CollisionConfig):
    """``(x0 (size,), x1 (size,)) -> ts (clamp_substeps,)``: the clamp's sub-step fractions
    of one move (:func:`make_clamp`)."""
    n = int(config.clamp_substeps)
    length = float(config.clamp_step_fraction) * fns.min_thickness
    fracs = jnp.arange(1, n + 1, dtype=jnp.float32) / n

    def fractions(x0, x1):
        mu = jnp.maximum(fns.motion_bound(x0, x1), 1e-9)
        return jnp.minimum(1.0, n * length / mu) * fracs

    return fractions


def verdicts(fns: CollisionFns):
    """``(obj, poses (m, size)) -> colliding (m,)``: the batched labeller's verdicts alone
    (``fns.label_batch``'s first output), the ``label`` of :func:`free_prefixes`."""

    def label(obj, poses):
        return fns.label_batch(obj, poses)[0]

    return label


def make_batch_clamp(fns: CollisionFns, config: CollisionConfig = CollisionConfig()):
    """:func:`make_clamp` for a whole swarm at once: ``clamp_batch(obj, x0 (n, size),
    x1 (n, size)) -> t (n,)``, equal to ``vmap(clamp)`` on every particle.

    The ``n x clamp_substeps`` sub-step states of all the moves are labelled in one call of
    the batched labeller (``fns.label_batch``): the broad phase settles the sub-steps that
    are clearly free or clearly colliding, and the full test runs on the rest only. Under
    ``vmap`` the per-particle clamp has to run the full test on every sub-step.
    """
    fractions = jax.vmap(_clamp_fractions(fns, config))
    label = verdicts(fns)

    def clamp_batch(obj, x0, x1):
        return free_prefixes(label, obj, x0, x1, fractions(x0, x1))

    return clamp_batch


def label_states(fns: CollisionFns, obj: ObjectArrays, poses,
                 batch: int = KINEMATICS_BATCH):
    """Collision labels of many hand states, in fixed-size jitted batches.

    Each batch goes through ``fns.label_batch``: a broad phase certifies the states that
    are clearly free or clearly colliding, and the full test runs, ``LABEL_CHUNK`` states
    at a time, only on the rest. The labels are the full test's (``check_batch``) on every
    state; states far from the object or deep in it cost a few microseconds instead of the
    full test's tens.

    Args:
        fns: :class:`CollisionFns` (from :func:`make_collision`).
        obj: ``objects.ObjectArrays`` of the object.
        poses: (n, size) float, hand poses.
        batch: states per jitted call; every call is padded to it, so any ``n`` uses one
            compile per ``batch``. The default is the batch of the sampler's kinematics
            (``hands.frames_in_batches``), which then compiles once for both.

    Returns:
        colliding: (n,) bool.
        depth: (n,) float64, penetration depth in metres (0 when free): the full test's,
        except for states the broad phase certified colliding, where it is a lower bound
        above the tolerance.
    """
    if not isinstance(fns, CollisionFns):
        raise UserError("label_states needs the CollisionFns of make_collision(hand)")
    if not isinstance(obj, ObjectArrays):
        raise UserError("label_states needs the object's arrays (objects.object_arrays(obj))")
    poses = np.asarray(poses, dtype=np.float32)
    if poses.ndim != 2 or not np.all(np.isfinite(poses)):
        raise UserError(f"poses must be a finite (n, size) array, got shape {poses.shape}")
    if int(batch) < 1:
        raise UserError(f"batch must be >= 1, got {batch}")
    n = len(poses)
    if n == 0:
        return np.zeros(0, bool), np.zeros(0)
    b = int(batch)
    col, dep = [], []
    for start in range(0, n, b):
        chunk = poses[start:start + b]
        colliding, depth, _ = fns.label_batch(obj, jnp.asarray(pad_rows(chunk, b)))
        col.append(np.asarray(colliding)[:len(chunk)])
        dep.append(np.asarray(depth, dtype=np.float64)[:len(chunk)])
    return np.concatenate(col), np.concatenate(dep)


def free_prefix(check, obj, x0, x1, ts):
    """End of the collision-free prefix of the straight move ``x0 -> x1`` sampled at the
    increasing fractions ``ts (k,)``: the largest ``ts[i]`` with every sample up to it free
    (``check(obj, pose).colliding`` False), 0 when the first collides."""
    xs = _move_samples(x0, x1, ts)
    free = ~jax.vmap(check, in_axes=(None, 0))(obj, xs).colliding
    return _prefix_end(free, ts)


def free_prefixes(label, obj, x0, x1, ts):
    """:func:`free_prefix` of ``n`` moves ``x0 (n, size) -> x1 (n, size)`` at once, each
    sampled at its own increasing fractions ``ts (n, k)``: all ``n k`` samples are labelled
    in one call of ``label(obj, poses (m, size)) -> colliding (m,)`` (the batched labeller,
    ``CollisionFns.label_batch``). Returns ``(n,)``."""
    xs = jax.vmap(_move_samples)(x0, x1, ts)
    free = ~label(obj, xs.reshape(-1, xs.shape[-1])).reshape(ts.shape)
    return jax.vmap(_prefix_end)(free, ts)


def _move_samples(x0, x1, ts):
    """``(k, size)`` states at the fractions ``ts (k,)`` of the move ``x0 -> x1``."""
    return x0[None, :] + ts[:, None] * (x1 - x0)[None, :]


def _prefix_end(free, ts):
    """The largest ``ts[i]`` with ``free[:i + 1]`` all True, 0 when ``free[0]`` is False."""
    prefix = jnp.cumprod(free.astype(jnp.int32)).astype(bool)
    return jnp.max(jnp.where(prefix, ts, 0.0))
