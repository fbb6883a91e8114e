"""Hand models: MJCF loading, pose layout, DoF coupling, contact pads and batched kinematics.

A hand MJCF describes a hand on a fixed base (no free joint). :func:`load_hand` adds a free
wrist above the file's bodies with :class:`mujoco.MjSpec`, so that
``qpos = [wrist position (3), wrist quaternion (4, wxyz), finger joints...]``.

Conventions (see ``assets/hands/README.md``):

* Base frame: the palm faces +z of the base frame (approach direction); fingers extend
  roughly along +y (Barrett, five-finger hand: in the palm plane) or +z (example gripper).
* Pose vector: wrist translation (3, metres), wrist rotation vector (3, axis * angle,
  radians), then the hand's actuated DoFs; see :class:`PoseLayout`.
* DoFs are the position actuators: each drives one joint (``<position joint=...>``).
  Every other finger joint is coupled by a joint equality ``<joint joint1=J joint2=K
  polycoef="c0 c1 0 0 0"/>`` (J = c0 + c1 * K, linear). This gives the linear map
  ``finger qpos = coupling @ dofs + coupling_offset``.
* Contact pads: sites named ``contact_*``; the outward normal is the site's z axis.
* Collision primitives: every geom with contype or conaffinity non-zero; only capsule,
  sphere, box and cylinder are accepted.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from genusgrasp._assets import assets_dir
from genusgrasp.errors import UserError
from genusgrasp.geometry import GEOM_NAMES, quat_to_rotvec, rotvec_to_quat

# mujoco.mjx prints "Failed to import warp" on stdout when the optional GPU backend is
# absent; that line would corrupt the command line's JSON output, so it is swallowed.
with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
    warnings.simplefilter("ignore")
    from mujoco import mjx

__all__ = [
    "BUILTIN_HANDS",
    "Hand",
    "HandError",
    "HandFrames",
    "Pads",
    "PoseLayout",
    "Primitives",
    "batched_kinematics",
    "body_fingers",
    "check_pose",
    "closing_signs",
    "describe_hand",
    "frames_in_batches",
    "hand_file_spec",
    "hand_span",
    "list_hands",
    "load_hand",
    "make_kinematics",
    "pose_to_qpos",
    "qpos_to_pose",
    "reference_kinematics",
    "rest_pose",
]

BUILTIN_HANDS: tuple[str, ...] = ("barrett", "five_finger", "example")
PAD_PREFIX = "contact_"
WRIST_BODY = "genusgrasp_wrist"
WRIST_JOINT = "genusgrasp_wrist_free"
ALLOWED_GEOMS: dict[int, str] = GEOM_NAMES


class HandError(UserError):
    """A hand file or a hand pose is not usable; the message says what to change."""


class PoseLayout(NamedTuple):
    """Named slices of the pose vector ``[translation (3), rotation vector (3), dofs]``."""

    size: int  # 6 + n_dofs
    translation: slice  # slice(0, 3), metres
    rotation: slice  # slice(3, 6), rotation vector (axis * angle), radians
    dofs: slice  # slice(6, size)
    dof_names: tuple[str, ...]


class Pads(NamedTuple):
    """Contact pads: sites named ``contact_*``; outward normal = site z axis."""

    names: tuple[str, ...]
    site_id: np.ndarray  # (p,) int, MuJoCo site ids
    body: np.ndarray  # (p,) int, body id of each pad


class Primitives(NamedTuple):
    """Every collision geom of the hand (contype or conaffinity non-zero)."""

    names: tuple[str, ...]
    geom_id: np.ndarray  # (g,) int
    type: np.ndarray  # (g,) int, mjtGeom codes
    size: np.ndarray  # (g, 3) float, MuJoCo geom_size
    body: np.ndarray  # (g,) int
    pos: np.ndarray  # (g, 3) float, local to body
    mat: np.ndarray  # (g, 3, 3) float, local to body
    self_pairs: np.ndarray  # (k, 2) int, primitive index pairs on non-adjacent bodies
    finger: np.ndarray  # (g,) int, finger of each primitive (body_fingers), -1 the palm


class Hand(NamedTuple):
    """A loaded hand: models, pose layout, coupling map, pads and collision primitives."""

    name: str
    path: str
    hash: str  # sha256 hex of the MJCF file's bytes
    mj_model: mujoco.MjModel  # with free wrist; geom_margin / geom_gap zeroed
    mjx_model: mjx.Model
    layout: PoseLayout
    coupling: np.ndarray  # (n_finger_qpos, n_dofs)
    coupling_offset: np.ndarray  # (n_finger_qpos,)
    dof_lower: np.ndarray  # (n_dofs,)
    dof_upper: np.ndarray  # (n_dofs,)
    pads: Pads
    primitives: Primitives
    actuator_dof: np.ndarray  # (n_actuators,) int, dof driven by each actuator
    frame: np.ndarray  # (7,) pose (pos, quat wxyz) of the file's world frame in the wrist's
    closing: np.ndarray  # (n_dofs,) float, +1 / -1 closing direction, 0 not closing
    closing_groups: tuple[np.ndarray, ...]  # DoF index groups that close one finger each
    dof_finger: np.ndarray  # (n_dofs,) int, finger each DoF moves (-1 none or several)
    n_fingers: int
    min_fingers: int  # fingers (not the palm) a stable grasp must touch with
    palm_pads: np.ndarray  # (k,) int, indices of the pads on the palm
    notes: tuple[str, ...]  # what load_hand adapted in the file, one line each
    key: str  # sha256 hex of everything compiled functions of the hand depend on


def content_key(hand_fields: dict) -> str:
    """sha256 hex of a hand's content: the model arrays kinematics and collision read, the
    coupling, bounds, pads, primitives and structure (not its name or path), so compiled
    functions are shared by hands of the same content (a renamed copy of a file)."""
    m = hand_fields["mj_model"]
    h = hashlib.sha256()
    for name in ("body_pos", "body_quat", "body_parentid", "jnt_type", "jnt_axis", "jnt_pos",
                 "jnt_qposadr", "jnt_bodyid", "site_pos", "site_quat", "site_bodyid",
                 "geom_pos", "geom_quat", "geom_size", "geom_type", "geom_bodyid",
                 "geom_rbound"):
        h.update(np.ascontiguousarray(getattr(m, name)).tobytes())
    for name in ("frame", "coupling", "coupling_offset", "dof_lower", "dof_upper", "closing",
                 "dof_finger", "palm_pads", "actuator_dof"):
        h.update(np.ascontiguousarray(hand_fields[name], np.float64).tobytes())
    for group in hand_fields["closing_groups"]:
        h.update(b"|" + np.asarray(group, np.int64).tobytes())
    for part in (*hand_fields["pads"][1:], *hand_fields["primitives"][1:]):
        h.update(np.ascontiguousarray(part).tobytes())
    h.update(repr((hand_fields["layout"], hand_fields["min_fingers"],
                   hand_fields["n_fingers"])).encode())
    return h.hexdigest()


class HandFrames(NamedTuple):
    """World frames of the pads and primitives for one pose (or a batch, leading axis b)."""

    pad_pos: jax.Array  # (p, 3) world pad positions
    pad_normal: jax.Array  # (p, 3) world unit outward pad normals
    geom_pos: jax.Array  # (g, 3) world position of each primitive
    geom_mat: jax.Array  # (g, 3, 3) world orientation of each primitive


# ----------------------------------------------------------------------------- preparation
#
# A hand file as it comes from another project is turned into the hand genusgrasp plans
# with, by editing its MjSpec (the file itself is never changed):
#
# * the palm is found (``_palm``); joints on the palm and above it (a wrist, an arm) are
#   locked at their reference position (``ref``, normally 0); actuators, tendons, sensors
#   and equalities on locked joints go, and so do the geoms of the bodies above the palm
#   (the free wrist takes the arm's place);
# * a fixed tendon that ties two finger joints tightly becomes a joint equality;
# * finger joints that no actuator drives and nothing couples are locked;
# * mesh collision geoms become a fitted box or capsule (planning model only; the
#   simulation keeps the mesh);
# * the wrist frame is the palm body's frame turned so that +z is the palm normal.

#: Names of the optional ``<custom>`` entries (``<numeric>`` / ``<text>``) a hand file may
#: carry to override what is read from the model; see assets/hands/README.md.
CUSTOM_PALM = "genusgrasp_palm"  # text: the palm body's name
CUSTOM_PALM_NORMAL = "genusgrasp_palm_normal"  # numeric (3): palm normal in the palm frame
CUSTOM_MIN_FINGERS = "genusgrasp_min_fingers"  # numeric (1): fingers a grasp must use
CUSTOM_CLOSING = "genusgrasp_closing_"  # numeric (1) per DoF: +1, -1 or 0 (not closing)
CUSTOM_KEEP_ARM = "genusgrasp_keep_arm"  # numeric (1): 1 keeps the geoms above the palm

#: A fixed tendon over two joints whose length range is at most this many radians of
#: joint motion wide (width / sum |coef|) couples them (the Shadow hand's J1/J0).
TENDON_COUPLING_WIDTH = 0.3


def _custom(spec: mujoco.MjSpec) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    numerics = {n.name: np.asarray(n.data, np.float64) for n in spec.numerics}
    texts = {t.name: str(t.data) for t in spec.texts}
    return numerics, texts


def _compile(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return spec.compile()
    except Exception as exc:
        raise HandError(f"cannot compile hand file {str(path)!r}: "
                        f"{' '.join(str(exc).split())}") from exc


def _children(m: mujoco.MjModel) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(m.nbody)]
    for b in range(1, m.nbody):
        kids[int(m.body_parentid[b])].append(b)
    return kids


def _palm(m: mujoco.MjModel, texts: dict[str, str], path: Path) -> int:
    """The palm body: the first body, from the root down, below which two or more
    chains carry joints (or the body named by ``genusgrasp_palm``)."""
    if CUSTOM_PALM in texts:
        name = texts[CUSTOM_PALM].strip()
        pid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if pid < 0:
            raise HandError(f"{path.name}: <text name=\"{CUSTOM_PALM}\"> names body {name!r}, "
                            "which the file does not have")
        return int(pid)
    kids = _children(m)
    jointed = np.zeros(m.nbody, bool)
    for b in range(m.nbody - 1, 0, -1):
        jointed[b] = m.body_jntnum[b] > 0 or any(jointed[c] for c in kids[b])
    roots = [b for b in kids[0] if jointed[b]]
    if len(roots) != 1:
        raise HandError(
            f"{path.name}: {len(roots)} bodies under <worldbody> carry joints; a hand file "
            "holds one hand: one root body (the palm, or a mount or arm above it)")
    b = roots[0]
    while True:
        below = [c for c in kids[b] if jointed[c]]
        if len(below) >= 2:
            return b
        if not below:
            raise HandError(
                f"{path.name}: no body has two or more jointed chains (fingers) below it, so "
                f"the palm cannot be found; name it with <custom><text name=\"{CUSTOM_PALM}\" "
                "data=\"BODY\"/></custom>")
        b = below[0]


def _tendon_joints(m: mujoco.MjModel, t: int) -> list[tuple[int, float]] | None:
    """``[(joint, coef), ...]`` of a fixed tendon, None for a spatial one."""
    adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
    out = []
    for w in range(adr, adr + num):
        if m.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT:
            return None
        out.append((int(m.wrap_objid[w]), float(m.wrap_prm[w])))
    return out


def _fit_primitive(verts: np.ndarray) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, str]:
    """The smaller of a box and a capsule that contain ``verts`` (v, 3) (geom frame):
    ``(mjtGeom, size (3,), pos (3,), quat (4,), description)``, pose in the geom frame."""
    import trimesh

    hull = trimesh.convex.convex_hull(verts) if len(verts) >= 4 else None
    if hull is not None and hull.volume > 1e-15:
        to_box, extents = trimesh.bounds.oriented_bounds(hull)
        box_frame = np.linalg.inv(to_box)
    else:
        lo, hi = verts.min(0), verts.max(0)
        box_frame, extents = np.eye(4), hi - lo
        box_frame[:3, 3] = 0.5 * (lo + hi)
    rot, centre = box_frame[:3, :3], box_frame[:3, 3]
    half = np.maximum(0.5 * np.asarray(extents, np.float64), 1e-5)
    local = (verts - centre) @ rot
    axis = int(np.argmax(half))
    others = [i for i in range(3) if i != axis]
    radial = np.linalg.norm(local[:, others], axis=1)
    radius = max(float(radial.max()), 1e-5)
    reach = np.abs(local[:, axis]) - np.sqrt(np.maximum(radius ** 2 - radial ** 2, 0.0))
    length = max(float(reach.max()), 0.0)
    box_volume = 8.0 * float(np.prod(half))
    capsule_volume = np.pi * radius ** 2 * 2.0 * length + 4.0 / 3.0 * np.pi * radius ** 3
    quat = np.zeros(4)
    if capsule_volume < box_volume:
        # the capsule's axis is its z: turn the box frame's `axis` onto z
        perm = {0: [1, 2, 0], 1: [2, 0, 1], 2: [0, 1, 2]}[axis]
        mat = rot[:, perm]
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(mat).ravel())
        size = np.array([radius, length, 0.0])
        text = f"a capsule (radius {radius * 1e3:.1f} mm, length {2 * length * 1e3:.1f} mm)"
        return int(mujoco.mjtGeom.mjGEOM_CAPSULE), size, centre, quat, text
    if np.linalg.det(rot) < 0:
        rot = rot * np.array([1.0, 1.0, -1.0])
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
    text = "a box ({} mm)".format(" x ".join(f"{2e3 * h:.1f}" for h in half))
    return int(mujoco.mjtGeom.mjGEOM_BOX), half, centre, quat, text


def _compose(pos_a, quat_a, pos_b, quat_b) -> tuple[np.ndarray, np.ndarray]:
    """Pose a * pose b (b given in a's frame)."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat_a, np.float64))
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, np.asarray(quat_a, np.float64), np.asarray(quat_b, np.float64))
    return np.asarray(pos_a) + rot.reshape(3, 3) @ np.asarray(pos_b), quat


