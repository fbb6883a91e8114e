"""PSO on toy problems: vmapped swarm vs per-particle loop, obstacle kept out, best monotone."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genusgrasp import pso

D = 4
RADIUS = 1.0
TARGET = jnp.array([0.3, 0.0, 0.0, 0.0], jnp.float32)  # inside the obstacle: swarm must stop at it


def toy_energy(x, w):
    """Shifted sphere with a NaN hole (tests the NaN -> +inf rule)."""
    e = w * jnp.sum((x - TARGET) ** 2)
    return jnp.where(x[1] > 2.5, jnp.nan, e)


def sphere_first_contact(x0, x1, args=None):
    """Largest t in [0, 1] with |x0 + t (x1 - x0)| >= RADIUS along the whole segment."""
    d = x1 - x0
    a = jnp.maximum(jnp.dot(d, d), 1e-20)
    b = 2.0 * jnp.dot(x0, d)
    c = jnp.dot(x0, x0) - RADIUS**2
    disc = b * b - 4 * a * c
    t_hit = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / (2 * a)
    hits = (disc > 0) & (t_hit >= 0.0) & (t_hit <= 1.0)
    t = jnp.where(hits, jnp.maximum(t_hit - 1e-4, 0.0), 1.0)
    # already on / just inside the surface (round-off): only moves that leave are allowed
    return jnp.where(c <= 0.0, jnp.where(b > 0.0, 1.0, 0.0), t)


@pytest.fixture(scope="module")
def setup():
    params = pso.make_params(-3 * np.ones(D), 3 * np.ones(D), args=jnp.float32(1.0))
    swarm = pso.make_swarm(toy_energy, sphere_first_contact)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(16, D))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    particles = (dirs * rng.uniform(1.2, 2.8, size=(16, 1))).astype(np.float32)
    return swarm, params, particles


def test_a_batched_clamp_gives_the_same_swarm(setup):
    """``make_swarm(clamp_batch=...)`` (propose, clamp the whole swarm at once, finish)
    moves every particle as the vmapped per-particle update does."""
    swarm, params, particles = setup
    batched = pso.make_swarm(toy_energy, sphere_first_contact,
                             jax.vmap(sphere_first_contact, in_axes=(0, 0, None)))
    key, init_key = jax.random.PRNGKey(3), jax.random.PRNGKey(4)
    runs = []
    for sw in (swarm, batched):
        state = sw.init(init_key, particles, params)
        state, metrics = pso.run(sw, key, state, params, 12, chunk=4)
        runs.append((np.asarray(state.positions), np.asarray(state.best_energies),
                     np.asarray(metrics["clamped"])))
    assert runs[0][2].max() > 0  # the sphere cut some moves
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)


def test_constants_are_clerc_kennedy():
    phi = pso.C1 + pso.C2
    chi = 2.0 / abs(2.0 - phi - np.sqrt(phi**2 - 4 * phi))
    assert abs(chi - pso.CHI) < 1e-4


def test_vmap_matches_loop_reference(setup):
    swarm, params, particles = setup
    key, init_key = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    state = swarm.init(init_key, particles, params)
    state, _ = pso.run(swarm, key, state, params, 10, chunk=4)
    ref = pso.run_loop(swarm, key, init_key, particles, params, 10)
    np.testing.assert_allclose(np.asarray(state.positions), ref.positions, atol=1e-5)
    np.testing.assert_allclose(np.asarray(state.best_energies), ref.best_energies, rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.global_position), ref.global_position, atol=1e-5)


def test_chunking_does_not_change_result(setup):
    swarm, params, particles = setup
    key = jax.random.PRNGKey(3)
    s0 = swarm.init(key, particles, params)
    a, _ = pso.run(swarm, key, s0, params, 12, chunk=12)
    b, _ = pso.run(swarm, key, s0, params, 12, chunk=5)
    np.testing.assert_array_equal(np.asarray(a.positions), np.asarray(b.positions))


def test_a_shorter_last_chunk_compiles_no_second_scan(setup):
    """16 iterations in chunks of 7 run 7, 7 and 2 steps, all on one compiled scan of 7: the
    skipped steps change nothing and their metrics are dropped."""
    swarm, params, particles = setup
    key = jax.random.PRNGKey(5)
    s0 = swarm.init(key, particles, params)
    before = swarm.scan._cache_size()
    seen = []
    a, m = pso.run(swarm, key, s0, params, 16, chunk=7,
                   callback=lambda s, mm: seen.append(len(mm["global_energy"])))
    assert swarm.scan._cache_size() == before + 1
    assert seen == [7, 7, 2] and m["global_energy"].shape == (16,)
    assert int(a.iteration) == 16
    b, ref = pso.run(swarm, key, s0, params, 16, chunk=16)
    np.testing.assert_array_equal(np.asarray(a.positions), np.asarray(b.positions))
    np.testing.assert_array_equal(m["global_energy"], ref["global_energy"])


def test_never_enters_obstacle_and_best_monotone(setup):
    swarm, params, particles = setup
    key = jax.random.PRNGKey(4)
    state = swarm.init(key, particles, params)
    seen = []

    def check(s, metrics):
        norms = np.linalg.norm(np.asarray(s.positions), axis=1)
        assert np.all(norms >= RADIUS - 1e-4), norms.min()  # float32 round-off
        seen.append(metrics["global_energy"])

    state, metrics = pso.run(swarm, key, state, params, 60, chunk=1, callback=check)
    g = metrics["global_energy"]
    assert np.all(np.diff(g) <= 0)
    assert np.all(np.isfinite(g))
    assert np.all(np.asarray(state.best_energies) <= np.asarray(state.energies) + 0)
    lo, hi = np.asarray(params.lower), np.asarray(params.upper)
    assert np.all((np.asarray(state.positions) >= lo) & (np.asarray(state.positions) <= hi))
    # the constrained optimum is the obstacle point nearest TARGET: (1, 0, 0, 0), energy 0.49
    assert float(state.global_energy) < 0.49 + 0.05
    assert metrics["clamped"].max() > 0  # the obstacle really was hit


def test_nan_energy_never_becomes_best():
    def nan_energy(x, _):
        return jnp.where(x[0] > 0, jnp.nan, -x[0])

    params = pso.make_params(-np.ones(2), np.ones(2))
    swarm = pso.make_swarm(nan_energy)
    parts = np.array([[0.5, 0.0], [-0.5, 0.0], [0.9, 0.1], [-0.1, 0.2]], np.float32)
    key = jax.random.PRNGKey(0)
    state = swarm.init(key, parts, params)
    assert np.isinf(np.asarray(state.energies)[[0, 2]]).all()
    state, m = pso.run(swarm, key, state, params, 20, chunk=10)
    assert np.isfinite(float(state.global_energy))
    assert float(state.global_position[0]) <= 0
    assert not np.isnan(np.asarray(state.best_energies)).any()


def test_make_params_validates():
    with pytest.raises(ValueError, match="upper >= lower"):
        pso.make_params([1.0], [0.0])
    with pytest.raises(ValueError, match="vmax"):
        pso.make_params([-np.inf], [np.inf])
    p = pso.make_params([-np.inf, 0.0], [np.inf, 1.0], vmax=[0.1, 0.2])
    assert p.vmax.shape == (2,)


def test_trajectory_reports_every_iterations_particles(setup):
    swarm, params, particles = setup
    key = jax.random.PRNGKey(3)
    state = swarm.init(key, particles[:8], params)
    seen = []
    out, metrics = pso.run(swarm, key, state, params, 6, chunk=4, trajectory=True,
                           callback=lambda s, m: seen.append((np.asarray(s.positions), m)))
    assert [m["positions"].shape for _, m in seen] == [(4, 8, D), (2, 8, D)]
    for s_pos, m in seen:  # the last iteration of a chunk is the state handed back
        np.testing.assert_array_equal(m["positions"][-1], s_pos)
        assert m["energies"].shape == m["positions"].shape[:2]
    plain, _ = pso.run(swarm, key, state, params, 6, chunk=4)
    np.testing.assert_array_equal(np.asarray(plain.positions), np.asarray(out.positions))
    assert "positions" not in metrics and metrics["global_energy"].shape == (6,)
