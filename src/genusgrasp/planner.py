"""Algorithm 1 end to end: learn the C-space, search it with the swarm, keep stable grasps.

``plan(hand, obj)`` runs

1. :func:`cspace.learn_cspace` — ``rounds`` x ``samples_per_round`` labelled states, RBF SVM
   (Table I figures per round);
2. :func:`cspace.initial_particles` — k-means of the collision-free support vectors,
   snapped to free states;
3. the vmapped swarm of :mod:`pso` on the energy of :mod:`energy` (Eq. 1), every move clamped
   at first contact (:func:`make_clamp`), ``sync_every`` iterations per ``lax.scan``;
4. at every host sync, the **stable-grasp archive** (:func:`collect_stable`): the candidates
   are every particle of every iteration since the last sync (``pso.run(trajectory=True)``)
   plus the ``close_candidates`` distinct lowest-energy particles after GraspIt's approach
   and auto-grasp (:func:`make_closer`; distinct from each other and from every particle
   closed before, so a converged swarm does not close to the same grasp again). A candidate
   whose energy shows an epsilon estimate at the floor cannot be in force closure (the
   estimate is an upper bound) and is dropped; of the rest, the ``archive_candidates``
   lowest-energy distinct ones that are not duplicates of an archived grasp of lower energy
   are tested: collision-free (``collision.check``), at least ``min_contacts`` pads within
   the contact distance (``quality.hand_contacts``) and an exact Ferrari-Canny epsilon > 0
   (``quality.epsilon_exact_batch``, scipy Qhull); they are kept, deduplicated (below).
   The best epsilon at iterations 100, 200, ... and the archive size are recorded (Table II);
5. a :class:`~genusgrasp.grasps.GraspSet` of the archive, best epsilon first.

Search box: DoFs are clipped to the hand's joint limits; the wrist position to the bounding box
of every labelled training state (the sampling shell, so particles cannot drift away from the
object); the rotation vector is unbounded. Velocity limits: 20 % of each DoF's range, 0.2 x the
object's max radius for the wrist position and 0.25 rad per rotation-vector component.

Minimum contacts (``PlanConfig.min_contacts``, None = per hand): 3 for the Barrett hand (one
per finger), 4 for the five-finger hand (thumb and three fingers, as in a power or precision
grasp that does not need the little finger), otherwise ``min(3, number of pads)``. Three
frictional point contacts are the fewest that can give force closure robustly in 3-D.

Deduplication: two stable states are the same grasp when their wrist positions differ by less
than ``dedup_translation`` = 5 mm, their wrist rotations by less than ``dedup_rotation`` = 5 deg
(geodesic angle) and every DoF by less than ``dedup_dofs`` = 0.05 rad; the one with the larger
epsilon is kept.

Failures are reported, not raised: an object the hand cannot reach around, a configuration
space with only one label, or a run that finds no stable grasp all return an empty GraspSet
whose ``message`` says why and what to change.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["PlanConfig", "SearchSetup", "make_search", "plan", "default_min_contacts",
           "StableArchive", "clear_caches"]

_MIN_CONTACTS = {"barrett": 3, "five_finger": 4}
#: DoF groups closed together (towards their upper bounds) by :func:`make_closer`.
_CLOSING_GROUPS = {
    "barrett": (("f1",), ("f2",), ("f3",)),
    "five_finger": (("FFJ3", "FFJ2"), ("MFJ3", "MFJ2"), ("RFJ3", "RFJ2"), ("LFJ3", "LFJ2"),
                    ("THJ2", "THJ1")),
}
_NOT_CLOSING = ("spread", "abd", "j4", "j5")


@dataclass(frozen=True)
class PlanConfig:
    """Every setting of :func:`plan` (defaults: the paper's values where it gives them).

    Learning (paper: 5,000 samples x 4 rounds): ``samples_per_round``, ``rounds``,
    ``explore_fraction``, ``validation_samples``, ``svm_c``, ``svm_gamma`` (see
    :mod:`cspace`). Search (paper: 200 particles, 500 iterations): ``particles``,
    ``iterations``, ``sync_every`` (iterations per ``lax.scan`` chunk = archive period),
    ``report_every`` (Table II checkpoints), velocity limits. Energy (paper: w1 = 0.02 / mm,
    w2 = 1, w3 = 20): ``w_distance``, ``w_alignment``, ``w_quality``, ``epsilon_floor``.
    Quality (GraspIt): ``friction``, ``n_edges``, ``contact_distance``. Archive:
    ``min_contacts``, ``dedup_translation`` (m), ``dedup_rotation`` (rad), ``dedup_dofs`` (rad),
    ``archive_candidates`` (distinct states given an exact epsilon per sync).
    Clamp: ``clamp_substeps`` checked sub-steps per move (:func:`make_clamp`). Closing:
    ``close_steps`` checked samples per approach/close move and ``close_candidates``
    lowest-energy particles closed at every sync (:func:`make_closer`). Energy's epsilon
    estimate: ``estimate_refine_starts`` / ``estimate_refine_steps`` (see
    :func:`quality.epsilon_estimate`) and ``estimate_max_contacts`` (the nearest contacts it
    uses; see ``energy.energy_terms_from_frames``); the exact epsilon decides what is stable.
    Reach pre-check: the object is rejected when its smallest bounding-box extent exceeds
    ``max_size_ratio`` x the hand's span, or its largest extent is below ``min_size_ratio`` x
    the span (span = largest pad-to-pad distance over open / closed / mid DoFs).
    """

    samples_per_round: int = 5000
    rounds: int = 4
    explore_fraction: float = 0.5
    validation_samples: int = 2000
    svm_c: float = 10.0
    svm_gamma: Any = "scale"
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
    friction: float = 0.4
    n_edges: int = 8
    contact_distance: float = 0.005
    min_contacts: int | None = None
    dedup_translation: float = 0.005
    dedup_rotation: float = float(np.deg2rad(5.0))
    dedup_dofs: float = 0.05
    max_size_ratio: float = 1.5
    min_size_ratio: float = 0.02
    clamp_substeps: int = 3
    close_steps: int = 16
    close_candidates: int = 48
    archive_candidates: int = 256
    grip_particles: bool = False
    estimate_refine_starts: int = 0
    estimate_refine_steps: int = 0
    estimate_max_contacts: int = 16

    def __post_init__(self):
        for name in ("particles", "iterations", "sync_every", "report_every"):
            if int(getattr(self, name)) < (0 if name == "iterations" else 1):
                raise ValueError(f"PlanConfig.{name} must be a positive integer, "
                                 f"got {getattr(self, name)}")
        if self.min_contacts is not None and int(self.min_contacts) < 1:
            raise ValueError(f"min_contacts must be >= 1 or None, got {self.min_contacts}")

    def cspace_config(self):
        from genusgrasp.cspace import CSpaceConfig

        return CSpaceConfig(samples_per_round=self.samples_per_round, rounds=self.rounds,
                            explore_fraction=self.explore_fraction, svm_c=self.svm_c,
                            svm_gamma=self.svm_gamma,
                            validation_samples=self.validation_samples)

    def collision_config(self):
        from genusgrasp.collision import CollisionConfig

        return CollisionConfig()

    def quality_config(self):
        from genusgrasp.quality import QualityConfig

        return QualityConfig(friction=self.friction, n_edges=self.n_edges,
                             contact_distance=self.contact_distance,
                             refine_starts=self.estimate_refine_starts,
                             refine_steps=self.estimate_refine_steps,
                             max_contacts=self.estimate_max_contacts)

    def energy_params(self):
        from genusgrasp.energy import default_params

        return default_params(self.w_distance, self.w_alignment, self.w_quality,
                              self.epsilon_floor)


def default_min_contacts(hand) -> int:
    """Pads that must touch for a stable grasp: Barrett 3, five-finger 4, else min(3, pads)."""
    return _MIN_CONTACTS.get(hand.name, min(3, len(hand.pads.names)))


class SearchSetup(NamedTuple):
    """Everything the swarm needs for one hand and object (shared with the benchmark)."""

    swarm: Any  # pso.Swarm
    params: Any  # pso.PSOParams (energy weights inside)
    energy: Any  # energy.EnergyFns
    collision: Any  # collision.CollisionFns
    check_batch: Any  # jit(vmap(collision.check))
    contacts_batch: Any  # jit(vmap(energy.contacts))
    close_batch: Any  # jit(vmap(make_closer(hand, collision)))
    grip_batch: Any  # jit(vmap(make_closer(hand, collision, approach=False)))
    energy_batch: Any  # jit(vmap(energy.energy)): (poses (n, size), EnergyParams) -> (n,)


_SETUPS: dict = {}
_COLLISIONS: dict = {}


def clear_caches() -> None:
    """Drop every compiled search and collision function kept between plans.

    Each (hand, object) pair compiles its own functions (the object's arrays are
    compile-time constants), and they are kept so that planning the same pair again is
    fast; a process that plans many objects should call this between them to free the
    memory (gigabytes over a dozen pairs).
    """
    from genusgrasp import collision, pso

    _SETUPS.clear()
    _COLLISIONS.clear()
    collision._BATCHED.clear()
    pso._SCAN_CACHE.clear()
    pso._ONE_CACHE.clear()
    jax.clear_caches()


def _collision_fns(hand, obj, cfg: PlanConfig):
    """``collision.make_collision`` cached per (hand, object, scale): compiled once."""
    from genusgrasp import collision

    key = (hand.hash, obj.hash, float(obj.scale))
    fns = _COLLISIONS.get(key)
    if fns is None:
        fns = _COLLISIONS[key] = collision.make_collision(hand, obj, cfg.collision_config())
    return fns


def _cached_search(hand, obj, cfg: PlanConfig, translation_box, collision_fns) -> SearchSetup:
    """:func:`make_search`, cached so that repeated plans reuse the compiled swarm."""
    key = (hand.hash, obj.hash, float(obj.scale), id(collision_fns), cfg.friction,
           cfg.n_edges, cfg.contact_distance, cfg.clamp_substeps, cfg.close_steps,
           cfg.estimate_refine_starts, cfg.estimate_refine_steps, cfg.estimate_max_contacts)
    setup = _SETUPS.get(key)
    if setup is None:
        setup = _SETUPS[key] = make_search(hand, obj, cfg, translation_box=translation_box,
                                           collision_fns=collision_fns)
    # bounds, velocity limits and weights are arguments of the jitted step, not constants
    setup = setup._replace(params=search_params(hand, obj, cfg, translation_box))
    return setup


def make_search(hand, obj, config: PlanConfig | None = None, *, translation_box=None,
                collision_fns=None) -> SearchSetup:
    """Build the swarm, its bounds and the batched checks for ``hand`` on ``obj``.

    Args:
        hand, obj: ``hands.Hand``, ``objects.GraspObject``.
        config: :class:`PlanConfig`.
        translation_box: ``(lower (3,), upper (3,))`` wrist-position bounds; default the
            object's centre of mass +- (max radius + hand span).
        collision_fns: ``collision.make_collision(hand, obj)`` to share.
    """
    from genusgrasp import collision, energy, pso

    cfg = config if config is not None else PlanConfig()
    col = (collision_fns if collision_fns is not None
           else collision.make_collision(hand, obj, cfg.collision_config()))
    en = energy.make_energy(hand, obj, cfg.quality_config())
    params = search_params(hand, obj, cfg, translation_box)
    step = 0.4 * min_primitive_thickness(hand)
    swarm = pso.make_swarm(en.energy, make_clamp(col, cfg.clamp_substeps, step))
    return SearchSetup(swarm=swarm, params=params, energy=en, collision=col,
                       check_batch=jax.jit(jax.vmap(col.check)),
                       contacts_batch=jax.jit(jax.vmap(en.contacts)),
                       close_batch=jax.jit(jax.vmap(make_closer(
                           hand, col, approach_distance=float(obj.max_radius),
                           steps=cfg.close_steps, field=obj.field,
                           retreat_distance=0.5 * _hand_span(hand)))),
                       grip_batch=jax.jit(jax.vmap(make_closer(
                           hand, col, approach_distance=0.0, retreat_distance=0.0,
                           steps=cfg.close_steps, approach=False))),
                       energy_batch=jax.jit(jax.vmap(en.energy, in_axes=(0, None))))


def min_primitive_thickness(hand) -> float:
    """Smallest thickness (m) of any hand collision primitive (capsule/sphere/cylinder
    diameter, smallest box edge)."""
    prim = hand.primitives
    t = []
    for typ, size in zip(prim.type, prim.size, strict=True):
        t.append(2.0 * float(min(size)) if int(typ) == 6 else 2.0 * float(size[0]))
    return min(t) if t else 0.01


def make_clamp(collision_fns, substeps: int = 4, substep_length: float = 0.005):
    """First-contact clamp for the swarm: ``clamp(x0, x1) -> t``.

    The move is cut to the fraction ``t_cap`` along which no hand point travels more than
    ``substeps * substep_length`` metres (``collision.motion_bound``, a bound on every hand
    point's speed along the straight move in pose space), sampled at ``substeps`` equal
    sub-steps; ``t`` is the end of the collision-free prefix of those sub-steps
    (``collision.check``: penetration at most the collision tolerance), 0 when the first
    sub-step collides. ``x0`` itself is not checked: the swarm only ever stands on states
    that were checked free (its starting particles and the ends of earlier clamped moves).

    Guarantee: a sub-step moves every hand point by at most ``substep_length``, which
    :func:`make_search` sets to 0.4 x the thinnest hand primitive. A primitive can only
    cross an object wall of any thickness by overlapping it for at least its own thickness
    of travel, more than two sub-steps, so a crossing always shows a colliding sub-step and
    is stopped before it: particles never pass through or into the object. Unlike
    conservative advancement (``collision.first_contact``), which stalls at zero clearance,
    this lets a touching particle slide along or leave the surface, and it costs a fixed
    ``substeps`` checks per move, the same for every particle, which is what a vmapped step
    wants (a ``while_loop`` under ``vmap`` runs as long as its slowest particle).
    """
    k = int(substeps)
    fracs = jnp.arange(1, k + 1, dtype=jnp.float32) / k

    def clamp(x0, x1):
        mu = jnp.maximum(collision_fns.motion_bound(x0, x1), 1e-9)
        t_cap = jnp.minimum(1.0, k * substep_length / mu)
        ts = t_cap * fracs
        xs = x0[None, :] + ts[:, None] * (x1 - x0)[None, :]
        free = ~jax.vmap(collision_fns.check)(xs).colliding
        prefix = jnp.cumprod(free.astype(jnp.int32)).astype(bool)
        return jnp.max(jnp.where(prefix, ts, 0.0))

    return clamp


def _discrete_move(check, x, target, steps: int = 24, refine: int = 4):
    """Largest free prefix of ``x -> target`` on ``steps`` samples, refined by bisection."""
    ts = jnp.arange(1, steps + 1, dtype=jnp.float32) / steps
    xs = x[None, :] + ts[:, None] * (target - x)[None, :]
    free = ~jax.vmap(check)(xs).colliding
    prefix = jnp.cumprod(free.astype(jnp.int32)).astype(bool)
    lo = jnp.max(jnp.where(prefix, ts, 0.0))
    hi = jnp.minimum(lo + 1.0 / steps, 1.0)

    def body(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        ok = ~check(x + mid * (target - x)).colliding
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    lo, _ = jax.lax.fori_loop(0, refine, body, (lo, hi))
    return x + lo * (target - x)


def closing_groups(hand) -> list[np.ndarray]:
    """DoF index groups that close a finger (moved towards their upper bounds together).

    Barrett: each finger's flexion DoF; five-finger: the two flexion DoFs of each finger and
    of the thumb tip. Other hands: every DoF whose name does not look like an abduction
    (``spread``, ``abd``, ``J4``, ``J5``), one group each.
    """
    names = list(hand.layout.dof_names)
    groups = _CLOSING_GROUPS.get(hand.name)
    if groups is None or not all(n in names for g in groups for n in g):
        groups = [(n,) for n in names if not any(k in n.lower() for k in _NOT_CLOSING)]
    return [np.asarray([names.index(n) for n in g], int) for g in groups]


def _rotvec_matrix(r):
    """Rodrigues: rotation vector (3,) -> matrix (3, 3), safe at zero."""
    theta2 = jnp.sum(r * r)
    theta = jnp.sqrt(jnp.maximum(theta2, 1e-24))
    k = r / theta
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot = jnp.eye(3) + jnp.sin(theta) * kx + (1.0 - jnp.cos(theta)) * (kx @ kx)
    return jnp.where(theta2 < 1e-16, jnp.eye(3), rot)


def _quat_mul(a, b):
    """Hamilton product of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw])


