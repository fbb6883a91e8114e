"""The MuJoCo hold test on grasps built by hand around a ring."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import wrist_under_rim
from genusgrasp.physics import (
    DIRECTIONS,
    HoldTestConfig,
    closing_directions,
    penetration_depth,
    validate,
)


def test_closing_directions_of_the_barrett(barrett, ring, ring_grasp):
    closing = closing_directions(barrett, ring, ring_grasp)
    names = list(barrett.layout.dof_names)
    for k, name in enumerate(names):
        if "spread" not in name:
            assert closing[k] == 1.0, name  # flexion presses the pads into the ring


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
