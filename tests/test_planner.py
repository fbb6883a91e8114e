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


def _reference_duplicate(layout, archived, pose, thresholds):
    """Brute-force pose comparison with scipy rotations (the archive's reference)."""
    from scipy.spatial.transform import Rotation

    t, r, q = thresholds
    for j, a in enumerate(archived):
        dt = np.linalg.norm(a[layout.translation] - pose[layout.translation])
        da = (Rotation.from_rotvec(a[layout.rotation]).inv()
              * Rotation.from_rotvec(pose[layout.rotation])).magnitude()
        dq = np.abs(a[layout.dofs] - pose[layout.dofs]).max()
        if dt < t and da < r and dq < q:
            return j
    return -1


def test_archive_duplicates_match_brute_force(barrett):
    lay = barrett.layout
    rng = np.random.default_rng(0)
    base = rng.normal(size=(40, lay.size)) * np.asarray([0.01] * 3 + [0.0] * (lay.size - 3))
    base[:, lay.rotation] = rng.normal(size=(40, 3)) * 0.1
    arch = planner.StableArchive(lay)
    for p in base[:20]:
        arch.add(p, 0.1, None, None, None)
    # near copies (1 mm, 2 deg, 0.02 rad) of archived poses, and fresh random poses
    near = base[:20] + np.concatenate([rng.normal(size=(20, 3)) * 5e-4,
                                       rng.normal(size=(20, 3)) * 0.02,
                                       rng.normal(size=(20, 4)) * 0.01], axis=1)
    queries = np.concatenate([near, base[20:]])
    got = arch.duplicates(queries)
    ref = [_reference_duplicate(lay, arch.poses, q, arch.thresholds) for q in queries]
    np.testing.assert_array_equal(got, ref)
    assert (got[:20] >= 0).mean() > 0.5 and (got[20:] == -1).any()


def test_select_candidates_keeps_one_per_grasp_lowest_energy_first(barrett):
    lay = barrett.layout
    p0 = np.zeros(lay.size)
    p1 = p0.copy()
    p1[0] = 0.001  # 1 mm away: the same grasp as p0
    p2 = p0.copy()
    p2[0] = 0.02  # 2 cm away: another grasp
    p3 = p0.copy()
    p3[lay.dofs.start] = 0.3  # another finger posture
    poses = np.stack([p0, p1, p2, p3])
    arch = planner.StableArchive(lay)
    sel = planner.select_candidates(poses, np.array([5.0, 4.0, 6.0, np.inf]), arch, 10)
    assert list(sel) == [1, 2]  # p1 beats its twin p0; p3 has no finite energy
    assert list(planner.select_candidates(poses, np.array([5.0, 4.0, 6.0, 7.0]), arch, 1)) == [1]
    arch.add(p2, 0.05, None, None, None, energy=3.0)
    sel = planner.select_candidates(poses, np.array([5.0, 4.0, 6.0, 7.0]), arch, 10)
    assert list(sel) == [1, 3]  # p2 is archived with a lower energy
    sel = planner.select_candidates(poses, np.array([5.0, 4.0, 2.0, 7.0]), arch, 10)
    assert list(sel) == [2, 1, 3]  # ... unless it now comes with a lower one
