"""Grasp quality: contacts, friction pyramids and the Ferrari-Canny epsilon.

The measure follows GraspIt!'s ``QualEpsilon`` on an ``L1GWS`` (the grasp wrench space used
by the paper):

* **Point contacts with friction** (GraspIt ``PointContact``): the Coulomb cone of each
  contact is linearised by ``n_edges = 8`` edges.  ``PointContact::setUpFrictionEdges`` calls
  ``Contact::setUpFrictionEllipsoid`` with one latitude (``phi = 0``), eight directions and
  unit eccentricities, so the k-th friction edge is the unit tangent direction
  ``(cos 2πk/8, sin 2πk/8)``.  ``Contact::wrenchFromFrictionEdge`` then builds the force
  ``f_k = n + mu (cos θ_k t1 + sin θ_k t2)``: the **normal component is exactly 1** (unit
  normal force, "normalised here to 1N" in GraspIt's comment) and the edge vector is *not*
  renormalised, so ``|f_k| = sqrt(1 + mu²)``.  We do the same.
* **Tangent frame** (GraspIt ``Contact::Contact``): ``t1 = normalise(n × x̂)`` (or
  ``normalise(n × ẑ)`` when ``n`` is within machine precision of ±x̂), ``t2 = normalise(n × t1)``.
* **Torque scaling** (``wrenchFromFrictionEdge``): ``τ_k = (r × f_k) / max_radius`` with
  ``r = contact point - centre of mass`` and ``max_radius`` the object's largest distance
  from its centre of mass to a vertex (``GraspableBody::getMaxRadius``).
* **L1 GWS** (``L1GWS::build``): the union of all contact wrenches is passed to Qhull; each
  facet's hyperplane ``a·w + b = 0`` has a unit outward normal ``a``.
* **Epsilon** (``QualEpsilon::evaluate``): the smallest ``-b`` over facets; a facet with
  ``b > 0`` (origin outside) means no force closure.  GraspIt returns ``-1`` there; this
  module returns ``0.0`` with ``force_closure=False``.

Sign of the normal: GraspIt evaluates wrenches on the object's copy of the contact.  The
value of epsilon does not depend on that sign: flipping every normal maps every edge
wrench ``w`` to ``-w`` (the 8 edge angles are closed under ``θ -> θ + π`` and
``θ -> π - θ``, so the pyramid is the same set of vectors, negated), and the distance from
the origin to the boundary of ``conv(W)`` equals that of ``conv(-W) = -conv(W)``.  Here the
normal is the INWARD object normal, so ``f_k`` is the force the finger can push with.

Exact vs estimate.  :func:`epsilon_exact` builds the hull with ``scipy.spatial.ConvexHull``
(host, float64).  :func:`epsilon_estimate` is a jittable upper bound for the swarm:

    h(u) = max_k u·w_k  (support function of conv(W)),   eps_est = min_{u in U} h(u).

Proof sketch that ``min_{|u|=1} h(u)`` equals the exact epsilon ``r`` when the origin is
inside the hull: the ball ``B(0, r)`` lies in the hull, so ``h(u) >= u·(r u) = r`` for every
unit ``u``; for the nearest facet's unit normal ``a`` the facet plane supports the hull, so
``h(a) = -b = r``.  Hence the minimum over all unit directions is ``r`` and over any finite
set ``U`` it is ``>= r``: an upper bound that tightens as ``U`` fills the sphere.  When the
origin is outside the hull (or on its boundary), a separating direction has ``h(u) <= 0``
(``min_u h(u) = -dist(0, conv W)``), so the estimate is ``<= 0`` once ``U`` comes near that
direction.  The estimate evaluates ``h`` on ``D`` fixed well-spread directions
(:func:`wrench_directions`), then refines the best few by projected sub-gradient and
facet moves on the sphere; since every evaluated value is a true support value, the
result stays an upper bound of ``r``.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from genusgrasp import _jax  # noqa: F401  (JAX settings, before any computation)
from genusgrasp.errors import UserError
from genusgrasp.objects import closest, sdf

__all__ = [
    "Contacts",
    "QualityConfig",
    "contact_wrenches",
    "epsilon_estimate",
    "epsilon_exact",
    "epsilon_exact_batch",
    "friction_edges",
    "hand_contacts",
    "separated",
    "wrench_directions",
]

#: Epsilon at or below this is treated as "origin on the boundary": no force closure.
#: Qhull's joggle ("QJ") moves points by about 1e-11 relative, far below it.
FORCE_CLOSURE_TOL = 1e-9
#: Offset that takes masked-out wrenches out of the estimate's support maximum (support
#: values of real wrenches are a few units at most).
_MASKED = 1e3


class Contacts(NamedTuple):
    """Fixed-shape contact set of one hand state (one row per pad).

    Attributes:
        points: (p, 3) float, closest object-surface point of each pad, metres.
        normals: (p, 3) float, INWARD unit surface normal at that point.
        mask: (p,) bool, pad within the contact distance of the surface.
    """

    points: jax.Array
    normals: jax.Array
    mask: jax.Array


@dataclass(frozen=True)
class QualityConfig:
    """Static settings of the quality stage (defaults: GraspIt / the paper).

    These are the one home of every quality default; the planner, the energy and the
    estimate read them from here.

    Attributes:
        friction: Coulomb coefficient, 0.4 (GraspIt's plastic-wood).
        n_edges: friction pyramid edges per contact, 8 (GraspIt ``PointContact``).
        contact_distance: a pad is in contact when ``|sdf| <= contact_distance`` (m);
            5 mm, the value every planning run and committed result used.
        n_directions: fixed directions of the jittable estimate.
        refine_starts: best directions refined (sub-gradient and facet moves); 0: the
            swarm's estimate is evaluated on the fixed directions only (8x cheaper; the
            exact epsilon decides what is stable). Pass 16 / 24 for a tight estimate.
        refine_steps: refinement iterations (0 disables refinement).
        seed: seed of :func:`wrench_directions`.
        max_contacts: the energy's estimate uses at most this many contacts, those nearest
            the surface (None: all pads; see ``energy.energy_terms_from_frames``); a
            grasp is judged on at most this many contacts of its geometry.
        contact_threshold: a surface point within this distance (m) of a collision
            primitive is a contact of the grasp (GraspIt's contact model,
            ``collision.geometry_contacts``); 1 mm.
        contacts_per_primitive: contacts kept per touching primitive (its patch).
    """

    friction: float = 0.4
    n_edges: int = 8
    contact_distance: float = 0.005
    n_directions: int = 512
    refine_starts: int = 0
    refine_steps: int = 0
    seed: int = 0
    max_contacts: int | None = 16
    contact_threshold: float = 1e-3
    contacts_per_primitive: int = 3

    def __post_init__(self):
        if not self.friction >= 0.0:
            raise UserError(f"friction must be >= 0, got {self.friction}")
        if int(self.n_edges) < 1:
            raise UserError(f"n_edges must be >= 1, got {self.n_edges}")
        if not self.contact_distance >= 0.0:
            raise UserError(
                f"contact_distance must be >= 0 metres, got {self.contact_distance}"
            )
        if self.max_contacts is not None and int(self.max_contacts) < 1:
            raise UserError(f"max_contacts must be >= 1 or None, got {self.max_contacts}")
        if int(self.n_directions) < 1:
            raise UserError(f"n_directions must be >= 1, got {self.n_directions}")


# --------------------------------------------------------------------------------------
# contacts of a hand state
# --------------------------------------------------------------------------------------


def hand_contacts(field, frames,
                  contact_distance: float = QualityConfig.contact_distance) -> Contacts:
    """Contacts of one hand state: pads within ``contact_distance`` of the object surface.

    A pad is in contact when ``|sdf(pad)| <= contact_distance``: outside by at most the
    contact distance, or inside by at most the same amount (so pads that penetrate by less
    than the collision tolerance, 2e-4 m by default, always count; deeper penetration is the
    collision stage's business).  Each contact's point is the closest surface point
    (``objects.closest``), its normal the INWARD unit surface normal there.  Pure JAX:
    jittable and vmappable over frames; absent pads keep their row with ``mask=False``.

    Args:
        field: ``objects.ObjectField`` of the object.
        frames: ``hands.HandFrames`` (uses ``pad_pos: (p, 3)``).
        contact_distance: metres, >= 0.

    Returns:
        Contacts with ``points (p, 3)``, ``normals (p, 3)``, ``mask (p,)``.
    """
    if isinstance(contact_distance, (int, float)) and not contact_distance >= 0.0:
        raise UserError(f"contact_distance must be >= 0 metres, got {contact_distance}")
    pads = jnp.asarray(frames.pad_pos)
    dist = sdf(field, pads)
    points, outward = closest(field, pads)
    mask = jnp.abs(dist) <= contact_distance
    return Contacts(points=points, normals=-outward, mask=mask)


# --------------------------------------------------------------------------------------
# wrenches (shared by the exact and the estimated measure)
# --------------------------------------------------------------------------------------


def _tangents(normals, xp):
    """GraspIt's contact frame: t1 = n × x (n × z if n ∥ x), t2 = n × t1.  (..., 3) each."""
    ex = xp.asarray([1.0, 0.0, 0.0], dtype=normals.dtype)
    ez = xp.asarray([0.0, 0.0, 1.0], dtype=normals.dtype)
    near_x = xp.abs(normals[..., 0:1]) > 1.0 - 1e-6
    ref = xp.where(near_x, ez, ex)
    t1 = xp.cross(normals, xp.broadcast_to(ref, normals.shape))
    t1 = t1 / xp.maximum(xp.linalg.norm(t1, axis=-1, keepdims=True), 1e-30)
    t2 = xp.cross(normals, t1)
    t2 = t2 / xp.maximum(xp.linalg.norm(t2, axis=-1, keepdims=True), 1e-30)
    return t1, t2


def friction_edges(normals, friction: float = 0.4, n_edges: int = 8, *, xp=jnp):
    """Edge forces of the linearised friction cones.

    ``f_k = n + mu (cos(2πk/K) t1 + sin(2πk/K) t2)``: unit normal component, tangential part
    of length ``mu`` (GraspIt ``Contact::wrenchFromFrictionEdge``).

    Args:
        normals: (..., 3) float, unit contact normals (normalised again here).
        friction: Coulomb coefficient mu >= 0.
        n_edges: K, number of pyramid edges.
        xp: array module, ``jax.numpy`` (default) or ``numpy``.

    Returns:
        (..., K, 3) float edge forces.
    """
    n = xp.asarray(normals)
    n = n / xp.maximum(xp.linalg.norm(n, axis=-1, keepdims=True), 1e-30)
    t1, t2 = _tangents(n, xp)
    theta = 2.0 * np.pi * np.arange(n_edges) / n_edges
    c = xp.asarray(np.cos(theta), dtype=n.dtype)
    s = xp.asarray(np.sin(theta), dtype=n.dtype)
    tang = c[:, None] * t1[..., None, :] + s[:, None] * t2[..., None, :]
    return n[..., None, :] + friction * tang


def contact_wrenches(points, normals, center_of_mass, max_radius, *,
                     friction=QualityConfig.friction, n_edges=QualityConfig.n_edges, xp=jnp):
    """Edge wrenches ``[f_k, (r × f_k) / max_radius]`` of every contact.

    Args:
        points: (..., p, 3) contact points, metres.
        normals: (..., p, 3) inward unit normals.
        center_of_mass: (3,) object centre of mass, metres.
        max_radius: largest distance from the centre of mass to a vertex, metres (> 0).
        friction: mu; n_edges: K.
        xp: ``jax.numpy`` or ``numpy``.

    Returns:
        (..., p, K, 6) wrenches.
    """
    f = friction_edges(normals, friction, n_edges, xp=xp)
    r = xp.asarray(points) - xp.asarray(center_of_mass, dtype=f.dtype)
    tau = xp.cross(xp.broadcast_to(r[..., None, :], f.shape), f) / max_radius
    return xp.concatenate([f, tau], axis=-1)


def _check_contacts(points, normals, mask=None, batched=False):
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    nd = 3 if batched else 2
    if points.ndim != nd or points.shape[-1] != 3:
        shape = "(b, p, 3)" if batched else "(p, 3)"
        raise UserError(f"points must have shape {shape}, got {points.shape}")
    if normals.shape != points.shape:
        raise UserError(
            f"normals must have the shape of points {points.shape}, got {normals.shape}"
        )
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise UserError("points and normals must be finite (found NaN or inf)")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != points.shape[:-1]:
            raise UserError(f"mask must have shape {points.shape[:-1]}, got {mask.shape}")
    return points, normals, mask


def _check_object(center_of_mass, max_radius, friction, n_edges):
    com = np.asarray(center_of_mass, dtype=np.float64)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise UserError(f"center_of_mass must be a finite (3,) vector, got {com!r}")
    if not (np.isfinite(max_radius) and max_radius > 0):
        raise UserError(f"max_radius must be a positive length in metres, got {max_radius}")
    if not friction >= 0.0:
        raise UserError(f"friction must be >= 0, got {friction}")
    if int(n_edges) < 1:
        raise UserError(f"n_edges must be >= 1, got {n_edges}")
    return com


# --------------------------------------------------------------------------------------
# exact epsilon (host, Qhull)
# --------------------------------------------------------------------------------------


def _hull_epsilon(wrenches: np.ndarray):
    """Epsilon of the L1 GWS of ``wrenches (m, 6)``: ``(eps, force_closure, facet normal)``.

    The facet normal (6,) is that of the nearest facet (``None`` without force closure).
    """
    if len(wrenches) < 7:
        return 0.0, False, None
    # Degenerate (flat) wrench sets cannot contain a 6-D ball; catch them before Qhull,
    # whose joggle would otherwise build a hull of width ~1e-11.
    centred = wrenches - wrenches.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
        return 0.0, False, None
    try:
        hull = ConvexHull(wrenches, qhull_options="QJ")
    except (QhullError, ValueError):
        return 0.0, False, None
    normals = hull.equations[:, :6]
    offsets = hull.equations[:, 6] / np.linalg.norm(normals, axis=1)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    dist = -offsets
    i = int(np.argmin(dist))
    eps = float(dist[i])
    if not eps > FORCE_CLOSURE_TOL:
        return 0.0, False, None
    return eps, True, normals[i]


def _dedupe(wrenches: np.ndarray) -> np.ndarray:
    """Drop repeated wrenches (frictionless contacts give K copies of one wrench)."""
    scale = max(float(np.abs(wrenches).max()), 1e-300)
    key = np.round(wrenches / scale, 12)
    _, idx = np.unique(key, axis=0, return_index=True)
    return wrenches[np.sort(idx)]


def epsilon_exact(points, normals, center_of_mass, max_radius, *,
                  friction=QualityConfig.friction,
                  n_edges=QualityConfig.n_edges) -> tuple[float, bool]:
    """Exact Ferrari-Canny epsilon of one contact set (GraspIt ``QualEpsilon``, L1 GWS).

    Builds ``p * n_edges`` wrenches (see the module docstring), their convex hull with
    ``scipy.spatial.ConvexHull(..., qhull_options="QJ")`` and returns the smallest distance
    from the origin to a facet plane.  No force closure (origin not strictly inside the
    hull, fewer than 7 distinct wrenches, a flat wrench set or a failed hull) gives
    ``(0.0, False)``.

    Args:
        points: (p, 3) float, contact points on the object, metres.
        normals: (p, 3) float, INWARD unit surface normals.
        center_of_mass: (3,) float, metres.
        max_radius: float, metres (torque normalisation).
        friction: Coulomb mu >= 0 (0.4 default).
        n_edges: friction pyramid edges (8 default).

    Returns:
        ``(epsilon, force_closure)``; epsilon in the units of normalised force (the wrench
        space of unit normal forces).
    """
    points, normals, _ = _check_contacts(points, normals)
    com = _check_object(center_of_mass, max_radius, friction, n_edges)
    eps, fc, _ = _epsilon_with_facet(points, normals, com, max_radius, friction, n_edges)
    return eps, fc


def _epsilon_with_facet(points, normals, com, max_radius, friction, n_edges):
    if len(points) == 0:
        return 0.0, False, None
    w = contact_wrenches(points, normals, com, float(max_radius), friction=float(friction),
                         n_edges=int(n_edges), xp=np).reshape(-1, 6)
    w = _dedupe(w)
    return _hull_epsilon(w)


def epsilon_exact_batch(points, normals, mask=None, center_of_mass=(0.0, 0.0, 0.0),
                        max_radius=1.0, *, friction=QualityConfig.friction,
                        n_edges=QualityConfig.n_edges):
    """:func:`epsilon_exact` over a batch of fixed-shape contact sets (host, one Qhull per
    set, on a thread per core).

    Args:
        points: (b, p, 3) float; normals: (b, p, 3) float, inward.
        mask: (b, p) bool, contacts to use (None: all).
        center_of_mass: (3,) float; max_radius: float (metres).
        friction, n_edges: as in :func:`epsilon_exact`.

    Returns:
        ``(eps (b,) float64, force_closure (b,) bool)``.
    """
    points, normals, mask = _check_contacts(points, normals, mask, batched=True)
    com = _check_object(center_of_mass, max_radius, friction, n_edges)
    if mask is None:
        mask = np.ones(points.shape[:2], dtype=bool)
    b = points.shape[0]
    eps, fc = np.zeros(b, np.float64), np.zeros(b, bool)
    # a set with a separating direction is outside force closure: (0, False), no hull
    todo = np.flatnonzero(~separated(points, normals, mask, com, max_radius,
                                     friction=friction, n_edges=n_edges))

    def one(i):
        m = mask[i]
        return _epsilon_with_facet(points[i][m], normals[i][m], com, max_radius, friction,
                                   n_edges)[:2]

    # Qhull releases the GIL: threads share the hulls out over the cores (2.1x on two)
    threads = min(os.cpu_count() or 1, 8, max(len(todo) // 4, 1))
    if threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            results = list(pool.map(one, todo))
    else:
        results = [one(i) for i in todo]
    for i, (e, f) in zip(todo, results, strict=True):
        eps[i], fc[i] = e, f
    return eps, fc


#: A set is separated when some direction's support value is below this: far above
#: float64 round-off and Qhull's joggle (about 1e-11 relative), far below any margin that
#: matters (support values of real wrenches are of order 1).
SEPARATION_MARGIN = 1e-6
SEPARATION_DIRECTIONS = 128  # fixed directions :func:`separated` tries
SEPARATION_STEPS = 64  # steps of its search for the hull's point nearest the origin
_SEPARATION_CHUNK = 256  # sets per NumPy product (bounds its (sets, directions, wrenches))


def separated(points, normals, mask, center_of_mass, max_radius, *,
              friction=QualityConfig.friction, n_edges=QualityConfig.n_edges) -> np.ndarray:
    """Which contact sets are certainly outside force closure: ``(b,)`` bool.

    A set is separated when a unit direction ``u`` has ``u . w < -SEPARATION_MARGIN`` for
    every wrench ``w`` of the set: the hyperplane ``u . w = 0`` then has the whole hull
    strictly on one side, so the origin is outside it and :func:`epsilon_exact` is
    ``(0.0, False)``. The directions tried, for the whole batch in NumPy products: the
    ``SEPARATION_DIRECTIONS`` fixed directions of :func:`wrench_directions`, and the
    iterates of Gilbert's algorithm for the hull's point nearest the origin (Frank-Wolfe
    from the mean wrench, ``SEPARATION_STEPS`` steps): ``u = -p / |p|`` for each iterate
    ``p``, which separates once ``p`` is near the nearest point of a hull that does not
    hold the origin. A set that is not separated may still be outside force closure;
    Qhull decides it. A set without contacts is separated (every direction's maximum is
    over nothing).

    Args:
        points, normals: (b, p, 3) float, inward normals; mask: (b, p) bool.
        center_of_mass: (3,) float; max_radius: float (metres).
        friction, n_edges: as in :func:`epsilon_exact`.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    mask = np.asarray(mask, bool)
    if len(points) > _SEPARATION_CHUNK:
        return np.concatenate([
            separated(points[i:i + _SEPARATION_CHUNK], normals[i:i + _SEPARATION_CHUNK],
                      mask[i:i + _SEPARATION_CHUNK], center_of_mass, max_radius,
                      friction=friction, n_edges=n_edges)
            for i in range(0, len(points), _SEPARATION_CHUNK)])
    b = points.shape[0]
    w = contact_wrenches(points, normals, np.asarray(center_of_mass, np.float64),
                         float(max_radius), friction=float(friction), n_edges=int(n_edges),
                         xp=np).reshape(b, -1, 6)
    wmask = np.repeat(mask, int(n_edges), axis=1)  # (b, m)
    support = np.einsum("ud,bmd->bum", _separation_directions(), w)  # (b, u, m)
    support = np.where(wmask[:, None, :], support, -np.inf).max(axis=2)
    out = support.min(axis=1) < -SEPARATION_MARGIN
    # Gilbert: p in the hull, s = its nearest wrench along -p, p <- nearest point of [p, s]
    count = np.maximum(wmask.sum(axis=1, keepdims=True), 1)
    p = np.einsum("bm,bmd->bd", wmask.astype(np.float64), w) / count
    rows = np.arange(b)
    for _ in range(SEPARATION_STEPS):
        dots = np.where(wmask, np.einsum("bmd,bd->bm", w, p), np.inf)
        k = np.argmin(dots, axis=1)
        norm = np.linalg.norm(p, axis=1)
        out |= dots[rows, k] > SEPARATION_MARGIN * norm  # u = -p/|p|: max u.w < -margin
        d = w[rows, k] - p
        t = np.clip(-np.einsum("bd,bd->b", p, d) / np.maximum(
            np.einsum("bd,bd->b", d, d), 1e-300), 0.0, 1.0)
        p = p + t[:, None] * d
    return out


@functools.cache
def _separation_directions() -> np.ndarray:
    return wrench_directions(SEPARATION_DIRECTIONS, seed=0).astype(np.float64)


# --------------------------------------------------------------------------------------
# jittable estimate
# --------------------------------------------------------------------------------------


def wrench_directions(n: int, seed: int = 0) -> np.ndarray:
    """Fixed, well-spread unit directions in 6-D wrench space.

    Starts from the 12 coordinate directions ``±e_i`` (exact for axis-aligned hulls), adds
    Gaussian samples, and spreads them by a few rounds of mutual repulsion on the sphere
    (deterministic given ``seed``).

    Args:
        n: number of directions, >= 1.
        seed: random seed.

    Returns:
        (n, 6) float32 unit vectors.
    """
    n = int(n)
    if n < 1:
        raise UserError(f"n must be >= 1 direction, got {n}")
    rng = np.random.default_rng(seed)
    axes = np.concatenate([np.eye(6), -np.eye(6)])[: min(n, 12)]
    u = rng.standard_normal((n, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[: len(axes)] = axes
    if n > 12:
        for _ in range(60):  # repulsion (Riesz energy, s = 7) with the axes held fixed
            d = u[:, None, :] - u[None, :, :]
            r2 = np.einsum("ijk,ijk->ij", d, d) + np.eye(n)
            force = (d / r2[..., None] ** 4.5).sum(axis=1)
            force -= np.einsum("ij,ij->i", force, u)[:, None] * u
            step = 0.05 / max(float(np.linalg.norm(force, axis=1).max()), 1e-30)
            u[12:] += step * force[12:]
            u[12:] /= np.linalg.norm(u[12:], axis=1, keepdims=True)
    return u.astype(np.float32)


def _with_one(u):
    """Directions ``(m, 6)`` with a 7th coordinate 1, to meet the masked wrenches ``(n, 7)``
    of :func:`epsilon_estimate`: ``_with_one(u) @ w7.T`` is the masked support value."""
    return jnp.concatenate([u, jnp.ones((u.shape[0], 1), u.dtype)], axis=1)


def epsilon_estimate(points, normals, mask, center_of_mass, max_radius, directions, *,
                     friction=QualityConfig.friction, n_edges=QualityConfig.n_edges,
                     refine_starts=QualityConfig.refine_starts,
                     refine_steps=QualityConfig.refine_steps) -> jax.Array:
    """Jittable upper bound of the exact epsilon: ``min_u max_k u·w_k``.

    Evaluates the support function of the wrench hull on the fixed ``directions`` (masked
    contacts excluded), then refines the ``refine_starts`` best directions by
    ``refine_steps`` steps; each step tries a projected sub-gradient move on the unit sphere
    (step shrinking geometrically) and a facet move (the normal of the hyperplane through the
    six wrenches that support the current direction best, which lands exactly on a facet
    normal once those six span the nearest facet) and keeps the better.  The result is the
    smallest support value seen, so it is never below the exact epsilon (module docstring);
    it is ``<= 0`` when a separating direction was found.
    With no contact it is ``-inf``.  Pure JAX: jit, vmap and grad friendly (static:
    ``friction``, ``n_edges``, ``refine_*``; shapes fixed).

    Args:
        points: (p, 3) float; normals: (p, 3) float, inward; mask: (p,) bool.
        center_of_mass: (3,) float; max_radius: () float, metres.
        directions: (D, 6) unit directions (:func:`wrench_directions`).
        friction, n_edges: as in :func:`epsilon_exact`.
        refine_starts: directions refined (clipped to D); refine_steps: 0 disables.

    Returns:
        () float estimate.
    """
    mask = jnp.asarray(mask, dtype=bool)
    # absent rows get a harmless unit normal so that no NaN can leak into gradients
    normals = jnp.where(mask[:, None], jnp.asarray(normals), jnp.asarray([0.0, 0.0, 1.0]))
    points = jnp.where(mask[:, None], jnp.asarray(points), jnp.asarray(center_of_mass))
    w = contact_wrenches(points, normals, center_of_mass, max_radius, friction=friction,
                         n_edges=n_edges)
    w = w.reshape(-1, 6)
    wmask = jnp.repeat(mask, n_edges)
    # The mask rides along as a 7th coordinate: absent wrenches get -_MASKED there and every
    # direction a 1, so one matrix product gives masked support values (much faster on CPU
    # than a select over the (directions, wrenches) product).
    w7 = jnp.concatenate([w, jnp.where(wmask, 0.0, -_MASKED)[:, None].astype(w.dtype)], axis=1)

    def support(u, w7):  # (m, 6) -> (m,), (m, 6) maximising wrench
        s = _with_one(u) @ w7.T
        k = jnp.argmax(s, axis=1)
        return s[jnp.arange(u.shape[0]), k], w7[k, :6]

    # The directions are chosen without gradient; by the envelope theorem the derivative of
    # min_u h(u) is that of h at the chosen u, so only the final evaluation is differentiated.
    wc = jax.lax.stop_gradient(w7)
    u = jnp.asarray(directions, dtype=w.dtype)
    h = jnp.max(wc @ _with_one(u).T, axis=0)
    m = min(int(refine_starts), u.shape[0])
    if refine_steps > 0 and m > 0 and w.shape[0] >= 6:
        u = _refine_directions(u, h, wc, m, int(refine_steps), support)
    h = jnp.min(jnp.max(w7 @ _with_one(u).T, axis=0))
    return jnp.where(jnp.any(mask), h, -jnp.inf)


def _refine_directions(u, h, w7, m, steps, support):
    """(D, 6) directions + refined copies of the m best: (D + m, 6), all unit.

    ``w7 (n, 7)``: wrenches with the mask coordinate of :func:`epsilon_estimate`.
    """
    _, idx = jax.lax.top_k(-h, m)
    w = w7[:, :6]
    eye = 1e-9 * jnp.eye(6, dtype=w.dtype)
    ones = jnp.ones((m, 6, 1), dtype=w.dtype)

    def facet_direction(u):  # (m, 6): normal of the plane through the 6 best supporters
        s = _with_one(u) @ w7.T
        _, top = jax.lax.top_k(s, 6)
        a = jnp.linalg.solve(w[top] + eye, ones)[..., 0]
        # a near-singular solve gives entries so large that their squares overflow float32:
        # scale by the largest entry first, or the norm is inf and the direction 0
        scale = jnp.max(jnp.abs(a), axis=1, keepdims=True)
        a = a / jnp.where(scale > 0, scale, 1.0)
        ok = jnp.all(jnp.isfinite(a), axis=1, keepdims=True) & (scale > 0)
        a = jnp.where(ok, a, u)
        return a / jnp.linalg.norm(a, axis=1, keepdims=True)

    def step(carry, eta):
        u, best_u, best_v = carry
        _, g = support(u, w7)
        g = g - jnp.sum(g * u, axis=1, keepdims=True) * u  # tangent sub-gradient
        gn = jnp.linalg.norm(g, axis=1, keepdims=True)
        u_sub = u - eta * g / jnp.maximum(gn, 1e-12)
        u_sub = u_sub / jnp.linalg.norm(u_sub, axis=1, keepdims=True)
        u_fac = facet_direction(u)
        v_sub, _ = support(u_sub, w7)
        v_fac, _ = support(u_fac, w7)
        take = v_fac <= v_sub
        u_next = jnp.where(take[:, None], u_fac, u_sub)
        v_next = jnp.where(take, v_fac, v_sub)
        better = v_next < best_v
        best_u = jnp.where(better[:, None], u_next, best_u)
        return (u_next, best_u, jnp.minimum(best_v, v_next)), None

    etas = 0.25 * 0.8 ** jnp.arange(steps, dtype=w.dtype)
    (_, best_u, _), _ = jax.lax.scan(step, (u[idx], u[idx], h[idx]), etas)
    return jnp.concatenate([u, best_u], axis=0)
