"""MuJoCo scenes of a grasp: the hand fixed at a grasp pose, the object a free body.

MuJoCo collides a mesh as its convex hull, which would fill the holes of a high-genus
object (a ring becomes a disc). The object's collision geometry is therefore its CoACD
convex decomposition (cached on disk by mesh hash and parameters; CoACD runs in a child
interpreter, because on some meshes it ends its process with a C++ assertion); the
original mesh is added as a visual-only geom. The same scene serves ``genusgrasp export``
and the hold test of :mod:`genusgrasp.physics`.

Scene layout (names in the compiled model):

* ``hand_base``: a body fixed at the grasp's wrist pose; the hand file, prepared as
  :func:`genusgrasp.hands.hand_file_spec` describes (mesh collision geoms kept), is
  attached below it at ``Hand.frame`` with the name prefix ``hand/`` (joints, actuators,
  equalities, sites).
* ``object``: a free body (joint ``object_free``) of ``object_mass`` kg with the mesh's
  inertia (uniform density), collision geoms ``object_part_<i>`` and the visual geom
  ``object_visual``. The object frame is the mesh frame; it starts at the origin.
* keyframe ``grasp``: finger joints at the grasp posture, actuator targets equal to it.
* options: ``timestep`` (default 2 ms), implicitfast integrator, elliptic friction cones,
  gravity on by default (the hold test switches it off).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import subprocess
import sys
import tempfile
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from genusgrasp._assets import cache_dir
from genusgrasp._io import atomic_path, atomic_write_bytes
from genusgrasp.errors import UserError
from genusgrasp.geometry import rotvec_to_quat
from genusgrasp.hands import (
    WRIST_BODY,
    check_pose,
    copy_sizes,
    hand_file_spec,
    pose_to_qpos,
)
from genusgrasp.objects import ObjectError

HAND_PREFIX = "hand/"
HAND_BASE = "hand_base"
OBJECT_BODY = "object"
OBJECT_JOINT = "object_free"
KEYFRAME = "grasp"
DEFAULT_OBJECT_MASS = 0.1  # kg
DEFAULT_FRICTION = 0.6  # tangential friction coefficient of hand-object contacts
DEFAULT_TIMESTEP = 0.002  # s
COACD_THRESHOLD = 0.03  # CoACD concavity threshold (fraction of the object's size)


def _coacd_version() -> str:
    try:
        return importlib.metadata.version("coacd")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        return "unknown"


#: CoACD's run in a child interpreter (numpy and coacd only): argv = mesh .npz, output
#: .npz, threshold, seed, preprocess mode. CoACD stops the whole process with a C++
#: assertion on some meshes (degenerate or nearly coplanar triangles); in a child that
#: costs the child, not a plan's minutes of work.
_COACD_SCRIPT = """
import sys
import coacd
import numpy as np
src, dst, threshold, seed, mode = sys.argv[1:6]
with np.load(src) as data:
    mesh = coacd.Mesh(data["vertices"], data["faces"])
coacd.set_log_level("error")
parts = coacd.run_coacd(mesh, threshold=float(threshold), seed=int(seed), preprocess_mode=mode)
vs = [np.asarray(v, np.float64) for v, _ in parts]
fs = [np.asarray(f, np.int64) for _, f in parts]
with open(dst, "wb") as fh:
    np.savez(fh, vertices=np.concatenate(vs), faces=np.concatenate(fs),
             vertex_offsets=np.cumsum([0] + [len(v) for v in vs]),
             face_offsets=np.cumsum([0] + [len(f) for f in fs]))
