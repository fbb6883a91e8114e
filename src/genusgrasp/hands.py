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


class HandFrames(NamedTuple):
    """World frames of the pads and primitives for one pose (or a batch, leading axis b)."""

    pad_pos: jax.Array  # (p, 3) world pad positions
    pad_normal: jax.Array  # (p, 3) world unit outward pad normals
    geom_pos: jax.Array  # (g, 3) world position of each primitive
    geom_mat: jax.Array  # (g, 3, 3) world orientation of each primitive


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


def _wrap_with_wrist(child: mujoco.MjSpec) -> mujoco.MjSpec:
    """Return a new spec: world -> free wrist body -> the child file's bodies (names kept)."""
    parent = mujoco.MjSpec()
    parent.modelname = child.modelname
    for field in ("degree", "eulerseq", "autolimits", "boundmass", "boundinertia"):
        setattr(parent.compiler, field, getattr(child.compiler, field))
    for field in ("timestep", "integrator", "gravity", "cone", "impratio", "iterations"):
        setattr(parent.option, field, getattr(child.option, field))
    wrist = parent.worldbody.add_body(name=WRIST_BODY)
    wrist.add_freejoint(name=WRIST_JOINT)
    frame = wrist.add_frame()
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
    """Derive DoFs, the linear coupling map and DoF bounds from actuators + joint equalities."""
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
    dof_joint: list[int] = []
    dof_names: list[str] = []
    actuator_dof = np.zeros(m.nu, dtype=np.int64)
    for a in range(m.nu):
        aname = m.actuator(a).name or f"actuator{a}"
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            raise HandError(
                f"{path.name}: actuator {aname!r} does not drive a joint; the hand convention "
                "needs <position joint=...> actuators (couple other joints with <equality joint>)"
            )
        if not _is_position_actuator(m, a):
            raise HandError(f"{path.name}: actuator {aname!r} is not a <position> actuator")
        j = int(m.actuator_trnid[a, 0])
        if j not in dof_joint:
            dof_joint.append(j)
            dof_names.append(m.actuator(a).name or m.joint(j).name)
        actuator_dof[a] = dof_joint.index(j)
    n_dofs = len(dof_joint)

    rows: dict[int, tuple[np.ndarray, float]] = {}
    for k, j in enumerate(dof_joint):
        e = np.zeros(n_dofs)
        e[k] = 1.0
        rows[j] = (e, 0.0)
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
    for k, j in enumerate(dof_joint):
        if m.jnt_limited[j]:
            lower[k], upper[k] = m.jnt_range[j]
        else:
            acts = [a for a in range(m.nu) if actuator_dof[a] == k and m.actuator_ctrllimited[a]]
            if not acts:
                raise HandError(
                    f"{path.name}: DoF {dof_names[k]!r} has no joint range and no ctrlrange; "
                    "give the joint a range"
                )
            lower[k], upper[k] = m.actuator_ctrlrange[acts[0]]
    return tuple(dof_names), coupling, offset, lower, upper, actuator_dof


def _pads(m: mujoco.MjModel, path: Path) -> Pads:
    ids = [i for i in range(m.nsite) if m.site(i).name.startswith(PAD_PREFIX)]
    if not ids:
        raise HandError(
            f"{path.name}: no contact pads; add <site name=\"{PAD_PREFIX}...\"> on the inner "
            "faces of the links (outward normal along the site's z axis)"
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

    Args:
        name_or_path: built-in name or path of an MJCF file following the hand convention.

    Returns:
        Hand with a free wrist, zeroed geom margins/gaps, the MJX model, the pose layout,
        the DoF -> finger qpos coupling, pads and collision primitives.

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
    try:
        child = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser message
        raise HandError(f"cannot parse hand file {str(path)!r}: "
                        f"{' '.join(str(exc).split())}") from exc
    if not child.worldbody.bodies:
        raise HandError(
            f"{path.name}: the file has no bodies under <worldbody>; a hand is a tree of "
            "bodies (palm, then fingers) with contact_* pad sites (see "
            "assets/hands/README.md)")
    if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in child.joints):
        raise HandError(
            f"{path.name}: the file has a free joint; describe the hand on a fixed base "
            "(load_hand adds the free wrist)"
        )
    try:
        spec = _wrap_with_wrist(child)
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
    try:
        mx = mjx.put_model(m)
    except Exception as exc:
        raise HandError(f"{path.name}: MJX cannot use this model: {exc}") from exc
    return Hand(
        name=name, path=str(path), hash=hashlib.sha256(data).hexdigest(), mj_model=m,
        mjx_model=mx, layout=layout, coupling=coupling, coupling_offset=offset,
        dof_lower=lower, dof_upper=upper, pads=pads, primitives=primitives,
        actuator_dof=actuator_dof,
    )


def rest_pose(hand: Hand, closure: float = 0.0) -> np.ndarray:
    """A pose at the origin with identity rotation, fingers ``closure`` of the way closed.

    Each DoF starts at 0 clipped to its range (open) and moves towards its upper bound;
    DoFs with a range symmetric about 0 (abduction, roll) stay at 0.

    Args:
        hand: the hand.
        closure: 0 = open, 1 = every flexing DoF at its upper bound.

    Returns:
        (size,) float64 pose.
    """
    if not 0.0 <= float(closure) <= 1.0:
        raise HandError(f"closure must be in [0, 1] (0 = open, 1 = closed), got {closure}")
    lo, hi = hand.dof_lower, hand.dof_upper
    rest = np.clip(0.0, lo, hi)
    symmetric = np.abs(lo + hi) <= 1e-6 * np.maximum(hi - lo, 1e-12)
    dofs = np.where(symmetric, rest, rest + float(closure) * (hi - rest))
    pose = np.zeros(hand.layout.size)
    pose[hand.layout.dofs] = dofs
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


def list_hands() -> list[dict]:
    """Describe the built-in hands.

    Returns:
        One dict per hand: name, dofs, pads, primitives, size (pose vector length) and
        size_m (largest extent of the open hand in metres).
    """
    out = []
    for name in BUILTIN_HANDS:
        h = load_hand(name)
        out.append({
            "name": name,
            "dofs": len(h.layout.dof_names),
            "pads": len(h.pads.names),
            "primitives": len(h.primitives.names),
            "size": h.layout.size,
            "size_m": round(hand_extent(h), 4),
        })
    return out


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


def make_kinematics(hand: Hand) -> Callable[[jax.Array], HandFrames]:
    """Return a pure ``fk(pose (size,)) -> HandFrames`` through ``mjx.kinematics``."""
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
    """Return the ``jax.jit(jax.vmap(fk))`` for poses ``(b, size)``, one per hand content
    (cached by the MJCF's path and hash; ``batched_kinematics.cache_clear()`` drops them)."""
    key = (hand.path, hand.hash)
    fn = _BATCHED.get(key)
    if fn is None:
        fn = _BATCHED[key] = jax.jit(jax.vmap(make_kinematics(hand)))
    return fn


batched_kinematics.cache_clear = _BATCHED.clear


def hand_span(hand: Hand) -> float:
    """Largest pad-to-pad distance (m) with the DoFs at their lower, upper and middle values."""
    lay = hand.layout
    lo, hi = np.asarray(hand.dof_lower), np.asarray(hand.dof_upper)
    poses = np.zeros((3, lay.size), np.float32)
    poses[0, lay.dofs], poses[1, lay.dofs], poses[2, lay.dofs] = lo, hi, 0.5 * (lo + hi)
    pads = np.asarray(batched_kinematics(hand)(jnp.asarray(poses)).pad_pos, np.float64)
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