def _delete_referring(spec: mujoco.MjSpec, m: mujoco.MjModel, joints: set[int]) -> None:
    """Delete the joints ``joints`` (model ids) and every actuator, sensor, equality and
    tendon that refers to them."""
    names = {m.joint(j).name for j in joints}
    if "" in names:
        raise HandError("a joint genusgrasp must lock (above the palm, or driven and coupled "
                        "by nothing) has no name; name every joint of the hand file")
    tendons = [t for t in range(m.ntendon)
               if any(int(m.wrap_objid[w]) in joints
                      and m.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT
                      for w in range(int(m.tendon_adr[t]),
                                     int(m.tendon_adr[t] + m.tendon_num[t])))]
    tendon_names = {m.tendon(t).name for t in tendons}
    spec_tendons = list(spec.tendons)
    for a in list(spec.actuators):
        if a.target in names or (a.target and a.target in tendon_names):
            spec.delete(a)
    for s in list(spec.sensors):
        if s.objname in names or (s.objname and s.objname in tendon_names):
            spec.delete(s)
    for e in list(spec.equalities):
        if e.type == mujoco.mjtEq.mjEQ_JOINT and (e.name1 in names or e.name2 in names):
            spec.delete(e)
    for t in sorted(tendons, reverse=True):
        spec.delete(spec_tendons[t])
    for j in list(spec.joints):
        if j.name in names:
            spec.delete(j)


