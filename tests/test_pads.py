"""Pads for hands that have none, and a hand from another project: the Shadow hand of
gymnasium-robotics (its assets, read from the installed package), wrapped, padded, read,
drawn, and planned on the mug at a small budget by the command line. The paper's budget is
measured in benchmarks/shadow.py (204 stable grasps, 27 through the physics filter, 26 of 27
hold)."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image

from genusgrasp import hands as H
from genusgrasp import pads as P
from genusgrasp.archive import StableArchive
from genusgrasp.cli import main
from genusgrasp.grasps import load_grasps
from genusgrasp.objects import load_object
from genusgrasp.physics import validate

# one worker runs this module: the Shadow hand is padded and loaded once
pytestmark = pytest.mark.xdist_group("shadow")


def _example_without_pads(tmp_path) -> Path:
    text = (H.assets_dir() / "hands" / "example.xml").read_text()
    lines = [line for line in text.splitlines() if "<site name=\"contact_" not in line]
    path = tmp_path / "bare_gripper.xml"
    path.write_text("\n".join(lines))
    return path


def _surface_distance(m, d, g, p) -> float:
    """Distance of point ``p`` from the surface of geom ``g`` (capsule or box)."""
    c, rot, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    q = rot.T @ (p - c)
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        t = np.clip(q[2], -size[1], size[1])
        return abs(np.linalg.norm(q - [0, 0, t]) - size[0])
    outside = np.abs(q) - size
    return float(np.linalg.norm(np.maximum(outside, 0)) + min(outside.max(), 0))


def test_pads_for_the_example_gripper_match_its_own(tmp_path):
    """The gripper stripped of its pads gets pads on the same faces: same closing signs,
    palm normal +z, every pad on its geom's surface facing the space the finger closes
    onto."""
    bare = _example_without_pads(tmp_path)
    with pytest.raises(H.HandError, match="genusgrasp pads"):
        H.load_hand(bare)
    out, layout = P.write_padded_hand(bare, tmp_path / "padded.xml")
    hand, original = H.load_hand(out), H.load_hand("example")
    np.testing.assert_allclose(layout.palm_normal, [0, 0, 1], atol=1e-9)
    np.testing.assert_array_equal(hand.closing, original.closing)
    assert [g.tolist() for g in hand.closing_groups] == [
        g.tolist() for g in original.closing_groups]
    np.testing.assert_array_equal(hand.frame, original.frame)
    assert len(hand.palm_pads) >= 1
    # pads every ~15 mm along the links: 50 mm and 40 mm links get 4 and 3, the tips 1 more
    counts = {b: layout.body.count(b) for b in set(layout.body)}
    assert counts == {"palm": counts["palm"], "left_proximal": 4, "right_proximal": 4,
                      "left_distal": 4, "right_distal": 4}
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    for pose in (H.rest_pose(hand), H.rest_pose(hand, 0.7)):
        d.qpos[:] = H.pose_to_qpos(hand, pose)
        mujoco.mj_kinematics(m, d)
        for sid, body in zip(hand.pads.site_id, hand.pads.body, strict=True):
            g = int(hand.primitives.geom_id[np.flatnonzero(hand.primitives.body == body)[0]])
            assert _surface_distance(m, d, g, d.site_xpos[sid]) < 1e-6
    # the left finger's pads face +x (towards the right finger), the right's -x
    frames = H.reference_kinematics(hand, H.rest_pose(hand))
    for sign, side in ((1, "left"), (-1, "right")):
        rows = [i for i, n in enumerate(hand.pads.names) if side in n and "_tip" not in n]
        rows = [i for i in rows if hand.pads.body[i] == m.body(f"{side}_proximal").id]
        assert np.all(sign * frames.pad_normal[rows][:, 0] > 0.99)


def test_pads_refuses_bad_requests(tmp_path):
    with pytest.raises(H.HandError, match="already has contact pads"):
        P.place_pads(H.assets_dir() / "hands" / "example.xml")
    bare = _example_without_pads(tmp_path)
    with pytest.raises(H.HandError, match="spacing"):
        P.place_pads(bare, spacing=0.5)
    with pytest.raises(H.HandError, match="input file"):
        P.write_padded_hand(bare, bare)
    assert main(["pads", str(bare), "--out", str(tmp_path / "x.txt")]) == 2
    assert not (tmp_path / "x.txt").exists()


# ----------------------------------------------------------------------------- Shadow hand


def shadow_wrapper(folder: Path) -> Path:
    """The four-line hand file of assets/hands/README.md around gymnasium-robotics' files."""
    if importlib.util.find_spec("gymnasium_robotics") is None:
        pytest.skip("gymnasium-robotics (the test extra) is not installed")
    return P.gymnasium_shadow_hand(folder)