def _aim(hand, field, x, palm_pads):
    """Turn the hand about its palm centre so that the palm normal points at the object.

    The target is the object's surface point closest to the palm centre (the mean of the
    palm pads, or the base origin); the turn is the smallest rotation taking the palm
    normal (+z of the base frame) onto the direction to it.
    """
    from genusgrasp import hands, objects

    lay = hand.layout
    ti = np.arange(lay.translation.start, lay.translation.stop)
    ri = np.arange(lay.rotation.start, lay.rotation.stop)
    rot = _rotvec_matrix(x[ri])
    n = rot[:, 2]
    frames = hands.make_kinematics(hand)(x)
    centre = (jnp.mean(frames.pad_pos[palm_pads], axis=0) if len(palm_pads)
              else x[ti])
    target, _ = objects.closest(field, centre[None])
    d = target[0] - centre
    d = d / jnp.maximum(jnp.linalg.norm(d), 1e-9)
    axis = jnp.cross(n, d)
    s, c = jnp.linalg.norm(axis), jnp.dot(n, d)
    angle = jnp.arctan2(s, c)
    axis = jnp.where(s > 1e-6, axis / jnp.maximum(s, 1e-9), rot[:, 0])
    q_turn = jnp.concatenate([jnp.cos(0.5 * angle)[None], jnp.sin(0.5 * angle) * axis])
    q_new = _quat_mul(q_turn, hands._rotvec_to_quat(x[ri], jnp))
    r_turn = _rotvec_matrix(angle * axis)
    t_new = centre + r_turn @ (x[ti] - centre)
    return x.at[ti].set(t_new).at[ri].set(hands._quat_to_rotvec(q_new, jnp))