def hand_file_spec(path: str | os.PathLike, *, fit_meshes: bool = True
                   ) -> tuple[mujoco.MjSpec, np.ndarray, tuple[str, ...]]:
    """The hand file as genusgrasp uses it (see the comment above): ``(spec, frame,
    notes)``. ``frame`` (7,) is the pose (position, quaternion wxyz) at which the file's
    world frame is attached below the wrist; ``notes`` say, one line each, what was
    changed. ``fit_meshes=False`` keeps mesh collision geoms (the simulation scene)."""
    path = Path(path)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser message
        raise HandError(f"cannot parse hand file {str(path)!r}: "
                        f"{' '.join(str(exc).split())}") from exc
    if not spec.worldbody.bodies:
        raise HandError(
            f"{path.name}: the file has no bodies under <worldbody>; a hand is a tree of "
            "bodies (palm, then fingers) with contact_* pad sites (see "
            "assets/hands/README.md)")
    if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in spec.joints):
        raise HandError(
            f"{path.name}: the file has a free joint; describe the hand on a fixed base "
            "(load_hand adds the free wrist)")
    numerics, texts = _custom(spec)
    notes: list[str] = []
    _absolute_asset_paths(spec, path)
    m = _compile(spec, path)
    palm = _palm(m, texts, path)
    palm_name = m.body(palm).name
    if not palm_name:
        raise HandError(f"{path.name}: the palm body (body {palm}) has no name; name it")

    # Bodies and geoms outside the hand's tree (a floor, targets) would ride on the wrist.
    root = palm
    while m.body_parentid[root] != 0:
        root = int(m.body_parentid[root])
    for body in list(spec.worldbody.bodies):
        if body.name != m.body(root).name:
            notes.append(f"dropped body {body.name!r}: it is not part of the hand's tree")
            spec.delete(body)
    for geom in list(spec.worldbody.geoms):
        notes.append(f"dropped world geom {geom.name or '(unnamed)'!r}")
        spec.delete(geom)

    # Joints on the palm and above it: locked.
    above, b = [], palm
    while b != 0:
        above.extend(range(int(m.body_jntadr[b]), int(m.body_jntadr[b] + m.body_jntnum[b])))
        b = int(m.body_parentid[b])
    locked = set(above)
    if above:
        notes.append("locked the wrist/arm joints above the palm at their reference "
                     f"position: {', '.join(m.joint(j).name for j in sorted(above))}")
    # The arm above the palm: the free wrist takes its place, so its geoms are dropped
    # (``genusgrasp_keep_arm`` = 1 keeps them, rigid with the palm).
    keep_arm = CUSTOM_KEEP_ARM in numerics and float(numerics[CUSTOM_KEEP_ARM][0]) != 0.0
    arm = set()
    b = int(m.body_parentid[palm])
    while b != 0:
        arm.add(m.body(b).name)
        b = int(m.body_parentid[b])
    dropped = [g for g in spec.geoms if g.parent.name in arm]
    if dropped and not keep_arm:
        for g in dropped:
            spec.delete(g)
        notes.append(f"dropped the {len(dropped)} geoms of the bodies above the palm "
                     f"({', '.join(sorted(arm))}): the free wrist takes the arm's place")

    # Tight fixed tendons over two finger joints: a joint equality.
    driven = {int(m.actuator_trnid[a, 0]) for a in range(m.nu)
              if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    tendon_driven = {int(m.actuator_trnid[a, 0]) for a in range(m.nu)
                     if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON}
    coupled = {int(m.eq_obj1id[e]) for e in range(m.neq)
               if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT and m.eq_active0[e]}
    for t in range(m.ntendon):
        wraps = _tendon_joints(m, t)
        if (wraps is None or len(wraps) != 2 or not m.tendon_limited[t] or t in tendon_driven
                or any(j in locked for j, _ in wraps)):
            continue
        lo, hi = (float(v) for v in m.tendon_range[t])
        if (hi - lo) / sum(abs(c) for _, c in wraps) > TENDON_COUPLING_WIDTH:
            continue
        free = [(j, c) for j, c in wraps if j not in driven and j not in coupled]
        if not free:
            continue
        (ja, ca), (jb, cb) = free[0], next(w for w in wraps if w[0] != free[0][0])
        qa0 = float(m.qpos0[m.jnt_qposadr[ja]])
        qb0 = float(m.qpos0[m.jnt_qposadr[jb]])
        c1 = -cb / ca
        c0 = (0.5 * (lo + hi) - cb * qb0) / ca - qa0
        data = np.zeros(m.eq_data.shape[1])
        data[:2] = (c0, c1)
        spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=m.joint(ja).name,
                          name2=m.joint(jb).name, data=data,
                          name=f"genusgrasp_coupling_{m.tendon(t).name or t}")
        coupled.add(ja)
        notes.append(f"tendon {m.tendon(t).name or t!r} couples {m.joint(ja).name} = "
                     f"{c0:+.4g} {c1:+.4g} * {m.joint(jb).name}")

    # Finger joints nothing drives or couples: locked.
    in_tendon = {j for t in tendon_driven for j, _ in (_tendon_joints(m, t) or [])}
    idle = [j for j in range(m.njnt) if j not in locked and j not in driven
            and j not in coupled and j not in in_tendon]
    if idle:
        notes.append("locked the finger joints that no actuator drives and no equality or "
                     f"tendon couples: {', '.join(m.joint(j).name for j in idle)}")
    locked |= set(idle)
    if locked:
        _delete_referring(spec, m, locked)

    # Mesh collision geoms: a fitted primitive.
    if fit_meshes:
        m = _compile(spec, path)
        spec_geoms = list(spec.geoms)
        by_name = {g.name: g for g in spec_geoms if g.name}
        for g in range(m.ngeom):
            if (m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or m.geom_bodyid[g] == 0
                    or (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0)):
                continue
            gname = m.geom(g).name
            if gname not in by_name:
                raise HandError(f"{path.name}: collision mesh geom #{g} has no name; name it "
                                "so that it can be approximated by a primitive")
            mesh = int(m.geom_dataid[g])
            adr, num = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
            verts = np.asarray(m.mesh_vert[adr:adr + num], np.float64)
            gtype, size, pos, quat, text = _fit_primitive(verts)
            pos, quat = _compose(m.geom_pos[g], m.geom_quat[g], pos, quat)
            old = by_name[gname]
            body = old.parent
            attrs = dict(name=gname, type=mujoco.mjtGeom(gtype), size=size, pos=pos,
                         quat=quat, contype=int(m.geom_contype[g]),
                         conaffinity=int(m.geom_conaffinity[g]), condim=int(m.geom_condim[g]),
                         friction=np.asarray(m.geom_friction[g]), group=int(m.geom_group[g]),
                         rgba=np.asarray(m.geom_rgba[g]))
            spec.delete(old)
            body.add_geom(**attrs)
            message = f"{path.name}: collision geom {gname!r} is a mesh; approximated by {text}"
            warnings.warn(message, stacklevel=3)
            notes.append(f"collision geom {gname!r} is a mesh; approximated by {text}")

    # The wrist frame: the palm body's frame, +z turned onto the palm normal.
    m = _compile(spec, path)
    palm = m.body(palm_name).id
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    normal = _palm_normal(m, palm, numerics, path)
    align = np.zeros(4)
    z = np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(normal - z) > 1e-9:
        axis = np.cross(normal, z)
        s, c = np.linalg.norm(axis), float(normal @ z)
        axis = axis / s if s > 1e-9 else np.array([1.0, 0.0, 0.0])
        mujoco.mju_axisAngle2Quat(align, axis, float(np.arctan2(s, c)))
    else:
        align[0] = 1.0
    inv_pos, inv_quat = np.zeros(3), np.zeros(4)
    mujoco.mju_negPose(inv_pos, inv_quat, d.xpos[palm], d.xquat[palm])
    pos, quat = _compose(np.zeros(3), align, inv_pos, inv_quat)
    if np.allclose(pos, 0.0, atol=1e-12) and np.allclose(quat, [1, 0, 0, 0], atol=1e-12):
        pos, quat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    else:
        notes.append(f"wrist frame: the palm body {palm_name!r}, palm normal {np.round(normal, 3)} "
                     "of its frame turned onto +z")
    return spec, np.concatenate([pos, quat]), tuple(notes)


