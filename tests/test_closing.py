"""GraspIt's approach and auto-grasp: fingers closed to contact, checked with python-fcl."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import wrist_under_rim
from genusgrasp.closing import closing_groups, make_closer
from genusgrasp.collision import CollisionConfig, make_collision
from genusgrasp.objects import object_arrays
from genusgrasp.physics import penetration_depth
from genusgrasp.quality import QualityConfig

fcl = pytest.importorskip("fcl")

from fcl_reference import FclScene  # noqa: E402


def test_closing_groups_of_the_barrett(barrett):
    names = barrett.layout.dof_names
    groups = [[names[i] for i in g] for g in closing_groups(barrett)]
    assert groups == [["f1"], ["f2"], ["f3"]]  # spread does not close


def test_auto_grasp_closes_every_finger_to_contact(barrett, ring):
    """From open poses under the ring's rim, each closed finger ends within the contact
    threshold of the mesh (python-fcl distance) and the hand penetrates at most twice the
    collision tolerance (exact dense check; the test's own grid errs by up to that)."""
    grip = jax.jit(make_closer(barrett, make_collision(barrett), retreat_distance=0.0,
                               steps=16, approach=False))
    arrays = object_arrays(ring)
    scene = FclScene(barrett, ring)
    threshold, tolerance = QualityConfig().contact_threshold, CollisionConfig().tolerance
    rng = np.random.default_rng(0)
    for _ in range(2):
        start = wrist_under_rim(barrett)
        start[:3] += rng.normal(scale=0.004, size=3)
        closed = np.asarray(grip(arrays, jnp.asarray(start, jnp.float32)), np.float64)
        assert np.all(closed[6:7] == start[6:7])  # the spread is not a closing DoF
        assert np.all(closed[7:] > 0.5)  # every finger flexed
        scene.place(closed)
        dist = [max(fcl.distance(g, scene.mesh_obj, fcl.DistanceRequest(),
                                 fcl.DistanceResult()), 0.0) for g in scene.geoms]
        for f in range(3):
            nearest = min(d for d, ff in zip(dist, barrett.primitives.finger, strict=True)
                          if ff == f)
            assert nearest <= threshold, f"finger {f} stopped {nearest * 1e3:.2f} mm short"
        assert penetration_depth(barrett, ring, closed, 5e-4) <= 2 * tolerance


def test_a_hand_that_flexes_towards_negative_angles_closes_onto_the_object(tmp_path):
    """The example gripper and its mirror image (joint axes reversed, ranges negated)
    grip a rod between their fingers: the mirror's fingers close towards their lower
    bounds and stop at the same places (DoFs negated)."""
    import trimesh

    from genusgrasp.hands import load_hand, rest_pose
    from genusgrasp.objects import load_object
    from test_hands import _mirrored_example

    rod = trimesh.creation.cylinder(radius=0.012, height=0.08, sections=48)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    rod.apply_translation([0.0, 0.0, 0.1])
    rod.export(tmp_path / "rod.obj")
    obj = object_arrays(load_object(tmp_path / "rod.obj", resolution=0.002))
    (tmp_path / "mirrored.xml").write_text(_mirrored_example())
    closed = []
    for hand in (load_hand("example"), load_hand(tmp_path / "mirrored.xml")):
        grip = jax.jit(make_closer(hand, make_collision(hand), retreat_distance=0.0,
                                   steps=16, approach=False))
        closed.append(np.asarray(grip(obj, jnp.asarray(rest_pose(hand), jnp.float32))))
    original, mirrored = closed
    assert np.all(original[6:] > 0.15)  # both fingers flexed onto the rod
    np.testing.assert_allclose(mirrored[6:], -original[6:], atol=0.02)


def test_a_finger_blocked_at_its_base_curls_its_outer_joints_around_the_object(tmp_path):
    """A rod across the five-finger hand's proximal phalanges stops each finger's group
    (MCP and the coupled PIP/DIP, moved together in proportion) early; the curl stage then
    flexes the outer DoF alone until the middle and distal phalanges touch too (GraspIt's
    autoGrasp: a link in contact stops its joint, the joints beyond it go on). Without the
    curl the outer DoF would stop at the same fraction of its range as the MCP. Barrett's
    one-DoF groups get no curl stage."""
    import trimesh

    from genusgrasp.closing import _closing_bounds, _stage_table
    from genusgrasp.hands import load_hand, rest_pose
    from genusgrasp.objects import load_object

    hand = load_hand("five_finger")
    rod = trimesh.creation.cylinder(radius=0.01, height=0.1, sections=48)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    rod.apply_translation([0.0, 0.12, 0.024])
    rod.export(tmp_path / "rod.obj")
    rod_obj = load_object(tmp_path / "rod.obj", resolution=0.002)
    obj = object_arrays(rod_obj)
    grip = jax.jit(make_closer(hand, make_collision(hand), retreat_distance=0.0, steps=16,
                               approach=False))
    closed = np.asarray(grip(obj, jnp.asarray(rest_pose(hand), jnp.float32)))
    opened, shut = _closing_bounds(hand)
    fraction = (closed[6:] - opened) / (shut - opened)  # of each DoF's closing range
    names = hand.layout.dof_names
    for f in ("FF", "MF", "RF", "LF"):
        mcp, outer = names.index(f"{f}J3"), names.index(f"{f}J2")
        assert fraction[mcp] < 0.4 and fraction[outer] > fraction[mcp] + 0.3, (
            f, fraction[mcp], fraction[outer])
    assert penetration_depth(hand, rod_obj, closed, 5e-4) <= 2 * CollisionConfig().tolerance
    barrett = load_hand("barrett")
    groups = closing_groups(barrett)
    assert len(_stage_table(barrett, groups, 0.0, False, False)[0]) == len(groups)
    assert len(_stage_table(hand, closing_groups(hand), 0.0, False, False)[0]) == 10


def test_the_approach_brings_the_fingers_not_the_palm_pads_to_the_object(barrett):
    """The grasp centre is the palm centre moved, within the palm plane, to the centre of
    the box around the fingers' centroids at half closure: on the five-finger hand 4 cm
    from the palm pads' centre (which sits near the thumb's base) towards the fingers,
    between the proximal phalanges and the thumb; on the Barrett hand, whose thumb opposes
    its two fingers across the palm, the palm centre itself."""
    from genusgrasp.closing import grasp_centre
    from genusgrasp.hands import load_hand

    hand = load_hand("five_finger")
    palm, centre = grasp_centre(hand, fingers=False), grasp_centre(hand)
    assert centre[2] == palm[2]  # in the palm plane
    np.testing.assert_allclose(centre[:2] - palm[:2], [0.007, 0.039], atol=0.002)
    assert 0.09 < centre[1] < 0.11  # the thumb's tip and the proximal phalanges
    palm, centre = grasp_centre(barrett, fingers=False), grasp_centre(barrett)
    np.testing.assert_allclose(palm, [0.0, 0.0, 0.08], atol=1e-6)
    np.testing.assert_allclose(centre, palm, atol=1e-6)


def test_batched_closer_equals_the_vmapped_one(barrett):
    """``make_closer(batched=True)``, every stage's samples of all candidates labelled in
    one batch (broad phase first), closes 16 near-surface states of the mug exactly as the
    vmapped per-state closer does (approach, aim, close: every kind of stage)."""
    from genusgrasp.cspace import sample_states
    from genusgrasp.hands import hand_span
    from genusgrasp.objects import load_object

    mug = load_object("mug", progress=False)
    arrays = object_arrays(mug)
    fns = make_collision(barrett)
    # mostly free starts; a colliding one is moved (or not) the same way by both
    x = jnp.asarray(sample_states(barrett, mug, 16, seed=4, near_surface=True,
                                  surface_offset=(0.002, 0.02), max_tilt=np.pi / 3),
                    jnp.float32)
    kw = dict(retreat_distance=0.5 * hand_span(barrett), steps=16)
    one = jax.jit(jax.vmap(make_closer(barrett, fns, **kw), in_axes=(None, 0)))
    batch = jax.jit(make_closer(barrett, fns, batched=True, **kw))
    expected, got = np.asarray(one(arrays, x)), np.asarray(batch(arrays, x))
    assert np.abs(expected - np.asarray(x)).max() > 0.1  # the closer moved the states
    np.testing.assert_array_equal(got, expected)