def make_closer(hand, collision_fns, approach_distance: float, retreat_distance: float,
                steps: int = 24, field=None, approach: bool = True):
    """``close(pose (size,)) -> pose``: GraspIt-style approach and auto-grasp.

    Straight moves, each stopped at first contact: ``steps`` (24) discrete samples of
    ``collision.check`` along the move (the collision-free prefix), refined by 4
    bisection steps (1/384 of the move). A Barrett finger's tip travels ~0.2 m over its
    whole flexion range, so a sample step is ~9 mm, less than a link's thickness (21 mm)
    plus an object wall; the closed pose is checked again before it is kept:

    0. retreat: the wrist back along the palm normal by ``retreat_distance`` metres, so
       the fingers have room to open;
    1. open: every closing DoF (:func:`closing_groups`) to its lower bound;
    2. aim (when ``field`` is given): turn the hand about its palm centre towards the pose
       whose palm normal points at the closest object point, stopped at first contact;
    3. approach: the wrist along the palm normal (+z of the hand's base frame) by at most
       ``approach_distance + retreat_distance`` metres;
    4. close: each finger group towards its upper bounds, one group at a time.

    With ``approach=False`` only stage 4 runs (GraspIt's auto-grasp from the pose as it is).
    The stages are one ``lax.scan`` over a table of targets, so the collision test is
    compiled twice (sampled prefix, bisection) rather than once per stage.
    """
    lay = hand.layout
    size = lay.size
    lower = np.asarray(hand.dof_lower, np.float32)
    upper = np.asarray(hand.dof_upper, np.float32)
    offset = lay.dofs.start
    groups = closing_groups(hand)
    all_closing = np.concatenate(groups) if groups else np.zeros(0, int)
    ti = np.arange(lay.translation.start, lay.translation.stop)
    ri = np.arange(lay.rotation.start, lay.rotation.stop)
    palm_pads = np.asarray([i for i, n in enumerate(hand.pads.names) if "palm" in n], int)

    # stage table: set DoFs (mask, value), shift along the palm normal, or aim
    masks, values, shifts, aims = [], [], [], []

    def stage(dofs=(), value=None, shift=0.0, aim=False):
        m = np.zeros(size, bool)
        v = np.zeros(size, np.float32)
        idx = np.asarray(dofs, int)
        m[idx + offset] = True
        if len(idx):
            v[idx + offset] = value[idx]
        masks.append(m)
        values.append(v)
        shifts.append(shift)
        aims.append(aim)

    if approach:
        stage(shift=-retreat_distance)
        if len(all_closing):
            stage(all_closing, lower)
        if field is not None:
            stage(aim=True)
        stage(shift=approach_distance + retreat_distance)
    for g in groups:
        stage(g, upper)
    table = (jnp.asarray(np.asarray(masks)), jnp.asarray(np.asarray(values)),
             jnp.asarray(np.asarray(shifts, np.float32)), jnp.asarray(np.asarray(aims)))

    def body(x, row):
        mask, value, shift, aim = row
        palm = _rotvec_matrix(x[ri])[:, 2]
        target = jnp.where(mask, value, x).at[ti].add(shift * palm)
        if field is not None and approach:
            target = jnp.where(aim, _aim(hand, field, x, palm_pads), target)
        return _discrete_move(collision_fns.check, x, target, steps=steps), None

    def close(pose):
        x, _ = jax.lax.scan(body, jnp.asarray(pose, jnp.float32), table)
        return x

    return close