def _absolute_asset_paths(spec: mujoco.MjSpec, path: Path) -> None:
    """Make the spec's mesh, texture, height-field and skin files absolute, so that the
    spec still finds them once attached to a scene elsewhere or written as XML."""
    base = path.resolve().parent
    for items, folder in ((spec.meshes, spec.meshdir), (spec.textures, spec.texturedir),
                          (spec.hfields, spec.meshdir), (spec.skins, spec.meshdir)):
        root = base / folder if folder else base
        for item in items:
            file = getattr(item, "file", "")
            if file and not Path(file).is_absolute():
                item.file = str((root / file).resolve())


def _palm_normal(m: mujoco.MjModel, palm: int, numerics: dict, path: Path) -> np.ndarray:
    """Palm normal in the palm body's frame: ``genusgrasp_palm_normal``, else the mean z
    axis of the palm's pads, else +z."""
    if CUSTOM_PALM_NORMAL in numerics:
        n = numerics[CUSTOM_PALM_NORMAL]
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise HandError(f"{path.name}: <numeric name=\"{CUSTOM_PALM_NORMAL}\"> must hold "
                            "3 numbers, a non-zero vector in the palm body's frame")
        return n / np.linalg.norm(n)
    sites = [s for s in range(m.nsite) if m.site_bodyid[s] == palm
             and m.site(s).name.startswith(PAD_PREFIX)]
    if not sites:
        return np.array([0.0, 0.0, 1.0])
    z = np.zeros((len(sites), 3))
    for k, s in enumerate(sites):
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, m.site_quat[s])
        z[k] = mat.reshape(3, 3)[:, 2]
    n = z.sum(0)
    if np.linalg.norm(n) < 1e-6:
        return np.array([0.0, 0.0, 1.0])
    return n / np.linalg.norm(n)


# ----------------------------------------------------------------------------- loading


def _resolve_path(name_or_path: str | os.PathLike) -> tuple[str, Path]:
    text = os.fspath(name_or_path)
    if text in BUILTIN_HANDS:
        return text, assets_dir() / "hands" / f"{text}.xml"
    path = Path(text).expanduser()
    if not path.is_file():
        raise HandError(
            f"hand file {str(path)!r} does not exist; give one of the built-in hands "
            f"{', '.join(BUILTIN_HANDS)} or the path of an MJCF file"
        )
    return path.stem, path.resolve()


_SIZES = ("njmax", "nconmax", "nstack", "nuserdata", "nuser_body", "nuser_jnt", "nuser_geom",
          "nuser_site", "nuser_cam", "nuser_tendon", "nuser_actuator", "nuser_sensor")


def copy_sizes(parent: mujoco.MjSpec, child: mujoco.MjSpec) -> None:
    """Give ``parent`` the size fields (``<size nuser_jnt=...>`` etc.) that ``child`` sets,
    before ``child`` is attached to it (MuJoCo otherwise prints an attach conflict)."""
    for name in _SIZES:
        value = getattr(child, name, -1)
        if value != -1 and getattr(parent, name, -1) == -1:
            setattr(parent, name, value)


def _wrap_with_wrist(child: mujoco.MjSpec, frame: np.ndarray) -> mujoco.MjSpec:
    """Return a new spec: world -> free wrist body -> the child file's bodies (names kept),
    attached at ``frame`` (7,) (position, quaternion wxyz) in the wrist's frame."""
    parent = mujoco.MjSpec()
    parent.modelname = child.modelname
    for field in ("degree", "eulerseq", "autolimits", "boundmass", "boundinertia"):
        setattr(parent.compiler, field, getattr(child.compiler, field))
    for field in ("timestep", "integrator", "gravity", "cone", "impratio", "iterations"):
        setattr(parent.option, field, getattr(child.option, field))
    copy_sizes(parent, child)
    wrist = parent.worldbody.add_body(name=WRIST_BODY)
    wrist.add_freejoint(name=WRIST_JOINT)
    frame = wrist.add_frame(pos=frame[:3], quat=frame[3:])
    # An empty prefix keeps the file's names; MuJoCo warns that such a model may not save
    # back to XML, which does not matter here, so the warning is silenced.
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            parent.attach(child, frame=frame, prefix="")
    finally:
        mujoco.set_mju_user_warning(previous)
    return parent


def _is_position_actuator(m: mujoco.MjModel, i: int) -> bool:
    return (
        m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
        and m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_AFFINE
        and np.isclose(m.actuator_biasprm[i, 1], -m.actuator_gainprm[i, 0])
    )


