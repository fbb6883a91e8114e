"""Configuration-space learning: iterative SVM on labelled hand states, then k-means particles.

Section IV-A/B and Algorithm 1 (lines 1-6) of the paper. Each round draws hand states, labels
them in-collision / collision-free with the batched collision check (``collision.py``), and
fits an RBF support vector classifier on all labels so far; the decision boundary is where the
hand touches the object, and the collision-free support vectors are hand states just outside
it. k-means then turns those support vectors into the swarm's starting particles.

Sampling per round (``CSpaceConfig``):

* round 1: ``samples_per_round`` states from ``collision.sample_states`` (shell around the
  object, orientations facing it or uniform, DoFs uniform in their bounds);
* later rounds: ``explore_fraction`` (default 0.5) of them fresh from ``sample_states`` to
  explore unseen regions, the rest Gaussian perturbations of uniformly chosen support vectors
  of the previous fit, to refine the boundary ("some are selected randomly ... and some are
  chosen near existing support vectors"). Perturbation scales: translation
  ``N(0, (0.05 max_radius)^2)`` per axis, rotation by a rotation vector ``N(0, 0.1^2)`` rad per
  axis composed on the left (about 0.17 rad ~ 10 deg in total), DoFs ``N(0, (0.05 range)^2)``
  clipped to the bounds. These are a few percent of each coordinate's range, so a new sample
  stays in the support vector's neighbourhood of the boundary but does not duplicate it.

Feature map (:func:`pose_features`), so that one RBF width fits every coordinate:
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

__all__ = [
    "CSpaceConfig",
    "CSpaceResult",
    "CSpaceError",
    "pose_features",
    "perturb_states",
    "learn_cspace",
    "initial_particles",
]


class CSpaceError(ValueError):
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
    validation_samples: int = 2000
    kmeans_n_init: int = 3

    def __post_init__(self):
        if int(self.samples_per_round) < 2:
            raise ValueError(f"samples_per_round must be >= 2, got {self.samples_per_round}")
        if int(self.rounds) < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")
        if not 0.0 <= self.explore_fraction <= 1.0:
            raise ValueError(f"explore_fraction must be in [0, 1], got {self.explore_fraction}")
        for name in ("translation_sigma", "rotation_sigma", "dof_sigma", "svm_c"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if int(self.validation_samples) < 0:
            raise ValueError(f"validation_samples must be >= 0, got {self.validation_samples}")


@dataclass
class CSpaceResult:
    """Outcome of :func:`learn_cspace`.

    Attributes:
        svc: the fitted ``sklearn.svm.SVC`` (labels: 1 = in collision, 0 = free).
        poses: (N, size) float64, every labelled training state.
        colliding: (N,) bool, their labels.
        support: (s,) int, indices into ``poses`` of the support vectors.
        free_support: (m,) int, indices into ``poses`` of the collision-free support vectors.
        history: per-round dicts (Table I): round, seconds, samples, support_vectors,
            free_support_vectors, accuracy (on the validation set; NaN without one).
        feature_args: what :func:`pose_features` needs for this hand and object.
    """

    svc: Any
    poses: np.ndarray
    colliding: np.ndarray
    support: np.ndarray
    free_support: np.ndarray
    history: list[dict] = field(default_factory=list)
    feature_args: dict = field(default_factory=dict)

    def features(self, poses) -> np.ndarray:
        return pose_features(poses, **self.feature_args)


def pose_features(poses, *, layout, center_of_mass, max_radius, dof_lower, dof_upper):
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
        raise ValueError(f"poses must be (n, {layout.size}), got {poses.shape}")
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


def _label(fns, poses):
    from genusgrasp import collision

    colliding, _ = collision.label_states(fns, np.asarray(poses, np.float32))
    return np.asarray(colliding, bool)


def learn_cspace(hand, obj, config: CSpaceConfig | None = None, *, seed: int = 0,
                 collision_fns=None, progress=None) -> CSpaceResult:
    """Algorithm 1, lines 1-5: ``rounds`` rounds of sampling, labelling and SVM fitting.

    Args:
        hand: ``hands.Hand``; obj: ``objects.GraspObject``.
        config: :class:`CSpaceConfig` (default: the paper's 5,000 samples x 4 rounds).
        seed: seeds sampling (round ``r`` uses ``seed * 1000 + r``; validation ``+ 999``).
        collision_fns: ``collision.make_collision(hand, obj)`` to share (built if None).
        progress: optional callable ``progress(round_dict)`` after every round.

    Returns:
        :class:`CSpaceResult`.

    Raises:
        CSpaceError: when every labelled state is in collision or every one is free (the
            object is too large or too small for the hand, or the sampler misses it).
    """
    from sklearn.svm import SVC

    from genusgrasp import collision

    cfg = config if config is not None else CSpaceConfig()
    fns = collision_fns if collision_fns is not None else collision.make_collision(hand, obj)
    fargs = dict(layout=hand.layout, center_of_mass=np.asarray(obj.center_of_mass),
                 max_radius=float(obj.max_radius), dof_lower=np.asarray(hand.dof_lower),
                 dof_upper=np.asarray(hand.dof_upper))
    rng = np.random.default_rng([seed, 17])

    val_x = val_y = None
    if cfg.validation_samples > 0:
        vposes = np.asarray(collision.sample_states(hand, obj, int(cfg.validation_samples),
                                                    seed * 1000 + 999), np.float64)
        val_y = _label(fns, vposes)
        val_x = pose_features(vposes, **fargs)

    poses = np.zeros((0, hand.layout.size))
    labels = np.zeros((0,), bool)
    history: list[dict] = []
    svc = None
    n = int(cfg.samples_per_round)
    for r in range(int(cfg.rounds)):
        t0 = time.perf_counter()
        if svc is None:
            new = np.asarray(collision.sample_states(hand, obj, n, seed * 1000 + r), np.float64)
        else:
            n_explore = int(round(cfg.explore_fraction * n))
            parts = []
            if n_explore:
                parts.append(np.asarray(collision.sample_states(hand, obj, n_explore,
                                                                seed * 1000 + r), np.float64))
            if n - n_explore:
                parts.append(perturb_states(hand, obj, poses[svc.support_], n - n_explore, rng,
                                            cfg))
            new = np.concatenate(parts)
        new_y = _label(fns, new)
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
        svc = SVC(C=float(cfg.svm_c), gamma=cfg.svm_gamma, kernel="rbf", cache_size=500)
        svc.fit(pose_features(poses, **fargs), labels.astype(np.int32))
        support = np.asarray(svc.support_)
        free = support[~labels[support]]
        acc = float(svc.score(val_x, val_y.astype(np.int32))) if val_x is not None else float(
            "nan")
        row = {
            "round": r + 1,
            "seconds": time.perf_counter() - t0,
            "samples": int(len(labels)),
            "colliding_fraction": float(labels.mean()),
            "support_vectors": int(len(support)),
            "free_support_vectors": int(len(free)),
            "accuracy": acc,
        }
        history.append(row)
        if progress is not None:
            progress(row)
    support = np.asarray(svc.support_)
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
    from sklearn.cluster import KMeans

    n_particles = int(n_particles)
    if n_particles < 1:
        raise ValueError(f"n_particles must be >= 1, got {n_particles}")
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
