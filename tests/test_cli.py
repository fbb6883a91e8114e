"""The ``genusgrasp`` command: every sub-command on a tiny input, and its user errors."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from PIL import Image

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
