"""The grasp energy of the paper's Eq. (1), for one hand state, in pure JAX.

For a hand state with contact pads ``p_i`` (outward unit normals ``n_i``) and their closest
object-surface points ``c_i``::

    E = sum_i [ w1 * ||p_i - c_i||_mm  +  w2 * (1 - n_i . (c_i - p_i) / ||c_i - p_i||) ]
        + w3 * log(1 / max(epsilon, floor))

* The distance term is in **millimetres** (paper weight w1 = 0.02 per mm, the value of
  Ciocarlie's eigengrasp planner that the paper cites as [6]).
* The alignment term uses outward pad normals and the pad-to-surface direction ``c - p``, so
  it is 0 when the pad faces the object squarely and 2 when it faces away (w2 = 1.0). When the
  pad is on the surface (``||c - p|| < ALIGN_EPS`` = 0.1 mm) the direction is undefined and the
  inward surface normal at ``c`` (the limit of ``(c - p)/||c - p||`` from outside) is used.
* The quality term uses :func:`quality.epsilon_estimate` (w3 = 20) on the contacts of the
  hand's whole collision geometry near the surface (``collision.geometry_contacts`` within
  ``QualityConfig.contact_distance`` = 5 mm: every primitive, not only the pads, so that
  what the swarm minimises is what the archive judges). Epsilon is clipped to
  ``floor = 1e-4``: above it the term is ``w3 log(1/epsilon)``. Below it the term is graded,
  not flat: the estimate outside force closure is ``min_u max_k u . w_k < 0``, minus the
  distance from the origin to the wrench hull in the best direction seen, and the term
  grows with that shortfall, ``w3 (log(1/floor) + min(floor - epsilon, 2) / closure_scale)``
  (``closure_scale`` 0.1; one contact alone has a shortfall of about 1, no contact at all
  counts as 2, +400). The swarm therefore climbs towards force closure: from no contact, to
  a contact, to contacts that almost oppose, to closure, where the log takes over.

Weights live in :class:`EnergyParams`, an array pytree (so a batch of weights can be
vmapped). :func:`make_energy` builds the function of a hand; the object's arrays
(``objects.ObjectArrays``) are its argument, so it compiles once per hand. The per-pad
maths is in :func:`energy_terms_from_frames`, which needs no hand model and is what the
tests check against hand-computed values. The swarm and the archive evaluate whole batches
with ``EnergyFns.energy_batch``, which computes the estimate only for the states that have
a contact (:func:`epsilon_estimates`; one without has ``-inf``): the same estimates as the
vmapped ``energy``, and energies within float32 rounding of its. The swarm's call
(``few_contacts=True``) finds the contacts with the batched finder
(``collision.geometry_contacts_batch``: the per-state finder's contacts bit for bit, on a
quarter of its pairs for the states with few pairs within reach, most of a swarm's).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from genusgrasp import quality
from genusgrasp.collision import (
    CollisionFns,
    GeomContacts,
    make_collision,
    map_rows_where,
)
from genusgrasp.errors import UserError
from genusgrasp.hands import make_kinematics
from genusgrasp.objects import ObjectArrays, closest

__all__ = [
    "ALIGN_EPS",
    "EnergyParams",
    "EnergyTerms",
    "EnergyFns",
    "default_params",
    "energy_terms_from_frames",
    "make_energy",
]

ALIGN_EPS = 1e-4  # m: below this pad-surface distance the alignment direction is the normal


class EnergyParams(NamedTuple):
    """Weights of Eq. (1) (arrays, so they can be vmapped).

    Attributes:
        w_distance: () float, per millimetre of pad-to-surface distance (paper: 0.02).
        w_alignment: () float, pad-normal misalignment weight (paper: 1.0).
        w_quality: () float, weight of ``log(1/epsilon)`` (paper: 20).
        epsilon_floor: () float, epsilon is clipped to at least this (default 1e-4).
        closure_scale: () float, shortfall of the estimate below the floor that costs
            another ``w_quality`` (default 0.1; the module docstring).
    """

    w_distance: jax.Array
    w_alignment: jax.Array
    w_quality: jax.Array
    epsilon_floor: jax.Array
    closure_scale: jax.Array


def default_params(
    w_distance: float = 0.02,
    w_alignment: float = 1.0,
    w_quality: float = 20.0,
    epsilon_floor: float = 1e-4,
    closure_scale: float = 0.1,
) -> EnergyParams:
    """The paper's weights (w1 = 0.02 / mm, w2 = 1.0, w3 = 20), the epsilon floor and the
    scale of the graded term below it."""
    for name, value in (("w_distance", w_distance), ("w_alignment", w_alignment),
                        ("w_quality", w_quality)):
        if not (np.isfinite(value) and value >= 0):
            raise UserError(f"{name} must be a finite weight >= 0, got {value}")
    if not (0 < epsilon_floor <= 1):
        raise UserError(f"epsilon_floor must be in (0, 1], got {epsilon_floor}")
    if not (np.isfinite(closure_scale) and closure_scale > 0):
        raise UserError(f"closure_scale must be > 0, got {closure_scale}")
    f = jnp.float32
    return EnergyParams(jnp.asarray(w_distance, f), jnp.asarray(w_alignment, f),
                        jnp.asarray(w_quality, f), jnp.asarray(epsilon_floor, f),
                        jnp.asarray(closure_scale, f))


class EnergyTerms(NamedTuple):
    """Eq. (1) split into its parts, for one hand state."""

    total: jax.Array  # () float32
    distance: jax.Array  # () float32, w1 * sum of distances (mm)
    alignment: jax.Array  # () float32, w2 * sum of (1 - n . d)
    quality: jax.Array  # () float32, w3 * log(1 / max(eps, floor))
    epsilon: jax.Array  # () float32, the (unclipped) epsilon estimate
    n_contacts: jax.Array  # () int32, contacts the quality term used
    pad_distance: jax.Array  # (p,) float32, metres


class EnergyFns(NamedTuple):
    """Energy of one hand; pure, jit/vmap-able functions of one pose.

    Attributes:
        energy: ``energy(obj: ObjectArrays, pose (size,), params) -> ()``.
        terms: ``terms(obj, pose (size,), params) -> EnergyTerms``.
        contacts: ``contacts(obj, pose (size,)) -> collision.GeomContacts``, the contacts
            the quality term uses (the geometry's, within ``contact_distance``).
        energy_batch: ``energy_batch(obj, poses (b, size), params) -> (b,)``, the vmapped
            ``energy`` with the estimate computed only for states with a contact
            (:func:`epsilon_estimates`); the same estimates, energies within float32
            rounding. ``few_contacts=True`` (static) finds the contacts with
            ``collision.geometry_contacts_batch``, the same contacts bit for bit, cheaper
            when most states have few (primitive, leaf) pairs within reach (a swarm's),
            dearer when many have many (closed grasps).
    """

    energy: Callable[[ObjectArrays, jax.Array, EnergyParams], jax.Array]
    terms: Callable[[ObjectArrays, jax.Array, EnergyParams], EnergyTerms]
    contacts: Callable[[ObjectArrays, jax.Array], GeomContacts]
    energy_batch: Callable[[ObjectArrays, jax.Array, EnergyParams], jax.Array]


def energy_terms_from_frames(
    pad_pos,
    pad_normal,
    closest_points,
    surface_normals,
    contact_points,
    contact_normals,
    contact_mask,
    center_of_mass,
    max_radius,
    directions,
    params: EnergyParams,
    *,
    friction: float = quality.QualityConfig.friction,
    n_edges: int = quality.QualityConfig.n_edges,
    refine_starts: int = quality.QualityConfig.refine_starts,
    refine_steps: int = quality.QualityConfig.refine_steps,
    max_contacts: int | None = None,
    epsilon=None,
) -> EnergyTerms:
    """Eq. (1) from pad frames and their closest surface points (no hand model needed).

    Args:
        pad_pos: (p, 3) pad positions, metres; pad_normal: (p, 3) outward unit pad normals.
        closest_points: (p, 3) closest surface point of each pad.
        surface_normals: (p, 3) OUTWARD unit surface normal at each closest point.
        contact_points, contact_normals, contact_mask: ``quality.Contacts`` fields
            ((p, 3), (p, 3) inward, (p,) bool).
        center_of_mass: (3,); max_radius: () metres; directions: (D, 6) wrench directions.
        params: :class:`EnergyParams`.
        friction, n_edges, refine_starts, refine_steps: forwarded to
            ``quality.epsilon_estimate``.
        max_contacts: when set (static), the estimate uses only the ``max_contacts``
            contacts nearest the surface (all of them when fewer touch): ``p`` pads make
            ``p * n_edges`` wrenches, and most pads of a dense layout are far from the
            object. With more contacts than that the estimate is of a subset's hull, so
            it can only be lower.
        epsilon: the estimate, already computed (:func:`epsilon_estimates` gives the
            same value); None computes it here.

    Returns:
        :class:`EnergyTerms`.
    """
    p = jnp.asarray(pad_pos, jnp.float32)
    n = jnp.asarray(pad_normal, jnp.float32)
    c = jnp.asarray(closest_points, jnp.float32)
    diff = c - p
    dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1))  # (p,) metres
    safe = jnp.maximum(dist, ALIGN_EPS)
    direction = jnp.where((dist > ALIGN_EPS)[:, None], diff / safe[:, None],
                          -jnp.asarray(surface_normals, jnp.float32))
    align = 1.0 - jnp.sum(n * direction, axis=-1)
    contact_mask = jnp.asarray(contact_mask, bool)
    if epsilon is None:
        e_points, e_normals, e_mask = _estimate_contacts(dist, contact_points, contact_normals,
                                                         contact_mask, max_contacts)
        eps = quality.epsilon_estimate(
            e_points, e_normals, e_mask, center_of_mass, max_radius, directions,
            friction=friction, n_edges=n_edges, refine_starts=refine_starts,
            refine_steps=refine_steps,
        )
    else:
        eps = epsilon
    eps = jnp.where(jnp.isnan(eps), -jnp.inf, jnp.asarray(eps, jnp.float32))
    eps_c = jnp.maximum(eps, params.epsilon_floor)
    shortfall = jnp.clip(params.epsilon_floor - eps, 0.0, 2.0)
    e_dist = params.w_distance * jnp.sum(dist) * 1000.0
    e_align = params.w_alignment * jnp.sum(align)
    e_qual = params.w_quality * (-jnp.log(eps_c) + shortfall / params.closure_scale)
    total = e_dist + e_align + e_qual
    return EnergyTerms(total, e_dist, e_align, e_qual, eps,
                       jnp.sum(jnp.asarray(contact_mask)).astype(jnp.int32), dist)


def _estimate_contacts(dist, points, normals, mask, max_contacts):
    """The contacts the estimate uses (``max_contacts``: see
    :func:`energy_terms_from_frames`)."""
    if max_contacts is not None and int(max_contacts) < mask.shape[0]:
        _, near = jax.lax.top_k(jnp.where(mask, -dist, -jnp.inf), int(max_contacts))
        return jnp.asarray(points)[near], jnp.asarray(normals)[near], mask[near]
    return points, normals, mask


#: States per call of the estimate in :func:`epsilon_estimates` (32-128 measured).
ESTIMATE_CHUNK = 64


def epsilon_estimates(points, normals, mask, center_of_mass, max_radius, directions, *,
                      chunk: int = ESTIMATE_CHUNK, **settings) -> jax.Array:
    """``quality.epsilon_estimate`` of a batch of states, ``(b,)``, computed only for the
    states with a contact: one without has ``-inf`` by definition, and in a swarm most
    states are without (the estimate is two thirds of the energy's cost).

    Args:
        points, normals: (b, c, 3); mask: (b, c) bool; center_of_mass: (3,);
            max_radius: (); directions: (D, 6).
        chunk: states per call of the estimate (``collision.map_rows_where``).
        settings: ``friction``, ``n_edges``, ``refine_starts``, ``refine_steps``.
    """
    mask = jnp.asarray(mask, bool)
    one = jax.vmap(lambda p, n, m: quality.epsilon_estimate(
        p, n, m, center_of_mass, max_radius, directions, **settings))
    fill = jnp.full(mask.shape[:1], -jnp.inf, jnp.float32)
    (eps,) = map_rows_where(lambda p, n, m: (one(p, n, m).astype(jnp.float32),),
                            jnp.any(mask, axis=1), (points, normals, mask), (fill,), chunk)
    return eps


def make_energy(hand, quality_config=None, *, kinematics=None,
                collision_fns: CollisionFns | None = None) -> EnergyFns:
    """Eq. (1) for a hand; the object's arrays are an argument of every function.

    Args:
        hand: ``hands.Hand``.
        quality_config: ``quality.QualityConfig`` (friction, pyramid edges, contact distance,
            estimate directions); default ``QualityConfig()``.
        kinematics: optional per-state ``fk(pose) -> HandFrames``; default
            ``hands.make_kinematics(hand)``, the one function every stage shares.
        collision_fns: ``collision.make_collision(hand)`` to share (its contact finder).

    Returns:
        :class:`EnergyFns` of pure, jit/vmap-able functions of one pose ``(size,)``.
    """
    qc = quality_config if quality_config is not None else quality.QualityConfig()
    fk = kinematics if kinematics is not None else make_kinematics(hand)
    col = collision_fns if collision_fns is not None else make_collision(hand)
    directions = jnp.asarray(quality.wrench_directions(qc.n_directions, qc.seed))
    size = hand.layout.size
    count = int(qc.max_contacts or 16)

    def _check(pose):
        pose = jnp.asarray(pose, jnp.float32)
        if pose.shape != (size,):
            raise UserError(f"pose must have shape ({size},) for hand {hand.name!r}, "
                             f"got {tuple(pose.shape)}; vmap over a batch")
        return pose

    def contacts(obj: ObjectArrays, pose):
        """The geometry's contacts within the steering distance (``contact_distance``)."""
        return col.contacts(obj, _check(pose), float(qc.contact_distance),
                            int(qc.contacts_per_primitive), count)

    settings = {"friction": qc.friction, "n_edges": qc.n_edges,
                "refine_starts": qc.refine_starts, "refine_steps": qc.refine_steps}

    def _terms(obj: ObjectArrays, pose, params: EnergyParams, con, epsilon) -> EnergyTerms:
        frames = fk(pose)
        cps, out_normals = closest(obj.field, frames.pad_pos)
        return energy_terms_from_frames(
            frames.pad_pos, frames.pad_normal, cps, out_normals, con.points, con.normals,
            con.mask, obj.center_of_mass, obj.max_radius, directions, params,
            epsilon=epsilon, **settings)

    def terms(obj: ObjectArrays, pose, params: EnergyParams) -> EnergyTerms:
        pose = _check(pose)
        return _terms(obj, pose, params, contacts(obj, pose), None)

    def energy(obj: ObjectArrays, pose, params: EnergyParams) -> jax.Array:
        return terms(obj, pose, params).total

    def energy_batch(obj: ObjectArrays, poses, params: EnergyParams, *,
                     few_contacts: bool = False) -> jax.Array:
        poses = jnp.asarray(poses, jnp.float32)
        if poses.ndim != 2 or poses.shape[1] != size:
            raise UserError(f"poses must have shape (n, {size}) for hand {hand.name!r}, "
                             f"got {tuple(poses.shape)}")
        if few_contacts:
            con = col.contacts_batch(obj, poses, float(qc.contact_distance),
                                     int(qc.contacts_per_primitive), count)
        else:
            con = jax.vmap(contacts, in_axes=(None, 0))(obj, poses)
        eps = epsilon_estimates(con.points, con.normals, con.mask, obj.center_of_mass,
                                obj.max_radius, directions, **settings)
        return jax.vmap(lambda x, c, e: _terms(obj, x, params, c, e).total)(poses, con, eps)

    return EnergyFns(energy=energy, terms=terms, contacts=contacts, energy_batch=energy_batch)
