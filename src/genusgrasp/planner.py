"""Algorithm 1 end to end: learn the C-space, search it with the swarm, keep stable grasps.

``plan(hand, obj)`` runs

1. **learn** — :func:`cspace.learn_cspace`: ``rounds`` x ``samples_per_round`` labelled
   states, RBF SVM (Table I figures per round);
2. **initialise** — :func:`cspace.initial_particles`: k-means of the collision-free support
   vectors, snapped to free states;
3. **search** — the vmapped swarm of :mod:`pso` on the energy of :mod:`energy` (Eq. 1),
   every move clamped at first contact (:func:`collision.make_clamp`), ``sync_every``
   iterations per ``lax.scan``;
4. **archive** — at every host sync, :func:`archive.collect_stable` on every particle of
   every iteration since the last sync plus the ``close_candidates`` distinct
   lowest-energy particles after GraspIt's approach and auto-grasp (:mod:`closing`),
   judged on the contacts where the hand's geometry really touches the object, with a
   stability rule a squeezing hand can meet (see :mod:`archive`). The best epsilon at
   iterations 100, 200, ... and the archive size are recorded (Table II), with the
   swarm's best particle's epsilon estimate at every sync and the first iteration at
   which it is in force closure (``closure_iteration``);
   A local refinement follows the swarm (``ArchiveConfig.refine_rounds``, at most 20
   rounds): each round perturbs ``close_candidates`` archived grasps, best epsilon first
   and cycling through the archive, by a few millimetres, degrees and hundredths of a
   radian, opens their fingers, auto-grasps them again and archives the stable ones
   (:func:`archive.refined_states`, seeded by ``seed``), until the archive holds
   ``refine_target`` (256) distinct grasps. A hill-climb from the best grasps follows
   (``ArchiveConfig.polish_rounds``, 10 rounds): each round perturbs the
   ``polish_top`` best grasps by smaller spreads and judges every neighbour, so one with
   a larger exact epsilon replaces the grasp it duplicates (:func:`archive.polished_states`);
5. **physics** — every distinct stable grasp is squeezed and settled in C MuJoCo
   (:func:`physics.validate`, the standard protocol): it is dropped when the object moves
   more than 1 cm or turns more than 15 deg, or it loses a finger that touched it in the
   grasp's contacts (a grasp of four or more fingers may lose one, down to three; never
   fewer than two: ``physics.settle_fingers``), or when it lets go in one of six quick
   pulls (1 s each, ``physics.filter_config``). With ``hold_test=True`` the full
   hold test (2 s pulls) decides instead, and only grasps that hold all six are kept;
6. **return** a :class:`~genusgrasp.grasps.GraspSet` of the survivors, best epsilon first,
   with each grasp's settle result and pulls held.

Compilation: the swarm, the clamp, the energy and the archive's batched checks are built
once per hand and configuration (:func:`search.search_functions`), with the object's
arrays as their argument: planning a second object with the same hand compiles nothing
new when its arrays have the same shapes (see :mod:`genusgrasp.search`).

Search box: DoFs are clipped to the hand's joint limits; the wrist position to the bounding
box of every labelled training state (the sampling shell, so particles cannot drift away
from the object); the rotation vector is unbounded. Velocity limits: 20 % of each DoF's
range, 0.2 x the object's max radius for the wrist position and 0.25 rad per
rotation-vector component.

Failures are reported, not raised: an object the hand cannot reach around, a configuration
space with only one label, or a run that finds no stable grasp all return an empty GraspSet
whose ``message`` says why and what to change.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from genusgrasp import archive as arc
from genusgrasp import cspace, pso
from genusgrasp.collision import CollisionConfig
from genusgrasp.errors import UserError
from genusgrasp.grasps import GraspSet, make_grasp_set
from genusgrasp.hands import Hand, hand_span, load_hand
from genusgrasp.objects import GraspObject, load_object, object_arrays
from genusgrasp.physics import (
    contact_fingers,
    filter_config,
    protocol_config,
    settle_fingers,
    validate,
)
from genusgrasp.quality import QualityConfig
from genusgrasp.search import (
    SearchConfig,
    SearchFns,
    clear_caches,
    search_functions,
    search_params,
)

__all__ = ["PlanConfig", "clear_caches", "demo_config", "plan"]


@dataclass(frozen=True)
class PlanConfig:
    """Every setting of :func:`plan`, one stage config each, one default per setting.

    ``PlanConfig().replace(samples_per_round=1000, particles=48)`` sets settings by name,
    whichever stage owns them (every name is unique across the stages).
    """

    cspace: cspace.CSpaceConfig = field(default_factory=cspace.CSpaceConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    archive: arc.ArchiveConfig = field(default_factory=arc.ArchiveConfig)

    def replace(self, **settings) -> PlanConfig:
        """A copy with the named settings changed (ValueError for an unknown name)."""
        stages = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        changes: dict[str, dict] = {}
        for name, value in settings.items():
            owners = [s for s, c in stages.items() if name in {f.name for f in
                                                                 dataclasses.fields(c)}]
            if not owners:
                raise UserError(f"PlanConfig has no setting {name!r}")
            changes.setdefault(owners[0], {})[name] = value
        return dataclasses.replace(self, **{s: dataclasses.replace(stages[s], **c)
                                            for s, c in changes.items()})


def demo_config() -> PlanConfig:
    """The small run of ``genusgrasp demo`` (a few minutes on two cores, the local
    refinement and the physics filter of its grasps included)."""
    return PlanConfig().replace(samples_per_round=1000, rounds=2, particles=48, iterations=100)


def _resolve(hand, obj) -> tuple[Hand, GraspObject]:
    hand = load_hand(hand) if isinstance(hand, str) else hand
    obj = load_object(obj) if isinstance(obj, str) else obj
    if not isinstance(hand, Hand):
        raise UserError("hand must be a genusgrasp Hand (hands.load_hand) or a hand name, "
                         f"got {type(hand).__name__}")
    if not isinstance(obj, GraspObject):
        raise UserError("obj must be a GraspObject (objects.load_object) or an object name, "
                         f"got {type(obj).__name__}")
    return hand, obj


def reach_message(hand: Hand, obj: GraspObject, cfg: SearchConfig) -> str:
    """Why ``hand`` cannot grasp ``obj`` at all (too large or too small for it), or ""."""
    span = hand_span(hand)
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


@dataclass
class _Search:
    """What the search carries from sync to sync (the archive and the Table II traces)."""

    fns: SearchFns
    obj: GraspObject
    params: pso.PSOParams
    config: PlanConfig
    fingers: np.ndarray  # (g,) int, finger of each hand primitive
    archive: arc.StableArchive
    tried: arc.StableArchive  # poses closed before
    milestones: list[int]
    best_at: list[float] = field(default_factory=list)
    size_at: list[int] = field(default_factory=list)
    energy_trace: list[float] = field(default_factory=list)
    epsilon_trace: list[list] = field(default_factory=list)  # [iteration, best epsilon]
    archive_seconds: float = 0.0
    stable_states: int = 0  # stable states found, duplicates included
    leader_trace: list[list] = field(default_factory=list)  # [iteration, estimate]
    closure_iteration: int | None = None  # first sync where the leader is in closure

    def watch_leader(self, state: pso.SwarmState) -> None:
        """Record the epsilon estimate of the swarm's best particle (``leader_trace``) and
        the first iteration at which it is in force closure (estimate > 0)."""
        terms = self.fns.terms(self.params.args.obj, state.global_position,
                               self.params.args.weights)
        it, eps = int(state.iteration), float(terms.epsilon)
        self.leader_trace.append([it, eps])
        if self.closure_iteration is None and eps > 0:
            self.closure_iteration = it

    def harvest(self, poses, energies, current, current_e) -> None:
        """Archive the stable grasps among ``poses`` and the closed ``current`` particles."""
        t0 = time.perf_counter()
        a, f = self.config.archive, self.fns.archive
        obj, weights = self.params.args.obj, self.params.args.weights
        extra = [(poses, energies)]
        if a.grip_particles:
            extra.append(arc.closed_states(f, obj, weights, current, current_e, len(current),
                                           approach=False))
        if a.close_candidates > 0:
            extra.append(arc.closed_states(f, obj, weights, current, current_e,
                                           a.close_candidates, tried=self.tried))
        found = arc.collect_stable(f, obj, self.obj, np.concatenate([p for p, _ in extra]),
                                   np.concatenate([e for _, e in extra]), self.archive,
                                   fingers=self.fingers, config=a, quality=self.config.quality)
        self.stable_states += found.stable
        self.archive_seconds += time.perf_counter() - t0

    def on_sync(self, state: pso.SwarmState, metrics: dict) -> None:
        it, size = int(state.iteration), self.params.lower.shape[0]
        self.harvest(metrics["positions"].reshape(-1, size), metrics["energies"].reshape(-1),
                     np.asarray(state.positions), np.asarray(state.energies))
        self.energy_trace.extend(float(e) for e in metrics["global_energy"])
        self.watch_leader(state)
        self.epsilon_trace.append([it, self.archive.best()])
        while (len(self.best_at) < len(self.milestones)
               and it >= self.milestones[len(self.best_at)]):
            self.best_at.append(self.archive.best())
            self.size_at.append(len(self.archive))


def _milestones(cfg: SearchConfig) -> list[int]:
    out = list(range(cfg.report_every, cfg.iterations + 1, cfg.report_every))
    if cfg.iterations and (not out or out[-1] != cfg.iterations):
        out.append(cfg.iterations)
    return out


def _learn(hand, obj, fns, arrays, cfg: PlanConfig, seed: int, progress: bool):
    bar = tqdm(total=cfg.cspace.rounds, desc="learning C-space", unit="round",
               disable=not progress)
    try:
        return cspace.learn_cspace(
            hand, obj, fns.collision, arrays, cfg.cspace, seed=seed,
            progress=lambda row: (bar.update(1), bar.set_postfix(
                sv=row["support_vectors"], free=row["free_support_vectors"],
                acc=f"{row['accuracy']:.3f}")))
    finally:
        bar.close()


def _search(search: _Search, particles: np.ndarray, seed: int, progress: bool):
    cfg, swarm, params = search.config.search, search.fns.swarm, search.params
    init_key, run_key = jax.random.split(jax.random.PRNGKey(seed))
    state = swarm.init(init_key, jnp.asarray(particles, jnp.float32), params)
    pos0, e0 = np.asarray(state.positions), np.asarray(state.energies)
    search.harvest(pos0, e0, pos0, e0)
    search.watch_leader(state)
    bar = tqdm(total=cfg.iterations, desc="swarm search", unit="it", disable=not progress)

    def on_sync(s, metrics):
        search.on_sync(s, metrics)
        bar.update(len(metrics["global_energy"]))
        bar.set_postfix(stable=len(search.archive), best_eps=f"{search.archive.best():.4f}")

    try:
        pso.run(swarm, run_key, state, params, cfg.iterations, chunk=cfg.sync_every,
                callback=on_sync, trajectory=True)
    finally:
        bar.close()


def _refine(search: _Search, hand: Hand, seed: int, progress: bool) -> dict:
    """The local refinement after the swarm (at most ``refine_rounds`` rounds, until the
    archive holds ``refine_target`` grasps); its figures."""
    a, f = search.config.archive, search.fns.archive
    obj, weights = search.params.args.obj, search.params.args.weights
    rng = np.random.default_rng([int(seed), 1])
    t0, before, best = time.perf_counter(), len(search.archive), search.archive.best()
    stable, new = 0, []
    for r in tqdm(range(int(a.refine_rounds)), desc="refining", unit="round",
                  disable=not progress):
        if len(search.archive) >= int(a.refine_target):
            break
        closed, energies = arc.refined_states(
            f, obj, weights, search.archive, int(a.close_candidates), r, rng, config=a,
            closing=np.asarray(hand.closing), lower=hand.dof_lower, upper=hand.dof_upper)
        found = arc.collect_stable(f, obj, search.obj, closed, energies, search.archive,
                                   fingers=search.fingers, config=a,
                                   quality=search.config.quality)
        stable += found.stable
        new.append(int(found.new))
    search.stable_states += stable
    return {"rounds": len(new), "seconds": time.perf_counter() - t0,
            "stable_states": stable, "new_grasps": len(search.archive) - before,
            "new_per_round": new,
            "best_epsilon_before": best, "best_epsilon": search.archive.best()}


def _polish(search: _Search, hand: Hand, seed: int, progress: bool) -> dict:
    """The hill-climb from the archive's best grasps (``polish_rounds`` rounds, after the
    refinement); its figures. Its stable states are not added to ``stable_states`` (the
    paper's count): most are the climbed grasps themselves, within the duplicate
    thresholds (5 mm, 5 degrees, 0.05 rad a DoF) of them."""
    a, f = search.config.archive, search.fns.archive
    obj, weights = search.params.args.obj, search.params.args.weights
    rng = np.random.default_rng([int(seed), 2])
    t0, before, best = time.perf_counter(), len(search.archive), search.archive.best()
    stable, best_at = 0, []
    for _ in tqdm(range(int(a.polish_rounds)), desc="polishing", unit="round",
                  disable=not progress):
        closed, energies = arc.polished_states(
            f, obj, weights, search.archive, int(a.close_candidates), rng, config=a,
            closing=np.asarray(hand.closing), lower=hand.dof_lower, upper=hand.dof_upper)
        ok = np.all(np.isfinite(closed), axis=1)
        found = arc.judge_states(f, obj, search.obj, closed[ok], energies[ok],
                                 search.archive, fingers=search.fingers, config=a,
                                 quality=search.config.quality)
        stable += found.stable
        best_at.append(search.archive.best())
    return {"rounds": len(best_at), "seconds": time.perf_counter() - t0,
            "stable_states": stable, "new_grasps": len(search.archive) - before,
            "best_epsilon_before": best, "best_epsilon": search.archive.best(),
            "best_epsilon_per_round": best_at}


def _physics(hand, obj, stable, hold_test: bool, workers: int, progress: bool):
    """The physics filter (step 5) of the archive's ``stable`` arrays: ``(keep (n,) bool,
    settle (n, 3), pulls_held (n,), summary dict)``. No finger may be lost in the squeeze
    but one of four or more (``physics.settle_fingers``)."""
    poses, geom, mask = stable[0], stable[5], stable[4]
    config = protocol_config("standard") if hold_test else filter_config("standard")
    report = validate(poses, hand, obj, config=config, workers=workers, progress=progress,
                      min_fingers=settle_fingers(contact_fingers(hand, geom, mask), config),
                      pull_unsettled=False, stop_at_failure=not hold_test)
    settle = np.full((len(poses), 3), np.nan)
    pulls = np.full(len(poses), -1, np.int64)
    keep = np.zeros(len(poses), bool)
    for k, rec in enumerate(report["grasps"]):
        if rec["settle"] is not None:
            st = rec["settle"]
            settle[k] = st["displacement_m"], st["rotation_deg"], st["fingers"]
            keep[k] = bool(rec["held"])
        if hold_test:
            pulls[k] = sum(bool(r["held"]) for r in rec["directions"].values())
    summary = {"candidates": len(poses), "settled": report["summary"]["settled"],
               "kept": int(keep.sum()), "hold_test": bool(hold_test), "protocol": "standard",
               "pull_seconds": float(config.pull_time),
               "rejected": report["summary"]["rejected"]}
    return keep, settle, pulls, summary


def plan(hand, obj, config: PlanConfig | None = None, *, seed: int = 0,
         progress: bool = True, hold_test: bool = False, workers: int = 1) -> GraspSet:
    """Compute stable grasps of ``hand`` on ``obj`` (Algorithm 1 of the paper).

    Args:
        hand: ``hands.Hand`` or a hand name (``"barrett"``, ``"five_finger"``, an MJCF path).
        obj: ``objects.GraspObject`` or an object name / mesh path.
        config: :class:`PlanConfig` (default: the paper's budget, several minutes on a CPU).
        seed: seeds sampling, k-means, and the swarm; the same seed gives the same result.
        progress: show a tqdm bar per stage.
        hold_test: keep only grasps that hold all six pulls of the hold test (step 5).
        workers: processes for the physics step.

    Returns:
        :class:`~genusgrasp.grasps.GraspSet`, best epsilon first, with the Table I figures in
        ``history["learning"]`` and the Table II figures in ``history["optimisation"]``. When
        nothing could be found it is empty and ``message`` says why and what to change.
    """
    cfg = config if config is not None else PlanConfig()
    if not isinstance(cfg, PlanConfig):
        raise UserError(f"config must be a PlanConfig, got {type(cfg).__name__}")
    if not isinstance(seed, (int, np.integer)):
        raise UserError(f"seed must be an integer, got {seed!r}")
    seed = int(seed)
    hand, obj = _resolve(hand, obj)
    if cfg.archive.min_fingers is None:
        cfg = cfg.replace(min_fingers=hand.min_fingers)
    history: dict = {"learning": [], "optimisation": {}}
    lay, n_con = hand.layout, int(cfg.quality.max_contacts or 16)

    def result(grasps: tuple | None, message: str = "", **extra) -> GraspSet:
        if grasps is None:
            grasps = arc.StableArchive(lay).arrays(n_con, lay.size)
        poses, eps, pts, nrm, mask, geom = grasps
        return make_grasp_set(hand, obj, poses, eps, pts, nrm, mask, contact_geom=geom,
                              history=history, config=dataclasses.asdict(cfg), seed=seed,
                              message=message, **extra)

    msg = reach_message(hand, obj, cfg.search)
    if msg:
        return result(None, msg)
    fns = search_functions(hand, cfg.collision, cfg.quality, cfg.archive.close_steps)
    arrays = object_arrays(obj, cfg.collision.leaf_size)
    # 1. learn
    try:
        learned = _learn(hand, obj, fns, arrays, cfg, seed, progress)
    except cspace.CSpaceError as err:
        return result(None, str(err))
    history["learning"] = learned.history
    if len(learned.free_support) == 0:
        return result(None, "the SVM has no collision-free support vectors, so there is "
                            "nothing to start the swarm from; raise samples_per_round or rounds")
    # 2. initialise
    particles = cspace.initial_particles(learned, cfg.search.particles, seed=seed,
                                         n_init=cfg.cspace.kmeans_n_init)
    # 3-4. search, with the archive at every sync
    tpos = learned.poses[:, lay.translation]
    params = search_params(hand, obj, arrays, cfg.search, (tpos.min(0), tpos.max(0)))
    search = _Search(fns=fns, obj=obj, params=params, config=cfg,
                     fingers=np.asarray(hand.primitives.finger),
                     archive=arc.StableArchive.from_config(lay, cfg.archive),
                     tried=arc.StableArchive.from_config(lay, cfg.archive),
                     milestones=_milestones(cfg.search))
    t0 = time.perf_counter()
    _search(search, particles, seed, progress)
    refined = (_refine(search, hand, seed, progress)
               if cfg.archive.refine_rounds and len(search.archive) else None)
    polished = (_polish(search, hand, seed, progress)
                if cfg.archive.polish_rounds and len(search.archive) else None)
    stable = search.archive.arrays(n_con, lay.size)
    history["optimisation"] = {
        "iterations": search.milestones,
        "best_epsilon": search.best_at,
        "stable_grasps_at": search.size_at,
        "seconds": time.perf_counter() - t0,
        "archive_seconds": search.archive_seconds,
        "stable_states": search.stable_states,
        "stable_grasps": len(search.archive),
        "average_epsilon": float(np.mean(stable[1])) if len(stable[1]) else 0.0,
        "min_fingers": cfg.archive.min_fingers,
        "best_energy": search.energy_trace,
        "best_epsilon_trace": search.epsilon_trace,
        "leader_epsilon_trace": search.leader_trace,
        "closure_iteration": search.closure_iteration,
    }
    if refined is not None:
        history["optimisation"]["refine"] = refined
    if polished is not None:
        history["optimisation"]["polish"] = polished
    if len(search.archive) == 0:
        return result(None, f"the swarm found no stable grasp in {cfg.search.iterations} "
                            f"iterations with {cfg.search.particles} particles (none was "
                            f"collision-free with >= {cfg.archive.min_fingers} opposing "
                            "fingers touching and force closure); raise iterations or "
                            "particles, or check that the object's scale suits the hand")
    # 5. physics
    t1 = time.perf_counter()
    keep, settle, pulls, summary = _physics(hand, obj, stable, hold_test, workers, progress)
    history["physics"] = {**summary, "seconds": time.perf_counter() - t1}
    message = "" if keep.any() else (
        f"none of the {len(keep)} stable grasps survived the physics filter "
        f"({'hold test' if hold_test else 'squeeze, settle and quick pulls'}); raise "
        "iterations or particles for more candidates")
    # 6. return
    return result(tuple(a[keep] for a in stable), message, settle=settle[keep],
                  pulls_held=pulls[keep])