def search_params(hand, obj, cfg: PlanConfig, translation_box=None):
    """``pso.PSOParams`` of the search box and velocity limits (module doc), weights inside."""
    from genusgrasp import pso

    lay = hand.layout
    r = float(obj.max_radius)
    if translation_box is None:
        com = np.asarray(obj.center_of_mass, np.float64)
        reach = r + _hand_span(hand)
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
    return pso.make_params(lower, upper, vmax=vmax, energy=cfg.energy_params())


def _hand_span(hand) -> float:
    """Largest pad-to-pad distance with the DoFs at their lower, upper and middle values."""
    from genusgrasp import hands

    fk = hands.batched_kinematics(hand)
    lay = hand.layout
    lo, hi = np.asarray(hand.dof_lower), np.asarray(hand.dof_upper)
    poses = np.zeros((3, lay.size), np.float32)
    poses[0, lay.dofs], poses[1, lay.dofs], poses[2, lay.dofs] = lo, hi, 0.5 * (lo + hi)
    pads = np.asarray(fk(jnp.asarray(poses)).pad_pos, np.float64)  # (3, p, 3)
    d = np.linalg.norm(pads[:, :, None, :] - pads[:, None, :, :], axis=-1)
    return float(d.max())


def _nan_inf(energies) -> np.ndarray:
    """Energies as float64 with NaN read as +inf (``np.nan_to_num`` would make inf finite)."""
    e = np.asarray(energies, np.float64)
    return np.where(np.isnan(e), np.inf, e)


