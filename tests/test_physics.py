"""The MuJoCo hold test on grasps built by hand around a ring."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import wrist_under_rim
from genusgrasp.physics import (
    DIRECTIONS,
    HoldTestConfig,
    closing_directions,
    contact_fingers,
    penetration_depth,
    penetration_depth_dense,
    protocol_config,
    settle_fingers,
    validate,
)


def test_closing_directions_of_the_barrett(barrett, ring, ring_grasp):
    closing = closing_directions(barrett, ring, ring_grasp)
    names = list(barrett.layout.dof_names)
    for k, name in enumerate(names):
        if "spread" not in name:
            assert closing[k] == 1.0, name  # flexion presses the pads into the ring


def test_penetration_depth_equals_libigl_on_every_sample(barrett, ring, ring_grasp):
    """The field pre-filter drops only samples that are outside: the depth, block-culled or
    dense, equals libigl's over all of every primitive's solid samples (the ring's field is
    a coarse 3 mm grid)."""
    import mujoco

    from genusgrasp.geometry import solid_samples
    from genusgrasp.hands import pose_to_qpos
    from genusgrasp.objects import exact_signed_distance

    lay = barrett.layout
    deeper = ring_grasp.copy()
    deeper[lay.dofs] = np.minimum(deeper[lay.dofs] + 0.08, barrett.dof_upper)
    shifted = ring_grasp.copy()
    shifted[lay.translation.start + 2] += 0.01
    d = mujoco.MjData(barrett.mj_model)
    prim = barrett.primitives
    depths = []
    for pose in (ring_grasp, deeper, shifted):
        d.qpos[:] = pose_to_qpos(barrett, pose)
        mujoco.mj_kinematics(barrett.mj_model, d)
        pts = solid_samples(prim.type, prim.size, d.geom_xpos[prim.geom_id],
                            d.geom_xmat[prim.geom_id].reshape(-1, 3, 3), 1e-3)
        ref = max(0.0, -float(exact_signed_distance(ring.mesh, pts).min()))
        depths.append(ref)
        assert penetration_depth(barrett, ring, pose, 1e-3) == pytest.approx(ref, abs=1e-9)
        assert penetration_depth_dense(barrett, ring, pose, 1e-3) == pytest.approx(ref, abs=1e-9)
    assert max(depths) > 2e-3  # the pushed poses do penetrate


def test_batched_depths_and_closing_equal_one_pose_at_a_time(barrett, ring, ring_grasp):
    """The batch functions send several grasps' points to libigl in one call: the same
    depths as the dense reference, and the closing rule computed pose by pose here."""
    from genusgrasp.hands import pose_to_qpos
    from genusgrasp.objects import exact_signed_distance
    from genusgrasp.physics import closing_directions_batch, penetration_depths

    lay = barrett.layout
    rng = np.random.default_rng(3)
    poses = np.repeat(ring_grasp[None], 6, axis=0)
    poses[:, lay.dofs] = np.clip(poses[:, lay.dofs] + rng.uniform(-0.1, 0.15, (6, lay.size - 6)),
                                 barrett.dof_lower, barrett.dof_upper)
    poses[:, lay.translation] += rng.normal(0, 0.004, (6, 3))
    poses[5, lay.translation] += 0.3  # far from the ring: no sample reaches libigl
    dense = [penetration_depth_dense(barrett, ring, p, 1e-3) for p in poses]
    depths = penetration_depths(barrett, ring, poses, 1e-3, group=4)
    np.testing.assert_array_equal(depths, dense)
    assert (depths[:5] > 0).any() and depths[5] == 0.0

    import mujoco

    m, d = barrett.mj_model, mujoco.MjData(barrett.mj_model)

    def pad_sd(p):
        d.qpos[:] = pose_to_qpos(barrett, p)
        mujoco.mj_kinematics(m, d)
        return exact_signed_distance(ring.mesh, d.site_xpos[barrett.pads.site_id])

    expect = np.zeros((len(poses), lay.size - 6))
    for i, pose in enumerate(poses):
        base = pad_sd(pose)
        for k in np.flatnonzero(barrett.closing):
            p = pose.copy()
            p[6 + k] = np.clip(p[6 + k] + 0.02 * barrett.closing[k], barrett.dof_lower[k],
                               barrett.dof_upper[k])
            delta = pad_sd(p) - base
            moved = np.abs(delta) > 1e-6
            if moved.any() and delta[moved].sum() < -1e-4:
                expect[i, k] = barrett.closing[k]
    got = closing_directions_batch(barrett, ring, poses, group=4)
    np.testing.assert_array_equal(got, expect)
    assert np.abs(got).sum() > 0 and not got[:, 0].any()  # the spread never squeezes


def test_grasp_around_the_ring_holds(barrett, ring, ring_grasp):
    # The closed fingers touch the ring (contact within 1.5 mm) without penetrating.
    assert penetration_depth(barrett, ring, ring_grasp, 5e-4) < 2e-3
    report = validate(ring_grasp[None], barrett, ring, progress=False)
    (rec,) = report["grasps"]
    assert not rec["rejected"]
    assert set(rec["directions"]) == set(DIRECTIONS)
    assert rec["held"], rec["directions"]
    for r in rec["directions"].values():
        assert r["displacement_m"] < 0.05 and r["rotation_deg"] < 15.0
    assert report["summary"]["success_rate"] == 1.0


def test_open_hand_and_unreachable_object_fail(barrett, ring, ring_grasp):
    opened = wrist_under_rim(barrett)
    far = ring_grasp.copy()
    far[:3] += [0.0, 0.0, -0.3]  # the closed hand 30 cm below the ring: nothing touches
    report = validate(np.stack([opened, far]), barrett, ring, progress=False)
    for rec in report["grasps"]:
        assert not rec["held"]
        # With nothing holding it, a 1 N pull on 0.1 kg moves the object far.
        assert max(r["displacement_m"] for r in rec["directions"].values()) > 0.05
    assert report["summary"]["success_rate"] == 0.0


def test_deep_penetration_is_rejected(barrett, ring, ring_grasp):
    deep = ring_grasp.copy()
    deep[2] += 0.03  # push the palm 3 cm into the ring
    report = validate(deep[None], barrett, ring, progress=False)
    (rec,) = report["grasps"]
    assert rec["penetration_m"] > 0.01
    assert rec["rejected"] and not rec["held"] and rec["directions"] == {}


def test_same_input_same_result_in_workers(barrett, ring, ring_grasp):
    poses = np.stack([ring_grasp, wrist_under_rim(barrett)])
    cfg = HoldTestConfig(pull_time=0.5)
    one = validate(poses, barrett, ring, config=cfg, progress=False)
    two = validate(poses, barrett, ring, config=cfg, progress=False, workers=2)
    assert one["grasps"] == two["grasps"]
    with pytest.raises(ValueError, match="friction"):
        validate(poses, barrett, ring, friction=-1.0, progress=False)


def test_protocols_set_the_contact_model(barrett, ring, ring_grasp):
    """standard: DexGraspBench's impratio 10 and friction 0.6 / 0.02 / 1e-4 on every hand and
    object geom, condim 6; strict: MuJoCo's impratio 1, the hand file's own torsional and
    rolling friction, condim 4."""
    import mujoco

    from genusgrasp.scene import HAND_PREFIX, build_scene

    for name, impratio, condim in (("standard", 10.0, 6), ("strict", 1.0, 4)):
        cfg = protocol_config(name)
        assert cfg.condim == condim
        model = build_scene(barrett, ring, ring_grasp, friction=cfg.friction,
                            torsional_friction=cfg.torsional_friction,
                            rolling_friction=cfg.rolling_friction, condim=cfg.condim,
                            impratio=cfg.impratio, parts=[]).compile()
        assert model.opt.impratio == pytest.approx(impratio)
        hand_geoms = [g for g in range(model.ngeom)
                      if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "")
                      .startswith(HAND_PREFIX) and model.geom_contype[g]]
        fr = model.geom_friction[hand_geoms]
        np.testing.assert_allclose(fr[:, 0], 0.6)
        if name == "standard":
            np.testing.assert_allclose(fr[:, 1:], [[0.02, 1e-4]] * len(fr))
        else:  # the Barrett file's own: friction="0.4 0.02 0.001"
            np.testing.assert_allclose(fr[:, 1:], [[0.02, 0.001]] * len(fr))
    with pytest.raises(ValueError, match="protocol"):
        protocol_config("lenient")


def test_settle_check_is_the_planners_filter(barrett, ring, ring_grasp):
    """Without pulls: the squeezed grasp settles with >= 2 fingers on the ring; an open hand
    below it touches nothing and fails."""
    opened = wrist_under_rim(barrett)
    report = validate(np.stack([ring_grasp, opened]), barrett, ring, pulls=False,
                      progress=False)
    good, bad = report["grasps"]
    assert good["settle"]["ok"] and good["settle"]["fingers"] >= 2
    assert good["settle"]["displacement_m"] < 0.01 and good["held"] is None
    assert good["directions"] == {}
    assert not bad["settle"]["ok"] and bad["settle"]["fingers"] == 0
    assert report["summary"]["settled"] == 1


def test_a_squeeze_may_not_lose_a_finger(barrett, ring, ring_grasp):
    """The ring grasp settles with some fingers on the ring; asking for one finger more than
    still touches (a grasp whose recorded contacts had more) fails the settle check."""
    report = validate(ring_grasp[None], barrett, ring, pulls=False, progress=False)
    touching = report["grasps"][0]["settle"]["fingers"]
    assert touching >= 2
    more = validate(ring_grasp[None], barrett, ring, pulls=False, progress=False,
                    min_fingers=[touching + 1])
    assert not more["grasps"][0]["settle"]["ok"]
    assert more["grasps"][0]["settle"]["fingers"] == touching
    same = validate(ring_grasp[None], barrett, ring, pulls=False, progress=False,
                    min_fingers=[touching])
    assert same["grasps"][0]["settle"]["ok"]
    with pytest.raises(ValueError, match="min_fingers"):
        validate(ring_grasp[None], barrett, ring, pulls=False, progress=False,
                 min_fingers=[2, 2])


def test_contact_fingers_counts_fingers_not_contacts(barrett):
    finger = np.asarray(barrett.primitives.finger)
    on = [int(np.flatnonzero(finger == f)[0]) for f in sorted(set(finger[finger >= 0]))]
    palm = int(np.flatnonzero(finger < 0)[0])
    geom = np.array([[on[0], on[0], on[1], palm], [on[2], -1, on[1], palm]])
    mask = np.array([[True, True, True, True], [True, True, False, False]])
    np.testing.assert_array_equal(contact_fingers(barrett, geom, mask), [2, 1])


def test_settle_fingers_spares_one_finger_of_four_or_more():
    # three fingers or fewer keep every one; more may lose one, down to three
    np.testing.assert_array_equal(settle_fingers([0, 1, 2, 3, 4, 5]), [2, 2, 2, 3, 3, 4])
    cfg = HoldTestConfig(settle_spare_above=4, settle_min_fingers=1)
    np.testing.assert_array_equal(settle_fingers([1, 4, 5, 6], cfg), [1, 4, 4, 5])


def test_stopping_at_the_first_failed_pull_keeps_the_verdicts(barrett, ring, ring_grasp):
    """``stop_at_failure`` (the planner's filter) ends a grasp's pulls at the first that
    fails: the same verdict, the same pulls before it, and the failed one stopped as soon
    as the object is past a limit. 10 N pulls (100 x the mass) tear the ring out along -y."""
    cfg = HoldTestConfig(pull_time=0.5, pull_factor=100.0)
    every = validate(ring_grasp[None], barrett, ring, config=cfg, progress=False)["grasps"][0]
    stop = validate(ring_grasp[None], barrett, ring, config=cfg, progress=False,
                    stop_at_failure=True)["grasps"][0]
    assert every["settle"] == stop["settle"] and every["settle"]["ok"]
    assert every["held"] is False and stop["held"] is False
    failed = [d for d in DIRECTIONS if not every["directions"][d]["held"]]
    first = DIRECTIONS.index(failed[0])
    assert list(stop["directions"]) == list(DIRECTIONS[:first + 1])
    for d in DIRECTIONS[:first]:
        assert stop["directions"][d] == every["directions"][d]
    cut, full = stop["directions"][DIRECTIONS[first]], every["directions"][DIRECTIONS[first]]
    assert not cut["held"]
    assert (cut["displacement_m"] >= cfg.max_displacement
            or cut["rotation_deg"] >= cfg.max_rotation_deg)
    assert cut["displacement_m"] <= full["displacement_m"]


def test_the_filter_skips_the_pulls_of_grasps_that_did_not_settle(barrett, ring, ring_grasp):
    """``pull_unsettled=False`` (the planner's filter) pulls only the grasps that settled:
    the same verdicts, and no pulls for the open hand that touches nothing."""
    poses = np.stack([ring_grasp, wrist_under_rim(barrett)])
    cfg = HoldTestConfig(pull_time=0.5)
    every = validate(poses, barrett, ring, config=cfg, progress=False)
    settled = validate(poses, barrett, ring, config=cfg, progress=False, pull_unsettled=False)
    assert [r["held"] for r in settled["grasps"]] == [r["held"] for r in every["grasps"]]
    assert [r["held"] for r in settled["grasps"]] == [True, False]
    good, bad = settled["grasps"]
    assert good["directions"] == every["grasps"][0]["directions"]
    assert not bad["settle"]["ok"] and bad["directions"] == {}
    assert set(every["grasps"][1]["directions"]) == set(DIRECTIONS)
