"""The swarm search of one hand: its compiled functions and the search box.

:func:`search_functions` builds, once per hand content and stage settings, the vmapped
swarm of :mod:`pso` on the energy of :mod:`energy` (Eq. 1) with every move clamped at
first contact (:func:`collision.make_clamp`), and the batched checks and closers the
archive calls (:class:`archive.ArchiveFns`). The object's arrays (``objects.ObjectArrays``)
are an argument of all of them, carried in the swarm's ``PSOParams.args``
(:class:`SearchArgs`, built by :func:`search_params`): planning a second object with the
same hand compiles nothing new when its arrays have the same shapes (fields are padded to a
power of two of nodes, see ``objects.ObjectField``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import numpy as np

from genusgrasp import archive as arc
from genusgrasp import pso
from genusgrasp.closing import make_closer
from genusgrasp.collision import (
    CollisionConfig,
    CollisionFns,
    make_batch_clamp,
    make_clamp,
    make_collision,
)
from genusgrasp.energy import EnergyFns, EnergyParams, default_params, make_energy
from genusgrasp.errors import UserError
from genusgrasp.hands import Hand, batched_kinematics, hand_span
from genusgrasp.objects import GraspObject, ObjectArrays
from genusgrasp.quality import QualityConfig

__all__ = ["SearchArgs", "SearchConfig", "SearchFns", "clear_caches", "search_functions",
           "search_params"]


@dataclass(frozen=True)
class SearchConfig:
    """Settings of the swarm search (defaults: the paper's where it gives them).

    Attributes:
        particles, iterations: swarm size and length (paper: 200, 500).
        sync_every: iterations per ``lax.scan`` chunk = archive period.
        report_every: Table II checkpoints.
        dof_vmax_fraction, translation_vmax, rotation_vmax: velocity limits (fraction of
            each DoF's range; x the object's max radius; radians per component).
        w_distance, w_alignment, w_quality, epsilon_floor, closure_scale: Eq. (1)'s weights (paper:
            0.02 / mm, 1, 20) and the epsilon floor (``energy.default_params``).
        max_size_ratio, min_size_ratio: reach pre-check; the object is rejected when its
            smallest bounding-box extent exceeds ``max_size_ratio`` x the hand's span or its
            largest is below ``min_size_ratio`` x the span (``hands.hand_span``).
    """

    particles: int = 200
    iterations: int = 500
    sync_every: int = 25
    report_every: int = 100
    dof_vmax_fraction: float = 0.2
    translation_vmax: float = 0.2
    rotation_vmax: float = 0.25
    w_distance: float = 0.02
    w_alignment: float = 1.0
    w_quality: float = 20.0
    epsilon_floor: float = 1e-4
    closure_scale: float = 0.1
    max_size_ratio: float = 1.5
    min_size_ratio: float = 0.02

    def __post_init__(self):
        for name in ("particles", "iterations", "sync_every", "report_every"):
            if int(getattr(self, name)) < (0 if name == "iterations" else 1):
                raise UserError(f"SearchConfig.{name} must be a positive integer, "
                                 f"got {getattr(self, name)}")

    def energy_params(self) -> EnergyParams:
        return default_params(self.w_distance, self.w_alignment, self.w_quality,
                              self.epsilon_floor, self.closure_scale)


class SearchArgs(NamedTuple):
    """The swarm's problem data (``PSOParams.args``): traced, not compiled in."""

    weights: EnergyParams
    obj: ObjectArrays


class SearchFns(NamedTuple):
    """Everything jitted for one hand and configuration; the object is an argument."""

    swarm: pso.Swarm
    collision: CollisionFns
    energy: EnergyFns
    archive: arc.ArchiveFns
    terms: Any  # jit(energy.terms): (obj, pose (size,), weights) -> EnergyTerms


_SEARCH: dict = {}
_SEARCH_KEEP = 4  # hands kept compiled at once (a few GB at most)


