"""The ``genusgrasp`` command: every sub-command on a tiny input, and its user errors."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from PIL import Image

from conftest import CLI_WITH_SIGINT, torn_sphere
from genusgrasp.cli import main


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def grasp_file(ring_grasp_set, tmp_path_factory):
    return ring_grasp_set.save(tmp_path_factory.mktemp("cli") / "ring.npz")


@pytest.fixture(scope="module")
def empty_file(ring_grasp_set, tmp_path_factory):
    empty = ring_grasp_set.select([]).replace(
        message="no stable grasp found: raise --iterations")
    return empty.save(tmp_path_factory.mktemp("cli") / "empty.npz")


def test_objects_and_hands_listings(capsys):
    code, out, _ = run(capsys, "objects", "--json")
    assert code == 0
    rows = {r["name"]: r for r in json.loads(out)}
    assert rows["mug"]["genus"] == 1 and rows["olympic_logo"]["genus"] == 9
    assert all(0.08 <= r["extent_m"] <= 0.20 for r in rows.values())
    code, out, _ = run(capsys, "objects")
    assert code == 0 and "porous_sphere" in out and "genus" in out
    code, out, _ = run(capsys, "hands", "--json")
    hands = {r["name"]: r for r in json.loads(out)}
    assert hands["barrett"]["dofs"] == 4 and hands["five_finger"]["dofs"] >= 16


def test_query(capsys, grasp_file, ring_grasp_set):
    pose = ring_grasp_set.poses[1]
    code, out, _ = run(capsys, "query", grasp_file, "--posture", json.dumps(pose.tolist()),
                       "--json")
    assert code == 0
    result = json.loads(out)
    assert result["neighbours"][0]["index"] == 1
    assert result["latency_ms"] > 0
    code, out, _ = run(capsys, "query", grasp_file, "--posture", "random", "--k", "2")
    assert code == 0 and "latency" in out


def test_show_writes_a_picture(capsys, grasp_file, tmp_path):
    out_png = tmp_path / "grasp.png"
    code, _, _ = run(capsys, "show", grasp_file, "--index", "0", "--out", out_png,
                     "--width", "320", "--height", "240")
    assert code == 0
    image = np.asarray(Image.open(out_png))
    assert image.shape == (240, 320, 3)
    assert image.std() > 10  # not blank
    grid = tmp_path / "grid.png"
    code, _, _ = run(capsys, "show", grasp_file, "--best", "2", "--out", grid,
                     "--width", "160", "--height", "120")
    assert code == 0 and np.asarray(Image.open(grid)).shape == (120, 320, 3)


def test_export_loads_and_steps(capsys, grasp_file, tmp_path):
    scene = tmp_path / "scene.xml"
    code, _, _ = run(capsys, "export", grasp_file, "--index", "1", "--out", scene)
    assert code == 0
    model = mujoco.MjModel.from_xml_path(str(scene))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))


def test_validate_writes_results_back(capsys, grasp_file, tmp_path):
    from genusgrasp.grasps import load_grasps

    copy = tmp_path / "copy.npz"
    copy.write_bytes(grasp_file.read_bytes())
    code, out, _ = run(capsys, "validate", copy, "--json", "--write", "--quiet")
    assert code == 0
    report = json.loads(out)
    assert report["summary"]["grasps"] == 2
    assert report["grasps"][0]["held"]
    assert load_grasps(copy).history["validation"]["summary"] == report["summary"]


@pytest.mark.parametrize("argv, message", [
    (["plan", "--object", "teapot", "--hand", "barrett", "--out", "x.npz"], "mug"),
    (["plan", "--object", "mug", "--hand", "robotiq", "--out", "x.npz"], "barrett"),
    (["query", "missing.npz", "--posture", "random"], "does not exist"),
])
def test_user_errors_are_one_line(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_errors_on_grasp_files(capsys, grasp_file, empty_file, tmp_path):
    code, _, err = run(capsys, "query", grasp_file, "--posture", "[1, 2, 3]")
    assert code == 2 and "10 entries" in err
    code, _, err = run(capsys, "show", grasp_file, "--index", "5", "--out", tmp_path / "a.png")
    assert code == 2 and "out of range" in err
    code, _, err = run(capsys, "export", grasp_file, "--index", "-1", "--out",
                       tmp_path / "a.xml")
    assert code == 2 and "out of range" in err
    for argv in (["query", empty_file, "--posture", "random"],
                 ["show", empty_file, "--out", tmp_path / "b.png"],
                 ["export", empty_file, "--index", "0", "--out", tmp_path / "b.xml"]):
        code, _, err = run(capsys, *argv)
        assert code == 2 and "no stable grasps" in err and "iterations" in err
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(grasp_file.read_bytes()[:200])
    code, _, err = run(capsys, "query", truncated, "--posture", "random")
    assert code == 2 and "truncated" in err
    assert not (tmp_path / "a.png").exists() and not (tmp_path / "b.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["--out", "{tmp}/x.txt"], "must end in .npz"),
    (["--out", "{tmp}/x.npz/"], "ends with a slash"),
    (["--out", "{tmp}"], "must end in .npz"),
    (["--out", "{tmp}/folder.npz"], "is a folder"),
    (["--out", "{tmp}/missing/x.npz"], "does not exist; create it first"),
    (["--out", "{tmp}/x.npz", "--samples", "1"], "--samples must be at least 2"),
    (["--out", "{tmp}/x.npz", "--rounds", "0"], "--rounds must be at least 1"),
    (["--out", "{tmp}/x.npz", "--particles", "0"], "--particles must be at least 1"),
    (["--out", "{tmp}/x.npz", "--workers", "-5"], "--workers must be at least 1"),
    (["--out", "{tmp}/x.npz", "--iterations", "-1"], "--iterations must be >= 0"),
    (["--out", "{tmp}/x.npz", "--refine", "-1"], "--refine must be >= 0"),
    (["--out", "{tmp}/x.npz", "--polish", "-1"], "--polish must be >= 0"),
    (["--out", "{tmp}/x.npz", "--scale", "-1"], "--scale must be a positive number"),
    (["--out", "{tmp}/x.npz", "--scale", "nan"], "--scale must be a positive number"),
])
def test_plan_flags_are_checked_before_any_work(capsys, tmp_path, monkeypatch, argv, message):
    import genusgrasp.cli as cli

    (tmp_path / "folder.npz").mkdir()

    def no_work(*args, **kwargs):
        raise AssertionError("work started before the flags were checked")

    monkeypatch.setattr(cli, "_load_pair", no_work)
    argv = [a.format(tmp=tmp_path) for a in argv]
    code, _, err = run(capsys, "plan", "--object", "mug", "--hand", "barrett", *argv)
    assert code == 2, err
    assert message in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.npz"]


def test_output_flags_of_the_other_commands(capsys, grasp_file, tmp_path):
    cases = [
        (["show", grasp_file, "--out", tmp_path / "a.jpg"], "must end in .png"),
        (["show", grasp_file, "--best", "-3", "--out", tmp_path / "a.png"],
         "--best must be at least 1"),
        (["show", grasp_file, "--width", "100000", "--out", tmp_path / "a.png"],
         "--width must be at most 8192"),
        (["export", grasp_file, "--index", "0", "--out", tmp_path / "a.txt"],
         "must end in .xml"),
        (["render-hand", "barrett", "--out", tmp_path / "h.jpg"], "must end in .png"),
        (["render-hand", "barrett", "--closure", "2", "--out", tmp_path / "h.png"],
         "--closure must be between 0 and 1"),
        (["validate", grasp_file, "--workers", "0"], "--workers must be at least 1"),
        (["demo", "--out-dir", tmp_path / "missing" / "deeper"], "does not exist"),
        (["query", grasp_file, "--posture", '{"a": 1}'], "--posture must be a JSON list"),
        (["query", grasp_file, "--posture", json.dumps([float("nan")] * 10)],
         "NaN or inf"),
        (["query", grasp_file, "--posture", json.dumps([[0.0] * 5] * 2)], "shape (2, 5)"),
    ]
    for argv, message in cases:
        code, _, err = run(capsys, *argv)
        assert code == 2, (argv, err)
        assert message in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert list(tmp_path.iterdir()) == []


def test_a_batch_of_postures_answers_every_one(capsys, grasp_file, ring_grasp_set):
    poses = ring_grasp_set.poses[[1, 0, 1]]
    code, out, _ = run(capsys, "query", grasp_file, "--posture", json.dumps(poses.tolist()),
                       "--json")
    assert code == 0
    result = json.loads(out)
    assert result["queries"] == 3
    assert [(r["query"], r["index"]) for r in result["neighbours"]] == [(0, 1), (1, 0), (2, 1)]


def test_interrupt_and_os_errors_are_one_line(capsys, grasp_file, tmp_path, monkeypatch):
    import genusgrasp.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    def denied(args):
        raise PermissionError(13, "Permission denied", str(tmp_path / "x.png"))

    def no_memory(args):
        raise MemoryError

    for fn, code_expected, message in ((interrupted, 130, "interrupted"),
                                       (denied, 2, "Permission denied"),
                                       (no_memory, 2, "out of memory")):
        monkeypatch.setattr(cli, "cmd_objects", fn)
        code, _, err = run(capsys, "objects")
        assert code == code_expected and message in err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_bug_is_not_reported_as_a_user_error(capsys, monkeypatch):
    import genusgrasp.cli as cli

    def bug(args):
        raise ValueError("internal shape mismatch")

    monkeypatch.setattr(cli, "cmd_objects", bug)
    with pytest.raises(ValueError, match="internal"):
        main(["objects"])


def test_plan_takes_a_scan_only_with_repair(capsys, tmp_path, monkeypatch, ring_grasp_set):
    """A scanned-style mesh (open, holes) is refused with a message naming --repair; with
    --repair it is rebuilt and handed to the planner as one watertight solid. (The planner
    itself is replaced here: planning any watertight mesh is tested in test_planner.)"""
    import genusgrasp.planner as planner

    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path / "cache"))
    scan = tmp_path / "scan.ply"
    torn_sphere().export(scan)
    out = tmp_path / "scan.npz"
    code, _, err = run(capsys, "plan", "--object", scan, "--hand", "barrett", "--out", out)
    assert code == 2 and "--repair" in err and not out.exists()
    seen = {}

    def plan(hand, obj, config, **kwargs):
        seen["obj"] = obj
        return ring_grasp_set

    monkeypatch.setattr(planner, "plan", plan)
    code, _, err = run(capsys, "plan", "--object", scan, "--hand", "barrett", "--out", out,
                       "--repair", "--resolution", "0.005", "--quiet")
    assert code == 0, err
    obj = seen["obj"]
    assert obj.repaired and obj.mesh.is_watertight and obj.genus == 0
    assert obj.path == str(scan)


def test_a_stale_grasp_file_is_refused_before_any_field_build(capsys, ring_grasp_set, tmp_path,
                                                            monkeypatch):
    import trimesh

    import genusgrasp.objects as objects

    mesh_path = tmp_path / "ring.obj"
    trimesh.creation.torus(0.05, 0.012).export(mesh_path)  # another ring at the same path
    meta = {**ring_grasp_set.metadata,
            "object": {**ring_grasp_set.metadata["object"], "path": str(mesh_path)}}
    stale = ring_grasp_set.replace(metadata=meta).save(tmp_path / "stale.npz")

    def no_field(*args, **kwargs):
        raise AssertionError("the field was built before the hash was checked")

    monkeypatch.setattr(objects, "build_field", no_field)
    code, _, err = run(capsys, "show", stale, "--out", tmp_path / "s.png")
    assert code == 2 and "now holds another mesh" in err
    assert not (tmp_path / "s.png").exists()


def test_ctrl_c_during_plan_is_one_line_and_writes_nothing(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "g.npz"
    out.write_bytes(b"old result")
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI_WITH_SIGINT, "plan",
         "--object", "mug", "--hand", "barrett", "--out", str(out), "--samples", "400",
         "--rounds", "1", "--particles", "8", "--iterations", "10", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(8.0)  # loading the mug and the hand, compiling the first stages
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=240)
    # promptly, even from inside an XLA compilation (cli.INTERRUPT_GRACE_S)
    assert time.monotonic() - t0 < 30.0, err
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if line.strip()]) == 1, err
    assert out.read_bytes() == b"old result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.npz"]


_SIGINT_IN_GC_CALLBACK = """
import gc, signal, time
from genusgrasp import cli
signal.signal(signal.SIGINT, cli._on_sigint)
fired = []
def callback(phase, info):  # Ctrl-C arriving while the collector runs a callback
    if phase == "start" and not fired:
        fired.append(1)
        signal.raise_signal(signal.SIGINT)
        sum(range(1000))  # the Python handler runs here, inside the callback
gc.callbacks.append(callback)
try:
    gc.collect()
    time.sleep(10)
    print("not interrupted")
except KeyboardInterrupt:
    print("interrupted")
"""


def test_ctrl_c_inside_a_gc_callback_still_interrupts_and_prints_nothing():
    """With Python's own handler, this prints "Exception ignored in: <function callback"
    and a traceback, and the program runs on."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _SIGINT_IN_GC_CALLBACK],
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.strip() == "interrupted", proc.stdout + proc.stderr
    assert "Exception ignored" not in proc.stderr and "Traceback" not in proc.stderr


def test_an_object_the_hand_cannot_reach_is_refused_before_planning(capsys, tmp_path,
                                                                   monkeypatch):
    import genusgrasp.planner as planner

    monkeypatch.setattr(planner, "hand_span", lambda hand: 0.01)  # a tiny hand

    def no_plan(*args, **kwargs):
        raise AssertionError("planning started")

    monkeypatch.setattr(planner, "plan", no_plan)
    out = tmp_path / "g.npz"
    code, _, err = run(capsys, "plan", "--object", "mug", "--hand", "barrett", "--out", out)
    assert code == 2 and "too large for hand 'barrett'" in err and not out.exists()