def _coupling_from_model(m: mujoco.MjModel, path: Path):
    """Derive DoFs, the linear coupling map and DoF bounds from actuators, joint equalities
    and tendon actuators.

    A position actuator on a joint makes that joint a DoF. A position actuator on a fixed
    tendon ``L = sum c_i q_i`` makes the tendon length a DoF; its joints (those nothing
    else drives or couples) take the smallest motion that gives that length,
    ``q_i = c_i L / sum c_j^2``. Joint equalities couple the rest. A DoF's bounds are its
    joint's (or tendon's) range, or the actuator's ctrlrange, narrowed so that every joint
    coupled to it alone stays within its own range.
    """
    njnt = m.njnt
    finger_joints = list(range(1, njnt))  # joint 0 is the free wrist
    one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    for j in finger_joints:
        if int(m.jnt_type[j]) not in one_dof:
            raise HandError(
                f"{path.name}: joint {m.joint(j).name!r} is a free or ball joint; a hand file "
                "describes the hand on a fixed base with hinge/slide finger joints only"
            )
    qidx = {j: int(m.jnt_qposadr[j]) - 7 for j in finger_joints}
    n_fq = m.nq - 7
    if m.nu == 0:
        raise HandError(
            f"{path.name}: no actuators; every DoF is a <position joint=...> actuator"
        )
    dof_target: list[tuple[str, int]] = []  # ("joint" | "tendon", id)
    dof_names: list[str] = []
    actuator_dof = np.zeros(m.nu, dtype=np.int64)
    for a in range(m.nu):
        aname = m.actuator(a).name or f"actuator{a}"
        trn = m.actuator_trntype[a]
        target_id = int(m.actuator_trnid[a, 0])
        if trn == mujoco.mjtTrn.mjTRN_JOINT:
            target = ("joint", target_id)
            label = m.joint(target_id).name
        elif trn == mujoco.mjtTrn.mjTRN_TENDON and _tendon_joints(m, target_id):
            target = ("tendon", target_id)
            label = m.tendon(target_id).name or f"tendon{target_id}"
        else:
            raise HandError(
                f"{path.name}: actuator {aname!r} drives neither a joint nor a fixed tendon; "
                "the hand convention needs <position joint=...> or <position tendon=...> "
                "actuators (couple other joints with <equality joint>)")
        if not _is_position_actuator(m, a):
            raise HandError(f"{path.name}: actuator {aname!r} is not a <position> actuator")
        if target not in dof_target:
            dof_target.append(target)
            dof_names.append(m.actuator(a).name or label)
        actuator_dof[a] = dof_target.index(target)
    n_dofs = len(dof_target)

    rows: dict[int, tuple[np.ndarray, float]] = {}
    for k, (kind, t) in enumerate(dof_target):
        if kind == "joint":
            e = np.zeros(n_dofs)
            e[k] = 1.0
            rows[t] = (e, 0.0)
    pending: dict[int, tuple[int, float, float]] = {}
    for e in range(m.neq):
        if m.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT or not m.eq_active0[e]:
            continue
        j1, j2 = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
        coef = np.asarray(m.eq_data[e, :5], dtype=np.float64)
        name1 = m.joint(j1).name
        if np.any(coef[2:] != 0.0):
            raise HandError(
                f"{path.name}: joint equality on {name1!r} is not linear (polycoef terms 3-5 "
                "must be 0); only linear couplings are supported"
            )
        if j1 in rows or j1 in pending:
            raise HandError(
                f"{path.name}: joint {name1!r} is both actuated/coupled more than once; each "
                "finger joint is either driven by one DoF or coupled by one joint equality"
            )
        pending[j1] = (j2, float(coef[0]), float(coef[1]))
    for k, (kind, t) in enumerate(dof_target):
        if kind != "tendon":
            continue
        wraps = [(j, c) for j, c in _tendon_joints(m, t) if j not in rows and j not in pending]
        if not wraps:
            raise HandError(f"{path.name}: every joint of tendon {dof_names[k]!r} is driven or "
                            "coupled otherwise, so the tendon's actuator moves nothing")
        norm = sum(c * c for _, c in wraps)
        for j, c in wraps:
            e = np.zeros(n_dofs)
            e[k] = c / norm
            rows[j] = (e, 0.0)
    while pending:
        progress = False
        for j1, (j2, c0, c1) in list(pending.items()):
            q1_0 = float(m.qpos0[m.jnt_qposadr[j1]])
            if j2 < 0:
                rows[j1] = (np.zeros(n_dofs), q1_0 + c0)
            elif j2 in rows:
                q2_0 = float(m.qpos0[m.jnt_qposadr[j2]])
                r2, o2 = rows[j2]
                # MuJoCo: q1 - q1_0 = c0 + c1 (q2 - q2_0)
                rows[j1] = (c1 * r2, q1_0 + c0 + c1 * (o2 - q2_0))
            else:
                continue
            del pending[j1]
            progress = True
        if not progress:
            names = ", ".join(m.joint(j).name for j in pending)
            raise HandError(f"{path.name}: joint couplings form a cycle or dangle: {names}")
    coupling = np.zeros((n_fq, n_dofs))
    offset = np.zeros(n_fq)
    for j in finger_joints:
        if j not in rows:
            raise HandError(
                f"{path.name}: joint {m.joint(j).name!r} is neither driven by a position "
                "actuator nor coupled by a joint equality; add one of the two"
            )
        coupling[qidx[j]], offset[qidx[j]] = rows[j]

    lower = np.zeros(n_dofs)
    upper = np.zeros(n_dofs)
    for k, (kind, t) in enumerate(dof_target):
        limited = m.jnt_limited[t] if kind == "joint" else m.tendon_limited[t]
        if limited:
            lower[k], upper[k] = m.jnt_range[t] if kind == "joint" else m.tendon_range[t]
        else:
            acts = [a for a in range(m.nu) if actuator_dof[a] == k and m.actuator_ctrllimited[a]]
            if not acts:
                raise HandError(
                    f"{path.name}: DoF {dof_names[k]!r} has no joint range and no ctrlrange; "
                    "give the joint a range"
                )
            lower[k], upper[k] = m.actuator_ctrlrange[acts[0]]
    # Narrow a DoF's range so that the joints coupled to it alone stay within theirs.
    for j in finger_joints:
        row, off = coupling[qidx[j]], offset[qidx[j]]
        ks = np.flatnonzero(np.abs(row) > 1e-12)
        if len(ks) != 1 or not m.jnt_limited[j] or dof_target[ks[0]] == ("joint", j):
            continue
        k = int(ks[0])
        a, b = sorted((float(r) - off) / row[k] for r in m.jnt_range[j])
        lo, hi = max(lower[k], a), min(upper[k], b)
        if hi - lo > 1e-9 and (lo > lower[k] + 1e-9 or hi < upper[k] - 1e-9):
            lower[k], upper[k] = lo, hi
    return tuple(dof_names), coupling, offset, lower, upper, actuator_dof


def _pads(m: mujoco.MjModel, path: Path) -> Pads:
    ids = [i for i in range(m.nsite) if m.site(i).name.startswith(PAD_PREFIX)]
    if not ids:
        raise HandError(
            f"{path.name}: no contact pads (sites named {PAD_PREFIX}*); write a copy with pads "
            f"on every finger link and the palm with `genusgrasp pads {path} --out "
            f"{path.stem}_pads.xml`, or add them by hand (see assets/hands/README.md)"
        )
    return Pads(
        names=tuple(m.site(i).name for i in ids),
        site_id=np.asarray(ids, dtype=np.int64),
        body=np.asarray(m.site_bodyid[ids], dtype=np.int64),
    )


def body_fingers(m: mujoco.MjModel) -> np.ndarray:
    """``(nbody,)`` int: the finger each body belongs to, -1 for the palm (and the world).

    A finger is a kinematic chain below the palm that carries joints: walking up from a
    body to the free wrist, its finger is the highest body on the way with a joint of its
    own (every body below a finger's first joint moves with that finger). Bodies with no
    joint above them are the palm. Fingers are numbered in body order.
    """
    wrist_joint = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    wrist = int(m.jnt_bodyid[wrist_joint[0]]) if wrist_joint else 0
    root = np.full(m.nbody, -1)
    for b in range(m.nbody):
        c = b
        while c not in (0, wrist):
            if m.body_jntnum[c] > 0:
                root[b] = c
            c = int(m.body_parentid[c])
    roots = sorted({int(r) for r in root if r >= 0})
    return np.asarray([roots.index(int(r)) if r >= 0 else -1 for r in root], np.int64)


