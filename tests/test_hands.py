"""Hand models and batched MJX kinematics against C MuJoCo."""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from PIL import Image

from genusgrasp import hands as H

# one worker runs this module: its batched frames of every built-in hand compile once
pytestmark = pytest.mark.xdist_group("hands")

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
    assert H.make_kinematics(hand) is H.make_kinematics(hand)


def test_frames_in_batches_compiles_one_batch_for_any_count(loaded, batched):
    """3 poses and KINEMATICS_BATCH + 5 poses run on one compiled batch, padded, and give the
    batched kinematics' frames of the same poses."""
    hand = loaded["barrett"]
    poses, frames = batched["barrett"]
    fk = H.batched_kinematics(hand)
    before = fk._cache_size()
    few = H.frames_in_batches(hand, poses[:3])
    after_first = fk._cache_size()
    many = random_poses(hand, H.KINEMATICS_BATCH + 5, seed=9)
    many[-3:] = poses[:3]  # the padded last batch
    big = H.frames_in_batches(hand, many)
    assert fk._cache_size() == after_first <= before + 1
    for field in H.HandFrames._fields:
        assert getattr(few, field).shape == (3, *getattr(frames, field).shape[1:])
        assert getattr(big, field).shape[0] == len(many)
        for got in (getattr(few, field), getattr(big, field)[-3:]):
            np.testing.assert_allclose(got, getattr(frames, field)[:3], atol=1e-6)
    with pytest.raises(H.HandError, match="non-empty"):
        H.frames_in_batches(hand, np.zeros((0, hand.layout.size)))


def test_every_stage_shares_one_trace_of_the_kinematics(loaded, monkeypatch):
    """Stages that call ``make_kinematics`` under their own ``jit`` and ``vmap``, at
    different batch sizes, trace MJX's kinematics once between them (traced, not
    compiled: ``test_vmap_equals_python_loop`` checks the values)."""
    hand = loaded["barrett"]
    calls = []
    real = H.mjx.kinematics
    monkeypatch.setattr(H.mjx, "kinematics", lambda *a: calls.append(1) or real(*a))
    H.batched_kinematics.cache_clear()
    try:
        fk = H.make_kinematics(hand)
        poses = jnp.asarray(random_poses(hand, 6, seed=3), jnp.float32)
        jax.jit(jax.vmap(fk)).trace(poses[:4])
        jax.jit(jax.vmap(lambda p: fk(p).pad_pos.sum())).trace(poses[:6])
        H.batched_kinematics(hand).trace(poses[:5])
        jax.jit(lambda p: jax.lax.scan(lambda c, x: (c, fk(x).geom_pos), 0, p)[1]).trace(poses)
    finally:
        H.batched_kinematics.cache_clear()  # no traced function keeps the patched call
    assert len(calls) == 1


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
    back = jax.jit(lambda q: H.qpos_to_pose(hand, q))(
        jnp.asarray(qpos * np.r_[1, 1, 1, -1, -1, -1, -1, np.ones(qpos.shape[1] - 7)]))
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


# ----------------------------------------------------------------------------- structure


def test_structure_read_from_the_model(loaded):
    """Closing signs, groups, fingers and palm pads come from the kinematics and the pads."""
    def groups(hand):
        return [[hand.layout.dof_names[i] for i in g] for g in hand.closing_groups]

    b, f, e = loaded["barrett"], loaded["five_finger"], loaded["example"]
    assert groups(b) == [["f1"], ["f2"], ["f3"]]
    assert dict(zip(b.layout.dof_names, b.closing, strict=True))["spread"] == 0
    assert groups(f) == [["FFJ3", "FFJ2"], ["MFJ3", "MFJ2"], ["RFJ3", "RFJ2"], ["LFJ3", "LFJ2"],
                         ["THJ3", "THJ1"]]
    assert groups(e) == [["left"], ["right"]]
    for hand, fingers, palm in ((b, 3, 9), (f, 5, 6), (e, 2, 1)):
        assert hand.n_fingers == fingers and hand.min_fingers == 2
        assert len(hand.palm_pads) == palm
        assert all(hand.pads.names[i].startswith("contact_palm") for i in hand.palm_pads)
        np.testing.assert_array_equal(hand.frame, [0, 0, 0, 1, 0, 0, 0])
        assert hand.notes == ()
    # closing a DoF of a group moves its pads along their outward normals
    for hand in loaded.values():
        for k in np.flatnonzero(hand.closing):
            x = H.rest_pose(hand, 0.3)
            y = x.copy()
            y[6 + k] += 0.05 * hand.closing[k]
            a, c = H.reference_kinematics(hand, x), H.reference_kinematics(hand, y)
            moved = c.pad_pos - a.pad_pos
            assert np.sum(moved * a.pad_normal) > 0.5 * np.sum(np.linalg.norm(moved, axis=1))


