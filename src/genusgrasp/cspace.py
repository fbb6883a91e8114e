"""Configuration-space learning: iterative SVM on labelled hand states, then k-means particles.

Section IV-A/B and Algorithm 1 (lines 1-6) of the paper. Each round draws hand states, labels
them in-collision / collision-free with the batched collision check (``collision.py``), and
fits an RBF support vector classifier on all labels so far; the decision boundary is where the
hand touches the object, and the collision-free support vectors are hand states just outside
it. k-means then turns those support vectors into the swarm's starting particles.

Sampling per round (``CSpaceConfig``):

* round 1: ``samples_per_round`` states from ``sample_states`` (shell around the
  object, orientations facing it or uniform, DoFs uniform in their bounds);
* later rounds: ``explore_fraction`` (default 0.5) of them fresh from ``sample_states`` to
  explore unseen regions, the rest Gaussian perturbations of uniformly chosen support vectors
  of the previous fit, to refine the boundary ("some are selected randomly ... and some are
  chosen near existing support vectors"). Perturbation scales: translation
  ``N(0, (0.05 max_radius)^2)`` per axis, rotation by a rotation vector ``N(0, 0.1^2)`` rad per
  axis composed on the left (about 0.17 rad ~ 10 deg in total), DoFs ``N(0, (0.05 range)^2)``
  clipped to the bounds. These are a few percent of each coordinate's range, so a new sample
  stays in the support vector's neighbourhood of the boundary but does not duplicate it.

What each round's SVC is fitted on (``CSpaceConfig.svm_refit``): by default the previous
fit's support vectors and the round's new samples, the support-vector form of incremental
SVM learning (Syed, Liu and Sung, 1999): the samples that were not support vectors lie on
the right side of the margin and leave the boundary where it is, so the support vectors
stand for them. The paper refits on every sample so far (``"all"``), which costs each
round more than the last (its Table I: 9, 40, 127, 279 s). About half the samples are
support vectors at this kernel width, so the last round fits about 12,000 samples instead
of 20,000; the boundary's held-out accuracy and the free support vector count stay the
same (mug, Barrett hand: 0.839 / 4,919 against 0.843 / 5,090) at half the fitting time.

Feature map (:func:`svm_features`), so that one RBF width fits every coordinate:
translation ``(t - centre_of_mass) / max_radius`` (3), rotation as the first two columns of
the rotation matrix (6; continuous, unlike a rotation vector near pi, and a complete
description of the rotation), DoFs scaled to ``[-1, 1]`` by their bounds (``n_dofs``). Every
feature is then O(1).

SVC hyper-parameters: ``C = 10`` and ``gamma = "scale"`` (sklearn: ``1 / (n_features *
X.var())``). With every feature O(1), ``"scale"`` sets the kernel width to the typical spread of
the data, the standard starting point, and adapts to the hand's number of DoFs. Labels are
exact (not noisy), which argues for a harder margin than sklearn's ``C = 1``; ``C = 10`` keeps
the boundary tight without the over-fitting (and much slower fits) of ``C >= 100``. Held-out
accuracy is recorded per round (``history[i]["accuracy"]``); on the mug with the Barrett hand
it was 0.77 after 1,000 and 0.80 after 2,000 samples (no other C / gamma was compared yet).

Particles (:func:`initial_particles`): ``KMeans(n_clusters=n, random_state=seed, n_init=3)`` on
the features of the collision-free support vectors; each centre is then **snapped to the
nearest collision-free support vector** (feature space, each support vector used at most once,
centres processed in order), so every particle is a state the collision check labelled free.
If there are fewer free support vectors than particles, the rest are the collision-free
training samples closest to the boundary (smallest ``|decision_function|``), and, only if even
those run out, repeats.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from sklearn.cluster import KMeans
from sklearn.svm import SVC

from genusgrasp.collision import CollisionFns, label_states, motion_levers
from genusgrasp.errors import UserError
from genusgrasp.geometry import GEOM_BOX, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_SPHERE
from genusgrasp.hands import Hand, frames_in_batches
from genusgrasp.objects import GraspObject, ObjectArrays

__all__ = [
    "CSpaceConfig",
    "CSpaceResult",
    "CSpaceError",
    "svm_features",
    "perturb_states",
    "sample_states",
    "learn_cspace",
    "initial_particles",
]


class CSpaceError(UserError):
    """The configuration space could not be learned (e.g. one class only); says what to do."""


@dataclass(frozen=True)
class CSpaceConfig:
    """Settings of the learning stage (defaults: the paper).

    Attributes:
        samples_per_round: labelled states added per round (paper: 5,000).
        rounds: learning rounds (paper: 4).
        explore_fraction: share of each later round drawn fresh (the rest near support vectors).
        translation_sigma: perturbation std of the wrist position, in object max radii.
        rotation_sigma: perturbation std of the wrist rotation vector per axis, radians.
        dof_sigma: perturbation std of the DoFs, as a fraction of each DoF's range.
        svm_c: SVC ``C``.
        svm_gamma: SVC ``gamma`` (``"scale"`` or a float).
        svm_refit: what each later round's SVC is fitted on: ``"support"`` (the previous
            fit's support vectors and the round's new samples) or ``"all"`` (every sample
            so far, the paper's; see the module docstring).
        validation_samples: size of the separate labelled validation set (Table I accuracy).
        kmeans_n_init: k-means restarts.
    """

    samples_per_round: int = 5000
    rounds: int = 4
    explore_fraction: float = 0.5
    translation_sigma: float = 0.05
    rotation_sigma: float = 0.1
    dof_sigma: float = 0.05
    svm_c: float = 10.0
    svm_gamma: Any = "scale"
    svm_refit: str = "support"
    validation_samples: int = 2000
    kmeans_n_init: int = 3

    def __post_init__(self):
        if int(self.samples_per_round) < 2:
            raise UserError(f"samples_per_round must be >= 2, got {self.samples_per_round}")
        if int(self.rounds) < 1:
            raise UserError(f"rounds must be >= 1, got {self.rounds}")
        if not 0.0 <= self.explore_fraction <= 1.0:
            raise UserError(f"explore_fraction must be in [0, 1], got {self.explore_fraction}")
        for name in ("translation_sigma", "rotation_sigma", "dof_sigma", "svm_c"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.svm_refit not in ("support", "all"):
            raise UserError(f"svm_refit must be 'support' or 'all', got {self.svm_refit!r}")
        if int(self.validation_samples) < 0:
            raise UserError(f"validation_samples must be >= 0, got {self.validation_samples}")


@dataclass
class CSpaceResult:
    """Outcome of :func:`learn_cspace`.

    Attributes:
        svc: the fitted ``sklearn.svm.SVC`` (labels: 1 = in collision, 0 = free).
        poses: (N, size) float64, every labelled training state.
        colliding: (N,) bool, their labels.
        support: (s,) int, indices into ``poses`` of the support vectors (of the last fit,
            whose training states are a subset of ``poses`` with ``svm_refit="support"``).
        free_support: (m,) int, indices into ``poses`` of the collision-free support vectors.
        history: per-round dicts (Table I): round, seconds, samples, support_vectors,
            free_support_vectors, accuracy (on the validation set; NaN without one).
        feature_args: what :func:`svm_features` needs for this hand and object.
    """

    svc: Any
    poses: np.ndarray
    colliding: np.ndarray
    support: np.ndarray
    free_support: np.ndarray
    history: list[dict] = field(default_factory=list)
    feature_args: dict = field(default_factory=dict)

    def features(self, poses) -> np.ndarray:
        return svm_features(poses, **self.feature_args)


def svm_features(poses, *, layout, center_of_mass, max_radius, dof_lower, dof_upper):
    """Continuous feature map of hand poses for the SVM and k-means.

    Args:
        poses: (n, size) float pose vectors (``hands.PoseLayout``).
        layout: the hand's ``PoseLayout``.
        center_of_mass: (3,) object centre of mass; max_radius: float, metres.
        dof_lower, dof_upper: (n_dofs,) DoF bounds.

    Returns:
        (n, 9 + n_dofs) float64: translation / max_radius (3), rotation-matrix columns 0 and 1
        (6), DoFs scaled to [-1, 1].
    """
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 2 or poses.shape[1] != layout.size:
        raise UserError(f"poses must be (n, {layout.size}), got {poses.shape}")
    t = (poses[:, layout.translation] - np.asarray(center_of_mass, np.float64)) / float(
        max_radius
    )
    mats = Rotation.from_rotvec(poses[:, layout.rotation]).as_matrix()
    lo = np.asarray(dof_lower, np.float64)
    span = np.maximum(np.asarray(dof_upper, np.float64) - lo, 1e-9)
    q = 2.0 * (poses[:, layout.dofs] - lo) / span - 1.0
    return np.concatenate([t, mats[:, :, 0], mats[:, :, 1], q], axis=1)


def perturb_states(hand, obj, centres, n, rng, config: CSpaceConfig) -> np.ndarray:
    """Gaussian perturbations of ``n`` uniformly chosen rows of ``centres`` (see module doc).

    Args:
        hand: ``hands.Hand``; obj: ``objects.GraspObject``.
        centres: (m, size) states to perturb (support vectors), m >= 1.
        n: number of new states.
        rng: ``numpy.random.Generator``.
        config: :class:`CSpaceConfig` (sigmas).

    Returns:
        (n, size) float64.
    """
    lay = hand.layout
    centres = np.asarray(centres, np.float64)
    pick = centres[rng.integers(0, len(centres), size=n)]
    out = pick.copy()
    out[:, lay.translation] += rng.normal(
        0.0, config.translation_sigma * float(obj.max_radius), size=(n, 3)
    )
    dr = Rotation.from_rotvec(rng.normal(0.0, config.rotation_sigma, size=(n, 3)))
    out[:, lay.rotation] = (dr * Rotation.from_rotvec(pick[:, lay.rotation])).as_rotvec()
    lo, hi = np.asarray(hand.dof_lower, np.float64), np.asarray(hand.dof_upper, np.float64)
    out[:, lay.dofs] = np.clip(
        pick[:, lay.dofs] + rng.normal(0.0, 1.0, size=(n, len(lo))) * config.dof_sigma * (hi - lo),
        lo, hi,
    )
    return out


def _label(fns, arrays, poses):
    # label_states' fixed batch is the sampler's (KINEMATICS_BATCH): one kinematics compile
    colliding, _ = label_states(fns, arrays, np.asarray(poses, np.float32))
    return np.asarray(colliding, bool)


def learn_cspace(hand, obj, collision_fns: CollisionFns, arrays: ObjectArrays,
                 config: CSpaceConfig | None = None, *, seed: int = 0,
                 progress=None) -> CSpaceResult:
    """Algorithm 1, lines 1-5: ``rounds`` rounds of sampling, labelling and SVM fitting.

    Args:
        hand: ``hands.Hand``; obj: ``objects.GraspObject``.
        collision_fns: ``collision.make_collision(hand)``.
        arrays: ``objects.object_arrays(obj)``, the object's arrays for the collision test.
        config: :class:`CSpaceConfig` (default: the paper's 5,000 samples x 4 rounds).
        seed: seeds sampling (round ``r`` uses ``seed * 1000 + r``; validation ``+ 999``).
        progress: optional callable ``progress(round_dict)`` after every round.

    Returns:
        :class:`CSpaceResult`.

    Raises:
        CSpaceError: when every labelled state is in collision or every one is free (the
            object is too large or too small for the hand, or the sampler misses it).
    """
    cfg = config if config is not None else CSpaceConfig()
    fns = collision_fns
    fargs = dict(layout=hand.layout, center_of_mass=np.asarray(obj.center_of_mass),
                 max_radius=float(obj.max_radius), dof_lower=np.asarray(hand.dof_lower),
                 dof_upper=np.asarray(hand.dof_upper))
    rng = np.random.default_rng([seed, 17])

    val_x = val_y = None
    if cfg.validation_samples > 0:
        vposes = np.asarray(sample_states(hand, obj, int(cfg.validation_samples),
                                                    seed * 1000 + 999), np.float64)
        val_y = _label(fns, arrays, vposes)
        val_x = svm_features(vposes, **fargs)

    poses = np.zeros((0, hand.layout.size))
    labels = np.zeros((0,), bool)
    history: list[dict] = []
    svc = None
    support = np.zeros(0, int)  # indices into ``poses`` of the last fit's support vectors
    n = int(cfg.samples_per_round)
    for r in range(int(cfg.rounds)):
        t0 = time.perf_counter()
        if svc is None:
            new = np.asarray(sample_states(hand, obj, n, seed * 1000 + r), np.float64)
        else:
            n_explore = int(round(cfg.explore_fraction * n))
            parts = []
            if n_explore:
                parts.append(np.asarray(sample_states(hand, obj, n_explore,
                                                                seed * 1000 + r), np.float64))
            if n - n_explore:
                parts.append(perturb_states(hand, obj, poses[support], n - n_explore, rng,
                                            cfg))
            new = np.concatenate(parts)
        new_y = _label(fns, arrays, new)
        poses = np.concatenate([poses, new])
        labels = np.concatenate([labels, new_y])
        n_coll = int(labels.sum())
        if n_coll == 0 or n_coll == len(labels):
            what = "collision-free" if n_coll == 0 else "in collision"
            hint = ("the object is too small for the hand (or the sampling shell misses it): "
                    "scale the object up or use a smaller hand" if n_coll == 0 else
                    "the object is too large for the hand (the hand cannot be placed outside "
                    "it): scale the object down or use a larger hand")
            raise CSpaceError(f"all {len(labels)} sampled hand states are {what}, so there is "
                              f"no collision boundary to learn; {hint}")
        if svc is None or cfg.svm_refit == "all":
            train = np.arange(len(poses))
        else:  # the previous support vectors stand for the samples they were fitted on
            train = np.concatenate([support, np.arange(len(poses) - len(new), len(poses))])
        svc = SVC(C=float(cfg.svm_c), gamma=cfg.svm_gamma, kernel="rbf", cache_size=500)
        svc.fit(svm_features(poses[train], **fargs), labels[train].astype(np.int32))
        support = train[np.asarray(svc.support_)]
        free = support[~labels[support]]
        acc = float(svc.score(val_x, val_y.astype(np.int32))) if val_x is not None else float(
            "nan")
        row = {
            "round": r + 1,
            "seconds": time.perf_counter() - t0,
            "samples": int(len(labels)),
            "fit_samples": int(len(train)),
            "colliding_fraction": float(labels.mean()),
            "support_vectors": int(len(support)),
            "free_support_vectors": int(len(free)),
            "accuracy": acc,
        }
        history.append(row)
        if progress is not None:
            progress(row)
    return CSpaceResult(svc=svc, poses=poses, colliding=labels, support=support,
                        free_support=support[~labels[support]], history=history,
                        feature_args=fargs)


def initial_particles(result: CSpaceResult, n_particles: int, *, seed: int = 0,
                      n_init: int = 3) -> np.ndarray:
    """Algorithm 1, line 6: k-means of the collision-free support vectors -> ``n`` particles.

    Each k-means centre is snapped to the nearest not-yet-used collision-free support vector
    (feature space), so every particle is a labelled collision-free state (module doc).

    Args:
        result: from :func:`learn_cspace`.
        n_particles: number of particles (paper: 200).
        seed: k-means ``random_state``.
        n_init: k-means restarts.

    Returns:
        (n_particles, size) float64 poses, all labelled collision-free.

    Raises:
        CSpaceError: no collision-free training state at all.
    """
    n_particles = int(n_particles)
    if n_particles < 1:
        raise UserError(f"n_particles must be >= 1, got {n_particles}")
    free_sv = np.asarray(result.free_support)
    free_all = np.flatnonzero(~result.colliding)
    if len(free_all) == 0:
        raise CSpaceError("no collision-free hand state was sampled; the object is too large "
                          "for the hand: scale it down or use a larger hand")
    chosen: list[int] = []
    if len(free_sv) > 0:
        feats = result.features(result.poses[free_sv])
        k = min(n_particles, len(free_sv))
        km = KMeans(n_clusters=k, random_state=seed, n_init=n_init).fit(feats)
        d2 = ((km.cluster_centers_[:, None, :] - feats[None, :, :]) ** 2).sum(-1)  # (k, m)
        used = np.zeros(len(free_sv), bool)
        for c in range(k):
            order = np.argsort(d2[c], kind="stable")
            j = next(j for j in order if not used[j])
            used[j] = True
            chosen.append(int(free_sv[j]))
    if len(chosen) < n_particles:  # top up with free samples nearest the boundary
        rest = np.setdiff1d(free_all, np.asarray(chosen, int))
        if len(rest):
            margin = np.abs(result.svc.decision_function(result.features(result.poses[rest])))
            rest = rest[np.argsort(margin, kind="stable")]
            chosen.extend(int(i) for i in rest[: n_particles - len(chosen)])
    base = list(chosen)
    while len(chosen) < n_particles:  # repeats, only when the free samples run out
        chosen.append(base[(len(chosen) - len(base)) % len(base)])
    return result.poses[np.asarray(chosen[:n_particles])].copy()


# ----------------------------------------------------------------------------------------
# Sampling hand states around an object.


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
                  near_surface: bool = False, surface_offset: tuple[float, float] = (-0.01, 0.01)
                  ) -> np.ndarray:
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
    if not isinstance(hand, Hand) or not isinstance(obj, GraspObject):
        raise UserError("sample_states needs a hands.Hand and an objects.GraspObject (load_hand, "
                         f"load_object), got {type(hand).__name__}, {type(obj).__name__}")
    if int(n) < 0:
        raise UserError(f"n must be >= 0, got {n}")
    if orientation not in ("facing", "uniform"):
        raise UserError(f"orientation must be 'facing' or 'uniform', got {orientation!r}")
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
            raise UserError(f"shell must satisfy 0 <= r_min <= r_max, got {(r_min, r_max)}")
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
    frames = frames_in_batches(hand, poses)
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
