"""The planner end to end on a small budget, the swarm checked against python-fcl."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genusgrasp import planner, pso

SMALL = planner.PlanConfig(samples_per_round=1000, rounds=2, validation_samples=500,
                           particles=32, iterations=60)


@pytest.fixture(scope="module")
def mug():
    from genusgrasp.objects import load_object

    return load_object("mug")


@pytest.fixture(scope="module")
def planned(barrett, mug):
    return planner.plan(barrett, mug, SMALL, seed=0, progress=False)


@pytest.fixture(scope="module")
def fcl_scene(barrett, mug):
    pytest.importorskip("fcl")
    from genusgrasp._fcl_reference import FclScene

    return FclScene(barrett, mug)


def test_swarm_never_enters_object_and_best_never_increases(barrett, mug, fcl_scene):
    from genusgrasp import cspace

    cfg = planner.PlanConfig(samples_per_round=400, rounds=1, validation_samples=0)
    col = planner._collision_fns(barrett, mug, cfg)
    res = cspace.learn_cspace(barrett, mug, cfg.cspace_config(), seed=1, collision_fns=col)
    parts = cspace.initial_particles(res, 8, seed=1)
    setup = planner._cached_search(barrett, mug, cfg, (parts[:, :3].min(0) - 0.05,
                                                       parts[:, :3].max(0) + 0.05), col)
    key = jax.random.PRNGKey(1)
    state = setup.swarm.init(key, jnp.asarray(parts, jnp.float32), setup.params)
    worst = []

    def check(s, _):
        lab = fcl_scene.label(np.asarray(s.positions, np.float64), tolerance=1e-3)
        worst.append(float(lab["object_depth"].max()))
        assert not lab["colliding"].any(), lab["object_depth"]

    check(state, None)
    state, metrics = pso.run(setup.swarm, key, state, setup.params, 12, chunk=1,
                             callback=check)
    assert len(worst) == 13
    g = metrics["global_energy"]
    assert np.all(np.isfinite(g)) and np.all(np.diff(g) <= 0)
    assert float(state.global_energy) <= float(np.min(np.asarray(state.best_energies))) + 1e-6


def test_vmapped_swarm_matches_loop_on_the_real_energy(barrett, mug):
    """16 particles, 10 iterations of Eq. (1) with the first-contact clamp: loop == vmap."""
    from genusgrasp import cspace

    cfg = planner.PlanConfig(samples_per_round=400, rounds=1, validation_samples=0)
    col = planner._collision_fns(barrett, mug, cfg)
    res = cspace.learn_cspace(barrett, mug, cfg.cspace_config(), seed=2, collision_fns=col)
    parts = jnp.asarray(cspace.initial_particles(res, 16, seed=2), jnp.float32)
    setup = planner._cached_search(barrett, mug, cfg, (parts[:, :3].min(0) - 0.05,
                                                       parts[:, :3].max(0) + 0.05), col)
    init_key, run_key = jax.random.split(jax.random.PRNGKey(2))
    state = setup.swarm.init(init_key, parts, setup.params)
    vmapped, _ = pso.run(setup.swarm, run_key, state, setup.params, 10, chunk=10)
    looped = pso.run_loop(setup.swarm.energy_fn, setup.swarm.clamp_fn, run_key, init_key,
                          np.asarray(parts), setup.params, 10)
    np.testing.assert_allclose(np.asarray(vmapped.positions), looped.positions, atol=1e-5)
    np.testing.assert_allclose(np.asarray(vmapped.best_energies), looped.best_energies,
                               rtol=1e-5)


def test_small_budget_finds_stable_grasps(planned, barrett, mug, fcl_scene):
    from genusgrasp import quality

    gs = planned
    assert len(gs) >= 5, gs.message
    assert gs.message == ""
    assert np.all(gs.epsilon > 0) and np.all(np.diff(gs.epsilon) <= 0)
    lab = fcl_scene.label(gs.poses, tolerance=1e-3)
    assert not lab["colliding"].any(), lab["object_depth"]
    for i in range(len(gs)):
        m = gs.contact_mask[i]
        assert m.sum() >= planner.default_min_contacts(barrett)
        eps, fc = quality.epsilon_exact(gs.contact_points[i][m], gs.contact_normals[i][m],
                                        mug.center_of_mass, mug.max_radius)
        assert fc and eps > 0
        assert eps == pytest.approx(gs.epsilon[i], rel=1e-6)
    # distinct under the documented pose distance
    arch = planner.StableArchive(barrett.layout)
    for i in range(len(gs)):
        assert arch.add(gs.poses[i], gs.epsilon[i], None, None, None)
    learning = gs.history["learning"]
    assert [r["round"] for r in learning] == [1, 2]
    assert {"seconds", "support_vectors", "free_support_vectors", "accuracy"} <= set(learning[0])
    opt = gs.history["optimisation"]
    assert opt["iterations"] == [60] and opt["stable_grasps"] == len(gs)
    assert opt["best_epsilon"][-1] == pytest.approx(gs.epsilon.max())


def test_same_seed_same_result(planned, barrett, mug):
    again = planner.plan(barrett, mug, SMALL, seed=0, progress=False)
    np.testing.assert_array_equal(again.poses, planned.poses)
    np.testing.assert_array_equal(again.epsilon, planned.epsilon)


def test_unreachable_object_gives_empty_set_with_message(barrett, mug, monkeypatch):
    monkeypatch.setattr(planner, "_hand_span", lambda hand: 0.01)  # a tiny hand
    gs = planner.plan(barrett, mug, SMALL, progress=False)
    assert len(gs) == 0 and "too large" in gs.message and "scale" in gs.message


def test_bad_inputs():
    with pytest.raises(ValueError, match="particles"):
        planner.PlanConfig(particles=0)
    with pytest.raises(ValueError, match="hand must be"):
        planner.plan(object(), object(), progress=False)