@pytest.fixture(scope="module")
def shadow(tmp_path_factory):
    """The Shadow hand with pads from ``genusgrasp pads`` (the command line)."""
    folder = tmp_path_factory.mktemp("shadow")
    bare = shadow_wrapper(folder)
    out = folder / "shadow_pads.xml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["pads", str(bare), "--out", str(out)]) == 0
        return H.load_hand(out)


def test_shadow_hand_without_pads_is_told_what_to_run(tmp_path):
    bare = shadow_wrapper(tmp_path)
    with pytest.raises(H.HandError, match=r"genusgrasp pads .*shadow\.xml --out"):
        H.load_hand(bare)


def test_the_viewer_draws_the_shadow_hand_with_its_visual_meshes(shadow):
    from genusgrasp.viewer import body_poses, hand_geometry

    geometry = hand_geometry(shadow)
    m = shadow.mj_model
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): i
             for i, g in enumerate(geometry.geom)}
    assert {"robot0:V_palm", "robot0:V_ffdistal", "robot0:V_thdistal"} <= set(names)
    visual = names["robot0:V_palm"]
    assert not geometry.collision[visual]
    k = m.geom_dataid[geometry.geom[visual]]
    assert len(geometry.vertices[visual]) == m.mesh_vertnum[k]  # the mesh itself
    assert set(shadow.primitives.geom_id) <= set(geometry.geom)
    pose = H.rest_pose(shadow, 0.5)
    xpos, xquat = body_poses(shadow, pose)
    d = mujoco.MjData(m)
    d.qpos[:] = H.pose_to_qpos(shadow, pose)
    mujoco.mj_kinematics(m, d)
    for i, g in enumerate(geometry.geom):
        world = np.empty(3)
        mujoco.mju_rotVecQuat(world, geometry.pos[i], xquat[geometry.body[i]])
        np.testing.assert_allclose(xpos[geometry.body[i]] + world, d.geom_xpos[g], atol=1e-9)


