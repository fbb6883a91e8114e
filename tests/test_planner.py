"""The planner end to end on a small budget, the swarm checked against python-fcl."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import small_plan
from genusgrasp import archive, cspace, planner, pso, quality, search
from genusgrasp.objects import load_object, object_arrays
from genusgrasp.physics import HoldTestConfig, contact_fingers, validate

# one worker runs this module (and test_batch), so the compiled search and the
# small_mug_plan fixture are shared
pytestmark = pytest.mark.xdist_group("planner")

SMALL = small_plan()
LEARN = planner.PlanConfig().replace(samples_per_round=400, rounds=1, validation_samples=0)


@pytest.fixture(scope="module")
def mug():
    return load_object("mug")


@pytest.fixture(scope="module")
def fcl_scene(barrett, mug):
    pytest.importorskip("fcl")
    from fcl_reference import FclScene

    return FclScene(barrett, mug)


def _swarm_start(hand, obj, n, seed):
    """A learned C-space's first ``n`` particles and the swarm's params around them."""
    fns = search.search_functions(hand, SMALL.collision, SMALL.quality,
                                  SMALL.archive.close_steps)
    arrays = object_arrays(obj)
    res = cspace.learn_cspace(hand, obj, fns.collision, arrays, LEARN.cspace, seed=seed)
    parts = cspace.initial_particles(res, n, seed=seed)
    params = search.search_params(hand, obj, arrays, SMALL.search,
                                  (parts[:, :3].min(0) - 0.05, parts[:, :3].max(0) + 0.05))
    return fns, jnp.asarray(parts, jnp.float32), params


def test_swarm_never_enters_object_and_best_never_increases(barrett, mug, fcl_scene):
    fns, parts, params = _swarm_start(barrett, mug, 8, seed=1)
    key = jax.random.PRNGKey(1)
    state = fns.swarm.init(key, parts, params)
    worst = []

    def check(s, _):
        lab = fcl_scene.label(np.asarray(s.positions, np.float64), tolerance=1e-3)
        worst.append(float(lab["object_depth"].max()))
        assert not lab["colliding"].any(), lab["object_depth"]

    check(state, None)
    state, metrics = pso.run(fns.swarm, key, state, params, 8, chunk=1, callback=check)
    assert len(worst) == 9
    g = metrics["global_energy"]
    assert np.all(np.isfinite(g)) and np.all(np.diff(g) <= 0)
    assert float(state.global_energy) <= float(np.min(np.asarray(state.best_energies))) + 1e-6


def test_vmapped_swarm_matches_loop_on_the_real_energy(barrett, mug):
    """8 particles, 6 iterations of Eq. (1) with the first-contact clamp: loop == vmap."""
    fns, parts, params = _swarm_start(barrett, mug, 8, seed=2)
    init_key, run_key = jax.random.split(jax.random.PRNGKey(2))
    state = fns.swarm.init(init_key, parts, params)
    # chunk 1: the never-enters test's compiled scan (the chunking changes nothing)
    vmapped, _ = pso.run(fns.swarm, run_key, state, params, 6, chunk=1)
    looped = pso.run_loop(fns.swarm, run_key, init_key, np.asarray(parts), params, 6)
    np.testing.assert_allclose(np.asarray(vmapped.positions), looped.positions, atol=1e-5)
    np.testing.assert_allclose(np.asarray(vmapped.best_energies), looped.best_energies,
                               rtol=1e-5)


def test_small_budget_finds_stable_grasps(small_mug_plan, barrett, mug, fcl_scene):
    """>= 5 distinct grasps, each collision-free, squeezable (two opposing fingers on its
    real contacts), in force closure on them, settled in physics; most hold (standard
    protocol)."""
    gs = small_mug_plan
    assert len(gs) >= 5, gs.message
    assert gs.message == ""
    assert np.all(gs.epsilon > 0) and np.all(np.diff(gs.epsilon) <= 0)
    lab = fcl_scene.label(gs.poses, tolerance=1e-3)
    assert not lab["colliding"].any(), lab["object_depth"]
    fingers = barrett.primitives.finger[gs.contact_geom]
    assert archive.grip_rule(gs.contact_mask, gs.contact_normals, fingers).all()
    for i in range(len(gs)):
        m = gs.contact_mask[i]
        assert len(set(fingers[i][m]) - {-1}) >= 2
        eps, fc = quality.epsilon_exact(gs.contact_points[i][m], gs.contact_normals[i][m],
                                        mug.center_of_mass, mug.max_radius)
        assert fc and eps > 0
        assert eps == pytest.approx(gs.epsilon[i], rel=1e-6)
    assert np.all(gs.settle[:, 0] < 0.01) and np.all(gs.settle[:, 2] >= 2)
    # no finger that touched in the grasp's contacts was lost in the squeeze
    assert np.all(gs.settle[:, 2] >= contact_fingers(barrett, gs.contact_geom, gs.contact_mask))
    assert np.all(gs.pulls_held == -1)  # no hold test asked for
    # distinct under the documented pose distance
    arch = archive.StableArchive(barrett.layout)
    for i in range(len(gs)):
        assert arch.add(gs.poses[i], gs.epsilon[i], None, None, None)
    learning = gs.history["learning"]
    assert [r["round"] for r in learning] == [1, 2]
    assert {"seconds", "support_vectors", "free_support_vectors", "accuracy"} <= set(learning[0])
    opt, phys = gs.history["optimisation"], gs.history["physics"]
    assert opt["iterations"] == [60] and opt["stable_grasps"] == phys["candidates"] >= len(gs)
    assert opt["stable_states"] >= opt["stable_grasps"] and phys["kept"] == len(gs)
    assert opt["best_epsilon"][-1] >= gs.epsilon.max() - 1e-12
    # the swarm's best particle reached force closure by its own estimate, and the trace
    # of that estimate is recorded at every sync
    assert opt["closure_iteration"] is not None and 0 <= opt["closure_iteration"] <= 60
    assert [it for it, _ in opt["leader_epsilon_trace"]] == [0, 25, 50, 60]
    assert phys["pull_seconds"] == HoldTestConfig().filter_pull_time == 1.0
    assert not phys["hold_test"]
    report = validate(gs, barrett, mug, workers=2, progress=False)
    assert report["summary"]["success_rate"] == 1.0, report["summary"]


def test_hold_test_keeps_only_grasps_that_hold(small_mug_plan, barrett, mug):
    """``hold_test=True``: every grasp returned held all six pulls, and holds again."""
    gs = planner.plan(barrett, mug, SMALL.replace(rounds=1, iterations=25), seed=2,
                      progress=False, hold_test=True, workers=2)
    assert len(gs) >= 1, gs.message
    assert np.all(gs.pulls_held == 6)
    assert gs.history["physics"]["hold_test"] and gs.history["physics"]["kept"] == len(gs)
    report = validate(gs, barrett, mug, progress=False)
    assert all(r["held"] for r in report["grasps"])


def test_same_seed_same_result(small_mug_plan, barrett, mug):
    again = planner.plan(barrett, mug, SMALL, seed=0, progress=False)
    np.testing.assert_array_equal(again.poses, small_mug_plan.poses)
    np.testing.assert_array_equal(again.epsilon, small_mug_plan.epsilon)


def test_unreachable_object_gives_empty_set_with_message(barrett, mug, monkeypatch):
    monkeypatch.setattr(planner, "hand_span", lambda hand: 0.01)  # a tiny hand
    gs = planner.plan(barrett, mug, SMALL, progress=False)
    assert len(gs) == 0 and "too large" in gs.message and "scale" in gs.message


def test_bad_inputs():
    with pytest.raises(ValueError, match="particles"):
        planner.PlanConfig().replace(particles=0)
    with pytest.raises(ValueError, match="no setting 'particle'"):
        planner.PlanConfig().replace(particle=10)
    with pytest.raises(ValueError, match="hand must be"):
        planner.plan(object(), object(), progress=False)


def test_second_object_with_the_same_hand_compiles_nothing(small_mug_plan, barrett, mug):
    """The object is an argument of every jitted stage: once a hand has planned one object
    (``small_mug_plan``, the mug), planning another whose arrays have the same shapes (here the mug
    scaled by 0.97: another mesh, another field) compiles nothing new."""
    other = load_object("mug", scale=0.97)
    assert other.hash != mug.hash
    shapes = [jax.tree_util.tree_map(jnp.shape, object_arrays(o)) for o in (mug, other)]
    assert shapes[0] == shapes[1]
    compiled = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiled.append(kwargs.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        second = planner.plan(barrett, other, SMALL.replace(rounds=1, iterations=25), seed=1,
                              progress=False)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiled == [], f"planning a second object compiled {compiled}"
    assert len(second.history["learning"]) == 1
    assert second.history["optimisation"]["iterations"] == [25]


def test_a_renamed_copy_plans_the_same_grasps(barrett, mug, tmp_path):
    """Nothing in planning depends on the hand file's name (same seed, same grasps); the
    copy's content key equals the original's, so it reuses the compiled functions."""
    from pathlib import Path

    from genusgrasp.hands import load_hand

    copy = tmp_path / "my_three_finger_hand.xml"
    copy.write_bytes(Path(barrett.path).read_bytes())
    renamed = load_hand(copy)
    budget = SMALL.replace(rounds=1, iterations=25)
    a = planner.plan(barrett, mug, budget, seed=3, progress=False)
    b = planner.plan(renamed, mug, budget, seed=3, progress=False)
    assert len(a) > 0
    np.testing.assert_array_equal(b.poses, a.poses)
    np.testing.assert_array_equal(b.epsilon, a.epsilon)


@pytest.mark.slow
def test_refinement_adds_neighbours_to_the_swarm_s_archive(small_mug_plan, barrett, mug):
    """The refinement runs after the swarm, from its own seeded generator: the swarm's
    archive is the plan's without refinement, and the refinement only adds to it."""
    refined = planner.plan(barrett, mug, SMALL.replace(refine_rounds=2), seed=0,
                           progress=False)
    base, opt = small_mug_plan.history["optimisation"], refined.history["optimisation"]
    ref = opt["refine"]
    assert ref["rounds"] == 2 and ref["seconds"] > 0
    assert ref["best_epsilon_before"] == base["best_epsilon_trace"][-1][1]
    assert opt["best_epsilon"] == base["best_epsilon"]  # the swarm's milestones
    assert ref["new_grasps"] > 0 and sum(ref["new_per_round"]) == ref["new_grasps"]
    assert opt["stable_grasps"] == base["stable_grasps"] + ref["new_grasps"]
    assert opt["stable_states"] == base["stable_states"] + ref["stable_states"]
    assert ref["best_epsilon"] >= ref["best_epsilon_before"]