def _primitives(m: mujoco.MjModel, path: Path) -> Primitives:
    ids = [
        g for g in range(m.ngeom)
        if (m.geom_contype[g] != 0 or m.geom_conaffinity[g] != 0) and m.geom_bodyid[g] != 0
    ]
    for g in ids:
        if int(m.geom_type[g]) not in ALLOWED_GEOMS:
            gname = m.geom(g).name or f"#{g}"
            tname = mujoco.mjtGeom(int(m.geom_type[g])).name.replace("mjGEOM_", "").lower()
            raise HandError(
                f"{path.name}: collision geom {gname!r} is a {tname}; hand collision supports "
                f"only {', '.join(sorted(ALLOWED_GEOMS.values()))} (approximate it with those, "
                "or set contype=\"0\" conaffinity=\"0\" to make it visual only)"
            )
    mats = np.zeros((len(ids), 9))
    for k, g in enumerate(ids):
        mujoco.mju_quat2Mat(mats[k], m.geom_quat[g])
    body = np.asarray(m.geom_bodyid[ids], dtype=np.int64)
    parent = m.body_parentid
    excluded = {(int(s) >> 16, int(s) & 0xFFFF) for s in m.exclude_signature}
    pairs = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            ba, bb = int(body[a]), int(body[b])
            if ba == bb or parent[ba] == bb or parent[bb] == ba:
                continue
            if (min(ba, bb), max(ba, bb)) in excluded:
                continue
            ga, gb = ids[a], ids[b]
            if not (m.geom_contype[ga] & m.geom_conaffinity[gb]
                    or m.geom_contype[gb] & m.geom_conaffinity[ga]):
                continue
            pairs.append((a, b))
    # Explicit <contact><pair> entries between two hand geoms collide whatever their
    # contype and conaffinity (the Shadow hand's self collisions are written so).
    index = {g: k for k, g in enumerate(ids)}
    for p in range(m.npair):
        a, b = index.get(int(m.pair_geom1[p])), index.get(int(m.pair_geom2[p]))
        if a is not None and b is not None and body[a] != body[b]:
            pairs.append((min(a, b), max(a, b)))
    pairs = sorted(set(pairs))
    return Primitives(
        finger=body_fingers(m)[body],
        names=tuple(m.geom(g).name or f"geom{g}" for g in ids),
        geom_id=np.asarray(ids, dtype=np.int64),
        type=np.asarray(m.geom_type[ids], dtype=np.int64),
        size=np.asarray(m.geom_size[ids], dtype=np.float64),
        body=body,
        pos=np.asarray(m.geom_pos[ids], dtype=np.float64),
        mat=mats.reshape(-1, 3, 3),
        self_pairs=np.asarray(pairs, dtype=np.int64).reshape(-1, 2),
    )


def load_hand(name_or_path: str | os.PathLike) -> Hand:
    """Load a built-in hand (``"barrett"``, ``"five_finger"``, ``"example"``) or an MJCF file.

    The file is prepared as :func:`hand_file_spec` describes (wrist and arm joints above
    the palm locked, tendon couplings, mesh collision geoms fitted), a free wrist is added,
    and the hand's structure is read from the model: fingers (:func:`body_fingers`), the
    palm's pads, each DoF's closing sign (:func:`closing_signs`), the closing groups
    (:func:`closing_groups`) and the fingers a grasp must use (``genusgrasp_min_fingers``,
    default 2). ``Hand.notes`` lists what was adapted.

    Args:
        name_or_path: built-in name or path of an MJCF file following the hand convention.

    Returns:
        Hand with a free wrist, zeroed geom margins/gaps, the MJX model, the pose layout,
        the DoF -> finger qpos coupling, pads, collision primitives and structure.

    Raises:
        HandError: missing file, malformed XML, no ``contact_*`` sites, unsupported collision
            geoms, or actuators/couplings that do not follow the convention.
    """
    name, path = _resolve_path(name_or_path)
    data = path.read_bytes()
    head = data[:4096].decode("utf-8", errors="replace")
    if path.suffix.lower() == ".urdf" or "<robot" in head and "<mujoco" not in head:
        raise HandError(
            f"{path.name} is a URDF file; genusgrasp reads MJCF hands: convert it (MuJoCo's "
            "`compile` tool or mujoco.MjModel.from_xml_path then mj_saveLastXML) and add "
            "contact_* pad sites (see assets/hands/README.md)")
    child, frame, notes = hand_file_spec(path)
    numerics, _ = _custom(child)
    try:
        spec = _wrap_with_wrist(child, frame)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = spec.compile()
    except Exception as exc:
        raise HandError(f"cannot compile hand file {str(path)!r}: "
                        f"{' '.join(str(exc).split())}") from exc
    m.geom_margin[:] = 0.0
    m.geom_gap[:] = 0.0

    pads = _pads(m, path)
    primitives = _primitives(m, path)
    dof_names, coupling, offset, lower, upper, actuator_dof = _coupling_from_model(m, path)
    n = len(dof_names)
    layout = PoseLayout(
        size=6 + n, translation=slice(0, 3), rotation=slice(3, 6), dofs=slice(6, 6 + n),
        dof_names=dof_names,
    )
    fingers = body_fingers(m)
    n_fingers = int(fingers.max()) + 1 if len(fingers) else 0
    if n_fingers < 2:
        raise HandError(f"{path.name}: the hand has {n_fingers} finger(s) below its palm; a "
                        "grasp needs at least two opposing fingers")
    palm_pads = np.flatnonzero(fingers[pads.body] < 0).astype(np.int64)
    closing = closing_signs(m, coupling, offset, lower, upper, pads, dof_names, numerics, path)
    dof_finger = _dof_fingers(m, coupling, fingers)
    groups = _closing_groups(closing, dof_finger)
    min_fingers = 2
    if CUSTOM_MIN_FINGERS in numerics:
        value = numerics[CUSTOM_MIN_FINGERS]
        if value.shape != (1,) or not 1 <= value[0] <= n_fingers or value[0] != int(value[0]):
            raise HandError(f"{path.name}: <numeric name=\"{CUSTOM_MIN_FINGERS}\"> must be one "
                            f"whole number from 1 to the hand's {n_fingers} fingers")
        min_fingers = int(value[0])
    try:
        mx = mjx.put_model(m)
    except Exception as exc:
        raise HandError(f"{path.name}: MJX cannot use this model: {exc}") from exc
    fields = dict(
        name=name, path=str(path), hash=hashlib.sha256(data).hexdigest(), mj_model=m,
        mjx_model=mx, layout=layout, coupling=coupling, coupling_offset=offset,
        dof_lower=lower, dof_upper=upper, pads=pads, primitives=primitives,
        actuator_dof=actuator_dof, frame=frame, closing=closing, closing_groups=groups,
        dof_finger=dof_finger, n_fingers=n_fingers, min_fingers=min_fingers,
        palm_pads=palm_pads, notes=notes,
    )
    return Hand(**fields, key=content_key(fields))


# ----------------------------------------------------------------------------- structure

#: A DoF closes when the pads it moves travel along their outward normals by at least this
#: share of their motion, at the open and at the mid-range posture.
CLOSING_ALIGNMENT = 0.5


def _finger_qpos(coupling, offset, dofs) -> np.ndarray:
    return np.concatenate([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], coupling @ dofs + offset])


def closing_signs(m: mujoco.MjModel, coupling, offset, lower, upper, pads: Pads,
                  dof_names, numerics=None, path: Path | str = "") -> np.ndarray:
    """``(n_dofs,)`` float: +1 where raising a DoF closes its finger, -1 where lowering it
    does, 0 for DoFs that do not close (abduction, spread, roll).

    The rule, measured by kinematics once per hand: a DoF is moved by 5 % of its range at
    two postures (every DoF at 0 clipped to its range, the open hand; every DoF at the
    middle of its range). The pads it moves travel ``d_i``; with ``n_i`` their outward
    normals (they face the space the finger closes onto), the DoF's alignment is
    ``sum d_i . n_i / sum |d_i|``. Where it is at least ``CLOSING_ALIGNMENT`` (0.5) in
    size at both postures, with one sign, the DoF closes in that direction; otherwise it
    moves its pads sideways (abduction, spread, roll) or not at all. A
    ``<numeric name="genusgrasp_closing_<DoF>" data="1|-1|0"/>`` overrides the rule for
    that DoF.
    """
    numerics = numerics or {}
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    d = mujoco.MjData(m)
    sites = pads.site_id

    def frames(dofs):
        d.qpos[:] = _finger_qpos(coupling, offset, dofs)
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[sites].copy(), d.site_xmat[sites].reshape(-1, 3, 3)[:, :, 2].copy()

    postures = [np.clip(0.0, lower, upper), 0.5 * (lower + upper)]
    out = np.zeros(len(dof_names))
    for k, name in enumerate(dof_names):
        override = closing_override(numerics, name, path)
        if override is not None:
            out[k] = override
            continue
        out[k] = _closing_sign([_alignment(frames, x, k, lower, upper) for x in postures])
    return out


