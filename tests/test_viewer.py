"""The interactive page (``genusgrasp view``): drawing, nearest-grasp updates, actions,
and the page in a real browser (headless Chromium, driven by selenium)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from io import BytesIO
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image

from conftest import CLI_WITH_SIGINT
from genusgrasp.cli import main
from genusgrasp.errors import UserError
from genusgrasp.grasps import GraspFileError
from genusgrasp.hands import HandError, pose_to_qpos
from genusgrasp.viewer import GraspViewer, body_poses, hand_geometry, hold_label

pytestmark = pytest.mark.xdist_group("viewer")

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
#: .ci/run sets this, so that a machine without Chromium fails instead of skipping.
REQUIRE_BROWSER = os.environ.get("GENUSGRASP_REQUIRE_BROWSER") == "1"


def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, np.float64), np.asarray(quat, np.float64))
    return out


# --------------------------------------------------------------------------- drawing


def test_every_part_is_drawn_where_mujoco_puts_its_geom(barrett, ring_grasp):
    geometry = hand_geometry(barrett)
    m = barrett.mj_model
    assert set(geometry.geom) == set(barrett.primitives.geom_id)  # no visual geoms
    assert np.all(geometry.collision)
    xpos, xquat = body_poses(barrett, ring_grasp)
    d = mujoco.MjData(m)
    d.qpos[:] = pose_to_qpos(barrett, ring_grasp)
    mujoco.mj_kinematics(m, d)
    for i, g in enumerate(geometry.geom):
        b = geometry.body[i]
        world = xpos[b] + _rotate(xquat[b], geometry.pos[i])
        np.testing.assert_allclose(world, d.geom_xpos[g], atol=1e-9)
        # the part's mesh spans the geom's own bounding box (MuJoCo's geom_aabb)
        verts = geometry.vertices[i]
        lo, hi = verts.min(0), verts.max(0)
        centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        np.testing.assert_allclose(0.5 * (lo + hi), centre, atol=5e-5)
        np.testing.assert_allclose(0.5 * (hi - lo), half, rtol=0.06)


def test_hold_label_words():
    assert hold_label(-1) == "not hold-tested"
    assert hold_label(6) == "held 6/6 pulls"
    assert hold_label(2) == "failed (2/6 pulls held)"


# --------------------------------------------------------------------------- the viewer


@pytest.fixture(scope="module")
def viewer(ring_around_set, barrett, ring, tmp_path_factory):
    out = tmp_path_factory.mktemp("view")
    with GraspViewer(ring_around_set, barrett, ring, port=0, k=4, out_dir=out,
                     name="ring") as v:
        yield v


def _near(grasps, j: int, rng, hand) -> np.ndarray:
    """A posture near grasp ``j``: the wrist moved a few mm, the DoFs a little (within
    their ranges)."""
    pose = grasps.poses[j].copy()
    pose[:3] += rng.normal(0.0, 0.004, 3)
    pose[6:] = np.clip(pose[6:] + rng.normal(0.0, 0.05, len(pose) - 6), hand.dof_lower,
                       hand.dof_upper)
    return pose


def _frames(drawn) -> tuple[np.ndarray, np.ndarray]:
    bodies = sorted(drawn._frames)
    return (np.stack([drawn._frames[b].position for b in bodies]),
            np.asarray(bodies))


def test_a_posture_shows_the_nearest_grasp_with_its_contacts(viewer, ring_around_set,
                                                              barrett):
    grasps, rng = ring_around_set, np.random.default_rng(0)
    for j in range(len(grasps)):
        pose = _near(grasps, j, rng, barrett)
        shown = viewer.set_posture(pose)
        idx, _ = grasps.nearest(pose, k=viewer.k)
        assert shown == idx[0] == j
        np.testing.assert_array_equal(viewer.neighbours, idx)
        np.testing.assert_allclose(viewer.posture, pose)
        # both hands are drawn at their postures
        user, bodies = _frames(viewer.user)
        ghost, _ = _frames(viewer.ghost)
        np.testing.assert_allclose(user, body_poses(barrett, pose)[0][bodies], atol=5e-5)
        np.testing.assert_allclose(ghost, body_poses(barrett, grasps.poses[j])[0][bodies],
                                   atol=5e-5)
        # the gizmo sits on the wrist, the sliders on the DoFs
        np.testing.assert_allclose(viewer.gizmo.position, pose[:3], atol=5e-5)
        np.testing.assert_allclose([s.value for s in viewer.sliders], pose[6:], atol=5e-5)
        mask = grasps.contact_mask[j]
        np.testing.assert_allclose(viewer.contact_points.points,
                                   grasps.contact_points[j][mask], atol=5e-5)
        assert f"**Grasp #{j}** (nearest 1 of 4" in viewer.info.content
        assert viewer.timing["query_ms"] > 0.0 and viewer.timing["update_ms"] > 0.0


def test_a_slider_moves_the_hand_and_requeries(viewer, ring_around_set):
    grasps = ring_around_set
    viewer.set_posture(grasps.poses[2])
    before = viewer.posture
    viewer.sliders[1].value = float(barrett_mid(viewer))  # as a client's message does
    after = viewer.posture
    assert after[7] == pytest.approx(viewer.sliders[1].value)
    np.testing.assert_allclose(np.delete(after, 7), np.delete(before, 7))
    assert viewer.shown == grasps.nearest(after)[0][0]


def barrett_mid(viewer) -> float:
    return 0.5 * (viewer.hand.dof_lower[1] + viewer.hand.dof_upper[1])


def test_previous_next_step_through_the_k_nearest_and_snap_moves_onto_one(viewer,
                                                                          ring_around_set):
    grasps = ring_around_set
    viewer.set_posture(_near(grasps, 5, np.random.default_rng(1), viewer.hand))
    order = viewer.neighbours
    seen = [viewer.step(+1) for _ in range(viewer.k)]
    assert seen == [*order[1:], order[0]]  # wraps round
    assert viewer.step(-1) == order[-1]
    assert "nearest 4 of 4" in viewer.info.content
    target = viewer.shown
    assert viewer.snap() == target
    np.testing.assert_allclose(viewer.posture, grasps.poses[target])
    assert viewer.shown == target  # the nearest grasp to a grasp is itself
    assert "distance 0.000" in viewer.info.content


def test_the_list_is_sorted_by_epsilon_and_shows_a_pick(viewer, ring_around_set):
    grasps = ring_around_set
    labels = list(viewer.grasp_list.options)
    indices = [int(label.split()[0][1:]) for label in labels]
    assert indices == list(grasps.best(len(grasps)))
    assert np.all(np.diff(grasps.epsilon[indices]) <= 0)
    assert all(label.endswith("not tested") for label in labels)  # no hold test stored
    viewer.set_posture(grasps.poses[0])
    pick = labels[-1]
    viewer.grasp_list.value = pick
    assert viewer.shown == indices[-1]
    np.testing.assert_allclose(viewer.posture, grasps.poses[0])  # the user's hand stays
    assert "picked from the list" in viewer.info.content
    with pytest.raises(UserError, match="out of range"):
        viewer.show(len(grasps))


def test_export_writes_a_scene_of_the_shown_grasp(viewer, ring_around_set, tmp_path):
    viewer.show(3)
    path = viewer.export()
    assert path.name == "ring_grasp_3.xml" and path.parent == viewer.out_dir
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("grasp").id)
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.xpos[model.body("hand_base").id],
                               ring_around_set.poses[3][:3], atol=1e-6)  # 6 digits
    # a failure is reported on the page, not raised into the server
    viewer._guarded(lambda: viewer.export(tmp_path / "x.txt"))
    assert viewer.saved.content.startswith("could not save")
    # no browser connected in this test: a screenshot says so
    with pytest.raises(UserError, match="no browser"):
        viewer.screenshot()


def test_bad_input_is_refused(viewer, ring_around_set, barrett, ring):
    bad = viewer.posture
    bad[4] = np.nan
    with pytest.raises(HandError, match="NaN"):
        viewer.set_posture(bad)
    with pytest.raises(HandError, match="shape"):
        viewer.set_posture(bad[:5])
    with pytest.raises(UserError, match="no stable grasps"):
        GraspViewer(ring_around_set.select([]), barrett, ring, port=0)
    meta = dict(ring_around_set.metadata, hand=dict(ring_around_set.metadata["hand"],
                                                    hash="0" * 64))
    with pytest.raises(GraspFileError):
        GraspViewer(ring_around_set.replace(metadata=meta), barrett, ring, port=0)


def test_view_command_refuses_bad_arguments(capsys, tmp_path, ring_around_set):
    path = ring_around_set.save(tmp_path / "ring.npz")
    assert main(["view", str(tmp_path / "missing.npz")]) == 2
    assert main(["view", str(path), "--port", "70000"]) == 2
    assert "--port must be between 0 and 65535" in capsys.readouterr().err
    assert main(["view", str(path), "--out-dir", str(tmp_path / "nowhere")]) == 2
    assert "does not exist" in capsys.readouterr().err
    empty = ring_around_set.select([]).replace(message="nothing found").save(
        tmp_path / "empty.npz")
    assert main(["view", str(empty)]) == 2
    assert "holds no stable grasps" in capsys.readouterr().err
    assert main(["demo", "--view", "--port", "-1"]) == 2  # checked before planning


# --------------------------------------------------------------------------- in a browser


@pytest.fixture(scope="module")
def browser():
    """A factory of headless Chromium windows (selenium), all closed at the end."""
    if CHROMIUM is None or CHROMEDRIVER is None:
        if REQUIRE_BROWSER:
            pytest.fail("chromium and chromium-driver are not installed (apt-get install -y "
                        "chromium chromium-driver)")
        pytest.skip("chromium and chromium-driver are not installed")
    os.environ.setdefault("SE_OFFLINE", "true")  # selenium must not look for downloads
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    drivers = []

    def start():
        options = webdriver.ChromeOptions()
        options.binary_location = CHROMIUM
        for arg in ("--headless=new", "--no-sandbox", "--use-gl=swiftshader",
                    "--enable-unsafe-swiftshader", "--window-size=800,600",
                    "--disable-dev-shm-usage"):
            options.add_argument(arg)
        driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
        drivers.append(driver)
        return driver

    yield start
    for driver in drivers:
        if driver.service.process is not None and driver.service.process.poll() is None:
            driver.quit()  # not yet closed by its test


def _page_text(driver) -> str:
    from selenium.webdriver.common.by import By

    return driver.find_element(By.TAG_NAME, "body").text


def _wait_for(driver, text: str, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        page = _page_text(driver)
        if text in page:
            return page
        time.sleep(0.1)
    raise AssertionError(f"the page never showed {text!r}; it shows:\n{_page_text(driver)}")


def _screenshot(driver, settle: float = 3.0, keep: str | None = None) -> np.ndarray:
    """The 3-D view's pixels (left of the panel); the whole page is written to ``keep``."""
    time.sleep(settle)  # let the software renderer draw a few frames
    png = driver.get_screenshot_as_png()
    if keep:
        Path(keep).write_bytes(png)
    image = Image.open(BytesIO(png)).convert("RGB")
    return np.asarray(image, np.int16)[:, :440]