def _pad_rows(rows: np.ndarray, n: int) -> np.ndarray:
    """``rows (m, d)`` padded to ``(n, d)`` with copies of the first row (m >= 1), so that a
    batched jitted function sees one shape and compiles once."""
    return np.concatenate([rows, np.repeat(rows[:1], n - len(rows), axis=0)])


def _pose_parts(layout, poses):
    """``(translation (n, 3), unit quaternion (n, 4), dofs (n, k))`` of poses ``(n, size)``."""
    poses = np.atleast_2d(np.asarray(poses, np.float64))
    q = Rotation.from_rotvec(poses[:, layout.rotation]).as_quat()
    return poses[:, layout.translation], q, poses[:, layout.dofs]


class StableArchive:
    """Deduplicated stable grasps found so far (host side).

    Two states are the same grasp when their wrist positions differ by less than
    ``translation``, their wrist rotations by less than ``rotation`` (geodesic angle) and
    every DoF by less than ``dofs``; the archive keeps the one with the larger epsilon.

    Args:
        layout: the hand's ``PoseLayout``.
        translation, rotation, dofs: duplicate thresholds (m, rad, rad).
    """

    def __init__(self, layout, translation=0.005, rotation=0.0872664626, dofs=0.05):
        self.layout = layout
        self.thresholds = (float(translation), float(rotation), float(dofs))
        self.poses: list[np.ndarray] = []
        self.epsilon: list[float] = []
        self.energy: list[float] = []
        self.contacts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._parts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.poses)

    def best(self) -> float:
        return max(self.epsilon) if self.epsilon else 0.0

    def _arrays(self):
        if self._parts is None:
            self._parts = _pose_parts(self.layout, np.asarray(self.poses))
        return self._parts

    def duplicates(self, poses) -> np.ndarray:
        """``(m,)`` int: for each of ``poses (m, size)`` the index of an archived grasp it
        duplicates, or -1."""
        poses = np.atleast_2d(np.asarray(poses, np.float64))
        out = np.full(len(poses), -1, int)
        if not self.poses or not len(poses):
            return out
        return _first_match(_pose_parts(self.layout, poses), self._arrays(), self.thresholds)

    def add(self, pose, eps, points, normals, mask, energy=np.inf) -> bool:
        """Add one stable state; returns True when it is a new grasp (not a duplicate)."""
        pose = np.asarray(pose, np.float64)
        j = int(self.duplicates(pose[None])[0])
        if j >= 0:
            self.energy[j] = min(self.energy[j], float(energy))
            if eps > self.epsilon[j]:
                self.poses[j], self.epsilon[j] = pose, float(eps)
                self.contacts[j] = (points, normals, mask)
                self._parts = None
            return False
        self.poses.append(pose)
        self.epsilon.append(float(eps))
        self.energy.append(float(energy))
        self.contacts.append((points, normals, mask))
        self._parts = None
        return True

    def arrays(self, n_pads: int, size: int):
        """``(poses, epsilon, points, normals, mask)`` sorted by epsilon, best first."""
        if not self.poses:
            return (np.zeros((0, size)), np.zeros(0), np.zeros((0, n_pads, 3)),
                    np.zeros((0, n_pads, 3)), np.zeros((0, n_pads), bool))
        order = np.argsort(-np.asarray(self.epsilon), kind="stable")
        return (np.asarray(self.poses)[order], np.asarray(self.epsilon)[order],
                np.asarray([self.contacts[i][0] for i in order]),
                np.asarray([self.contacts[i][1] for i in order]),
                np.asarray([self.contacts[i][2] for i in order]))


