"""Configuration-space learning: feature map, perturbations, SVM rounds, k-means particles."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from genusgrasp import collision, cspace
from genusgrasp.objects import load_object, object_arrays

SMALL = cspace.CSpaceConfig(samples_per_round=400, rounds=2, validation_samples=200)


@pytest.fixture(scope="module")
def mug():
    return load_object("mug")


@pytest.fixture(scope="module")
def learned(barrett, mug):
    fns = collision.make_collision(barrett)
    return fns, cspace.learn_cspace(barrett, mug, fns, object_arrays(mug), SMALL, seed=0)


def _fargs(hand, obj):
    return dict(layout=hand.layout, center_of_mass=obj.center_of_mass,
                max_radius=obj.max_radius, dof_lower=hand.dof_lower, dof_upper=hand.dof_upper)


def test_feature_map(barrett, mug):
    lay = barrett.layout
    poses = np.zeros((3, lay.size))
    poses[0, lay.translation] = mug.center_of_mass + [mug.max_radius, 0, 0]
    poses[1, lay.rotation] = [0, 0, np.pi / 2]
    poses[1, lay.dofs] = barrett.dof_lower
    poses[2, lay.dofs] = barrett.dof_upper
    f = cspace.svm_features(poses, **_fargs(barrett, mug))
    assert f.shape == (3, 9 + len(barrett.dof_lower))
    np.testing.assert_allclose(f[0, :3], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(f[0, 3:9], [1, 0, 0, 0, 1, 0], atol=1e-12)  # identity columns
    np.testing.assert_allclose(f[1, 3:9], [0, 1, 0, -1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(f[1, 9:], -1)
    np.testing.assert_allclose(f[2, 9:], 1)
    with pytest.raises(ValueError, match="poses must be"):
        cspace.svm_features(np.zeros((2, 3)), **_fargs(barrett, mug))


def test_perturbations_stay_near_and_in_bounds(barrett, mug):
    lay = barrett.layout
    centre = np.zeros((1, lay.size))
    centre[0, lay.dofs] = barrett.dof_upper  # at the bound: clipping is exercised
    a = cspace.perturb_states(barrett, mug, centre, 500, np.random.default_rng(0), SMALL)
    b = cspace.perturb_states(barrett, mug, centre, 500, np.random.default_rng(0), SMALL)
    np.testing.assert_array_equal(a, b)
    assert np.all(a[:, lay.dofs] <= barrett.dof_upper + 1e-12)
    assert np.all(a[:, lay.dofs] >= barrett.dof_lower - 1e-12)
    sd = a[:, lay.translation].std(axis=0)
    np.testing.assert_allclose(sd, SMALL.translation_sigma * mug.max_radius, rtol=0.15)
    angles = Rotation.from_rotvec(a[:, lay.rotation]).magnitude()
    assert 0.05 < np.median(angles) < 0.4


def test_rounds_and_table_one(learned):
    _, res = learned
    assert [r["round"] for r in res.history] == [1, 2]
    assert [r["samples"] for r in res.history] == [400, 800]
    for row in res.history:
        assert row["support_vectors"] >= row["free_support_vectors"] > 0
        assert 0.5 <= row["accuracy"] <= 1.0 and row["seconds"] > 0
    assert not res.colliding[res.free_support].any()
    assert res.colliding[res.support].any()


def test_later_rounds_refit_on_support_vectors_and_new_samples(barrett, mug, learned):
    fns, res = learned
    first, second = res.history
    assert first["fit_samples"] == 400
    assert second["fit_samples"] == first["support_vectors"] + 400 < second["samples"]
    # the support indices point at the poses the last SVC really holds as support vectors
    np.testing.assert_allclose(res.svc.support_vectors_, res.features(res.poses[res.support]))
    # the paper's refit on every sample: the same samples, all in the last fit
    full = cspace.learn_cspace(barrett, mug, fns, object_arrays(mug),
                               cspace.CSpaceConfig(samples_per_round=400, rounds=2,
                                                   validation_samples=200, svm_refit="all"),
                               seed=0)
    assert [r["fit_samples"] for r in full.history] == [400, 800]
    np.testing.assert_array_equal(full.poses[:400], res.poses[:400])
    # the incremental boundary classifies held-out states as well as the full refit
    assert abs(second["accuracy"] - full.history[1]["accuracy"]) < 0.05
    with pytest.raises(ValueError, match="svm_refit"):
        cspace.CSpaceConfig(svm_refit="some")


def test_particles_are_free_distinct_and_seeded(learned):
    _, res = learned
    p = cspace.initial_particles(res, 32, seed=0)
    q = cspace.initial_particles(res, 32, seed=0)
    np.testing.assert_array_equal(p, q)
    assert p.shape == (32, res.poses.shape[1])
    assert len(np.unique(p, axis=0)) == 32
    idx = [int(np.flatnonzero((res.poses == row).all(axis=1))[0]) for row in p]
    assert not res.colliding[idx].any()
    assert set(idx) <= set(res.free_support.tolist())
    # more particles than free support vectors: topped up with free samples, still free
    many = cspace.initial_particles(res, len(res.free_support) + 10, seed=0)
    idx = [int(np.flatnonzero((res.poses == row).all(axis=1))[0]) for row in many]
    assert not res.colliding[idx].any()


def test_one_class_is_a_clear_error(barrett, mug, monkeypatch):
    monkeypatch.setattr(cspace, "_label", lambda fns, arrays, poses: np.zeros(len(poses), bool))
    cfg = cspace.CSpaceConfig(samples_per_round=50, rounds=1, validation_samples=0)
    with pytest.raises(cspace.CSpaceError, match="too small"):
        cspace.learn_cspace(barrett, mug, object(), object(), cfg)


def test_config_validates():
    with pytest.raises(ValueError, match="explore_fraction"):
        cspace.CSpaceConfig(explore_fraction=1.5)
    with pytest.raises(ValueError, match="rounds"):
        cspace.CSpaceConfig(rounds=0)


def test_sample_states_shell_and_bounds(barrett, mug):
    hand, obj = barrett, mug
    poses = cspace.sample_states(hand, obj, 500, seed=3, shell=(0.1, 0.2), max_tilt=0.5)
    lay = hand.layout
    assert poses.shape == (500, lay.size)
    r = np.linalg.norm(poses[:, lay.translation] - obj.center_of_mass, axis=1)
    assert np.all((r >= 0.1 - 1e-9) & (r <= 0.2 + 1e-9))
    d = poses[:, lay.dofs]
    assert np.all((d >= hand.dof_lower) & (d <= hand.dof_upper))
    z = Rotation.from_rotvec(poses[:, lay.rotation]).as_matrix()[:, :, 2]
    to_obj = obj.center_of_mass - poses[:, lay.translation]
    cos = np.sum(z * to_obj, 1) / np.linalg.norm(to_obj, axis=1)
    assert np.all(cos >= np.cos(0.5) - 1e-6)
    again = cspace.sample_states(hand, obj, 500, seed=3, shell=(0.1, 0.2), max_tilt=0.5)
    np.testing.assert_array_equal(poses, again)
    with pytest.raises(ValueError, match="orientation"):
        cspace.sample_states(hand, obj, 5, seed=0, orientation="sideways")