def _serve_cli(path, out_dir):
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI_WITH_SIGINT, "view", str(path), "--port", "0",
         "--out-dir", str(out_dir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    line = proc.stdout.readline()
    if " at http://" not in line:
        proc.kill()
        raise AssertionError(f"genusgrasp view did not start: {line}{proc.stderr.read()}")
    return proc, line.split(" at ")[1].split()[0]


def test_the_page_shows_the_object_and_hands_and_survives_the_browser(
        browser, ring_around_set, tmp_path):
    import viser

    path = ring_around_set.save(tmp_path / "ring.npz")
    proc, url = _serve_cli(path, tmp_path)
    try:
        assert url.startswith("http://127.0.0.1:")
        driver = browser()
        driver.get(url)
        _wait_for(driver, "Grasp #")
        # GENUSGRASP_PAGE_PNG=benchmarks/results/view_page.png keeps the README's picture
        full = _screenshot(driver, keep=os.environ.get("GENUSGRASP_PAGE_PNG"))
        # a second tab: two clients at once
        driver.switch_to.new_window("tab")
        driver.get(url)
        _wait_for(driver, "Grasp #")
        # the same page with nothing in the scene
        empty = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            driver.get(f"http://127.0.0.1:{empty.get_port()}")
            bare = _screenshot(driver)
        finally:
            empty.stop()
        assert full.std() > 10.0  # not a blank page
        changed = np.abs(full - bare).sum(axis=2) > 60
        assert changed.mean() > 0.03  # the object and the hands cover part of the view
        # closing the browser leaves the server running; a new browser gets the page
        driver.quit()
        time.sleep(1.0)
        assert proc.poll() is None
        again = browser()
        again.get(url)
        _wait_for(again, "Grasp #")
        assert proc.poll() is None
        # Ctrl-C is how serving ends: one line, exit status 0
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and "genusgrasp view: stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def test_a_posture_set_on_the_server_or_typed_in_the_page_shows_its_nearest(
        browser, viewer, ring_around_set):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    grasps = ring_around_set
    driver = browser()
    driver.get(viewer.url)
    _wait_for(driver, "Grasp #")
    # the wrist pose set through the server's API
    rng = np.random.default_rng(3)
    for j in (6, 1):
        pose = _near(grasps, j, rng, viewer.hand)
        expected = int(grasps.nearest(pose)[0][0])
        viewer.set_posture(pose)
        assert viewer.shown == expected == j
        _wait_for(driver, f"Grasp #{expected} (nearest 1 of 4", timeout=20.0)
    # a DoF typed into the page: the browser's message moves the hand on the server
    boxes = [e for e in driver.find_elements(By.TAG_NAME, "input")
             if "NumberInput" in (e.get_attribute("class") or "")]
    assert len(boxes) == len(viewer.sliders)
    value = round(float(viewer.hand.dof_upper[2]) * 0.9, 3)
    boxes[2].send_keys(Keys.CONTROL, "a")
    boxes[2].send_keys(str(value), Keys.ENTER)
    deadline = time.monotonic() + 20.0
    while abs(viewer.posture[8] - value) > 1e-3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert viewer.posture[8] == pytest.approx(value, abs=1e-3)
    expected = int(grasps.nearest(viewer.posture)[0][0])
    assert viewer.shown == expected
    _wait_for(driver, f"Grasp #{expected} (nearest 1 of 4", timeout=20.0)
    # the screenshot button's action, through this browser's renderer
    client = next(iter(viewer.server.get_clients().values()))
    shot = viewer.screenshot(client, width=320, height=240)
    image = np.asarray(Image.open(shot))
    assert image.shape == (240, 320, 3) and image.std() > 5.0
    driver.quit()
    deadline = time.monotonic() + 10.0
    while viewer.server.get_clients() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not viewer.server.get_clients()
    assert viewer.set_posture(grasps.poses[4]) == 4  # the server carries on alone