def test_shadow_hand_structure_is_read_from_the_model(shadow, capsys, tmp_path):
    names = [n.removeprefix("robot0:A_") for n in shadow.layout.dof_names]
    assert len(names) == 18 and shadow.n_fingers == 5
    groups = [[names[i] for i in g] for g in shadow.closing_groups]
    assert groups == [["FFJ2", "FFJ1"], ["MFJ2", "MFJ1"], ["RFJ2", "RFJ1"], ["LFJ2", "LFJ1"],
                      ["THJ1", "THJ0"]]
    closing = dict(zip(names, shadow.closing, strict=True))
    assert closing["THJ0"] == -1  # the thumb's distal joint flexes towards negative angles
    assert all(closing[f"{f}J3"] == 0 for f in ("FF", "MF", "RF", "LF"))  # abduction
    notes = " ".join(shadow.notes)
    assert "robot0:WRJ1" in notes and "robot0:WRJ0" in notes  # the wrist joints, locked
    assert "robot0:T_FFJ1c" in notes  # the tendon coupling
    for j in ("robot0:WRJ0", "robot0:WRJ1"):
        assert mujoco.mj_name2id(shadow.mj_model, mujoco.mjtObj.mjOBJ_JOINT, j) == -1
    assert "robot0:C_forearm" not in shadow.primitives.names
    # the visual meshes (contype 0) are not collision geometry
    assert not {"robot0:V_palm", "robot0:V_ffdistal", "robot0:V_thdistal"} & set(
        shadow.primitives.names)
    assert len(shadow.primitives.self_pairs) >= 19  # the file's explicit <pair>s
    m = shadow.mj_model
    q = H.pose_to_qpos(shadow, H.rest_pose(shadow, 0.5))
    j1, j0 = (q[m.jnt_qposadr[m.joint(f"robot0:FFJ{k}").id]] for k in (1, 0))
    assert j0 == pytest.approx(j1 * 0.00805 / 0.00705)
    # the palm faces +z of the wrist frame, the closed fingers curl over it
    open_, closed = (H.reference_kinematics(shadow, H.rest_pose(shadow, c)) for c in (0, 0.6))
    np.testing.assert_allclose(open_.pad_normal[shadow.palm_pads].mean(0), [0, 0, 1],
                               atol=1e-6)
    tips = [i for i, n in enumerate(shadow.pads.names) if "distal" in n]
    assert closed.pad_pos[tips, 2].mean() > open_.pad_pos[tips, 2].mean() + 0.02
    # what `genusgrasp hands` reports
    assert main(["hands", shadow.path, "--json"]) == 0
    row = json.loads(capsys.readouterr().out)[0]
    assert row["closing_groups"][-1] == ["robot0:A_THJ1", "robot0:A_THJ0"]
    assert len(row["fingers"]) == 5 and row["palm"]["body"] == "robot0:palm"
    # render-hand shows the padded hand
    png = tmp_path / "shadow.png"
    assert main(["render-hand", shadow.path, "--closure", "0.4", "--out", str(png)]) == 0
    image = np.asarray(Image.open(png).convert("L"), np.float64)
    assert image.std() > 10


@pytest.mark.slow
def test_the_shadow_hand_plans_grasps_on_the_mug_that_hold(shadow, tmp_path):
    """``genusgrasp plan`` with the padded Shadow hand at a small budget (2,000 x 3
    samples, 200 particles x 250 iterations): at least five distinct grasps come through
    the physics filter, and most of them hold the full hold test (seed 0: 97 stable, 10
    through the filter, 10 of 10 hold; seed 1: 40, 5, 5 of 5. At 200 iterations seed 0
    gives 5 through the filter at either XLA optimisation level, seed 1 gives 4). The plan
    leaves out the local refinement after the swarm (``--refine 0``; it is tested on the
    Barrett hand in test_planner), which would add its candidates to the physics filter.

    The plan runs as a user runs it, in its own process, at XLA's default optimisation
    level: at the tests' level 0 the archive's closer runs three times slower (at 200
    iterations a plan of 234 s against 111 s). Marked slow (2.5 minutes): ``.ci/run`` runs
    it after the suite, ``pytest -m slow tests`` alone."""
    out = tmp_path / "shadow_mug.npz"
    flags = re.sub(r"--xla_backend_optimization_level=\S+", "", os.environ.get("XLA_FLAGS", ""))
    proc = subprocess.run(
        [sys.executable, "-m", "genusgrasp.cli", "plan", "--object", "mug",
         "--hand", shadow.path, "--samples", "2000", "--rounds", "3", "--particles", "200",
         "--iterations", "250", "--refine", "0", "--polish", "0", "--seed", "0",
         "--workers", "2", "--quiet",
         "--out", str(out)],
        capture_output=True, text=True, env={**os.environ, "XLA_FLAGS": flags.strip()},
        timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    grasps = load_grasps(out)
    assert len(grasps) >= 5, grasps.message
    # distinct under the archive's documented pose distance
    arch = StableArchive(shadow.layout)
    for i in range(len(grasps)):
        assert arch.add(grasps.poses[i], grasps.epsilon[i], None, None, None)
    report = validate(grasps, shadow, load_object("mug"), workers=2, progress=False)
    held = sum(bool(r["held"]) for r in report["grasps"])
    assert held > len(grasps) / 2, report["summary"]