@pytest.mark.parametrize("name", ["barrett", "five_finger", "example"])
def test_a_renamed_copy_has_the_same_structure(loaded, tmp_path, name):
    """Nothing depends on the file's name: a copy under another name reads the same."""
    original = loaded[name]
    copy = tmp_path / "some_other_hand.xml"
    copy.write_bytes((H.assets_dir() / "hands" / f"{name}.xml").read_bytes())
    renamed = H.load_hand(copy)
    assert renamed.name == "some_other_hand" and renamed.hash == original.hash
    assert renamed.key == original.key  # so compiled functions are shared
    assert len({loaded[n].key for n in loaded}) == len(loaded)
    np.testing.assert_array_equal(renamed.closing, original.closing)
    assert [g.tolist() for g in renamed.closing_groups] == [
        g.tolist() for g in original.closing_groups]
    assert renamed.min_fingers == original.min_fingers
    np.testing.assert_array_equal(renamed.palm_pads, original.palm_pads)
    np.testing.assert_array_equal(renamed.dof_finger, original.dof_finger)


def _mirrored_example() -> str:
    """The example gripper with every joint axis reversed and its range negated: its
    fingers flex towards negative angles."""
    text = _example_text()
    for old, new in (('axis="0 1 0" range="-0.3 1.2"', 'axis="0 -1 0" range="-1.2 0.3"'),
                     ('axis="0 1 0" range="-0.15 0.6"', 'axis="0 -1 0" range="-0.6 0.15"'),
                     ('axis="0 -1 0" range="-0.3 1.2"', 'axis="0 1 0" range="-1.2 0.3"'),
                     ('axis="0 -1 0" range="-0.15 0.6"', 'axis="0 1 0" range="-0.6 0.15"')):
        assert old in text
        text = text.replace(old, new)
    return text.replace('ctrlrange="-0.3 1.2"', 'ctrlrange="-1.2 0.3"')


def test_a_hand_that_flexes_towards_negative_angles_closes(loaded, tmp_path):
    path = tmp_path / "mirrored.xml"
    path.write_text(_mirrored_example())
    hand, original = H.load_hand(path), loaded["example"]
    np.testing.assert_array_equal(hand.closing, [-1.0, -1.0])
    np.testing.assert_allclose(H.rest_pose(hand, 1.0), -H.rest_pose(original, 1.0))
    # the same hand: negated DoFs give the same pads
    pose = H.rest_pose(original, 0.6)
    mirrored = pose.copy()
    mirrored[6:] *= -1
    np.testing.assert_allclose(H.reference_kinematics(hand, mirrored).pad_pos,
                               H.reference_kinematics(original, pose).pad_pos, atol=1e-12)


def test_custom_entries_override_what_is_read(tmp_path):
    text = _example_text().replace("<worldbody>", '''<custom>
    <numeric name="genusgrasp_min_fingers" data="1"/>
    <numeric name="genusgrasp_closing_right" data="0"/>
  </custom>
  <worldbody>''')
    path = tmp_path / "custom.xml"
    path.write_text(text)
    hand = H.load_hand(path)
    assert hand.min_fingers == 1
    np.testing.assert_array_equal(hand.closing, [1.0, 0.0])
    assert [g.tolist() for g in hand.closing_groups] == [[0]]
    path.write_text(text.replace('data="1"/>', 'data="7"/>', 1))
    with pytest.raises(H.HandError, match="genusgrasp_min_fingers"):
        H.load_hand(path)
    path.write_text(text.replace('"genusgrasp_closing_right" data="0"',
                                 '"genusgrasp_closing_right" data="2"'))
    with pytest.raises(H.HandError, match="must be 1, -1 or 0"):
        H.load_hand(path)