"""


def _run_coacd(vertices: np.ndarray, faces: np.ndarray, threshold: float, seed: int,
               mode: str) -> tuple[list[tuple[np.ndarray, np.ndarray]] | None, str]:
    """CoACD in a child interpreter: ``(parts, "")``, or ``(None, why)`` if it died."""
    with tempfile.TemporaryDirectory(prefix="genusgrasp-coacd-") as tmp:
        src, dst = Path(tmp) / "mesh.npz", Path(tmp) / "parts.npz"
        np.savez(src, vertices=np.asarray(vertices, np.float64),
                 faces=np.asarray(faces, np.int64))
        proc = subprocess.run([sys.executable, "-c", _COACD_SCRIPT, str(src), str(dst),
                               repr(float(threshold)), str(int(seed)), mode],
                              capture_output=True, text=True)
        if proc.returncode != 0 or not dst.is_file():
            code = proc.returncode
            why = (f"signal {-code}" if code < 0 else f"exit status {code}")
            last = proc.stderr.strip().splitlines()[-1:] if proc.stderr.strip() else []
            return None, why + (f": {last[0][:200]}" if last else "")
        return _read_parts(dst), ""


def _read_parts(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The convex parts of a ``.npz`` in the cache's format (concatenated vertices and
    faces with their offsets; the child of :func:`_run_coacd` writes the same)."""
    with np.load(path, allow_pickle=False) as data:
        verts, faces = data["vertices"], data["faces"]
        vo, fo = data["vertex_offsets"], data["face_offsets"]
    return [(verts[vo[i]:vo[i + 1]], faces[fo[i]:fo[i + 1]]) for i in range(len(vo) - 1)]


def _isolated_coacd(obj, threshold: float, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """CoACD on ``obj.mesh`` in a child process; when it crashes, once more with CoACD's
    own manifold preprocessing (``preprocess_mode="on"``, a remesh), with a warning."""
    v, f = np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces)
    parts, why = _run_coacd(v, f, threshold, seed, "auto")
    if parts is not None:
        return parts
    warnings.warn(f"convex decomposition (CoACD) of {obj.name!r} crashed ({why}); retrying "
                  "with CoACD's manifold preprocessing, which remeshes the object for "
                  "physics", stacklevel=3)
    parts, why2 = _run_coacd(v, f, threshold, seed, "on")
    if parts is None:
        raise ObjectError(
            f"convex decomposition (CoACD) of {obj.name!r} crashed twice ({why}; then "
            f"{why2}); the mesh likely has degenerate or self-intersecting faces: load it "
            "with repair=True (--repair on the command line) or fix it in a mesh editor")
    return parts