@pytest.mark.slow
def test_polish_climbs_from_the_best_grasps_without_touching_the_swarm(small_mug_plan,
                                                                      barrett, mug):
    """The hill-climb runs after the swarm from its own seeded generator: the swarm's
    figures are the unpolished plan's, the archive only grows or improves, its best epsilon
    never falls from round to round, and its stable states stay out of the paper's count."""
    polished = planner.plan(barrett, mug, SMALL.replace(polish_rounds=3), seed=0,
                            progress=False)
    base, opt = small_mug_plan.history["optimisation"], polished.history["optimisation"]
    pol = opt["polish"]
    assert pol["rounds"] == 3 and pol["seconds"] > 0 and pol["stable_states"] > 0
    assert pol["best_epsilon_before"] == base["best_epsilon_trace"][-1][1]
    assert opt["best_epsilon"] == base["best_epsilon"]  # the swarm's milestones
    assert opt["stable_states"] == base["stable_states"]
    assert opt["stable_grasps"] == base["stable_grasps"] + pol["new_grasps"]
    per_round = [pol["best_epsilon_before"], *pol["best_epsilon_per_round"]]
    assert np.all(np.diff(per_round) >= 0) and pol["best_epsilon"] == per_round[-1]
    assert pol["best_epsilon"] > pol["best_epsilon_before"]
