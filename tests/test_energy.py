"""Eq. (1): hand-computed terms, the epsilon floor, and the energy of real hand states."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genusgrasp import energy, quality

DIRS = jnp.asarray(quality.wrench_directions(256, 0))
COM = jnp.zeros(3, jnp.float32)
# one compilation per shape (an eager call compiles op by op, seconds each)
_from_frames = jax.jit(energy.energy_terms_from_frames,
                       static_argnames=("friction", "n_edges", "refine_starts", "refine_steps",
                                        "max_contacts"))


def _terms(pad_pos, pad_normal, closest, surf_normal, mask, params=None):
    pad_pos, pad_normal, closest, surf_normal = (
        jnp.asarray(a, jnp.float32) for a in (pad_pos, pad_normal, closest, surf_normal))
    return _from_frames(
        pad_pos, pad_normal, closest, surf_normal, closest, -surf_normal,
        jnp.asarray(mask), COM, jnp.float32(0.05), DIRS,
        params if params is not None else energy.default_params())


def test_default_weights_are_the_papers():
    p = energy.default_params()
    assert float(p.w_distance) == pytest.approx(0.02)
    assert float(p.w_alignment) == 1.0 and float(p.w_quality) == 20.0
    assert float(p.epsilon_floor) == pytest.approx(1e-4)


def test_hand_computed_terms_without_contact():
    # pad 1: 10 mm above the surface, facing it; pad 2: 4 mm away, facing away
    pads = [[0, 0, 0.06], [0, 0, -0.054]]
    normals = [[0, 0, -1.0], [0, 0, -1.0]]
    closest = [[0, 0, 0.05], [0, 0, -0.05]]
    surf = [[0, 0, 1.0], [0, 0, -1.0]]
    t = _terms(pads, normals, closest, surf, [False, False])
    assert float(t.distance) == pytest.approx(0.02 * (10 + 4), rel=1e-4)
    assert float(t.alignment) == pytest.approx(0.0 + 2.0, abs=1e-5)
    # no contact: epsilon estimate -inf, clipped to the floor -> 20 log(1e4), plus the
    # graded term's full shortfall of 2 / closure_scale 0.1 -> + 20 * 20
    assert float(t.quality) == pytest.approx(20 * np.log(1e4) + 400.0, rel=1e-5)
    assert float(t.total) == pytest.approx(0.28 + 2.0 + 20 * np.log(1e4) + 400.0, rel=1e-5)
    assert int(t.n_contacts) == 0


def test_alignment_on_the_surface_uses_the_normal():
    # pad exactly on the surface: (c - p) undefined, inward surface normal used instead
    t = _terms([[0, 0, 0.05]], [[0, 0, -1.0]], [[0, 0, 0.05]], [[0, 0, 1.0]], [True])
    assert float(t.alignment) == pytest.approx(0.0, abs=1e-6)
    assert np.isfinite(float(t.total))


def test_quality_term_matches_estimate_with_force_closure():
    # six pads on a sphere of radius 5 cm along +-x, +-y, +-z, touching and facing it
    r = 0.05
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    closest = axes * r
    pads = axes * (r + 0.0005)
    t = _terms(pads, -axes, closest, axes, [True] * 6)
    eps = quality.epsilon_estimate(jnp.asarray(closest, jnp.float32),
                                   jnp.asarray(-axes, jnp.float32), jnp.ones(6, bool), COM,
                                   jnp.float32(0.05), DIRS)
    assert float(eps) > 1e-4
    assert float(t.quality) == pytest.approx(-20 * np.log(float(t.epsilon)), rel=1e-5)
    # same estimate (up to ties in this symmetric set-up, which the refinement may break
    # differently)
    assert float(t.epsilon) == pytest.approx(float(eps), rel=0.05)
    assert float(t.distance) == pytest.approx(0.02 * 6 * 0.5, rel=1e-3)
    assert float(t.alignment) == pytest.approx(0.0, abs=1e-5)
    exact, fc = quality.epsilon_exact(closest, -axes, np.zeros(3), 0.05)
    assert fc and float(t.epsilon) >= exact - 1e-5  # the estimate is an upper bound


def test_weights_are_vmappable():
    pads = [[0, 0, 0.06]]
    batch = energy.EnergyParams(jnp.array([0.0, 0.02, 0.04]), jnp.ones(3), jnp.full(3, 20.0),
                                jnp.full(3, 1e-4), jnp.full(3, 0.1))
    f = jax.vmap(lambda p: _terms(pads, [[0, 0, -1.0]], [[0, 0, 0.05]], [[0, 0, 1.0]], [False],
                                  p).distance)
    np.testing.assert_allclose(np.asarray(f(batch)), [0.0, 0.2, 0.4], rtol=1e-5)


def test_bad_weights_rejected():
    with pytest.raises(ValueError, match="w_distance"):
        energy.default_params(w_distance=-1.0)
    with pytest.raises(ValueError, match="epsilon_floor"):
        energy.default_params(epsilon_floor=0.0)
    with pytest.raises(ValueError, match="closure_scale"):
        energy.default_params(closure_scale=0.0)


def test_quality_term_is_graded_outside_force_closure():
    """No contact > one contact > two antipodal contacts (no closure yet, but nearer) > six
    contacts in force closure: the swarm has a slope to climb, not a plateau."""
    r = 0.05
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    quality_of = []
    for used in ([], [0], [0, 3], [0, 1, 2, 3, 4, 5]):
        mask = np.zeros(6, bool)
        mask[used] = True
        t = _terms(axes * (r + 0.0005), -axes, axes * r, axes, mask)
        quality_of.append(float(t.quality))
    assert quality_of[0] > quality_of[1] > quality_of[2] > quality_of[3]
    assert quality_of[2] > 20 * np.log(1e4)  # still outside force closure
    assert quality_of[3] < 20 * np.log(1e4)  # closure: below the floor's term


@pytest.fixture(scope="module")
def barrett_mug():
    hands = pytest.importorskip("genusgrasp.hands")
    objects = pytest.importorskip("genusgrasp.objects")
    return hands.load_hand("barrett"), objects.load_object("mug")


def test_energy_of_hand_states(barrett_mug):
    hand, obj = barrett_mug
    from genusgrasp import hands, objects

    en = energy.make_energy(hand)
    arrays = objects.object_arrays(obj)
    params = energy.default_params()
    com = np.asarray(obj.center_of_mass)
    lay = hand.layout
    pose = np.zeros(lay.size, np.float32)
    far = pose.copy()
    far[lay.translation] = com + [0.0, 0.0, -1.0]
    near = pose.copy()
    near[lay.translation] = com + [0.0, 0.0, -0.15]
    batch = jnp.asarray(np.stack([far, near]))
    e_far, e_near = np.asarray(
        jax.jit(jax.vmap(en.energy, in_axes=(None, 0, None)))(arrays, batch, params))
    assert np.isfinite(e_far) and np.isfinite(e_near)
    assert e_near < e_far  # closer pads cost less (the distance term dominates)
    t = jax.jit(en.terms)(arrays, jnp.asarray(far), params)
    np.testing.assert_allclose(float(t.total), e_far, rtol=1e-5)
    frames = jax.jit(hands.make_kinematics(hand))(jnp.asarray(far))
    d = np.asarray(jax.jit(objects.sdf)(obj.field, frames.pad_pos))
    np.testing.assert_allclose(np.asarray(t.pad_distance), np.abs(d), rtol=0.02, atol=2e-3)
    with pytest.raises(ValueError, match="shape"):
        en.energy(arrays, jnp.zeros(lay.size + 1), params)


def test_max_contacts_keeps_the_estimate_when_fewer_pads_touch():
    """With at most ``max_contacts`` pads in contact the estimate is the full one; with
    more it uses the nearest and is never above the full estimate (a subset's hull)."""
    rng = np.random.default_rng(5)
    n = 12
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    surf = d * 0.05
    gap = rng.uniform(0.0, 0.004, n)
    pads = surf + d * gap[:, None]
    args = (jnp.asarray(pads, jnp.float32), jnp.asarray(-d, jnp.float32),
            jnp.asarray(surf, jnp.float32), jnp.asarray(d, jnp.float32),
            jnp.asarray(surf, jnp.float32), jnp.asarray(-d, jnp.float32))
    params = energy.default_params()
    for touching, cap in ((6, 8), (12, 8)):
        mask = jnp.asarray(np.arange(n) < touching)
        # fixed directions (no refinement, as in the planner): the subset's support
        # function is below the full one in every direction
        full = _from_frames(*args, mask, COM, jnp.float32(0.05), DIRS, params,
                            refine_steps=0)
        capped = _from_frames(*args, mask, COM, jnp.float32(0.05), DIRS, params,
                              refine_steps=0, max_contacts=cap)
        if touching <= cap:
            assert float(capped.epsilon) == pytest.approx(float(full.epsilon), abs=1e-6)
        else:
            assert float(capped.epsilon) <= float(full.epsilon) + 1e-6
        assert float(full.epsilon) > 0  # contacts all round a sphere: force closure


def test_batched_energy_equals_the_vmapped_energy(barrett_mug):
    """``energy_batch`` (the estimate only where a state has contacts, 64 at a time) gives
    the vmapped energy to float32 rounding on 256 states near the mug (most with contacts,
    some without) and 64 far from it (none): a state without contacts has the estimate
    ``-inf``, and its quality term (+584) would show any slip."""
    hand, obj = barrett_mug
    from genusgrasp import objects
    from genusgrasp.cspace import sample_states

    en = energy.make_energy(hand)
    arrays = objects.object_arrays(obj)
    params = energy.default_params()
    near = sample_states(hand, obj, 256, seed=5, near_surface=True,
                         surface_offset=(-0.004, 0.02))
    far = sample_states(hand, obj, 64, seed=6)
    x = jnp.asarray(np.concatenate([near, far]), jnp.float32)
    terms = jax.jit(jax.vmap(en.terms, in_axes=(None, 0, None)))(arrays, x, params)
    has = np.asarray(terms.n_contacts) > 0
    assert 0.3 < has[:256].mean() < 1.0 and has[256:].mean() < 0.5
    assert np.isneginf(np.asarray(terms.epsilon)[~has]).all()
    got = np.asarray(jax.jit(en.energy_batch)(arrays, x, params))
    np.testing.assert_allclose(got, np.asarray(terms.total), rtol=1e-6)
