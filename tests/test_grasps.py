"""GraspSet files and the jitted nearest-grasp query, against sklearn's NearestNeighbors."""

from __future__ import annotations

import types
import zipfile

import numpy as np
import pytest
from sklearn.neighbors import NearestNeighbors

from genusgrasp.grasps import (
    FORMAT_VERSION,
    GraspFileError,
    GraspSet,
    feature_distance,
    load_grasps,
    metric_features,
)

N_DOFS = 4
N_PADS = 7


def random_set(n: int, seed: int = 0) -> GraspSet:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    rotvec = axis * rng.uniform(0, np.pi, size=(n, 1))
    dof_lower = np.array([0.0, 0.0, 0.0, 0.0])
    dof_upper = np.array([np.pi, 2.44, 2.44, 2.44])
    poses = np.concatenate(
        [rng.uniform(-0.15, 0.15, (n, 3)), rotvec,
         rng.uniform(dof_lower, dof_upper, (n, N_DOFS))], axis=1)
    return GraspSet(
        poses=poses,
        qpos=rng.normal(size=(n, 15)),
        epsilon=rng.uniform(0, 0.3, n),
        contact_points=rng.normal(size=(n, N_PADS, 3)),
        contact_normals=rng.normal(size=(n, N_PADS, 3)),
        contact_mask=rng.uniform(size=(n, N_PADS)) < 0.5,
        contact_geom=rng.integers(-1, 10, (n, N_PADS)),
        settle=rng.uniform(size=(n, 3)),
        pulls_held=rng.integers(-1, 7, n),
        history={"learning": [{"round": 1, "seconds": 1.5}], "optimisation": {"best": [0.1]}},
        metadata={
            "hand": {"name": "barrett", "hash": "h" * 64, "pose_size": 6 + N_DOFS,
                     "dof_lower": dof_lower.tolist(), "dof_upper": dof_upper.tolist()},
            "object": {"name": "mug", "hash": "o" * 64, "scale": 1.0, "max_radius": 0.08},
            "config": {"particles": 200}, "seed": 3,
        },
    )


@pytest.fixture(scope="module")
def grasps() -> GraspSet:
    return random_set(500)


def test_save_load_round_trips_exactly(grasps, tmp_path):
    path = grasps.save(tmp_path / "g.npz")
    loaded = load_grasps(path)
    for name in ("poses", "qpos", "epsilon", "contact_points", "contact_normals", "contact_mask",
                 "contact_geom", "settle", "pulls_held"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(grasps, name))
        assert getattr(loaded, name).dtype == getattr(grasps, name).dtype
    assert loaded.history == grasps.history
    assert loaded.metadata == grasps.metadata
    assert loaded.message == grasps.message


def test_truncated_file_is_refused(grasps, tmp_path):
    path = grasps.save(tmp_path / "g.npz")
    data = path.read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(GraspFileError, match="truncated or corrupted"):
        load_grasps(bad)
    with pytest.raises(GraspFileError, match="does not exist"):
        load_grasps(tmp_path / "missing.npz")


def test_other_format_version_is_refused(grasps, tmp_path):
    path = grasps.save(tmp_path / "g.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["format_version"] = np.asarray(FORMAT_VERSION + 1)
    other = tmp_path / "v2.npz"
    np.savez(other, **arrays)
    with pytest.raises(GraspFileError, match="format version"):
        load_grasps(other)


def test_mismatched_hand_and_object_are_refused(grasps, tmp_path):
    path = grasps.save(tmp_path / "g.npz")
    other_hand = types.SimpleNamespace(name="five_finger", hash="x" * 64)
    other_obj = types.SimpleNamespace(name="mug", hash="y" * 64, scale=2.0)
    with pytest.raises(GraspFileError, match="made for the hand 'barrett'"):
        load_grasps(path, hand=other_hand)
    with pytest.raises(GraspFileError, match="made for the object 'mug'"):
        load_grasps(path, obj=other_obj)
    same_hand = types.SimpleNamespace(name="barrett", hash="h" * 64)
    assert len(load_grasps(path, hand=same_hand)) == len(grasps)


def test_failed_write_leaves_old_file(grasps, tmp_path, monkeypatch):
    path = grasps.save(tmp_path / "g.npz")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError):
        random_set(5, seed=9).save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.npz"]
    assert zipfile.is_zipfile(path)