def _first_match(a, b, thresholds, block: int = 1024) -> np.ndarray:
    """For each pose of ``a`` (pose parts) the first pose of ``b`` within ``thresholds``."""
    (ta, qa, da), (tb, qb, db) = a, b
    t, r, q = thresholds
    cos_half = np.cos(0.5 * r)
    out = np.full(len(ta), -1, int)
    for s in range(0, len(ta), block):
        sl = slice(s, s + block)
        hit = np.linalg.norm(ta[sl, None] - tb[None], axis=-1) < t
        hit &= np.abs(qa[sl] @ qb.T) > cos_half  # geodesic angle 2 acos|q1.q2| < r
        if da.shape[1]:
            hit &= np.abs(da[sl, None] - db[None]).max(axis=-1) < q
        any_hit = hit.any(axis=1)
        out[sl] = np.where(any_hit, hit.argmax(axis=1), -1)
    return out


def select_candidates(poses, energies, archive: StableArchive, limit: int) -> np.ndarray:
    """Indices of at most ``limit`` distinct poses worth an exact epsilon, lowest energy first.

    A pose is skipped when it duplicates (``archive.thresholds``) an archived grasp whose
    recorded energy is no higher, or a pose already selected (greedy leader clustering in
    energy order).
    """
    energies = _nan_inf(energies)
    order = np.argsort(energies, kind="stable")
    order = order[np.isfinite(energies[order])]
    if not len(order) or limit <= 0:
        return np.zeros(0, int)
    dup = archive.duplicates(poses[order])
    known = np.asarray(archive.energy + [np.inf])[dup]  # dup == -1 -> inf
    order = order[energies[order] < known - 1e-9]
    parts = _pose_parts(archive.layout, poses[order])
    chosen: list[int] = []
    for k in range(len(order)):
        if chosen:
            sel = np.asarray(chosen)
            mine = tuple(p[k:k + 1] for p in parts)
            if _first_match(mine, tuple(p[sel] for p in parts), archive.thresholds)[0] >= 0:
                continue
        chosen.append(k)
        if len(chosen) >= limit:
            break
    return order[np.asarray(chosen, int)]


def closed_states(setup: SearchSetup, poses, energies, count: int, approach: bool = True,
                  tried: StableArchive | None = None):
    """Up to ``count`` poses of lowest energy after opening the fingers, approaching along the
    palm normal and closing them until contact (:func:`make_closer`, GraspIt's approach and
    auto-grasp; ``approach=False``: closing only): ``(closed (m, size), energies (m,))``.

    With ``tried`` (an archive of the poses closed before), the poses are distinct from each
    other and from those (:func:`select_candidates`), and are added to it: a converged
    swarm's particles would otherwise close to the same grasp again and again. The batch is
    padded to ``count`` so it compiles once.
    """
    poses = np.asarray(poses, np.float32)
    energies = _nan_inf(energies)
    count = min(int(count), len(poses))
    if tried is None:
        low = np.argsort(energies, kind="stable")[:count]
    else:
        low = select_candidates(poses, energies, tried, count)
        for i in low:
            tried.add(poses[i], 0.0, None, None, None, -np.inf)
    if len(low) == 0:
        return np.zeros((0, poses.shape[1]), np.float32), np.zeros(0)
    batch = setup.close_batch if approach else setup.grip_batch
    closed = batch(jnp.asarray(_pad_rows(poses[low], count)))
    closed_e = np.asarray(setup.energy_batch(closed, setup.params.energy))[:len(low)]
    return np.asarray(closed)[:len(low)], _nan_inf(closed_e)


