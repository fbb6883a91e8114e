"""genusgrasp batch: manifests, the resumable index, and a local two-worker Ray run with a
broken pair and a worker killed mid-run; the dataset built from it."""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import small_plan
from genusgrasp import batch, cli

# the planner's worker runs this module: its plans have the planner tests' shapes, which
# compile once for both, and the module shares one Ray instance and one batch run
pytestmark = pytest.mark.xdist_group("planner")

TINY = small_plan()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- manifest


def test_manifest_csv_and_json_read_the_same_pairs(tmp_path):
    (tmp_path / "meshes").mkdir()
    csv_path = _write(tmp_path / "m.csv", "object,hand,scale,seed,repair\n"
                      "mug,barrett,,,\n"
                      "meshes/part.stl,five_finger,0.001,7,true\n"
                      "\n"
                      "knot,hands/my.xml,,3,no\n")
    json_path = _write(tmp_path / "m.json", json.dumps({"pairs": [
        {"object": "mug", "hand": "barrett"},
        {"object": "meshes/part.stl", "hand": "five_finger", "scale": 0.001, "seed": 7,
         "repair": True},
        {"object": "knot", "hand": "hands/my.xml", "seed": "3", "repair": "no"}]}))
    pairs = batch.read_manifest(csv_path, seed=5)
    assert pairs == batch.read_manifest(json_path, seed=5)
    assert pairs[0] == batch.Pair("mug", "barrett", None, 5, False)
    # relative paths are the manifest folder's, built-in names stay names
    assert pairs[1] == batch.Pair(str(tmp_path / "meshes" / "part.stl"), "five_finger",
                                  0.001, 7, True)
    assert pairs[2].hand == str(tmp_path / "hands" / "my.xml") and pairs[2].seed == 3
    assert len({p.id for p in pairs}) == 3
    assert pairs[1].stem("ab" * 32) == "part-five_finger-seed7-x0.001-" + "ab" * 5


@pytest.mark.parametrize("name,text,message", [
    ("m.csv", "object\nmug\n", "lacks the column"),
    ("m.csv", "object,hand,colour\nmug,barrett,red\n", "unknown column"),
    ("m.csv", "object,hand,seed\nmug,barrett,x\n", "m.csv row 2: seed 'x' is not an integer"),
    ("m.csv", "object,hand,scale\nmug,barrett,-1\n", "scale must be a positive number"),
    ("m.csv", "object,hand,scale\nmug,barrett,big\n", "scale 'big' is not a number"),
    ("m.csv", "object,hand,repair\nmug,barrett,maybe\n", "repair must be true or false"),
    ("m.csv", "object,hand\nmug,barrett,extra\n", "more values than header columns"),
    ("m.csv", "object,hand\n,barrett\n", "the object is empty"),
    ("m.csv", "object,hand\nmug,barrett\nmug,barrett\n", "row 3 repeats m.csv row 2"),
    ("m.csv", "object,hand\n", "lists no pairs"),
    ("m.json", "{not json", "not valid JSON"),
    ("m.json", '{"rows": []}', "give a JSON list of objects"),
    ("m.json", '[{"object": "mug", "hand": "barrett", "seed": 1.5}]', "not an integer"),
    ("m.txt", "object,hand\nmug,barrett\n", "must be a .csv or .json file"),
])
def test_a_bad_manifest_is_refused_naming_its_row(tmp_path, name, text, message):
    path = _write(tmp_path / name, text)
    with pytest.raises(batch.BatchError, match=message):
        batch.read_manifest(path)


def test_a_missing_manifest_is_refused(tmp_path):
    with pytest.raises(batch.BatchError, match="does not exist"):
        batch.read_manifest(tmp_path / "none.csv")


def test_config_hash_follows_settings_seed_and_file_bytes(tmp_path):
    mesh = tmp_path / "box.stl"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(mesh)
    pair = batch.Pair(str(mesh), "barrett")
    base = batch.config_hash(pair, TINY)
    assert base == batch.config_hash(pair, TINY)
    assert base != batch.config_hash(pair, TINY.replace(particles=17))
    assert base != batch.config_hash(pair._replace(seed=1), TINY)
    assert base != batch.config_hash(pair, TINY, hold_test=True)
    trimesh.creation.box((0.05, 0.05, 0.06)).export(mesh)
    assert base != batch.config_hash(pair, TINY)
    assert batch.config_hash(batch.Pair("mug", "barrett"), TINY) != batch.config_hash(
        batch.Pair("mug", "example"), TINY)


def test_the_index_skips_a_torn_last_row_and_appends_after_it(tmp_path):
    batch._append_row(tmp_path, {"id": "a", "status": "done"})
    with open(tmp_path / batch.INDEX, "a") as fh:
        fh.write('{"id": "b", "stat')  # a run killed while writing
    assert list(batch.read_index(tmp_path)) == ["a"]
    batch._append_row(tmp_path, {"id": "a", "status": "failed"})
    batch._append_row(tmp_path, {"id": "c", "status": "done"})
    rows = batch.read_index(tmp_path)
    assert {k: r["status"] for k, r in rows.items()} == {"a": "failed", "c": "done"}
    assert len((tmp_path / batch.INDEX).read_text().splitlines()) == 4