def closing_override(numerics: dict, dof: str, path: Path | str = "") -> float | None:
    """The file's ``genusgrasp_closing_<dof>`` (1, -1 or 0), or None where it has none."""
    key = CUSTOM_CLOSING + dof
    if key not in numerics:
        return None
    value = numerics[key]
    if value.shape != (1,) or value[0] not in (-1.0, 0.0, 1.0):
        raise HandError(f"{Path(path).name}: <numeric name=\"{key}\"> must be 1, -1 "
                        "or 0 (closes towards the upper bound, the lower, or not at all)")
    return float(value[0])


def _alignment(frames, x, k, lower, upper) -> float:
    """``sum d_i . n_i / sum |d_i|`` for DoF ``k`` raised by 5 % of its range at ``x``
    (``frames(dofs) -> (points (p, 3), normals (p, 3))``); 0 where nothing moves."""
    step = 0.05 * (upper[k] - lower[k])
    p0, n0 = frames(x)
    y = np.array(x, np.float64)
    sign = 1.0 if x[k] + step <= upper[k] else -1.0
    y[k] = x[k] + sign * step
    p1, _ = frames(y)
    moved = sign * (p1 - p0)
    travel = float(np.sum(np.linalg.norm(moved, axis=1)))
    return float(np.sum(moved * n0)) / travel if travel > 1e-9 else 0.0


def _closing_sign(alignments) -> float:
    """+1 / -1 where every alignment has that sign and at least ``CLOSING_ALIGNMENT`` in
    size, else 0."""
    a = np.asarray(alignments, np.float64)
    if np.all(a >= CLOSING_ALIGNMENT):
        return 1.0
    if np.all(a <= -CLOSING_ALIGNMENT):
        return -1.0
    return 0.0


def _dof_fingers(m: mujoco.MjModel, coupling, fingers) -> np.ndarray:
    """``(n_dofs,)`` int: the finger a DoF moves (-1: none or several)."""
    joint_finger = np.full(m.nq - 7, -1)
    for j in range(1, m.njnt):
        joint_finger[int(m.jnt_qposadr[j]) - 7] = fingers[int(m.jnt_bodyid[j])]
    out = np.full(coupling.shape[1], -1, np.int64)
    for k in range(coupling.shape[1]):
        moved = {int(f) for f in joint_finger[np.abs(coupling[:, k]) > 1e-12]}
        if len(moved) == 1:
            out[k] = moved.pop()
    return out


def _closing_groups(closing, dof_finger) -> tuple[np.ndarray, ...]:
    """Closing DoFs grouped by the finger they move, fingers in order (a closing DoF that
    moves several fingers, or none, is a group of its own, after them)."""
    groups: dict[int, list[int]] = {}
    alone = []
    for k in np.flatnonzero(closing):
        f = int(dof_finger[k])
        if f < 0:
            alone.append([int(k)])
        else:
            groups.setdefault(f, []).append(int(k))
    ordered = [groups[f] for f in sorted(groups)] + alone
    return tuple(np.asarray(g, np.int64) for g in ordered)


def rest_pose(hand: Hand, closure: float = 0.0) -> np.ndarray:
    """A pose at the origin with identity rotation, fingers ``closure`` of the way closed.

    Each DoF starts at 0 clipped to its range (the open hand); closing DoFs
    (``Hand.closing``) move towards the bound they close to, the others stay.

    Args:
        hand: the hand.
        closure: 0 = open, 1 = every closing DoF at its closing bound.

    Returns:
        (size,) float64 pose.
    """
    if not 0.0 <= float(closure) <= 1.0:
        raise HandError(f"closure must be in [0, 1] (0 = open, 1 = closed), got {closure}")
    lo, hi = hand.dof_lower, hand.dof_upper
    rest = np.clip(0.0, lo, hi)
    end = np.where(hand.closing > 0, hi, np.where(hand.closing < 0, lo, rest))
    pose = np.zeros(hand.layout.size)
    pose[hand.layout.dofs] = rest + float(closure) * (end - rest)
    return pose