def collect_stable(setup: SearchSetup, obj, poses, archive: StableArchive, min_contacts: int,
                   config: PlanConfig, energies=None) -> int:
    """Add the stable states among ``poses (n, size)`` to ``archive``; returns how many were new.

    ``energies (n,)`` (Eq. 1; computed when None) rank the poses: those whose energy shows
    an epsilon estimate at the floor (energy >= ``w_quality * log(1 / epsilon_floor)``)
    cannot be in force closure (the estimate is an upper bound) and are skipped; of the
    rest, at most ``config.archive_candidates`` distinct ones (:func:`select_candidates`)
    are tested: collision-free (``collision.check``), at least ``min_contacts`` pads within
    the contact distance, exact epsilon > 0 (Qhull).
    """
    from genusgrasp import quality

    poses = np.asarray(poses, np.float32)
    if energies is None:
        energies = np.asarray(setup.energy_batch(jnp.asarray(poses), setup.params.energy))
    energies = _nan_inf(energies)
    ceiling = config.w_quality * np.log(1.0 / config.epsilon_floor) - 1e-6
    keep = np.all(np.isfinite(poses), axis=1) & (energies < ceiling)
    idx = np.flatnonzero(keep)
    sel = idx[select_candidates(poses[idx], energies[idx], archive,
                                int(config.archive_candidates))]
    if len(sel) == 0:
        return 0
    poses, energies = poses[sel], energies[sel]
    # one fixed batch shape, so the batched checks compile once
    padded = _pad_rows(poses, int(config.archive_candidates))
    res = setup.check_batch(jnp.asarray(padded))
    free = ~np.asarray(res.colliding, bool)[:len(poses)]
    con = setup.contacts_batch(jnp.asarray(padded))
    pts, nrm, mask = (np.asarray(a)[:len(poses)] for a in (con.points, con.normals, con.mask))
    cand = np.flatnonzero(free & (mask.sum(axis=1) >= min_contacts))
    if len(cand) == 0:
        return 0
    eps, fc = quality.epsilon_exact_batch(
        pts[cand].astype(np.float64), nrm[cand].astype(np.float64), mask[cand],
        np.asarray(obj.center_of_mass, np.float64), float(obj.max_radius),
        friction=config.friction, n_edges=config.n_edges)
    new = 0
    for k, i in enumerate(cand):
        if fc[k] and eps[k] > 0:
            new += archive.add(poses[i], eps[k], pts[i], nrm[i], mask[i], energies[i])
    return new


def _resolve(hand, obj):
    from genusgrasp import hands, objects

    if isinstance(hand, str):
        hand = hands.load_hand(hand)
    if isinstance(obj, str):
        obj = objects.load_object(obj)
    if not hasattr(hand, "layout") or not hasattr(hand, "pads"):
        raise ValueError("hand must be a genusgrasp Hand (hands.load_hand) or a hand name, "
                         f"got {type(hand).__name__}")
    if not hasattr(obj, "field") or not hasattr(obj, "max_radius"):
        raise ValueError("obj must be a GraspObject (objects.load_object) or an object name, "
                         f"got {type(obj).__name__}")
    return hand, obj


def _reach_message(hand, obj, cfg: PlanConfig) -> str:
    span = _hand_span(hand)
    ext = np.asarray(obj.mesh.bounding_box.extents, np.float64)
    if ext.min() > cfg.max_size_ratio * span:
        return (f"object {obj.name!r} is too large for hand {hand.name!r}: its smallest extent "
                f"{ext.min() * 1000:.0f} mm exceeds {cfg.max_size_ratio} x the hand's span "
                f"({span * 1000:.0f} mm), so the fingers cannot reach around it; load it with a "
                "smaller scale (load_object(..., scale=...)) or use a larger hand")
    if ext.max() < cfg.min_size_ratio * span:
        return (f"object {obj.name!r} is too small for hand {hand.name!r}: its largest extent "
                f"{ext.max() * 1000:.1f} mm is below {cfg.min_size_ratio} x the hand's span "
                f"({span * 1000:.0f} mm); load it with a larger scale or use a smaller hand")
    return ""