def test_a_worker_reports_a_bad_mesh_as_one_line(tmp_path):
    row = batch._plan_pair({}, batch.Pair("/nonexistent/part.stl", "barrett"), TINY, False)
    assert row["status"] == "failed" and row["data"] is None
    assert "neither a built-in name" in row["error"] and "\n" not in row["error"]
    assert "traceback" not in row
    folder = tmp_path / "part.stl"  # a folder where the mesh should be: cannot be read
    folder.mkdir()
    row = batch._plan_pair({}, batch.Pair(str(folder), "barrett"), TINY, False)
    assert row["status"] == "failed" and "traceback" not in row
    assert "part.stl" in row["error"] and "\n" not in row["error"]


# --------------------------------------------------------------------------- on Ray


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    """Three small pairs: the built-in mug (two seeds) and a broken mesh file named by a
    path relative to the manifest."""
    root = tmp_path_factory.mktemp("manifest")
    (root / "broken.stl").write_bytes(b"solid broken\n facet normal 0 0 1\n garbage\n")
    return _write(root / "pairs.csv", "object,hand,seed\n"
                  "mug,barrett,0\nbroken.stl,barrett,0\nmug,barrett,1\n")


@pytest.fixture(scope="module")
def local_ray(small_mug_plan):
    """A local Ray instance with 2 CPUs. The mug plan in this process comes first: it
    compiles every stage at the test budget's shapes into the session's persistent cache,
    so the workers load them instead of each compiling them at once on the same two
    cores; the batch's retried pair must reproduce it."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning",
             log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def batch_run(local_ray, manifest, tmp_path_factory):
    """The manifest on two workers, the worker planning the mug with seed 0 killed
    (SIGKILL) two seconds into its first attempt: ``(out_dir, report, killed pid)``."""
    out = tmp_path_factory.mktemp("batch")
    killed = []

    def kill_once(pair, host, pid):
        if pair.object == "mug" and pair.seed == 0 and not killed:
            killed.append(pid)
            threading.Timer(2.0, os.kill, (pid, signal.SIGKILL)).start()

    report = batch.run_batch(batch.read_manifest(manifest), out, TINY, workers=2,
                             progress=False, on_dispatch=kill_once)
    return out, report, killed


def _rows(out: Path) -> dict[str, dict]:
    return {Path(r["pair"]["object"]).name + f"/{r['pair']['seed']}": r
            for r in batch.read_index(out).values()}


def test_the_good_pairs_finish_and_the_broken_one_is_recorded(batch_run):
    from genusgrasp.grasps import load_grasps

    out, report, _ = batch_run
    assert (report.pairs, report.done, report.failed, report.skipped) == (3, 2, 1, 0)
    rows = _rows(out)
    assert {k: r["status"] for k, r in rows.items()} == {
        "mug/0": "done", "mug/1": "done", "broken.stl/0": "failed"}
    broken = rows["broken.stl/0"]
    assert "broken.stl" in broken["error"] and "file" not in broken
    assert report.failures == [{"id": broken["id"], "error": broken["error"]}]
    total = 0
    for key in ("mug/0", "mug/1"):
        row = rows[key]
        grasps = load_grasps(out / row["file"])
        assert len(grasps) == row["grasps"] <= row["candidates"]
        assert grasps.metadata["seed"] == row["pair"]["seed"]
        assert set(row["seconds"]) >= {"total", "compile", "swarm"}
        total += len(grasps)
    assert report.grasps == total > 0
    # the workers shared the three pairs; each reports its compile time and utilisation
    assert len(report.workers) >= 2
    assert sum(w["pairs"] for w in report.workers) == 3
    assert all(0 < w["utilisation"] <= 1 and w["compile_seconds"] > 0
               for w in report.workers)


def test_a_killed_worker_is_retried_and_its_pair_matches_an_in_process_plan(
        batch_run, small_mug_plan):
    """Fault injection: Ray restarts the killed worker, the pair is re-run, and its grasp
    file holds the grasps of the same pair planned in this process."""
    from genusgrasp.grasps import load_grasps

    out, _, killed = batch_run
    rows = _rows(out)
    assert len(killed) == 1
    assert rows["mug/0"]["attempts"] == 2 and rows["mug/1"]["attempts"] == 1
    assert rows["mug/0"]["worker"].split(":")[1] != str(killed[0])
    grasps = load_grasps(out / rows["mug/0"]["file"])
    assert len(grasps) > 0
    np.testing.assert_array_equal(grasps.poses, small_mug_plan.poses)
    np.testing.assert_array_equal(grasps.epsilon, small_mug_plan.epsilon)


def test_a_second_run_does_nothing_and_says_so(batch_run, manifest, capsys):
    out, _, _ = batch_run
    before = (out / batch.INDEX).read_bytes()
    report = batch.run_batch(batch.read_manifest(manifest), out, TINY, progress=False)
    assert (report.done, report.failed, report.skipped) == (0, 0, 3)
    assert report.message.startswith("nothing to do: all 3 pairs are already in")
    assert "1 recorded as failed; --retry-failed re-runs them" in report.message
    assert (out / batch.INDEX).read_bytes() == before


def test_the_command_runs_a_batch_then_has_nothing_to_do(local_ray, manifest, tmp_path,
                                                         capsys):
    one = _write(tmp_path / "one.csv", f"object,hand\n{manifest.parent / 'broken.stl'},barrett\n")
    out = tmp_path / "out"
    assert cli.main(["batch", str(one), "--out", str(out), "--json", "--quiet"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert (report["pairs"], report["done"], report["failed"]) == (1, 0, 1)
    assert "broken.stl" in report["failures"][0]["error"]
    assert cli.main(["batch", str(one), "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith(
        "nothing to do: all 1 pairs are already in")


def test_retry_failed_reruns_only_the_failed_pair(batch_run, manifest):
    out, _, _ = batch_run
    n_rows = len((out / batch.INDEX).read_text().splitlines())
    report = batch.run_batch(batch.read_manifest(manifest), out, TINY, workers=1,
                             retry_failed=True, progress=False)
    assert (report.done, report.failed, report.skipped) == (0, 1, 2)
    assert len((out / batch.INDEX).read_text().splitlines()) == n_rows + 1


def test_a_worker_that_dies_every_time_is_recorded_as_failed(local_ray, tmp_path):
    manifest = _write(tmp_path / "one.csv", "object,hand\nmug,barrett\n")

    def kill(pair, host, pid):
        threading.Timer(1.0, os.kill, (pid, signal.SIGKILL)).start()

    report = batch.run_batch(batch.read_manifest(manifest), tmp_path / "out", TINY,
                             workers=1, retries=1, progress=False, on_dispatch=kill)
    assert (report.done, report.failed) == (0, 1)
    (row,) = batch.read_index(tmp_path / "out").values()
    assert row["attempts"] == 2
    assert "its worker died on all 2 attempts (killed or out of memory)" in row["error"]


def test_the_dataset_is_every_grasp_of_every_done_pair(batch_run, tmp_path):
    pa = pytest.importorskip("pyarrow.parquet")
    out, report, _ = batch_run
    data = batch.load_dataset(out)
    assert len(data.pairs) == 2 and len(data.failed) == 1
    assert len(data.epsilon) == report.grasps
    assert data.poses.shape == (report.grasps, 10) and np.isfinite(data.poses).all()
    for i, row in enumerate(data.pairs):
        from genusgrasp.grasps import load_grasps

        grasps = load_grasps(out / row["file"])
        np.testing.assert_array_equal(data.poses[data.pair == i], grasps.poses)
        np.testing.assert_array_equal(data.contact_mask[data.pair == i], grasps.contact_mask)
    npz = batch.export_dataset(data, tmp_path / "all.npz")
    with np.load(npz, allow_pickle=False) as f:
        np.testing.assert_array_equal(f["poses"], data.poses)
        assert list(f["object"][:1]) == [data.pairs[0]["pair"]["object"]]
        assert len(json.loads(str(f["pairs"]))) == 2
    table = pa.read_table(batch.export_dataset(data, tmp_path / "all.parquet"))
    assert table.num_rows == report.grasps
    np.testing.assert_allclose(np.array(table["pose"].to_pylist()), data.poses)
    first = int(np.argmax(data.contact_mask.sum(1)))
    assert len(table["contact_points"][first].as_py()) == data.contact_mask[first].sum()


def test_the_dataset_command_prints_and_exports(batch_run, tmp_path, capsys):
    out, report, _ = batch_run
    assert cli.main(["dataset", str(out), "--out", str(tmp_path / "d.npz")]) == 0
    text = capsys.readouterr().out
    assert f"{report.grasps} grasps in 2 pairs; 1 pairs failed" in text
    assert "failed: " in text and "broken.stl" in text
    assert (tmp_path / "d.npz").is_file()
    assert cli.main(["dataset", str(out), "--json"]) == 0
    parsed = json.loads(capsys.readouterr().out)
    assert parsed["grasps"] == report.grasps and len(parsed["pairs"]) == 2


@pytest.mark.parametrize("argv,message", [
    (["dataset", "{tmp}"], "holds no index.jsonl"),
    (["dataset", "{tmp}/x", "--out", "{tmp}/d.csv"], "must end in .npz or .parquet"),
    (["batch", "{tmp}/none.csv", "--out", "{tmp}/o"], "does not exist"),
    (["batch", "{manifest}", "--out", "{manifest}"], "is a file; give a folder"),
    (["batch", "{manifest}", "--out", "{tmp}/a/b"], "does not exist; create it first"),
    (["batch", "{manifest}", "--out", "{tmp}/o", "--retries", "-1"], "--retries must be"),
    (["batch", "{manifest}", "--out", "{tmp}/o", "--particles", "0"], "--particles must"),
])
def test_batch_and_dataset_refuse_bad_input(tmp_path, capsys, argv, message):
    manifest = _write(tmp_path / "m.csv", "object,hand\nmug,barrett\n")
    argv = [a.format(tmp=tmp_path, manifest=manifest) for a in argv]
    assert cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