@pytest.mark.parametrize("n", [37, 500])
def test_nearest_matches_sklearn(n):
    gs = random_set(n, seed=n)
    feats = metric_features(gs.poses, gs.scales)
    queries = random_set(64, seed=100 + n).poses
    k = 5
    nn = NearestNeighbors(n_neighbors=k, algorithm="brute", metric=feature_distance).fit(feats)
    ref_dist, ref_idx = nn.kneighbors(metric_features(queries, gs.scales))
    idx, dist = gs.nearest(queries, k=k)
    assert idx.shape == (64, k)
    np.testing.assert_allclose(dist, ref_dist, atol=2e-4)
    # Indices agree except where two neighbours are tied to float32 precision.
    agree = idx == ref_idx
    tied = np.abs(dist - ref_dist) < 2e-4
    assert np.all(agree | tied)
    assert agree.mean() > 0.98


def test_stored_posture_returns_itself(grasps):
    idx, dist = grasps.nearest(grasps.poses[:50], k=1)
    np.testing.assert_array_equal(idx[:, 0], np.arange(50))
    assert np.all(dist < 1e-3)
    one_idx, one_dist = grasps.nearest(grasps.poses[17])
    assert one_idx.shape == (1,) and one_idx[0] == 17


def test_geodesic_angle_is_the_rotation_angle():
    gs = random_set(1)
    pose = gs.poses[0].copy()
    pose[3:6] = [0.0, 0.0, 0.3]
    other = pose.copy()
    other[3:6] = [0.0, 0.0, 0.3 + 1.2]
    single = gs.replace(poses=pose[None])
    _, dist = single.nearest(other)
    np.testing.assert_allclose(dist[0], 1.2, atol=1e-5)
    # q and -q: a turn by pi - a and by -(pi - a) about the same axis is 2a apart.
    a = 0.1
    pose[3:6] = [np.pi - a, 0.0, 0.0]
    other[3:6] = [-(np.pi - a), 0.0, 0.0]
    _, dist = gs.replace(poses=pose[None]).nearest(other)
    np.testing.assert_allclose(dist[0], 2 * a, atol=1e-5)


def test_bad_queries(grasps):
    with pytest.raises(ValueError, match="10 entries"):
        grasps.nearest(np.zeros(9))
    with pytest.raises(ValueError, match="NaN"):
        grasps.nearest(np.full(10, np.nan))
    with pytest.raises(ValueError, match="k must be"):
        grasps.nearest(np.zeros(10), k=0)
    empty = random_set(0).replace(message="no stable grasp: try more iterations")
    with pytest.raises(ValueError, match="empty.*more iterations"):
        empty.nearest(np.zeros(10))


def test_version_one_files_load_with_unknown_physics(grasps, tmp_path):
    """A version-1 file (no contact_geom, settle, pulls_held) still loads."""
    path = grasps.save(tmp_path / "g.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files
                  if k not in ("contact_geom", "settle", "pulls_held")}
    arrays["format_version"] = np.asarray(1)
    old = tmp_path / "v1.npz"
    np.savez(old, **arrays)
    back = load_grasps(old)
    assert np.all(back.pulls_held == -1) and np.all(np.isnan(back.settle))
    assert back.contact_geom.shape == back.contact_mask.shape
    np.testing.assert_array_equal(back.poses, grasps.poses)


def test_select_slices_every_per_grasp_field(grasps):
    sub = grasps.select([1, 0])
    np.testing.assert_array_equal(sub.poses, grasps.poses[[1, 0]])
    np.testing.assert_array_equal(sub.contact_geom, grasps.contact_geom[[1, 0]])
    assert len(grasps.select(np.zeros(len(grasps), bool))) == 0