def plan(hand, obj, config: PlanConfig | None = None, *, seed: int = 0, progress: bool = True):
    """Compute stable grasps of ``hand`` on ``obj`` (Algorithm 1 of the paper).

    Args:
        hand: ``hands.Hand`` or a hand name (``"barrett"``, ``"five_finger"``, an MJCF path).
        obj: ``objects.GraspObject`` or an object name / mesh path.
        config: :class:`PlanConfig` (default: the paper's budget, several minutes on a CPU).
        seed: seeds sampling, k-means, and the swarm; the same seed gives the same result.
        progress: show a tqdm bar per stage.

    Returns:
        :class:`~genusgrasp.grasps.GraspSet`, best epsilon first, with the Table I figures in
        ``history["learning"]`` and the Table II figures in ``history["optimisation"]``. When
        nothing could be found it is empty and ``message`` says why and what to change.
    """
    from tqdm.auto import tqdm

    from genusgrasp import cspace, grasps, pso

    cfg = config if config is not None else PlanConfig()
    if not isinstance(cfg, PlanConfig):
        raise ValueError(f"config must be a PlanConfig, got {type(cfg).__name__}")
    if not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    seed = int(seed)
    hand, obj = _resolve(hand, obj)
    history: dict = {"learning": [], "optimisation": {}}
    cfg_dict = dataclasses.asdict(cfg)

    def empty(message):
        lay = hand.layout
        p = len(hand.pads.names)
        return grasps.make_grasp_set(hand, obj, np.zeros((0, lay.size)), np.zeros(0),
                                     np.zeros((0, p, 3)), np.zeros((0, p, 3)),
                                     np.zeros((0, p), bool), history=history, config=cfg_dict,
                                     seed=seed, message=message)

    msg = _reach_message(hand, obj, cfg)
    if msg:
        return empty(msg)

    # 1-2. configuration space learning and initial particles
    col = _collision_fns(hand, obj, cfg)
    bar = tqdm(total=cfg.rounds, desc="learning C-space", unit="round", disable=not progress)
    try:
        learned = cspace.learn_cspace(
            hand, obj, cfg.cspace_config(), seed=seed, collision_fns=col,
            progress=lambda row: (bar.update(1), bar.set_postfix(
                sv=row["support_vectors"], free=row["free_support_vectors"],
                acc=f"{row['accuracy']:.3f}")))
    except cspace.CSpaceError as err:
        return empty(str(err))
    finally:
        bar.close()
    history["learning"] = learned.history
    if len(learned.free_support) == 0:
        return empty("the SVM has no collision-free support vectors, so there is nothing to "
                     "start the swarm from; raise samples_per_round or rounds")
    particles = cspace.initial_particles(learned, cfg.particles, seed=seed)

    # 3-4. swarm search with the stable-grasp archive
    tpos = learned.poses[:, hand.layout.translation]
    setup = _cached_search(hand, obj, cfg, (tpos.min(0), tpos.max(0)), col)
    min_contacts = (int(cfg.min_contacts) if cfg.min_contacts is not None
                    else default_min_contacts(hand))
    archive = StableArchive(hand.layout, cfg.dedup_translation, cfg.dedup_rotation,
                            cfg.dedup_dofs)
    milestones = list(range(cfg.report_every, cfg.iterations + 1, cfg.report_every))
    if cfg.iterations and (not milestones or milestones[-1] != cfg.iterations):
        milestones.append(cfg.iterations)
    best_at: list[float] = []
    size_at: list[int] = []
    energy_trace: list[float] = []
    epsilon_trace: list[list] = []  # [iteration, best epsilon so far] at every sync
    key = jax.random.PRNGKey(seed)
    init_key, run_key = jax.random.split(key)
    t0 = time.perf_counter()
    state = setup.swarm.init(init_key, jnp.asarray(particles, jnp.float32), setup.params)

    archive_seconds = [0.0]
    tried = StableArchive(hand.layout, cfg.dedup_translation, cfg.dedup_rotation,
                          cfg.dedup_dofs)

    def harvest(poses, energies, current, current_e):
        t_start = time.perf_counter()
        extra = [(poses, energies)]
        if cfg.grip_particles:
            extra.append(closed_states(setup, current, current_e, len(current), False))
        if cfg.close_candidates > 0:
            extra.append(closed_states(setup, current, current_e, cfg.close_candidates,
                                       tried=tried))
        poses = np.concatenate([p for p, _ in extra])
        energies = np.concatenate([e for _, e in extra])
        collect_stable(setup, obj, poses, archive, min_contacts, cfg, energies)
        archive_seconds[0] += time.perf_counter() - t_start

    pos0, e0 = np.asarray(state.positions), np.asarray(state.energies)
    harvest(pos0, e0, pos0, e0)
    bar = tqdm(total=cfg.iterations, desc="swarm search", unit="it", disable=not progress)

    def on_sync(s, metrics):
        it = int(s.iteration)
        size = hand.layout.size
        harvest(metrics["positions"].reshape(-1, size), metrics["energies"].reshape(-1),
                np.asarray(s.positions), np.asarray(s.energies))
        energy_trace.extend(float(e) for e in metrics["global_energy"])
        epsilon_trace.append([it, archive.best()])
        while len(best_at) < len(milestones) and it >= milestones[len(best_at)]:
            best_at.append(archive.best())
            size_at.append(len(archive))
        bar.update(len(metrics["global_energy"]))
        bar.set_postfix(stable=len(archive), best_eps=f"{archive.best():.4f}")

    try:
        state, _ = pso.run(setup.swarm, run_key, state, setup.params, cfg.iterations,
                           chunk=cfg.sync_every, callback=on_sync, trajectory=True)
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    poses, eps, pts, nrm, mask = archive.arrays(len(hand.pads.names), hand.layout.size)
    history["optimisation"] = {
        "iterations": milestones,
        "best_epsilon": best_at,
        "stable_grasps_at": size_at,
        "seconds": seconds,
        "archive_seconds": archive_seconds[0],
        "stable_grasps": len(archive),
        "average_epsilon": float(np.mean(eps)) if len(eps) else 0.0,
        "min_contacts": min_contacts,
        "best_energy": energy_trace,
        "best_epsilon_trace": epsilon_trace,
    }
    message = ""
    if len(archive) == 0:
        message = (f"the swarm found no stable grasp in {cfg.iterations} iterations with "
                   f"{cfg.particles} particles (none was collision-free with >= {min_contacts} "
                   "contacts and force closure); raise iterations or particles, raise "
                   "contact_distance or lower min_contacts, or check that the object's scale "
                   "suits the hand")
    return grasps.make_grasp_set(hand, obj, poses, eps, pts, nrm, mask, history=history,
                                 config=cfg_dict, seed=seed, message=message)