def test_wrist_joints_tendon_couplings_and_tendon_actuators(tmp_path):
    """A hand as it comes from another project: an arm with a joint above the palm, a
    fixed tendon coupling two joints, an actuator on a tendon, an idle joint."""
    text = _example_text()
    # an arm body with a wrist joint above the palm, the palm turned so that it faces -y
    text = text.replace('<body name="palm">', '''<body name="arm" pos="0.3 0.2 0.1">
      <joint name="wrist" axis="1 0 0" range="-0.5 0.5"/>
      <geom name="forearm" type="capsule" fromto="0 0 -0.2 0 0 -0.05" size="0.03"/>
      <body name="palm" euler="1.5708 0 0">''', 1)
    text = text.replace("</worldbody>", "</body>\n  </worldbody>", 1)
    # the right distal joint coupled by a tight tendon instead of an equality
    text = text.replace(
        '<joint joint1="right_distal" joint2="right_proximal" polycoef="0 0.5 0 0 0"/>', "")
    text = text.replace("<actuator>", '''<tendon>
    <fixed name="right_coupling" limited="true" range="-0.0001 0.0001">
      <joint joint="right_distal" coef="0.02"/><joint joint="right_proximal" coef="-0.01"/>
    </fixed>
  </tendon>
  <actuator>
    <position name="wrist_motor" joint="wrist" kp="1"/>''')
    path = tmp_path / "from_elsewhere.xml"
    path.write_text(text)
    hand = H.load_hand(path)
    assert hand.layout.dof_names == ("left", "right")
    assert any("locked" in n and "wrist" in n for n in hand.notes)
    assert any("right_coupling" in n for n in hand.notes)
    assert mujoco.mj_name2id(hand.mj_model, mujoco.mjtObj.mjOBJ_JOINT, "wrist") == -1
    assert "forearm" not in hand.primitives.names
    q = H.pose_to_qpos(hand, H.rest_pose(hand, 0.5))
    m = hand.mj_model
    qp = q[m.jnt_qposadr[m.joint("right_proximal").id]]
    assert q[m.jnt_qposadr[m.joint("right_distal").id]] == pytest.approx(0.5 * qp)
    # the wrist frame is the palm's, turned so the palm faces +z: the same pads as the
    # example gripper's
    plain = H.load_hand("example")
    np.testing.assert_allclose(
        H.reference_kinematics(hand, H.rest_pose(hand, 0.5)).pad_pos,
        H.reference_kinematics(plain, H.rest_pose(plain, 0.5)).pad_pos, atol=1e-6)
    # an actuator on a fixed tendon: its length is the DoF, split with the least motion
    text = _example_text().replace(
        '<joint joint1="left_distal" joint2="left_proximal" polycoef="0 0.5 0 0 0"/>', "")
    text = text.replace('<position name="left" joint="left_proximal" ctrlrange="-0.3 1.2"/>',
                        '<position name="left" tendon="left_tendon" ctrlrange="-0.03 0.12"/>')
    text = text.replace("<actuator>", '''<tendon>
    <fixed name="left_tendon" limited="true" range="-0.03 0.12">
      <joint joint="left_proximal" coef="0.08"/><joint joint="left_distal" coef="0.04"/>
    </fixed>
  </tendon>
  <actuator>''')
    path.write_text(text)
    hand = H.load_hand(path)
    m = hand.mj_model
    q = H.pose_to_qpos(hand, np.r_[np.zeros(6), 0.1, 0.0])
    qp = q[m.jnt_qposadr[m.joint("left_proximal").id]]
    qd = q[m.jnt_qposadr[m.joint("left_distal").id]]
    assert 0.08 * qp + 0.04 * qd == pytest.approx(0.1)
    assert qp / qd == pytest.approx(2.0)
    assert hand.dof_lower[0] == pytest.approx(-0.03) and hand.dof_upper[0] == pytest.approx(0.12)