def search_functions(hand: Hand, collision: CollisionConfig | None = None,
                     quality: QualityConfig | None = None,
                     close_steps: int = arc.ArchiveConfig.close_steps) -> SearchFns:
    """The compiled functions of ``hand`` under the stage settings, built once per hand
    content and settings and reused by every plan (the object's arrays are their argument).

    Args:
        hand: ``hands.Hand``.
        collision, quality: the collision and quality stages' settings (default: theirs).
        close_steps: checked samples per approach / close move (``closing.make_closer``).
    """
    collision = collision if collision is not None else CollisionConfig()
    quality = quality if quality is not None else QualityConfig()
    key = (hand.key, collision, quality, int(close_steps))
    fns = _SEARCH.get(key)
    if fns is None:
        col = make_collision(hand, collision)
        en = make_energy(hand, quality, collision_fns=col)
        clamp = make_clamp(col, collision)
        clamp_batch = make_batch_clamp(col, collision)
        swarm = pso.make_swarm(lambda x, a: en.energy(a.obj, x, a.weights),
                               lambda x0, x1, a: clamp(a.obj, x0, x1),
                               lambda x0, x1, a: clamp_batch(a.obj, x0, x1),
                               lambda x, a: en.energy_batch(a.obj, x, a.weights,
                                                            few_contacts=True))
        steps, retreat = int(close_steps), 0.5 * hand_span(hand)
        close = make_closer(hand, col, retreat_distance=retreat, steps=steps, batched=True)
        grip = make_closer(hand, col, retreat_distance=0.0, steps=steps, approach=False,
                           batched=True)
        batched = arc.ArchiveFns(
            check=col.check_batch,
            contacts=jax.jit(jax.vmap(partial(
                _geometry_contacts, col.contacts, quality.contact_threshold,
                int(quality.contacts_per_primitive), int(quality.max_contacts or 16)),
                in_axes=(None, 0))),
            energy=jax.jit(en.energy_batch),
            close=jax.jit(close),
            grip=jax.jit(grip))
        while len(_SEARCH) >= _SEARCH_KEEP:
            _SEARCH.pop(next(iter(_SEARCH)))
        fns = _SEARCH[key] = SearchFns(swarm=swarm, collision=col, energy=en, archive=batched,
                                       terms=jax.jit(en.terms))
    return fns


def _geometry_contacts(contacts, threshold, per_primitive, count, obj, pose):
    return contacts(obj, pose, threshold, per_primitive, count)


def clear_caches() -> None:
    """Drop the compiled functions kept between plans (at most a few hands' worth are kept
    anyway; this frees them at once)."""
    _SEARCH.clear()
    batched_kinematics.cache_clear()
    jax.clear_caches()


def search_params(hand: Hand, obj: GraspObject, arrays: ObjectArrays, config: SearchConfig,
                  translation_box=None) -> pso.PSOParams:
    """``pso.PSOParams`` of the search box and velocity limits, with the
    energy weights and the object's arrays as the swarm's ``args``.

    ``translation_box``: ``(lower (3,), upper (3,))`` wrist-position bounds; default the
    object's centre of mass +- (max radius + hand span). The search box and velocity
    limits: DoFs are clipped to the hand's joint limits, the rotation vector is unbounded;
    speeds are limited to ``dof_vmax_fraction`` of each DoF's range, ``translation_vmax`` x
    the object's max radius and ``rotation_vmax`` radians per rotation-vector component.
    """
    lay, cfg = hand.layout, config
    r = float(obj.max_radius)
    if translation_box is None:
        com = np.asarray(obj.center_of_mass, np.float64)
        reach = r + hand_span(hand)
        translation_box = (com - reach, com + reach)
    lower = np.full(lay.size, -np.inf)
    upper = np.full(lay.size, np.inf)
    vmax = np.zeros(lay.size)
    lower[lay.translation], upper[lay.translation] = translation_box
    vmax[lay.translation] = cfg.translation_vmax * r
    vmax[lay.rotation] = cfg.rotation_vmax
    dlo, dhi = np.asarray(hand.dof_lower, np.float64), np.asarray(hand.dof_upper, np.float64)
    lower[lay.dofs], upper[lay.dofs] = dlo, dhi
    vmax[lay.dofs] = np.maximum(cfg.dof_vmax_fraction * (dhi - dlo), 1e-6)
    return pso.make_params(lower, upper, vmax=vmax,
                           args=SearchArgs(weights=cfg.energy_params(), obj=arrays))
