"""Shared fixtures: hands, objects and a grasp built by hand, loaded once per session.

JAX compiles once per function and shape, and the object fields and CoACD parts are
cached on disk, so everything heavy is session-scoped. The on-disk cache goes to a
per-session temporary folder unless ``GENUSGRASP_CACHE`` is set.
"""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")
# Compilation is more than half the suite's time: the tests compile with XLA's backend
# (LLVM) optimisation level 0, which compiles in about 60 % of the default's time and runs
# the compiled code about a quarter slower. Results match the default level's to float32
# rounding; benchmarks and plans outside the tests compile at the default level.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=0").strip()
if "GENUSGRASP_CACHE" not in os.environ:
    os.environ["GENUSGRASP_CACHE"] = tempfile.mkdtemp(prefix="genusgrasp-test-cache-")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

#: ``python -c`` code that runs the console script with SIGINT's default handler: a test
#: run started in the background of a non-interactive shell (``nohup pytest ... &``)
#: inherits SIGINT ignored, and so would the command the test interrupts.
CLI_WITH_SIGINT = ("import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
                   "from genusgrasp.cli import entry; entry()")


def torn_sphere(noise: float = 0.0, seed: int = 0) -> trimesh.Trimesh:
    """A scanned-style sphere (4 cm radius, open): five patches around random face normals
    torn out, and with ``noise`` each vertex's radius scaled by ``1 + noise * N(0, 1)``."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    v = sphere.vertices
    if noise:
        v = v * (1 + noise * rng.standard_normal((len(v), 1)))
    centres = sphere.face_normals[rng.choice(len(sphere.faces), 5, replace=False)]
    keep = np.all(sphere.face_normals @ centres.T < 0.97, axis=1)
    return trimesh.Trimesh(v, sphere.faces[keep], process=False)


def small_plan():
    """The planner's small test budget. test_planner and test_batch plan with it on the
    same worker, so its shapes compile once (and, for the batch's Ray workers, are loaded
    from JAX's persistent cache in the session's cache folder)."""
    from genusgrasp.planner import PlanConfig

    return PlanConfig().replace(samples_per_round=1000, rounds=2, validation_samples=500,
                                particles=32, iterations=60, refine_rounds=0,
                                polish_rounds=0)


@pytest.fixture(scope="session")
def small_mug_plan(barrett):
    """The Barrett hand's plan of the built-in mug at :func:`small_plan`'s budget, seed 0:
    planned once for test_planner and test_batch, which run on one worker."""
    from genusgrasp.objects import load_object
    from genusgrasp.planner import plan

    return plan(barrett, load_object("mug"), small_plan(), seed=0, progress=False)


# A thick ring in the x-z plane, its lower rim running along x just above the open
# Barrett fingers, thick enough (8 cm tube) that the flexed proximal links press on it.
RING_MAJOR, RING_MINOR = 0.075, 0.04
BARRETT_FINGER_TOP_Z = 0.104  # top of the open fingers (knuckle axis 0.093 + radius 0.011)


@pytest.fixture(scope="session")
def barrett():
    from genusgrasp.hands import load_hand

    return load_hand("barrett")


@pytest.fixture(scope="session")
def ring(tmp_path_factory):
    from genusgrasp.objects import load_object

    torus = trimesh.creation.torus(RING_MAJOR, RING_MINOR, major_sections=48,
                                   minor_sections=20)
    torus.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    path = tmp_path_factory.mktemp("ring") / "ring.obj"
    torus.export(path)
    return load_object(path, resolution=0.003, surface_samples=4096)


def wrist_under_rim(hand) -> np.ndarray:
    """Open Barrett pose with the ring's lower rim (centre (0, 0, -MAJOR)) just above it."""
    from genusgrasp.hands import rest_pose

    pose = rest_pose(hand)
    pose[:3] = [0.0, 0.0, -RING_MAJOR - (BARRETT_FINGER_TOP_Z + RING_MINOR + 0.003)]
    return pose


@pytest.fixture(scope="session")
def ring_grasp(barrett, ring):
    """Close each flexing finger to first touch, by bisection on the exact penetration."""
    from genusgrasp.physics import penetration_depth

    pose = wrist_under_rim(barrett)
    lay = barrett.layout
    for k, name in enumerate(lay.dof_names):
        if "spread" in name:
            continue
        lo, hi = 0.0, float(barrett.dof_upper[k])
        for _ in range(9):
            trial = pose.copy()
            trial[lay.dofs.start + k] = mid = 0.5 * (lo + hi)
            if penetration_depth(barrett, ring, trial, 1e-3) > 0.0:
                hi = mid
            else:
                lo = mid
        pose[lay.dofs.start + k] = lo
    return pose


def grasp_set_of(hand, obj, poses):
    """A GraspSet of the given poses, with their contacts and exact epsilon, as the
    archive would store them."""
    import jax.numpy as jnp

    from genusgrasp.grasps import make_grasp_set
    from genusgrasp.hands import batched_kinematics
    from genusgrasp.quality import epsilon_exact_batch, hand_contacts

    poses = np.asarray(poses, np.float64)
    frames = batched_kinematics(hand)(jnp.asarray(poses, jnp.float32))
    contacts = [hand_contacts(obj.field, type(frames)(*(f[i] for f in frames)),
                              contact_distance=0.004) for i in range(len(poses))]
    points = np.stack([np.asarray(c.points) for c in contacts])
    normals = np.stack([np.asarray(c.normals) for c in contacts])
    mask = np.stack([np.asarray(c.mask) for c in contacts])
    eps, _ = epsilon_exact_batch(points, normals, mask, obj.center_of_mass, obj.max_radius)
    return make_grasp_set(hand, obj, poses, eps, points, normals, mask,
                          history={"note": "built by hand"}, config={"test": True}, seed=0)


@pytest.fixture(scope="session")
def ring_grasp_set(barrett, ring, ring_grasp):
    """A GraspSet of two grasps (the closed grasp and a slightly turned copy) on the ring."""
    turned = ring_grasp.copy()
    turned[3:6] = [0.0, 0.0, 0.05]
    return grasp_set_of(barrett, ring, np.stack([ring_grasp, turned]))


def turned_about_ring_axis(pose, angle: float) -> np.ndarray:
    """``pose`` turned by ``angle`` about the ring's axis (world y, through the origin),
    which maps the ring onto itself: a grasp stays a grasp."""
    from scipy.spatial.transform import Rotation

    turn = Rotation.from_rotvec([0.0, angle, 0.0])
    out = np.array(pose, np.float64)
    out[:3] = turn.apply(out[:3])
    out[3:6] = (turn * Rotation.from_rotvec(out[3:6])).as_rotvec()
    return out


@pytest.fixture(scope="session")
def ring_around_set(barrett, ring, ring_grasp):
    """Eight grasps of the ring, the closed grasp turned about the ring's axis in steps of
    45 degrees, with different wrist positions, so each posture has one clear nearest."""
    return grasp_set_of(barrett, ring, [turned_about_ring_axis(ring_grasp, k * np.pi / 4)
                                        for k in range(8)])
