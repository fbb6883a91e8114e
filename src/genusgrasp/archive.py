"""The stable-grasp archive: which swarm states are stable grasps, and which are new.

At every host sync the planner hands :func:`collect_stable` the candidates (every particle
of every iteration since the last sync, and the lowest-energy particles after GraspIt's
approach and auto-grasp, :func:`closed_states`). A candidate whose energy shows an epsilon
estimate at the floor cannot be in force closure (the estimate is an upper bound) and is
The ``archive_candidates`` lowest-energy distinct candidates that are not duplicates of
an archived grasp of lower energy (:func:`select_candidates`) are judged on the contacts
that really exist: where the hand's collision geometry is within the contact threshold
(1 mm) of the object's surface, with the mesh's own normals
(``collision.geometry_contacts``, GraspIt's model). A candidate is **stable** when

1. it is collision-free (``collision.check``);
2. it is a grasp a hand can squeeze (:func:`grip_rule`): at least ``min_fingers`` (2)
   fingers touch (kinematic chains from the palm, ``hands.body_fingers``; palm contacts do
   not count as a finger), and the touching groups oppose each other: with each finger
   and the palm a group and ``m_g`` the unit mean contact normal of group ``g``, the
   groups' mean ``|mean_g m_g|`` is at most ``opposition`` (0.7). Two groups then push
   from more than 90 degrees apart; three or more may spread around the object, or wrap
   it and pull it into the palm (the Barrett fingers around a ring's tube: 0.68). A
   hooked grasp, every finger pulling from one side, has ``|mean| ~ 1`` and is rejected:
   it is the grasp the squeeze of the hold test ejects;
3. its exact Ferrari-Canny epsilon on those contacts is > 0
   (``quality.epsilon_exact_batch``, scipy Qhull).

Stable candidates are kept in a :class:`StableArchive`, deduplicated.

Local refinement (:func:`refined_states`, after the swarm): archived grasps, best epsilon
first, are perturbed by a few millimetres, degrees and hundredths of a radian, their
closing DoFs opened, and auto-grasped again; the candidates are judged like any other.

Deduplication: two stable states are the same grasp when their wrist positions differ by
less than ``dedup_translation`` = 5 mm, their wrist rotations by less than
``dedup_rotation`` = 5 deg (geodesic angle) and every DoF by less than ``dedup_dofs`` =
0.05 rad; the one with the larger epsilon is kept.

Everything here is host side (NumPy); the batched checks it calls are jitted once per
hand, with the object's arrays as their argument (:class:`ArchiveFns`), and every batch is
padded to a fixed size so that they compile once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from genusgrasp.collision import pad_rows
from genusgrasp.errors import UserError
from genusgrasp.geometry import (
    quat_multiply,
    quat_to_rotvec,
    rotations_within,
    rotvec_to_quat,
)
from genusgrasp.quality import QualityConfig, epsilon_exact_batch

__all__ = ["ArchiveConfig", "ArchiveFns", "StableArchive", "closed_states", "collect_stable",
           "grip_rule", "judge_states", "perturb_grasps", "polished_states", "refined_states",
           "select_candidates"]


@dataclass(frozen=True)
class ArchiveConfig:
    """Settings of the stable-grasp archive and of the candidates it is given.

    Attributes:
        min_fingers: fingers that must touch (:func:`grip_rule`); None: the hand's
            (``Hand.min_fingers``: 2, or the file's ``genusgrasp_min_fingers``).
        opposition: largest norm of the touching groups' mean normal (:func:`grip_rule`).
        dedup_translation: duplicate threshold of the wrist position (m).
        dedup_rotation: duplicate threshold of the wrist rotation (rad, geodesic).
        dedup_dofs: duplicate threshold of every DoF (rad).
        archive_candidates: distinct states given an exact epsilon per sync.
        close_candidates: lowest-energy particles approached and closed per sync.
        close_steps: checked samples per approach / close move (``closing.make_closer``).
        grip_particles: also close every particle's fingers where it stands (no approach).
        refine_rounds: most rounds of local refinement after the swarm
            (:func:`refined_states`; 0: none), ``close_candidates`` archived grasps each.
        refine_target: refinement stops once the archive holds this many distinct grasps
            (an archive the swarm filled that far is not refined at all).
        refine_translation, refine_rotation, refine_dofs: standard deviations of the
            refinement's perturbation of the wrist position (m), the wrist rotation (rad,
            about a random axis) and every DoF (rad).
        refine_opening: how far (rad) the closing DoFs are opened before the auto-grasp.
        polish_rounds: rounds of hill-climbing from the archive's best grasps after the
            refinement (:func:`polished_states`; 0: none), ``close_candidates`` neighbours
            each, every one judged (none skipped as a duplicate).
        polish_top: how many of the best grasps each polish round climbs from.
        polish_translation, polish_rotation, polish_dofs, polish_opening: the polish's
            perturbation, as ``refine_*`` but smaller.
    """

    min_fingers: int | None = None
    opposition: float = 0.7
    dedup_translation: float = 0.005
    dedup_rotation: float = float(np.deg2rad(5.0))
    dedup_dofs: float = 0.05
    archive_candidates: int = 256
    close_candidates: int = 128
    close_steps: int = 16
    grip_particles: bool = False
    refine_rounds: int = 20
    refine_target: int = 256
    refine_translation: float = 0.005
    refine_rotation: float = 0.08
    refine_dofs: float = 0.05
    refine_opening: float = 0.15
    polish_rounds: int = 10
    polish_top: int = 8
    polish_translation: float = 0.002
    polish_rotation: float = 0.03
    polish_dofs: float = 0.02
    polish_opening: float = 0.1

    def __post_init__(self):
        if self.min_fingers is not None and int(self.min_fingers) < 1:
            raise UserError(f"min_fingers must be >= 1, got {self.min_fingers}")
        if not 0.0 <= float(self.opposition) <= 1.0:
            raise UserError(f"opposition must be in [0, 1], got {self.opposition}")
        for name in ("archive_candidates", "close_steps"):
            if int(getattr(self, name)) < 1:
                raise UserError(f"ArchiveConfig.{name} must be >= 1, got {getattr(self, name)}")
        if int(self.close_candidates) < 0:
            raise UserError(f"close_candidates must be >= 0, got {self.close_candidates}")
        for name in ("refine_rounds", "refine_target", "polish_rounds"):
            if int(getattr(self, name)) < 0:
                raise UserError(f"{name} must be >= 0, got {getattr(self, name)}")
        if int(self.polish_top) < 1:
            raise UserError(f"polish_top must be >= 1, got {self.polish_top}")
        for name in ("refine_translation", "refine_rotation", "refine_dofs", "refine_opening",
                     "polish_translation", "polish_rotation", "polish_dofs",
                     "polish_opening"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value >= 0):
                raise UserError(f"ArchiveConfig.{name} must be a finite number >= 0, "
                                f"got {getattr(self, name)}")


class ArchiveFns(NamedTuple):
    """The jitted batched functions the archive calls; ``obj`` is ``ObjectArrays``.

    Attributes:
        check: ``(obj, poses (b, size)) -> CollisionResult`` of ``(b,)`` arrays.
        contacts: ``(obj, poses) -> collision.GeomContacts`` of ``(b, c, ...)`` arrays.
        energy: ``(obj, poses, weights) -> (b,)``, Eq. (1).
        close: ``(obj, poses) -> poses``, approach and auto-grasp (``closing``).
        grip: ``(obj, poses) -> poses``, auto-grasp only.
    """

    check: Any
    contacts: Any
    energy: Any
    close: Any
    grip: Any


def grip_rule(mask, normals, fingers, min_fingers: int = 2,
              opposition: float = ArchiveConfig.opposition) -> np.ndarray:
    """``(b,)`` bool: contact sets a hand can squeeze (see the module docstring).

    Args:
        mask: (b, c) bool, real contacts; normals: (b, c, 3) inward unit normals;
        fingers: (b, c) int, finger of each contact (-1: the palm).
        min_fingers: fingers (not the palm) that must touch.
        opposition: largest norm of the mean of the groups' unit mean normals.
    """
    mask = np.asarray(mask, bool)
    normals = np.asarray(normals, np.float64)
    fingers = np.asarray(fingers)
    ids = np.unique(fingers)
    out = np.zeros(len(mask), bool)
    for k in range(len(mask)):
        groups = []
        for f in ids:
            sel = mask[k] & (fingers[k] == f)
            if sel.any():
                m = normals[k][sel].sum(axis=0)
                groups.append((f, m / max(np.linalg.norm(m), 1e-12)))
        touching = sum(f >= 0 for f, _ in groups)
        if touching < min_fingers or len(groups) < 2:
            continue
        out[k] = np.linalg.norm(np.mean([m for _, m in groups], axis=0)) <= opposition
    return out


def nan_inf(energies) -> np.ndarray:
    """Energies as float64 with NaN read as +inf (``np.nan_to_num`` would make inf finite)."""
    e = np.asarray(energies, np.float64)
    return np.where(np.isnan(e), np.inf, e)


def _pose_parts(layout, poses):
    """``(translation (n, 3), unit quaternion (n, 4), dofs (n, k))`` of poses ``(n, size)``."""
    poses = np.atleast_2d(np.asarray(poses, np.float64))
    q = rotvec_to_quat(poses[:, layout.rotation], np)
    return poses[:, layout.translation], q, poses[:, layout.dofs]


def _first_match(a, b, thresholds, block: int = 1024) -> np.ndarray:
    """For each pose of ``a`` (pose parts) the first pose of ``b`` within ``thresholds``."""
    (ta, qa, da), (tb, qb, db) = a, b
    t, r, q = thresholds
    out = np.full(len(ta), -1, int)
    for s in range(0, len(ta), block):
        sl = slice(s, s + block)
        hit = np.linalg.norm(ta[sl, None] - tb[None], axis=-1) < t
        hit &= rotations_within(qa[sl], qb, r)
        if da.shape[1]:
            hit &= np.abs(da[sl, None] - db[None]).max(axis=-1) < q
        any_hit = hit.any(axis=1)
        out[sl] = np.where(any_hit, hit.argmax(axis=1), -1)
    return out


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
        self.contacts: list[tuple[np.ndarray, np.ndarray, np.ndarray, Any]] = []
        self._parts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_config(cls, layout, config: ArchiveConfig) -> StableArchive:
        return cls(layout, config.dedup_translation, config.dedup_rotation, config.dedup_dofs)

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

    def add(self, pose, eps, points, normals, mask, energy=np.inf, geom=None) -> bool:
        """Add one stable state (its contacts: points, normals, mask and the primitive each
        touches); returns True when it is a new grasp (not a duplicate)."""
        pose = np.asarray(pose, np.float64)
        j = int(self.duplicates(pose[None])[0])
        if j >= 0:
            self.energy[j] = min(self.energy[j], float(energy))
            if eps > self.epsilon[j]:
                self.poses[j], self.epsilon[j] = pose, float(eps)
                self.contacts[j] = (points, normals, mask, geom)
                self._parts = None
            return False
        self.poses.append(pose)
        self.epsilon.append(float(eps))
        self.energy.append(float(energy))
        self.contacts.append((points, normals, mask, geom))
        self._parts = None
        return True

    def arrays(self, n_contacts: int, size: int):
        """``(poses, epsilon, points, normals, mask, geom)`` sorted by epsilon, best first
        (``geom`` -1 where a contact's primitive was not recorded)."""
        if not self.poses:
            return (np.zeros((0, size)), np.zeros(0), np.zeros((0, n_contacts, 3)),
                    np.zeros((0, n_contacts, 3)), np.zeros((0, n_contacts), bool),
                    np.zeros((0, n_contacts), int))
        order = np.argsort(-np.asarray(self.epsilon), kind="stable")
        c = [self.contacts[i] for i in order]
        geom = [np.full(len(m), -1) if g is None else g for _, _, m, g in c]
        return (np.asarray(self.poses)[order], np.asarray(self.epsilon)[order],
                np.asarray([p for p, *_ in c]), np.asarray([n for _, n, *_ in c]),
                np.asarray([m for _, _, m, _ in c]), np.asarray(geom, int))


def select_candidates(poses, energies, archive: StableArchive, limit: int) -> np.ndarray:
    """Indices of at most ``limit`` distinct poses worth an exact epsilon, lowest energy first.

    A pose is skipped when it duplicates (``archive.thresholds``) an archived grasp whose
    recorded energy is no higher, or a pose already selected (greedy leader clustering in
    energy order).
    """
    energies = nan_inf(energies)
    order = np.argsort(energies, kind="stable")
    order = order[np.isfinite(energies[order])]
    if not len(order) or limit <= 0:
        return np.zeros(0, int)
    dup = archive.duplicates(poses[order])
    known = np.asarray(archive.energy + [np.inf])[dup]  # dup == -1 -> inf
    order = order[energies[order] < known - 1e-9]
    earlier = _earlier_matches(_pose_parts(archive.layout, poses[order]), archive.thresholds)
    taken = np.zeros(len(order), bool)
    chosen: list[int] = []
    for k, before in enumerate(earlier):
        if before.size and taken[before].any():
            continue
        taken[k] = True
        chosen.append(k)
        if len(chosen) >= limit:
            break
    return order[np.asarray(chosen, int)]


def _earlier_matches(parts, thresholds) -> list[np.ndarray]:
    """For each pose ``k`` of ``parts`` (:func:`_pose_parts`), the poses ``j < k`` within
    ``thresholds`` (the test of :func:`_first_match`).

    Candidate pairs come from a k-d tree on the wrist positions (``cKDTree.query_pairs``
    within the translation threshold, widened by a rounding margin), then the exact test
    of every threshold on those pairs only: near-linear in the poses where the all-pairs
    test was quadratic.
    """
    (t, q, d), (tt, rr, dd) = parts, thresholds
    n = len(t)
    if n == 0:
        return []
    pairs = cKDTree(t).query_pairs(tt * (1 + 1e-6), output_type="ndarray")
    if len(pairs):
        a, b = pairs.max(axis=1), pairs.min(axis=1)  # a later than b
        ok = np.linalg.norm(t[a] - t[b], axis=-1) < tt
        ok &= np.abs(np.sum(q[a] * q[b], axis=-1)) > np.cos(0.5 * float(rr))
        if d.shape[1]:
            ok &= np.abs(d[a] - d[b]).max(axis=-1) < dd
        a, b = a[ok], b[ok]
    else:
        a = b = np.zeros(0, int)
    by = np.argsort(a, kind="stable")
    a, b = a[by], b[by]
    return np.split(b, np.searchsorted(a, np.arange(1, n)))


def closed_states(fns: ArchiveFns, obj, weights, poses, energies, count: int,
                  approach: bool = True, tried: StableArchive | None = None):
    """Up to ``count`` poses of lowest energy after GraspIt's approach and auto-grasp
    (``closing.make_closer``; ``approach=False``: closing only):
    ``(closed (m, size), energies (m,))``.

    With ``tried`` (an archive of the poses closed before), the poses are distinct from each
    other and from those (:func:`select_candidates`), and are added to it: a converged
    swarm's particles would otherwise close to the same grasp again and again. The batch is
    padded to ``count`` so it compiles once.

    Args:
        fns: :class:`ArchiveFns`; obj: ``ObjectArrays``; weights: ``energy.EnergyParams``.
        poses: (n, size); energies: (n,).
    """
    poses = np.asarray(poses, np.float32)
    energies = nan_inf(energies)
    count = min(int(count), len(poses))
    if tried is None:
        low = np.argsort(energies, kind="stable")[:count]
    else:
        low = select_candidates(poses, energies, tried, count)
        for i in low:
            tried.add(poses[i], 0.0, None, None, None, -np.inf)
    if len(low) == 0:
        return np.zeros((0, poses.shape[1]), np.float32), np.zeros(0)
    batch = fns.close if approach else fns.grip
    closed = batch(obj, jnp.asarray(pad_rows(poses[low], count)))
    closed_e = np.asarray(fns.energy(obj, closed, weights))[:len(low)]
    return np.asarray(closed)[:len(low)], nan_inf(closed_e)


def perturb_grasps(layout, poses, rng: np.random.Generator, *, translation: float,
                   rotation: float, dofs: float, opening: float, closing, lower,
                   upper) -> np.ndarray:
    """Neighbours of ``poses (n, size)``, opened for an auto-grasp: ``(n, size)``.

    The wrist position moves by a normal offset of standard deviation ``translation`` per
    axis; the wrist rotation turns by a rotation vector of standard deviation ``rotation``
    per component (applied in the world frame, ``dq * q``); every DoF moves by a normal
    offset of standard deviation ``dofs``, then the closing DoFs (``closing (k,)``: +1 / -1
    closing direction, 0 not closing) open by ``opening``; DoFs are clipped to
    ``[lower, upper]``. The draws come from ``rng`` in that order, so a seeded generator
    gives the same neighbours.
    """
    poses = np.array(poses, np.float64, ndmin=2)
    n, k = len(poses), len(np.asarray(lower))
    out = poses.copy()
    out[:, layout.translation] += rng.normal(0.0, translation, (n, 3))
    q = rotvec_to_quat(poses[:, layout.rotation], np)
    dq = rotvec_to_quat(rng.normal(0.0, rotation, (n, 3)), np)
    out[:, layout.rotation] = quat_to_rotvec(quat_multiply(dq, q, np), np)
    moved = poses[:, layout.dofs] + rng.normal(0.0, dofs, (n, k))
    moved -= opening * np.asarray(closing, np.float64)
    out[:, layout.dofs] = np.clip(moved, lower, upper)
    return out


def refined_states(fns: ArchiveFns, obj, weights, archive: StableArchive, count: int,
                   round_index: int, rng: np.random.Generator, *, config: ArchiveConfig,
                   closing, lower, upper):
    """One round of local refinement: ``count`` archived grasps, best epsilon first and
    cycling through the archive from round to round (round ``r`` takes grasps ``r * count``
    to ``(r + 1) * count - 1``, modulo its size), perturbed and opened
    (:func:`perturb_grasps`) and auto-grasped again (``fns.grip``):
    ``(closed (count, size), energies (count,))``, for :func:`collect_stable` to judge.

    The swarm converges on a few basins; the grasps it archived there have stable
    neighbours a few millimetres and degrees away that it never visited. The batch always
    has ``count`` rows, so the auto-grasp compiles once.
    """
    return _regrasped(fns, obj, weights, archive, count, rng, "refine", config,
                      lambda n: np.arange(round_index * count, (round_index + 1) * count) % n,
                      closing=closing, lower=lower, upper=upper)


def polished_states(fns: ArchiveFns, obj, weights, archive: StableArchive, count: int,
                    rng: np.random.Generator, *, config: ArchiveConfig, closing, lower,
                    upper):
    """One round of hill-climbing: the archive's ``config.polish_top`` best grasps (best
    epsilon first), each perturbed into ``count // polish_top`` neighbours (the first
    ``count % polish_top`` grasps one more) by the ``polish_*`` spreads
    (:func:`perturb_grasps`) and auto-grasped again (``fns.grip``): ``(closed (count,
    size), energies (count,))``, for :func:`judge_states`.

    The refinement's neighbours go through :func:`select_candidates`, which skips a state
    that duplicates an archived grasp of no higher energy, so it cannot climb from a grasp
    by epsilon. Judged without that test, a neighbour within the duplicate thresholds that
    has the larger exact epsilon replaces its grasp (:meth:`StableArchive.add`); the next
    round climbs from the improved grasps.
    """
    return _regrasped(fns, obj, weights, archive, count, rng, "polish", config,
                      lambda n: np.sort(np.arange(count) % min(int(config.polish_top), n)),
                      closing=closing, lower=lower, upper=upper)


def _regrasped(fns: ArchiveFns, obj, weights, archive: StableArchive, count: int,
               rng: np.random.Generator, stage: str, config: ArchiveConfig, rows, *,
               closing, lower, upper):
    """The archived grasps ``rows(len(archive))`` (indices, best epsilon first) perturbed
    by ``config``'s ``<stage>_translation / _rotation / _dofs / _opening`` and auto-grasped
    again: ``(closed (count, size), energies (count,))``."""
    if len(archive) == 0 or count <= 0:
        return np.zeros((0, archive.layout.size), np.float32), np.zeros(0)
    poses = archive.arrays(1, archive.layout.size)[0]
    spreads = {k: getattr(config, f"{stage}_{k}")
               for k in ("translation", "rotation", "dofs", "opening")}
    opened = perturb_grasps(archive.layout, poses[rows(len(poses))], rng, **spreads,
                            closing=closing, lower=lower, upper=upper)
    closed = fns.grip(obj, jnp.asarray(opened, jnp.float32))
    energies = np.asarray(fns.energy(obj, closed, weights))
    return np.asarray(closed), nan_inf(energies)


class Harvest(NamedTuple):
    """What one :func:`collect_stable` call found."""

    stable: int  # stable states, duplicates included (the paper's count)
    new: int  # of those, grasps not in the archive before


def collect_stable(fns: ArchiveFns, obj, grasp_object, poses, energies,
                   archive: StableArchive, *, fingers: np.ndarray, config: ArchiveConfig,
                   quality: QualityConfig) -> Harvest:
    """Add the stable states among ``poses (n, size)`` to ``archive``.

    ``energies (n,)`` (Eq. 1) rank the poses: at most ``config.archive_candidates``
    distinct ones (:func:`select_candidates`) are judged by the module docstring's rule on
    their geometry's contacts, the exact epsilon with ``quality``'s friction and pyramid.

    Args:
        fns: :class:`ArchiveFns`; obj: the object's ``ObjectArrays``; grasp_object: the
            ``GraspObject`` (centre of mass and max radius of the exact epsilon).
        fingers: (g,) int, the finger of each hand primitive (``Primitives.finger``).
    """
    poses = np.asarray(poses, np.float32)
    energies = nan_inf(energies)
    idx = np.flatnonzero(np.all(np.isfinite(poses), axis=1))
    sel = idx[select_candidates(poses[idx], energies[idx], archive,
                                int(config.archive_candidates))]
    return judge_states(fns, obj, grasp_object, poses[sel], energies[sel], archive,
                        fingers=fingers, config=config, quality=quality)


def judge_states(fns: ArchiveFns, obj, grasp_object, poses, energies,
                 archive: StableArchive, *, fingers: np.ndarray, config: ArchiveConfig,
                 quality: QualityConfig) -> Harvest:
    """Judge every one of ``poses (n, size)`` (``n <= config.archive_candidates``, finite)
    by the module docstring's rule and add the stable ones to ``archive``: the second half
    of :func:`collect_stable`, without its selection."""
    poses = np.asarray(poses, np.float32)
    energies = nan_inf(energies)
    if len(poses) > int(config.archive_candidates):
        raise ValueError(f"judge_states takes at most archive_candidates "
                         f"({config.archive_candidates}) poses, got {len(poses)}")
    if len(poses) == 0:
        return Harvest(0, 0)
    padded = jnp.asarray(pad_rows(poses, int(config.archive_candidates)))
    free = ~np.asarray(fns.check(obj, padded).colliding, bool)[:len(poses)]
    con = fns.contacts(obj, padded)
    pts, nrm, mask, geom = (np.asarray(a)[:len(poses)]
                            for a in (con.points, con.normals, con.mask, con.geom))
    grip = grip_rule(mask, nrm, np.asarray(fingers)[geom],
                     2 if config.min_fingers is None else int(config.min_fingers),
                     config.opposition)
    cand = np.flatnonzero(free & grip)
    if len(cand) == 0:
        return Harvest(0, 0)
    eps, fc = epsilon_exact_batch(
        pts[cand].astype(np.float64), nrm[cand].astype(np.float64), mask[cand],
        np.asarray(grasp_object.center_of_mass, np.float64),
        float(grasp_object.max_radius), friction=quality.friction, n_edges=quality.n_edges)
    stable = new = 0
    for k, i in enumerate(cand):
        if fc[k] and eps[k] > 0:
            stable += 1
            new += archive.add(poses[i], eps[k], pts[i], nrm[i], mask[i], energies[i],
                               geom=geom[i])
    return Harvest(stable, new)
