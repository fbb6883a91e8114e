"""genusgrasp: stable grasps of multi-fingered hands on rigid objects of any genus.

Configuration-space learning (SVM) and a jitted, vmapped particle swarm in JAX, after
Tian, Wang, Manocha and Zhang, "Interactive Grasping for High-genus Objects using
Configuration Space Learning".

    >>> import genusgrasp as gg
    >>> hand, obj = gg.load_hand("barrett"), gg.load_object("mug")
    >>> grasps = gg.plan(hand, obj, seed=0)          # Algorithm 1, paper settings
    >>> grasps.save("mug_barrett.npz")
    >>> idx, dist = grasps.nearest(posture)           # run-time query
    >>> report = gg.validate(grasps, hand, obj)       # MuJoCo hold test

The public names below are imported on first use, so that ``import genusgrasp`` and
the command line start quickly.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import TYPE_CHECKING

# MuJoCo picks its GL backend when it is first imported, and every genusgrasp module that
# imports it runs this file first: on a Linux machine without a display, render headless.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

# XLA's CPU backend hands some elementwise+reduce fusions to YNNPACK; on the collision
# kernels (gathers from the distance field feeding min-reductions) that is 1.3-2x slower
# than XLA's own loops (benchmarks/README.md, "Profile"). The flag is read when JAX first
# starts its CPU backend, so it applies unless JAX ran before genusgrasp was imported.
# An XLA_FLAGS that already sets it, or GENUSGRASP_XLA_DEFAULTS=0, is left alone; so is a
# jaxlib other than the pinned 0.10 series (XLA aborts on a flag it does not know).


def _jaxlib_series() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return ".".join(version("jaxlib").split(".")[:2])
    except PackageNotFoundError:
        return ""


if (os.environ.get("GENUSGRASP_XLA_DEFAULTS", "1") != "0"
        and "ynn_fusion_type" not in os.environ.get("XLA_FLAGS", "")
        and _jaxlib_series() == "0.10"):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_experimental_ynn_fusion_type=").strip()

# JAX's persistent compilation cache: a hand's compiled stages are kept on disk (in the
# genusgrasp cache, ``$GENUSGRASP_CACHE`` or ``~/.cache/genusgrasp``, under ``jax/``), so
# every later process planning with the same shapes (a second ``genusgrasp plan``, each
# ``genusgrasp batch`` worker) loads them instead of compiling again: on 2 cores a small
# Barrett plan (the tests' budget) takes 40 s in a second process instead of 200 s in the
# first. Of those 40 s, 17 s are tracing, which no cache saves, 7 s lowering and 4 s loading
# its compilations (62 of them, 140 s to compile cold, when measured; 57 now that a short
# last swarm chunk and the learning stage reuse compiled shapes, README). An explicit
# JAX_COMPILATION_CACHE_DIR (or jax_compilation_cache_dir) is left alone;
# GENUSGRASP_JAX_CACHE=0 turns it off. Every compilation is kept, however short (the
# Barrett hand's 62 take 3.7 MB).
_JAX_CACHE_LIMIT = 1 << 30  # bytes; the oldest entries are dropped beyond it


def _jax_cache() -> None:
    if os.environ.get("GENUSGRASP_JAX_CACHE", "1") == "0":
        return
    root = os.environ.get("GENUSGRASP_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "genusgrasp")
    folder = os.path.join(root, "jax")
    if "jax" in sys.modules:  # JAX read its settings already: set them on its config
        config = sys.modules["jax"].config
        if not config.jax_compilation_cache_dir:
            config.update("jax_compilation_cache_dir", folder)
            config.update("jax_compilation_cache_max_size", _JAX_CACHE_LIMIT)
            config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    elif "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
        os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(_JAX_CACHE_LIMIT))
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


_jax_cache()

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    # objects
    "BUILTIN_OBJECTS": "objects", "GraspObject": "objects", "ObjectError": "objects",
    "ObjectArrays": "objects", "ObjectField": "objects", "closest": "objects",
    "list_objects": "objects", "load_object": "objects", "object_arrays": "objects",
    "sdf": "objects", "sdf_gradient": "objects",
    # hands
    "BUILTIN_HANDS": "hands", "Hand": "hands", "HandError": "hands", "HandFrames": "hands",
    "Pads": "hands", "PoseLayout": "hands", "Primitives": "hands",
    "batched_kinematics": "hands", "check_pose": "hands", "hand_span": "hands",
    "frames_in_batches": "hands",
    "closing_signs": "hands", "describe_hand": "hands", "hand_file_spec": "hands",
    "list_hands": "hands", "PadLayout": "pads", "place_pads": "pads",
    "write_padded_hand": "pads", "gymnasium_shadow_hand": "pads",
    "load_hand": "hands", "make_kinematics": "hands", "pose_to_qpos": "hands",
    "qpos_to_pose": "hands", "rest_pose": "hands",
    # collision
    "CollisionConfig": "collision", "CollisionFns": "collision",
    "CollisionResult": "collision", "label_states": "collision",
    "make_batch_clamp": "collision", "make_clamp": "collision",
    "make_collision": "collision",
    # geometry
    "quat_angle": "geometry", "quat_to_rotvec": "geometry", "rotvec_to_matrix": "geometry",
    "rotvec_to_quat": "geometry",
    # quality
    "Contacts": "quality", "QualityConfig": "quality", "epsilon_estimate": "quality",
    "epsilon_exact": "quality", "epsilon_exact_batch": "quality",
    "hand_contacts": "quality", "wrench_directions": "quality",
    # search
    "CSpaceConfig": "cspace", "learn_cspace": "cspace", "initial_particles": "cspace",
    "sample_states": "cspace",
    "EnergyParams": "energy", "make_energy": "energy",
    "PSOParams": "pso", "SwarmState": "pso", "make_swarm": "pso", "run_loop": "pso",
    "make_closer": "closing", "ArchiveConfig": "archive", "StableArchive": "archive",
    "PlanConfig": "planner", "plan": "planner", "clear_caches": "planner",
    "demo_config": "planner", "SearchConfig": "search", "search_functions": "search",
    # results and their use
    "GraspFileError": "grasps", "GraspSet": "grasps", "load_grasps": "grasps",
    "HoldTestConfig": "physics", "validate": "physics", "contact_fingers": "physics",
    "settle_fingers": "physics",
    "build_scene": "scene", "export_scene": "scene", "convex_decomposition": "scene",
    "render_grasps": "render", "render_hand": "render",
    "GraspViewer": "viewer",
    # many pairs
    "BatchReport": "batch", "Dataset": "batch", "Pair": "batch", "export_dataset": "batch",
    "load_dataset": "batch", "read_manifest": "batch", "run_batch": "batch",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'genusgrasp' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"genusgrasp.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # pragma: no cover - static analysers see the real imports
    from genusgrasp.archive import ArchiveConfig, StableArchive  # noqa: F401
    from genusgrasp.batch import (  # noqa: F401
        BatchReport,
        Dataset,
        Pair,
        export_dataset,
        load_dataset,
        read_manifest,
        run_batch,
    )
    from genusgrasp.closing import make_closer  # noqa: F401
    from genusgrasp.collision import (  # noqa: F401
        CollisionConfig,
        CollisionFns,
        CollisionResult,
        label_states,
        make_batch_clamp,
        make_clamp,
        make_collision,
    )
    from genusgrasp.cspace import (  # noqa: F401
        CSpaceConfig,
        initial_particles,
        learn_cspace,
        sample_states,
    )
    from genusgrasp.energy import EnergyParams, make_energy  # noqa: F401
    from genusgrasp.geometry import (  # noqa: F401
        quat_angle,
        quat_to_rotvec,
        rotvec_to_matrix,
        rotvec_to_quat,
    )
    from genusgrasp.grasps import GraspFileError, GraspSet, load_grasps  # noqa: F401
    from genusgrasp.hands import (  # noqa: F401
        BUILTIN_HANDS,
        Hand,
        HandError,
        HandFrames,
        Pads,
        PoseLayout,
        Primitives,
        batched_kinematics,
        check_pose,
        closing_signs,
        describe_hand,
        frames_in_batches,
        hand_file_spec,
        hand_span,
        list_hands,
        load_hand,
        make_kinematics,
        pose_to_qpos,
        qpos_to_pose,
        rest_pose,
    )
    from genusgrasp.objects import (  # noqa: F401
        BUILTIN_OBJECTS,
        GraspObject,
        ObjectArrays,
        ObjectError,
        ObjectField,
        closest,
        list_objects,
        load_object,
        object_arrays,
        sdf,
        sdf_gradient,
    )
    from genusgrasp.pads import (  # noqa: F401
        PadLayout,
        gymnasium_shadow_hand,
        place_pads,
        write_padded_hand,
    )
    from genusgrasp.physics import HoldTestConfig, validate  # noqa: F401
    from genusgrasp.planner import PlanConfig, clear_caches, demo_config, plan  # noqa: F401
    from genusgrasp.pso import PSOParams, SwarmState, make_swarm, run_loop  # noqa: F401
    from genusgrasp.quality import (  # noqa: F401
        Contacts,
        QualityConfig,
        epsilon_estimate,
        epsilon_exact,
        epsilon_exact_batch,
        hand_contacts,
        wrench_directions,
    )
    from genusgrasp.render import render_grasps, render_hand  # noqa: F401
    from genusgrasp.scene import build_scene, convex_decomposition, export_scene  # noqa: F401
    from genusgrasp.search import SearchConfig, search_functions  # noqa: F401
    from genusgrasp.viewer import GraspViewer  # noqa: F401
