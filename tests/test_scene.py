"""Grasp scenes: CoACD keeps holes, the exported MJCF is self-contained and simulates."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from conftest import RING_MAJOR, RING_MINOR
from genusgrasp.hands import rest_pose
from genusgrasp.scene import (
    HAND_PREFIX,
    KEYFRAME,
    OBJECT_BODY,
    build_scene,
    convex_decomposition,
    export_scene,
)


@pytest.fixture(scope="module")
def parts(ring):
    return convex_decomposition(ring)


def test_decomposition_keeps_the_hole(parts, ring):
    assert len(parts) >= 3
    centre = np.asarray(ring.mesh.bounds.mean(axis=0))
    for verts, _ in parts:
        hull = trimesh.convex.convex_hull(verts)
        assert hull.is_volume
        # The hole's centre is outside every convex part (the hull of the ring is a disc).
        assert hull.nearest.signed_distance(centre[None])[0] < -0.5 * (RING_MAJOR - RING_MINOR)
    # Together the parts cover the ring: every surface sample lies on or in some part.
    hulls = [trimesh.convex.convex_hull(v) for v, _ in parts]
    depth = np.max([h.nearest.signed_distance(ring.surface_points[:64]) for h in hulls], axis=0)
    assert np.all(depth > -2e-3)


def test_decomposition_is_cached_and_reproducible(parts, ring):
    again = convex_decomposition(ring)
    assert len(again) == len(parts)
    for (va, fa), (vb, fb) in zip(again, parts, strict=True):
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(fa, fb)


def test_exported_scene_loads_and_steps(barrett, ring, parts, tmp_path):
    pose = rest_pose(barrett, 0.2)
    pose[:3] = [0.0, 0.0, -0.2]
    path = export_scene(barrett, ring, pose, tmp_path / "scene.xml", parts=parts)
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(KEYFRAME).id)
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    assert model.nu == barrett.mj_model.nu
    assert model.body(OBJECT_BODY).mass[0] == pytest.approx(0.1)
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_keyframe_matches_the_grasp(barrett, ring, parts):
    from genusgrasp.hands import pose_to_qpos

    rng = np.random.default_rng(0)
    pose = rest_pose(barrett, 0.5)
    pose[:3] = rng.uniform(-0.1, 0.1, 3)
    pose[3:6] = rng.normal(size=3)
    model = build_scene(barrett, ring, pose, parts=parts).compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(KEYFRAME).id)
    mujoco.mj_kinematics(model, data)
    ref = mujoco.MjData(barrett.mj_model)
    ref.qpos[:] = pose_to_qpos(barrett, pose)
    mujoco.mj_kinematics(barrett.mj_model, ref)
    for site in barrett.pads.names:
        np.testing.assert_allclose(data.site(HAND_PREFIX + site).xpos,
                                   ref.site(site).xpos, atol=1e-9)
    np.testing.assert_allclose(data.ctrl, pose[barrett.layout.dofs][barrett.actuator_dof])


def test_export_rejects_bad_path(barrett, ring, parts, tmp_path):
    with pytest.raises(ValueError, match=".xml"):
        export_scene(barrett, ring, rest_pose(barrett), tmp_path / "scene.txt", parts=parts)


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    from genusgrasp.objects import load_object

    path = tmp_path_factory.mktemp("block") / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(path)
    return load_object(path, resolution=0.005, surface_samples=64)


def test_decomposition_in_a_child_matches_coacd_in_process(block):
    """CoACD runs in a child interpreter (a crash there cannot take a plan with it); its
    parts are CoACD's own, bit for bit."""
    import coacd

    from genusgrasp.scene import COACD_THRESHOLD

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(block.mesh.vertices), np.asarray(block.mesh.faces))
    direct = coacd.run_coacd(mesh, threshold=COACD_THRESHOLD, seed=0)
    child = convex_decomposition(block, cache=False)
    assert len(child) == len(direct)
    for (v, f), (dv, df) in zip(child, direct, strict=True):
        np.testing.assert_array_equal(v, dv)
        np.testing.assert_array_equal(f, df)


def test_a_crashing_decomposition_is_retried_then_refused(block, monkeypatch):
    """CoACD aborts the process on some meshes (a C++ assertion). The child's death is
    caught: one retry with CoACD's manifold preprocessing, then a user error."""
    from genusgrasp import scene
    from genusgrasp.objects import ObjectError

    script = scene._COACD_SCRIPT
    monkeypatch.setattr(scene, "_COACD_SCRIPT",
                        "import os, sys\nif sys.argv[5] == 'auto':\n    os.abort()\n" + script)
    with pytest.warns(UserWarning, match=r"crashed \(signal 6\); retrying"):
        parts = convex_decomposition(block, cache=False)
    assert len(parts) >= 1 and all(len(f) >= 4 for _, f in parts)
    monkeypatch.setattr(scene, "_COACD_SCRIPT", "import os\nos.abort()\n")
    with pytest.warns(UserWarning), pytest.raises(ObjectError, match="--repair"):
        convex_decomposition(block, cache=False)
