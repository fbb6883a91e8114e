"""Hand models and batched MJX kinematics against C MuJoCo."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from PIL import Image

from genusgrasp import hands as H

TOL_M = 1e-5  # metres (and unit-vector components): MJX float32 vs C MuJoCo float64
N_POSES = 200


@pytest.fixture(scope="module")
def loaded():
    return {name: H.load_hand(name) for name in H.BUILTIN_HANDS}


def random_poses(hand, n, seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, np.pi * 0.999, size=(n, 1))
    dofs = rng.uniform(hand.dof_lower, hand.dof_upper, size=(n, len(hand.dof_lower)))
    return np.concatenate([rng.uniform(-0.3, 0.3, (n, 3)), axis * angle, dofs], axis=1)


@pytest.fixture(scope="module")
def batched(loaded):
    """200 random poses per hand and their batched MJX frames (one batch shape per hand)."""
    out = {}
    for i, (name, hand) in enumerate(loaded.items()):
        poses = random_poses(hand, N_POSES, seed=i)
        frames = H.batched_kinematics(hand)(jnp.asarray(poses, jnp.float32))
        out[name] = (poses, jax.tree.map(np.asarray, frames))
    return out


def test_builtin_hands_follow_the_issue(loaded):
    b, f, e = loaded["barrett"], loaded["five_finger"], loaded["example"]
    assert b.layout.dof_names == ("spread", "f1", "f2", "f3")
    np.testing.assert_allclose(b.dof_upper, [np.pi, 2.44, 2.44, 2.44], atol=1e-4)
    assert len(b.pads.names) == 36 and "contact_palm_4" in b.pads.names
    assert {f"contact_f{k}_tip" for k in (1, 2, 3)} <= set(b.pads.names)
    assert len(f.layout.dof_names) >= 16 and len(f.pads.names) == 41
    assert 2 <= len(e.layout.dof_names) <= 3 and len(e.pads.names) >= 4
    for hand in loaded.values():
        lay = hand.layout
        assert lay.size == 6 + len(lay.dof_names) == lay.dofs.stop
        assert hand.mj_model.nq == 7 + hand.coupling.shape[0]
        assert hand.mj_model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
        assert np.all(hand.mj_model.geom_margin == 0) and np.all(hand.mj_model.geom_gap == 0)
        with open(hand.path, "rb") as fh:
            assert hand.hash == hashlib.sha256(fh.read()).hexdigest()
        assert set(hand.primitives.type) <= set(H.ALLOWED_GEOMS)
        body, parent = hand.primitives.body, hand.mj_model.body_parentid
        for a, c in hand.primitives.self_pairs:
            assert body[a] != body[c] and parent[body[a]] != body[c] and parent[body[c]] != body[a]
        assert len(hand.actuator_dof) == hand.mj_model.nu
        # non-adjacent links are apart in the open pose
        m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
        d.qpos[:] = H.pose_to_qpos(hand, H.rest_pose(hand))
        mujoco.mj_kinematics(m, d)
        g = hand.primitives.geom_id
        gaps = [mujoco.mj_geomDistance(m, d, int(g[a]), int(g[c]), 0.05, None)
                for a, c in hand.primitives.self_pairs]
        assert min(gaps) >= 0.0019, hand.name
    rows = {r["name"]: r for r in H.list_hands()}
    assert rows["barrett"]["dofs"] == 4 and rows["five_finger"]["pads"] == len(f.pads.names)


@pytest.mark.parametrize("name", ["barrett", "five_finger"])
def test_pads_lie_on_link_surfaces(loaded, name):
    """Every pad sits on its body's collision geom, its z axis the outward surface normal.

    Capsules: distance to the axis segment = radius, z = (pad - closest axis point) / radius,
    and z on the palmar side (+z of the link frame in both hands, up to the 45 deg fingertip
    pads).
    Boxes (palm): on a face, z = that face's outward normal.
    """
    hand = loaded[name]
    m, d = hand.mj_model, mujoco.MjData(hand.mj_model)
    prims = hand.primitives
    for pose in random_poses(hand, 5, seed=11):
        d.qpos[:] = H.pose_to_qpos(hand, pose)
        mujoco.mj_kinematics(m, d)
        for pad, sid, body in zip(hand.pads.names, hand.pads.site_id, hand.pads.body,
                                  strict=True):
            on_body = np.flatnonzero(prims.body == body)
            assert len(on_body) == 1, pad
            g = int(prims.geom_id[on_body[0]])
            p, z = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3)[:, 2]
            c, rot, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                axis = rot[:, 2]
                t = np.clip((p - c) @ axis, -size[1], size[1])
                offset = p - (c + t * axis)
                assert np.linalg.norm(offset) == pytest.approx(size[0], abs=1e-6), pad
                np.testing.assert_allclose(z, offset / size[0], atol=1e-6, err_msg=pad)
                palmar = d.xmat[body].reshape(3, 3)[:, 2]
                assert z @ palmar >= np.cos(np.pi / 4) - 1e-6, pad
            else:
                assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX, pad
                local = rot.T @ (p - c)
                face = int(np.argmax(np.abs(local) / size))
                assert abs(local[face]) == pytest.approx(size[face], abs=1e-6), pad
                assert np.all(np.abs(local) <= size + 1e-6), pad
                np.testing.assert_allclose(z, np.sign(local[face]) * rot[:, face], atol=1e-6,
                                           err_msg=pad)


@pytest.mark.parametrize("name", H.BUILTIN_HANDS)
def test_mjx_matches_c_mujoco(loaded, batched, name):
    hand = loaded[name]
    poses, frames = batched[name]
    for i in range(N_POSES):
        ref = H.reference_kinematics(hand, poses[i])
        for field in H.HandFrames._fields:
            np.testing.assert_allclose(getattr(frames, field)[i], getattr(ref, field),
                                       atol=TOL_M, err_msg=f"{name} {field} pose {i}")
    np.testing.assert_allclose(np.linalg.norm(frames.pad_normal, axis=-1), 1.0, atol=1e-5)


@pytest.mark.parametrize("name", H.BUILTIN_HANDS)
def test_vmap_equals_python_loop(loaded, batched, name):
    hand = loaded[name]
    poses, frames = batched[name]
    fk = jax.jit(H.make_kinematics(hand))
    for i in range(3):
        one = fk(jnp.asarray(poses[i], jnp.float32))
        for field in H.HandFrames._fields:
            np.testing.assert_allclose(getattr(frames, field)[i], np.asarray(getattr(one, field)),
                                       atol=1e-6)
    assert H.batched_kinematics(hand) is H.batched_kinematics(hand)


@pytest.mark.parametrize("name", H.BUILTIN_HANDS)
def test_pose_qpos_round_trip(loaded, name):
    hand = loaded[name]
    poses = random_poses(hand, 50, seed=7)
    poses[0, 3:6] = 0.0  # identity rotation
    poses[1, 3:6] = [1e-9, 0.0, 0.0]
    qpos = H.pose_to_qpos(hand, poses)
    assert isinstance(qpos, np.ndarray) and qpos.shape == (50, hand.mj_model.nq)
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(H.qpos_to_pose(hand, qpos), poses, atol=1e-9)
    # jax path (float32) and the angle convention: q and -q give the same rotation vector
    back = H.qpos_to_pose(hand, jnp.asarray(qpos * np.r_[1, 1, 1, -1, -1, -1, -1,
                                                          np.ones(qpos.shape[1] - 7)]))
    np.testing.assert_allclose(np.asarray(back), poses, atol=2e-5)
    jq = jax.jit(lambda p: H.pose_to_qpos(hand, p))(jnp.asarray(poses, jnp.float32))
    np.testing.assert_allclose(np.asarray(jq), qpos, atol=2e-6)
    # a rotation by more than pi comes back as the equivalent one with angle <= pi
    big = poses[2].copy()
    big[3:6] = [0.0, 0.0, 1.5 * np.pi]
    again = H.qpos_to_pose(hand, H.pose_to_qpos(hand, big))
    np.testing.assert_allclose(again[3:6], [0.0, 0.0, -0.5 * np.pi], atol=1e-9)


def _q(hand, qpos, joint):
    return qpos[..., hand.mj_model.jnt_qposadr[hand.mj_model.joint(joint).id]]


def test_coupling_holds_in_qpos(loaded):
    b = loaded["barrett"]
    q = H.pose_to_qpos(b, random_poses(b, 100, seed=3))
    np.testing.assert_allclose(_q(b, q, "f2_spread"), _q(b, q, "f1_spread"))
    for k in (1, 2, 3):
        np.testing.assert_allclose(_q(b, q, f"f{k}_distal"),
                                   _q(b, q, f"f{k}_proximal") / 3.0 + 0.733, atol=1e-8)
    f = loaded["five_finger"]
    q = H.pose_to_qpos(f, random_poses(f, 100, seed=4))
    for finger in ("FF", "MF", "RF", "LF"):
        np.testing.assert_allclose(_q(f, q, f"{finger}J1"), _q(f, q, f"{finger}J2"))
    e = loaded["example"]
    q = H.pose_to_qpos(e, random_poses(e, 100, seed=5))
    for side in ("left", "right"):
        np.testing.assert_allclose(_q(e, q, f"{side}_distal"), 0.5 * _q(e, q, f"{side}_proximal"))
    # each DoF sets the joint its actuator drives
    for hand in loaded.values():
        pose = random_poses(hand, 1, seed=9)[0]
        qpos = H.pose_to_qpos(hand, pose)
        m = hand.mj_model
        for a in range(m.nu):
            j = m.actuator_trnid[a, 0]
            assert qpos[m.jnt_qposadr[j]] == pytest.approx(pose[6 + hand.actuator_dof[a]])


def _example_text():
    with open(H.assets_dir() / "hands" / "example.xml") as fh:
        return fh.read()


def test_bad_inputs_raise_hand_error(loaded, tmp_path):
    with pytest.raises(H.HandError, match="does not exist"):
        H.load_hand(tmp_path / "missing.xml")
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    with pytest.raises(H.HandError, match="broken.xml"):
        H.load_hand(broken)
    no_pads = tmp_path / "no_pads.xml"
    no_pads.write_text(_example_text().replace('name="contact_', 'name="marker_'))
    with pytest.raises(H.HandError, match="no contact pads"):
        H.load_hand(no_pads)
    ellipsoid = tmp_path / "ellipsoid.xml"
    ellipsoid.write_text(_example_text().replace(
        '<geom name="palm" type="box"', '<geom name="palm" type="ellipsoid"'))
    with pytest.raises(H.HandError, match="'palm' is a ellipsoid"):
        H.load_hand(ellipsoid)
    loose = tmp_path / "loose.xml"
    loose.write_text(_example_text().replace(
        '<joint joint1="left_distal" joint2="left_proximal" polycoef="0 0.5 0 0 0"/>', ""))
    # a joint nothing drives or couples is locked at its reference position, with a note
    hand = H.load_hand(loose)
    assert any("left_distal" in n and "locked" in n for n in hand.notes)
    assert mujoco.mj_name2id(hand.mj_model, mujoco.mjtObj.mjOBJ_JOINT, "left_distal") == -1
    assert hand.mj_model.nq == loaded["example"].mj_model.nq - 1
    hand = loaded["example"]
    good = np.zeros(hand.layout.size)
    assert H.check_pose(hand, good).shape == (hand.layout.size,)
    with pytest.raises(H.HandError, match="shape"):
        H.check_pose(hand, np.zeros(hand.layout.size + 1))
    with pytest.raises(H.HandError, match="NaN"):
        H.check_pose(hand, np.where(np.arange(hand.layout.size) == 7, np.nan, good))


def test_custom_path_loads(tmp_path):
    path = tmp_path / "gripper.xml"
    path.write_text(_example_text())
    hand = H.load_hand(path)
    assert hand.name == "gripper" and hand.layout.dof_names == ("left", "right")


def test_render_writes_png(loaded, tmp_path):
    from genusgrasp.render import render_hand

    out = render_hand(loaded["example"], None, tmp_path / "hand.png", width=160, height=120,
                      closure=0.5)
    image = np.asarray(Image.open(out))
    assert image.shape[:2] == (120, 160)
    assert image.std() > 5.0 and len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 20


@pytest.mark.parametrize("name, text, message", [
    ("arm.urdf", '<robot name="arm"><link name="base"/></robot>',
     "is a URDF file; genusgrasp reads MJCF"),
    ("arm.xml", '<?xml version="1.0"?>\n<robot name="arm"><link name="b"/></robot>', "URDF"),
    ("empty.xml", "<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>",
     "no bodies under <worldbody>"),
    ("broken.xml", "<mujoco><worldbody><body></worldbody></mujoco>", "cannot parse"),
])
def test_urdf_bodiless_and_parser_errors_are_one_clear_line(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(H.HandError, match=message) as info:
        H.load_hand(path)
    assert "\n" not in str(info.value)