def _mesh_example(tmp_path) -> Path:
    """The example gripper with every collision primitive written as a mesh geom."""
    import trimesh

    spec = mujoco.MjSpec.from_file(str(H.assets_dir() / "hands" / "example.xml"))
    m = spec.compile()
    for g in range(m.ngeom):
        name, size = m.geom(g).name, m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            mesh = trimesh.creation.box(2 * size)
        else:
            mesh = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.geom_quat[g])
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rot.reshape(3, 3), m.geom_pos[g]
        mesh.apply_transform(transform)  # into the body's frame
        file = tmp_path / f"{name}.stl"
        mesh.export(file)
        old = spec.geom(name)
        body = old.parent
        spec.delete(old)
        spec.add_mesh(name=f"{name}_mesh", file=str(file))
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh")
    path = tmp_path / "mesh_gripper.xml"
    path.write_text(spec.to_xml())
    return path


def test_mesh_collision_geoms_are_fitted_by_primitives(loaded, tmp_path):
    path = _mesh_example(tmp_path)
    with pytest.warns(UserWarning, match="collision geom 'left_proximal' is a mesh"):
        hand = H.load_hand(path)
    plain = loaded["example"]
    assert hand.primitives.names == plain.primitives.names
    np.testing.assert_array_equal(hand.primitives.type, plain.primitives.type)
    # conservative and tight: the fitted shapes cover the original primitives, within 1 mm
    # (a box's axes may come in another order: compare its corners in the world)
    a = H.reference_kinematics(hand, H.rest_pose(hand, 0.5))
    b = H.reference_kinematics(plain, H.rest_pose(plain, 0.5))
    np.testing.assert_allclose(a.geom_pos, b.geom_pos, atol=1e-4)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    for k, gtype in enumerate(plain.primitives.type):
        fitted, original = hand.primitives.size[k], plain.primitives.size[k]
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            assert np.all(np.sort(fitted) >= np.sort(original) - 1e-6)
            corners = [np.sort(((signs * s) @ r.T).round(4), axis=0)
                       for s, r in ((fitted, a.geom_mat[k]), (original, b.geom_mat[k]))]
            np.testing.assert_allclose(corners[0], corners[1], atol=1e-3)
        else:
            assert np.all(fitted >= original - 1e-6)
            np.testing.assert_allclose(fitted, original, atol=1e-3)
            np.testing.assert_allclose(np.abs(a.geom_mat[k][:, 2] @ b.geom_mat[k][:, 2]), 1.0,
                                       atol=1e-6)


def test_a_hand_with_mesh_collision_geoms_labels_like_its_primitives(loaded, tmp_path):
    """The planner sees the mesh-geom gripper as the gripper itself: the batched collision
    test labels 512 states around the mug the same way (a fitted capsule is the original
    within 1e-6 m, so labels agree but for states within that of contact)."""
    import warnings

    from genusgrasp.collision import make_collision
    from genusgrasp.cspace import sample_states
    from genusgrasp.objects import load_object, object_arrays

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hand = H.load_hand(_mesh_example(tmp_path))
    assert sum("is a mesh" in n for n in hand.notes) == 5
    mug = load_object("mug")
    arrays = object_arrays(mug)
    poses = jnp.asarray(sample_states(loaded["example"], mug, 512, seed=3, near_surface=True,
                                      surface_offset=(-0.002, 0.01)),
                        jnp.float32)
    mesh_labels = np.asarray(make_collision(hand).check_batch(arrays, poses).colliding)
    plain = np.asarray(make_collision(loaded["example"]).check_batch(arrays, poses).colliding)
    assert 0.05 < plain.mean() < 0.95
    assert np.mean(mesh_labels == plain) >= 0.99


@pytest.mark.slow
def test_a_hand_with_mesh_collision_geoms_plans_the_grasps_of_its_primitives(loaded, tmp_path):
    """The mesh-geom gripper plans the mug like the gripper it was written from: same seed,
    same grasps (to float32 rounding: the fitted capsules are the originals within 1e-6 m).
    Marked slow: two plans, 1.5 minutes."""
    import warnings

    from conftest import small_plan
    from genusgrasp.planner import plan

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hand = H.load_hand(_mesh_example(tmp_path))
    meshes = plan(hand, "mug", small_plan(), seed=0, progress=False)
    plain = plan(loaded["example"], "mug", small_plan(), seed=0, progress=False)
    assert len(plain) >= 1, plain.message
    assert len(meshes) == len(plain)
    np.testing.assert_allclose(np.asarray(meshes.poses), np.asarray(plain.poses), atol=1e-4)
    np.testing.assert_allclose(meshes.epsilon, plain.epsilon, rtol=1e-3)