def hand_extent(hand: Hand, pose=None) -> float:
    """Largest axis-aligned extent (metres) of the hand's geoms at ``pose`` (default open)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = pose_to_qpos(hand, rest_pose(hand) if pose is None else np.asarray(pose))
    mujoco.mj_kinematics(m, d)
    g = hand.primitives.geom_id
    r = m.geom_rbound[g][:, None]
    return float(np.max((d.geom_xpos[g] + r).max(0) - (d.geom_xpos[g] - r).min(0)))


def describe_hand(hand: Hand) -> dict:
    """What was read from a hand's model, for a person to check (``genusgrasp hands``).

    Returns:
        A JSON-ready dict: name, path, dofs (name, range, closing sign, finger), fingers
        (bodies, pads), the palm (its body, the bodies rigid with it, its pads), closing
        groups (DoF names), min_fingers, counts (dofs, pads, primitives, pose size),
        size_m (largest extent of the open hand) and the notes of what was adapted.
    """
    m = hand.mj_model
    fingers = body_fingers(m)
    names = hand.layout.dof_names
    parents = m.body_parentid
    roots = [b for b in range(m.nbody) if fingers[b] >= 0 and fingers[parents[b]] < 0]
    palm = m.body(int(parents[roots[0]])).name if roots else ""
    rigid = sorted({m.body(int(b)).name for b in np.flatnonzero(fingers < 0) if b > 1})
    return {
        "name": hand.name,
        "path": hand.path,
        "dofs": len(names),
        "pads": len(hand.pads.names),
        "primitives": len(hand.primitives.names),
        "size": hand.layout.size,
        "size_m": round(hand_extent(hand), 4),
        "min_fingers": int(hand.min_fingers),
        "palm": {"body": palm, "bodies": rigid,
                 "pads": [hand.pads.names[i] for i in hand.palm_pads]},
        "fingers": [
            {"index": f,
             "bodies": [m.body(b).name for b in np.flatnonzero(fingers == f)],
             "pads": [n for n, b in zip(hand.pads.names, hand.pads.body, strict=True)
                      if fingers[b] == f]}
            for f in range(hand.n_fingers)],
        "dof": [{"name": n, "lower": float(lo), "upper": float(hi),
                 "closing": int(c), "finger": int(f)}
                for n, lo, hi, c, f in zip(names, hand.dof_lower, hand.dof_upper,
                                            hand.closing, hand.dof_finger, strict=True)],
        "closing_groups": [[names[i] for i in g] for g in hand.closing_groups],
        "notes": list(hand.notes),
    }


def list_hands(paths=()) -> list[dict]:
    """Describe the built-in hands and the hand files ``paths`` (:func:`describe_hand`)."""
    return [describe_hand(load_hand(p)) for p in (*BUILTIN_HANDS, *paths)]


# ----------------------------------------------------------------------------- pose <-> qpos


def pose_to_qpos(hand: Hand, pose):
    """Pose vectors ``(..., size)`` -> MuJoCo qpos ``(..., nq)``; jittable, batch-friendly.

    JAX arrays and tracers give a JAX array; NumPy arrays (or lists) give a float64 NumPy
    array, so host-side reference code keeps double precision.
    """
    xp = jnp if isinstance(pose, jax.Array) else np
    lay = hand.layout
    pose = xp.asarray(pose) if xp is jnp else np.asarray(pose, dtype=np.float64)
    quat = rotvec_to_quat(pose[..., lay.rotation], xp)
    fingers = pose[..., lay.dofs] @ xp.asarray(hand.coupling.T, dtype=pose.dtype)
    fingers = fingers + xp.asarray(hand.coupling_offset, dtype=pose.dtype)
    return xp.concatenate([pose[..., lay.translation], quat, fingers], axis=-1)


def qpos_to_pose(hand: Hand, qpos):
    """MuJoCo qpos ``(..., nq)`` -> pose ``(..., size)`` (rotation angle in [0, pi]).

    Finger joints are mapped back by least squares through the coupling (exact when the
    qpos satisfies the coupling). NumPy in -> NumPy out, JAX in -> JAX out.
    """
    xp = jnp if isinstance(qpos, jax.Array) else np
    qpos = xp.asarray(qpos) if xp is jnp else np.asarray(qpos, dtype=np.float64)
    pinv = np.linalg.pinv(hand.coupling)
    fingers = qpos[..., 7:] - xp.asarray(hand.coupling_offset, dtype=qpos.dtype)
    dofs = fingers @ xp.asarray(pinv.T, dtype=qpos.dtype)
    rot = quat_to_rotvec(qpos[..., 3:7], xp)
    return xp.concatenate([qpos[..., :3], rot, dofs], axis=-1)


def check_pose(hand: Hand, pose) -> np.ndarray:
    """Validate pose(s) on the host: shape ``(size,)`` or ``(b, size)``, all finite.

    Returns:
        The pose as a float64 array. Raises HandError otherwise.
    """
    arr = np.asarray(pose, dtype=np.float64)
    size = hand.layout.size
    if arr.ndim not in (1, 2) or arr.shape[-1] != size:
        raise HandError(
            f"pose for hand {hand.name!r} has shape {arr.shape}; expected ({size},) or (b, {size}):"
            f" translation 3, rotation vector 3, dofs {', '.join(hand.layout.dof_names)}"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise HandError(f"pose for hand {hand.name!r} has a NaN or infinite entry at {tuple(bad)}")
    return arr


# ----------------------------------------------------------------------------- kinematics


_KINEMATICS: dict[tuple[str, str], Callable] = {}


def make_kinematics(hand: Hand) -> Callable[[jax.Array], HandFrames]:
    """Return the pure, jitted ``fk(pose (size,)) -> HandFrames`` through
    ``mjx.kinematics``, one per hand content (cached by ``Hand.key``).

    Every stage that computes the hand's frames (collision test, energy, closer, archive,
    :func:`batched_kinematics`) calls this one function object, inside its own ``jit`` and
    ``vmap``. JAX traces a jitted function once per input shape and reuses that trace in
    every later trace that calls it (under ``vmap`` it batches the trace, it does not trace
    the Python again), so MJX's kinematics is traced once per hand instead of once per
    compiled stage: a small Barrett plan traces for 17 s instead of 35 s, and its grasps
    are bit-identical.
    """
    key = hand.key
    fn = _KINEMATICS.get(key)
    if fn is None:
        fn = _KINEMATICS[key] = jax.jit(_kinematics(hand))
    return fn


def _kinematics(hand: Hand) -> Callable[[jax.Array], HandFrames]:
    mx = hand.mjx_model
    d0 = mjx.make_data(mx)
    site_ids = jnp.asarray(hand.pads.site_id)
    geom_ids = jnp.asarray(hand.primitives.geom_id)

    def fk(pose: jax.Array) -> HandFrames:
        qpos = pose_to_qpos(hand, jnp.asarray(pose)).astype(d0.qpos.dtype)
        d = mjx.kinematics(mx, d0.replace(qpos=qpos))
        site_xmat = d.site_xmat.reshape(-1, 3, 3)
        return HandFrames(
            pad_pos=d.site_xpos[site_ids],
            pad_normal=site_xmat[site_ids, :, 2],
            geom_pos=d.geom_xpos[geom_ids],
            geom_mat=d.geom_xmat.reshape(-1, 3, 3)[geom_ids],
        )

    return fk


_BATCHED: dict[tuple[str, str], Callable] = {}


def batched_kinematics(hand: Hand) -> Callable[[jax.Array], HandFrames]:
    """Return the ``jax.jit(jax.vmap(fk))`` for poses ``(b, size)`` (``fk`` the
    :func:`make_kinematics` of the hand), one per hand content (cached by ``Hand.key``;
    ``batched_kinematics.cache_clear()`` drops them and the per-state ones)."""
    key = hand.key
    fn = _BATCHED.get(key)
    if fn is None:
        fn = _BATCHED[key] = jax.jit(jax.vmap(make_kinematics(hand)))
    return fn


def _clear_kinematics() -> None:
    _BATCHED.clear()
    _KINEMATICS.clear()


batched_kinematics.cache_clear = _clear_kinematics


#: states per call of :func:`frames_in_batches`; the learning stage labels in batches of
#: this size too (``cspace``), so one compile of the batched kinematics serves both
KINEMATICS_BATCH = 1024


def frames_in_batches(hand: Hand, poses, batch: int = KINEMATICS_BATCH) -> HandFrames:
    """:func:`batched_kinematics` of any number of poses ``(n, size)``, in calls of exactly
    ``batch`` states (the last one padded with copies of its last pose), so that every ``n``
    uses one compiled function. Returns host (NumPy float32) frames, each ``(n, ...)``."""
    poses = np.asarray(poses, np.float32)
    if poses.ndim != 2 or len(poses) == 0:
        raise HandError(f"poses must be a non-empty (n, size) array, got shape {poses.shape}")
    n, fk, out = len(poses), batched_kinematics(hand), []
    for start in range(0, n, batch):
        rows = pad_rows(poses[start:start + batch], batch)
        out.append([np.asarray(f)[:min(batch, n - start)] for f in fk(jnp.asarray(rows))])
    return HandFrames(*(np.concatenate(parts) for parts in zip(*out, strict=True)))


def pad_rows(rows: np.ndarray, n: int) -> np.ndarray:
    """``rows (m, d)`` padded to ``(n, d)`` with copies of the last row (1 <= m <= n), so
    that a batched jitted function sees one shape and compiles once."""
    rows = np.asarray(rows)
    return np.concatenate([rows, np.repeat(rows[-1:], n - len(rows), axis=0)])


def hand_span(hand: Hand) -> float:
    """Largest pad-to-pad distance (m) with the DoFs at their lower, upper and middle values."""
    lay = hand.layout
    lo, hi = np.asarray(hand.dof_lower), np.asarray(hand.dof_upper)
    poses = np.zeros((3, lay.size), np.float32)
    poses[0, lay.dofs], poses[1, lay.dofs], poses[2, lay.dofs] = lo, hi, 0.5 * (lo + hi)
    pads = np.asarray(frames_in_batches(hand, poses).pad_pos, np.float64)
    d = np.linalg.norm(pads[:, :, None, :] - pads[:, None, :, :], axis=-1)
    return float(d.max())


def reference_kinematics(hand: Hand, pose) -> HandFrames:
    """Slow reference: the same frames from C MuJoCo ``mj_kinematics`` (NumPy, float64)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = pose_to_qpos(hand, np.asarray(pose, np.float64))
    mujoco.mj_kinematics(m, d)
    sid, gid = hand.pads.site_id, hand.primitives.geom_id
    smat = d.site_xmat.reshape(-1, 3, 3)
    return HandFrames(
        pad_pos=d.site_xpos[sid].copy(), pad_normal=smat[sid, :, 2].copy(),
        geom_pos=d.geom_xpos[gid].copy(), geom_mat=d.geom_xmat.reshape(-1, 3, 3)[gid].copy(),
    )