def convex_decomposition(obj, *, threshold: float = COACD_THRESHOLD, seed: int = 0,
                         cache: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """CoACD convex decomposition of an object's mesh, cached by mesh hash.

    Args:
        obj: a :class:`~genusgrasp.objects.GraspObject`.
        threshold: CoACD's concavity threshold (smaller: more, tighter parts).
        seed: CoACD's random seed.
        cache: read and write the on-disk cache (``cache_dir()/coacd``).

    Returns:
        A list of convex parts, each ``(vertices (v, 3) float64, faces (f, 3) int64)``.
    """
    key = hashlib.sha256(
        f"{obj.hash}:{threshold}:{seed}:{_coacd_version()}".encode()).hexdigest()[:24]
    path = cache_dir() / "coacd" / f"{key}.npz"
    if cache and path.is_file():
        try:
            return _read_parts(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            warnings.warn(f"the cached convex decomposition {path} is damaged "
                          f"({type(exc).__name__}); recomputing it", stacklevel=2)
    out = _isolated_coacd(obj, threshold, seed)
    if cache:
        vo = np.cumsum([0] + [len(v) for v, _ in out])
        fo = np.cumsum([0] + [len(f) for _, f in out])
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, vertices=np.concatenate([v for v, _ in out]),
                         faces=np.concatenate([f for _, f in out]),
                         vertex_offsets=vo, face_offsets=fo)
    return out


def _object_inertia(obj, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (3,) and full inertia [ixx, iyy, izz, ixy, ixz, iyz] at it."""
    mesh = obj.mesh
    inertia = np.asarray(mesh.moment_inertia, float) * (mass / float(mesh.mass))
    full = np.array([inertia[0, 0], inertia[1, 1], inertia[2, 2],
                     inertia[0, 1], inertia[0, 2], inertia[1, 2]])
    return np.asarray(mesh.center_mass, float), full


def _parent_child_pairs(hand) -> list[tuple[str, str]]:
    """Body pairs whose contacts MuJoCo filters in the free-wrist hand model.

    MuJoCo ignores contacts between a body and its parent (compared by weld group),
    except where the parent is welded to the world. In a scene whose hand base is fixed
    the palm is welded to the world, so without explicit excludes every proximal link
    would collide with the palm it is hinged to.
    """
    m = hand.mj_model
    weld, parent = m.body_weldid, m.body_parentid
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(m.nbody)]
    pairs = []
    for y in range(1, m.nbody):
        up = weld[parent[weld[y]]]
        if up == 0 or weld[y] == up:
            continue
        for x in range(1, m.nbody):
            if weld[x] == up and names[x] != WRIST_BODY and names[y] != WRIST_BODY:
                pairs.append((names[x], names[y]))
    return pairs


def build_scene(hand, obj, pose, *, object_mass: float = DEFAULT_OBJECT_MASS,
                friction: float = DEFAULT_FRICTION, torsional_friction: float | None = None,
                rolling_friction: float | None = None, condim: int = 4,
                impratio: float | None = None, gravity: bool = True,
                timestep: float = DEFAULT_TIMESTEP,
                parts: list[tuple[np.ndarray, np.ndarray]] | None = None) -> mujoco.MjSpec:
    """A MuJoCo scene of one grasp (see the module docstring for its layout).

    Args:
        hand: the :class:`~genusgrasp.hands.Hand`.
        obj: the :class:`~genusgrasp.objects.GraspObject`.
        pose: (size,) the grasp's pose vector.
        object_mass: the object's mass in kg.
        friction: tangential friction of every hand and object geom (MuJoCo takes the
            larger of the two geoms' coefficients, so both are set).
        torsional_friction, rolling_friction: the same for the torsional and rolling
            coefficients (None: the hand file's own, and 0.005 / 1e-4 on the object).
        condim: contact dimensionality of the object's geoms (4: torsional friction,
            6: rolling too); MuJoCo uses the larger of the two geoms'.
        impratio: MuJoCo's frictional-to-normal impedance ratio (None: MuJoCo's 1).
        gravity: gravity along -z (9.81 m/s^2) or none.
        timestep: the simulation time step in seconds.
        parts: the object's convex parts (default: :func:`convex_decomposition`).

    Returns:
        The scene's :class:`mujoco.MjSpec` with the keyframe ``grasp``.
    """
    pose = check_pose(hand, pose)
    if pose.ndim != 1:
        raise UserError("build_scene takes one pose vector")
    if parts is None:
        parts = convex_decomposition(obj)

    spec = mujoco.MjSpec()
    spec.modelname = f"{hand.name}_on_{obj.name}"
    spec.compiler.autolimits = True
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.gravity = [0.0, 0.0, -9.81 if gravity else 0.0]
    if impratio is not None:
        spec.option.impratio = float(impratio)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=64, height=64,
                     rgb1=[0.95, 0.96, 0.98], rgb2=[0.75, 0.80, 0.88])

    lay = hand.layout
    base = spec.worldbody.add_body(name=HAND_BASE, pos=pose[lay.translation],
                                   quat=rotvec_to_quat(pose[lay.rotation], np))
    # The hand as load_hand prepared it (wrist joints locked, tendon couplings), but with
    # its mesh collision geoms kept: MuJoCo collides them as their convex hulls.
    hand_spec, _, _ = hand_file_spec(hand.path, fit_meshes=False)
    for geom in hand_spec.geoms:
        geom.friction = [friction,
                         geom.friction[1] if torsional_friction is None else torsional_friction,
                         geom.friction[2] if rolling_friction is None else rolling_friction]
        geom.margin, geom.gap = 0.0, 0.0
    copy_sizes(spec, hand_spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec.attach(hand_spec, frame=base.add_frame(pos=hand.frame[:3], quat=hand.frame[3:]),
                    prefix=HAND_PREFIX)
    for a, b in _parent_child_pairs(hand):
        spec.add_exclude(bodyname1=HAND_PREFIX + a, bodyname2=HAND_PREFIX + b)

    body = spec.worldbody.add_body(name=OBJECT_BODY)
    body.add_freejoint(name=OBJECT_JOINT)
    com, full = _object_inertia(obj, object_mass)
    body.explicitinertial = True
    body.mass = object_mass
    body.ipos = com
    body.fullinertia = full
    for i, (verts, faces) in enumerate(parts):
        name = f"object_part_{i}"
        spec.add_mesh(name=name, uservert=verts.ravel().tolist(),
                      userface=faces.ravel().tolist())
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name,
                      contype=1, conaffinity=1, condim=int(condim), group=3,
                      friction=[friction,
                                0.005 if torsional_friction is None else torsional_friction,
                                0.0001 if rolling_friction is None else rolling_friction],
                      rgba=[0.3, 0.6, 0.9, 0.5])
    spec.add_mesh(name="object_visual", uservert=np.asarray(obj.mesh.vertices).ravel().tolist(),
                  userface=np.asarray(obj.mesh.faces).ravel().tolist())
    body.add_geom(name="object_visual", type=mujoco.mjtGeom.mjGEOM_MESH,
                  meshname="object_visual", contype=0, conaffinity=0, group=1,
                  rgba=[0.85, 0.55, 0.25, 1.0])

    model = spec.compile()
    qpos, ctrl = hand_state(hand, model, scene_index(hand, model), pose)
    spec.add_key(name=KEYFRAME, qpos=qpos, ctrl=ctrl)
    return spec


class SceneIndex(NamedTuple):
    """Where the hand's state lives in a scene model (``HAND_PREFIX`` names)."""

    scene_qpos: np.ndarray  # (k,) int, scene qpos addresses of the hand's finger joints
    hand_qpos: np.ndarray   # (k,) int, their addresses in the free-wrist hand model
    actuators: np.ndarray   # (nu,) int, scene ids of the hand's actuators, in hand order


def scene_index(hand, model: mujoco.MjModel) -> SceneIndex:
    """The :class:`SceneIndex` of ``hand`` in a compiled scene ``model``."""
    hm = hand.mj_model
    joints = [j for j in range(hm.njnt) if hm.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    scene = [model.jnt_qposadr[model.joint(
        HAND_PREFIX + mujoco.mj_id2name(hm, mujoco.mjtObj.mjOBJ_JOINT, j)).id] for j in joints]
    acts = [model.actuator(HAND_PREFIX + mujoco.mj_id2name(hm, mujoco.mjtObj.mjOBJ_ACTUATOR, a)).id
            for a in range(hm.nu)]
    return SceneIndex(np.asarray(scene, int), np.asarray([hm.jnt_qposadr[j] for j in joints], int),
                      np.asarray(acts, int))


def hand_state(hand, model: mujoco.MjModel, index: SceneIndex, pose,
               dofs=None) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (nq,), ctrl (nu,))`` of a scene with the hand's fingers at ``pose`` and its
    actuators aiming at ``dofs`` (default: the pose's own DoFs); the rest at ``qpos0``."""
    qpos = np.array(model.qpos0)
    qpos[index.scene_qpos] = np.asarray(pose_to_qpos(hand, pose), np.float64)[index.hand_qpos]
    target = np.asarray(pose, np.float64)[hand.layout.dofs] if dofs is None else dofs
    ctrl = np.zeros(model.nu)
    ctrl[index.actuators] = np.asarray(target, np.float64)[hand.actuator_dof]
    return qpos, ctrl


def export_scene(hand, obj, pose, path, **kwargs) -> Path:
    """Write a self-contained MJCF scene of one grasp (meshes inline) atomically.

    The file loads with ``mujoco.MjModel.from_xml_path`` and in MuJoCo's viewer; reset
    to the keyframe ``grasp`` to see the grasp. Keyword arguments go to
    :func:`build_scene`.
    """
    path = Path(path)
    if path.suffix != ".xml":
        raise UserError(f"a MuJoCo scene is an .xml file; got {path.name!r}")
    spec = build_scene(hand, obj, pose, **kwargs)
    spec.compile()
    atomic_write_bytes(path, spec.to_xml().encode())
    return path