def _rewrite(path, tmp_path, name, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update(changes)
    out = tmp_path / name
    np.savez(out, **arrays)
    return out


@pytest.mark.parametrize("change, match", [
    ({"metadata": np.asarray("{}")}, "no hand record"),
    ({"metadata": np.asarray("[1, 2]")}, "metadata is not a JSON object \\(found list\\)"),
    ({"history": np.asarray("3")}, "history is not a JSON object \\(found int\\)"),
    ({"poses": np.asarray(1.5)}, "'poses' must be an"),
    ({"poses": np.zeros((500, 5))}, "'poses' must be an"),
    ({"epsilon": np.zeros(3)}, "'epsilon' must be 500"),
    ({"contact_mask": np.zeros((500, 2), bool)}, "contact arrays"),
    ({"settle": np.zeros((4, 3))}, "'settle' has 4 rows"),
    ({"message": np.zeros(3)}, "'message' must be one string"),
])
def test_damaged_contents_are_refused(grasps, tmp_path, change, match):
    path = grasps.save(tmp_path / "g.npz")
    bad = _rewrite(path, tmp_path, "bad.npz", **change)
    with pytest.raises(GraspFileError, match=match):
        load_grasps(bad)


def test_nan_pose_zero_radius_and_bad_scale_are_refused(grasps, tmp_path):
    import json

    path = grasps.save(tmp_path / "g.npz")
    poses = grasps.poses.copy()
    poses[7, 2] = np.nan
    with pytest.raises(GraspFileError, match=r"NaN or inf values \(grasps \[7\]\)"):
        load_grasps(_rewrite(path, tmp_path, "nan.npz", poses=poses))
    for field, value, match in (("max_radius", 0.0, "max_radius is 0.0"),
                                ("scale", "big", "scale is 'big'")):
        meta = json.loads(json.dumps(grasps.metadata))
        meta["object"][field] = value
        bad = _rewrite(path, tmp_path, f"{field}.npz", metadata=np.asarray(json.dumps(meta)))
        with pytest.raises(GraspFileError, match=match):
            load_grasps(bad)
    meta = json.loads(json.dumps(grasps.metadata))
    meta["hand"]["pose_size"] = 12
    bad = _rewrite(path, tmp_path, "size.npz", metadata=np.asarray(json.dumps(meta)))
    with pytest.raises(GraspFileError, match="hand 'barrett' has 12"):
        load_grasps(bad)


def test_a_text_file_named_npz_is_not_called_pickled(tmp_path):
    fake = tmp_path / "notes.npz"
    fake.write_text("these are my notes\n")
    with pytest.raises(GraspFileError, match="not an .npz archive"):
        load_grasps(fake)


def test_corrupted_files_raise_only_grasp_file_errors(grasps, tmp_path_factory):
    """Property: flipping, cutting or inserting bytes anywhere in a grasp file gives either
    a loadable set or a GraspFileError, never another exception."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    folder = tmp_path_factory.mktemp("fuzz")
    data = random_set(20, seed=4).save(folder / "g.npz").read_bytes()

    @settings(max_examples=80, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(st.tuples(st.sampled_from(["flip", "cut", "insert"]),
                              st.integers(0, len(data) - 1), st.integers(0, 255)),
                    min_size=1, max_size=4))
    def check(edits):
        blob = bytearray(data)
        for kind, at, value in edits:
            at = min(at, len(blob) - 1)
            if kind == "flip":
                blob[at] ^= value or 1
            elif kind == "cut":
                del blob[at:]
                if not blob:
                    blob = bytearray(b"x")
            else:
                blob[at:at] = bytes([value])
        path = folder / "c.npz"
        path.write_bytes(bytes(blob))
        try:
            loaded = load_grasps(path)
        except GraspFileError:
            return
        assert len(loaded) == 20

    check()
