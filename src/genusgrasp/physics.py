"""The hold test: does the hand, squeezing, keep the object against pulls in six directions?

Epsilon says a grasp could resist disturbances if the contacts were exactly where the
model puts them; a simulation says whether the hand holds the object. Per grasp, in C
MuJoCo on the CPU:

1. The scene of :func:`genusgrasp.scene.build_scene`: the object a free body of
   ``object_mass`` (0.1 kg) whose collision geometry is its CoACD convex decomposition,
   the wrist fixed at the grasp pose, every DoF driven by its position actuator.
   Time step 2 ms, implicitfast integrator, elliptic friction cones, gravity off. Two
   contact protocols (:data:`PROTOCOLS`):

   - ``standard`` (the default): DexGraspBench's MuJoCo settings (Chen et al., "BODex:
     Scalable and Efficient Robotic Dexterous Grasp Synthesis Using Bilevel
     Optimization", ICRA 2025; github.com/JYChen18/DexGraspBench): ``impratio`` 10,
     friction 0.6 tangential, 0.02 torsional, 1e-4 rolling on every hand and object geom
     (condim 6);
   - ``strict``: MuJoCo's defaults: ``impratio`` 1, friction 0.6 tangential, torsional and
     rolling as the hand file sets them (the object 0.005 / 1e-4), condim 4.
2. A grasp whose initial penetration (hand primitives vs the original mesh, exact:
   dense samples of every primitive's solid against libigl's signed distance)
   exceeds ``max_penetration`` (1 cm) is rejected without simulation.
3. Squeeze: every closing DoF that presses a pad into the object is driven ``squeeze``
   (0.1 rad) further in its closing direction (``Hand.closing``, the rule the planner
   closes the fingers by; it presses when moving it lowers its pads' signed distances).
   The targets move there from the grasp posture linearly over ``squeeze_ramp`` (0.25 s), as a hand
   closes, not at once (a step drove the five-finger hand's light phalanges into the
   object within 20 ms); the contacts then settle until ``settle_time`` (0.5 s).
4. Pull: from the settled state, a force of ``pull_factor`` x mass (10 x 0.1 kg = 1 N)
   on the object's centre of mass along +x, -x, +y, -y, +z, -z in turn, each for
   ``pull_time`` (2 s) of simulated time.
5. The grasp holds if in all six pulls the object moves less than ``max_displacement``
   (5 cm) and turns less than ``max_rotation`` (15 deg) relative to the hand (the
   wrist is fixed, so relative to the world), measured at every step of the pull.

The planner's physics filter is the settle check followed by *quick pulls*: the six pulls
for ``filter_pull_time`` (1 s) each instead of 2 s (:func:`filter_config`), of the grasps
that settled only (``validate(pull_unsettled=False)``; the others fail either way), each
grasp's pulls ending at the first that fails (``stop_at_failure``: the verdict is known
then). A quick pull
is the first second of the full test's pull from the same settled state, so it never drops
a grasp that holds the full test. On the Barrett hand's paper-settings valve-wheel grasps,
92 % of those that passed 0.5 s pulls held the full test, against 86 % of those that only
settled; on its baby-teether grasps 1 s pulls raise that share from 88 % to 90 %. The
settle check alone is ``pulls=False``: a grasp *settles* when, at the end of the squeeze,
the object has moved less than ``settle_max_displacement`` (1 cm) and turned less than
``max_rotation`` (15 deg), and no finger was lost in the squeeze (:func:`settle_fingers`):
at least as many fingers (``hands.body_fingers``) still touch it as touched it in the
grasp's recorded contacts (:func:`contact_fingers`), except that a grasp of more than
``settle_spare_above`` (3) fingers may lose one of them as long as that many still touch,
and never fewer than ``settle_min_fingers`` (2). A squeeze that pushes a finger off a
three-finger grasp has shifted it onto a pinch: on the Barrett hand's paper-settings
grasps those held the six pulls 60-83 % of the time, grasps that kept every finger
93-96 %. A five-finger grasp that loses one of four or five fingers still squeezes the
object with three or more: on its stable grasps of five of the built-in objects (200
iterations, seed 0), sparing one finger lets the filter return 33 grasps instead of 26,
and 28 of them hold the full test instead of 22 (85 % either way). The Barrett hand's
three fingers are never spared.

Independent grasps run in worker processes (``workers``); the results do not depend on
how many.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from tqdm.auto import tqdm

from genusgrasp.errors import UserError
from genusgrasp.geometry import (
    quat_angle,
    rotvec_to_quat,
    solid_blocks,
    solid_radii,
    solid_samples,
)
from genusgrasp.hands import body_fingers, pose_to_qpos
from genusgrasp.objects import exact_signed_distance
from genusgrasp.objects import sdf as field_sdf
from genusgrasp.scene import (
    HAND_BASE,
    HAND_PREFIX,
    OBJECT_BODY,
    OBJECT_JOINT,
    build_scene,
    convex_decomposition,
    hand_state,
    scene_index,
)

DIRECTIONS = ("+x", "-x", "+y", "-y", "+z", "-z")
_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
         "+z": (0, 0, 1), "-z": (0, 0, -1)}


@dataclass(frozen=True)
class HoldTestConfig:
    """The hold test's protocol (defaults: the standard protocol of the module docstring).

    ``torsional_friction`` / ``rolling_friction`` None keep the hand file's own values
    (the object then gets MuJoCo's 0.005 / 1e-4): the strict protocol.
    """

    friction: float = 0.6
    torsional_friction: float | None = 0.02
    rolling_friction: float | None = 1e-4
    condim: int = 6
    impratio: float = 10.0
    settle_max_displacement: float = 0.01  # m, the settle check (planner's filter)
    settle_min_fingers: int = 2
    settle_spare_above: int = 3  # a grasp of more fingers than this may lose one (settle_fingers)
    object_mass: float = 0.1  # kg
    timestep: float = 0.002  # s
    squeeze: float = 0.1  # rad past the grasp posture, for each closing DoF
    squeeze_ramp: float = 0.25  # s over which the targets move from the posture to the squeeze
    settle_time: float = 0.5  # s
    pull_factor: float = 10.0  # pull force = pull_factor * mass (newtons)
    pull_time: float = 2.0  # s per direction
    filter_pull_time: float = 1.0  # s per direction in the planner's filter (quick pulls)
    max_displacement: float = 0.05  # m
    max_rotation_deg: float = 15.0
    max_penetration: float = 0.01  # m; deeper grasps are rejected up front
    penetration_spacing: float = 1e-3  # m, sample spacing of the exact penetration check


#: The two protocols of the module docstring, by name (``validate(protocol=...)``).
PROTOCOLS = {
    "standard": HoldTestConfig(),
    "strict": HoldTestConfig(torsional_friction=None, rolling_friction=None, condim=4,
                             impratio=1.0),
}


def filter_config(protocol="standard") -> HoldTestConfig:
    """The protocol of the planner's physics filter: ``protocol``'s, with the quick pulls
    (``pull_time = filter_pull_time``)."""
    cfg = protocol_config(protocol)
    return HoldTestConfig(**{**asdict(cfg), "pull_time": cfg.filter_pull_time})


def protocol_config(protocol) -> HoldTestConfig:
    """A :class:`HoldTestConfig` from a protocol name or a config."""
    if isinstance(protocol, HoldTestConfig):
        return protocol
    if protocol not in PROTOCOLS:
        raise UserError(f"unknown hold-test protocol {protocol!r}; use one of "
                         f"{', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol]


# --------------------------------------------------------------------------- penetration


def penetration_depth(hand, obj, pose, spacing: float = 1e-3) -> float:
    """Deepest point of any hand primitive inside the object's mesh (metres, >= 0).

    Exact up to the sampling: libigl's signed distance of dense samples of every
    primitive's solid (C MuJoCo places the primitives); a sample spacing ``s`` can miss
    at most ``s * sqrt(3) / 2`` of depth. Only the samples that the object's distance field
    does not prove outside reach libigl: the trilinear field of exact node distances errs
    by at most ``sqrt(3)`` node spacings (the distance is 1-Lipschitz), so a sample where
    it reads more than that is outside the mesh. The same bound skips whole primitives,
    then 8 mm blocks of a primitive's samples (:func:`~genusgrasp.geometry.solid_blocks`),
    whose ball the field proves outside, before their points are placed: the samples that
    reach libigl, and the depth, are those of :func:`penetration_depth_dense`.
    """
    return float(penetration_depths(hand, obj, np.asarray(pose, np.float64)[None],
                                    spacing)[0])


def penetration_depths(hand, obj, poses, spacing: float = 1e-3, group: int = 64) -> np.ndarray:
    """:func:`penetration_depth` of each of ``poses (n, size)``: ``(n,)``. The samples of
    ``group`` poses go to libigl in one call (each call builds its tree of the mesh: 3-25
    ms on the built-in objects, more than the samples of a grasp cost)."""
    poses = np.asarray(poses, np.float64)
    m = hand.mj_model
    d = mujoco.MjData(m)
    lo, hi = obj.mesh.bounds
    bound = np.sqrt(3.0) * float(obj.field.spacing) + 1e-6
    out = np.zeros(len(poses))
    for start in range(0, len(poses), group):
        pts = [_deep_candidates(hand, obj, d, pose, spacing, lo, hi, bound)
               for pose in poses[start:start + group]]
        sizes = np.asarray([len(p) for p in pts])
        if sizes.sum() == 0:
            continue
        sd = exact_signed_distance(obj.mesh, np.concatenate(pts))
        some = np.flatnonzero(sizes)
        first = np.r_[0, np.cumsum(sizes)[:-1]][some]
        out[start + some] = np.maximum(0.0, -np.minimum.reduceat(sd, first))
    return out


def _deep_candidates(hand, obj, d, pose, spacing, lo, hi, bound) -> np.ndarray:
    """The solid samples of the hand at ``pose`` that :func:`penetration_depth` sends to
    libigl: ``(m, 3)`` (``d`` scratch MjData; ``lo``, ``hi`` the mesh bounds)."""
    m = hand.mj_model
    d.qpos[:] = pose_to_qpos(hand, pose)
    mujoco.mj_kinematics(m, d)
    prim = hand.primitives
    centre = d.geom_xpos[prim.geom_id]
    near = np.flatnonzero(_may_reach(obj, centre, solid_radii(prim.type, prim.size, spacing),
                                     bound))
    if len(near) == 0:
        return np.zeros((0, 3))
    mats = d.geom_xmat[prim.geom_id[near]].reshape(-1, 3, 3)
    blocks = [solid_blocks(int(prim.type[g]), tuple(float(v) for v in prim.size[g]),
                           float(spacing)) for g in near]
    centres = np.concatenate([b.centre @ r.T + centre[g]
                              for b, r, g in zip(blocks, mats, near, strict=True)])
    keep = _may_reach(obj, centres, np.concatenate([b.radius for b in blocks]), bound)
    parts, first = [], 0
    for b, r, g in zip(blocks, mats, near, strict=True):
        kept = np.flatnonzero(keep[first:first + len(b.radius)])
        first += len(b.radius)
        if len(kept):
            local = np.concatenate([b.points[b.offsets[k]:b.offsets[k + 1]] for k in kept])
            parts.append(local @ r.T + centre[g])
    return _field_inside(obj, np.concatenate(parts) if parts else np.zeros((0, 3)), lo, hi,
                         bound)


def penetration_depth_dense(hand, obj, pose, spacing: float = 1e-3) -> float:
    """:func:`penetration_depth` placing every sample of every primitive the field does not
    prove outside (the slow reference of its block culling): same arguments and result."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = pose_to_qpos(hand, np.asarray(pose, np.float64))
    mujoco.mj_kinematics(m, d)
    prim = hand.primitives
    lo, hi = obj.mesh.bounds
    bound = np.sqrt(3.0) * float(obj.field.spacing) + 1e-6
    centre = d.geom_xpos[prim.geom_id]
    near = _may_reach(obj, centre, solid_radii(prim.type, prim.size, spacing), bound)
    pts = solid_samples(prim.type[near], prim.size[near], centre[near],
                        d.geom_xmat[prim.geom_id[near]].reshape(-1, 3, 3), spacing)
    pts = _field_inside(obj, pts, lo, hi, bound)
    if len(pts) == 0:
        return 0.0
    return float(max(0.0, -exact_signed_distance(obj.mesh, pts).min()))


def _field_inside(obj, pts, lo, hi, bound) -> np.ndarray:
    """Those of ``pts (n, 3)`` inside the mesh bounds ``lo``, ``hi`` where the field reads
    at most ``bound``: the ones the field does not prove outside."""
    pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    return pts[field_values(obj.field, pts) <= bound] if len(pts) else pts


def _may_reach(obj, centre, radius, bound) -> np.ndarray:
    """``(g,)`` bool: primitives (centres ``(g, 3)``, sample radii ``(g,)``) that may have a
    sample :func:`penetration_depth` keeps (inside the mesh's bounds, field <= ``bound``).

    A primitive is skipped when its ball is outside the bounds, or when its centre is
    inside them and the field there exceeds ``bound + radius + 2 e`` (``e`` the field's
    error, ``sqrt(3)`` node spacings): the true distance is 1-Lipschitz, so every sample
    then reads more than ``bound``. The kept samples are exactly those of testing every
    primitive.
    """
    lo, hi = (np.asarray(b, np.float64) for b in obj.mesh.bounds)
    near = np.all((centre + radius[:, None] >= lo) & (centre - radius[:, None] <= hi), axis=1)
    inside = near & np.all((centre >= lo) & (centre <= hi), axis=1)
    if inside.any():
        err = np.sqrt(3.0) * float(obj.field.spacing)
        far = field_values(obj.field, centre[inside]) > bound + radius[inside] + 2 * err + 1e-5
        near[np.flatnonzero(inside)[far]] = False
    return near


_FIELD_SDF = jax.jit(field_sdf)


def field_values(field, points, chunk: int = 1 << 16) -> np.ndarray:
    """The distance field at ``points (n, 3)`` (host in, host out), in fixed-size padded
    chunks, so that the jitted lookup compiles once per field shape, whatever ``n``."""
    points = np.asarray(points, np.float32)
    out = np.empty(len(points), np.float32)
    padded = np.zeros((chunk, 3), np.float32)
    for start in range(0, len(points), chunk):
        part = points[start:start + chunk]
        padded[:len(part)] = part
        out[start:start + len(part)] = np.asarray(_FIELD_SDF(field, jnp.asarray(padded)))[
            :len(part)]
    return out


# --------------------------------------------------------------------------- simulation


def closing_directions(hand, obj, pose, step: float = 0.02) -> np.ndarray:
    """``Hand.closing`` for the closing DoFs that press pads into the object at ``pose``,
    0 for the others.

    Each closing DoF is moved by ``step`` in its closing direction (``Hand.closing``,
    read from the model by :func:`hands.closing_signs`, the same rule the planner's
    closing uses); it presses when the summed signed distance of the pads it moves drops
    by more than 0.1 mm. DoFs that do not close (abduction, spread) are never squeezed.

    Returns:
        (n_dofs,) float array of -1, 0, +1.
    """
    return closing_directions_batch(hand, obj, np.asarray(pose, np.float64)[None], step)[0]


def closing_directions_batch(hand, obj, poses, step: float = 0.02,
                             group: int = 64) -> np.ndarray:
    """:func:`closing_directions` of each of ``poses (n, size)``: ``(n, n_dofs)``; the pads
    of ``group`` poses go to libigl in one call."""
    poses = np.asarray(poses, np.float64)
    m = hand.mj_model
    d = mujoco.MjData(m)
    sites = hand.pads.site_id
    dofs = np.flatnonzero(hand.closing)
    out = np.zeros((len(poses), hand.layout.size - 6))
    for start in range(0, len(poses), group):
        chunk = poses[start:start + group]
        # per pose: the pose itself, then the pose with one closing DoF moved
        trials = np.repeat(chunk[:, None], len(dofs) + 1, axis=1)
        for row, k in enumerate(dofs, start=1):
            trials[:, row, 6 + k] = np.clip(chunk[:, 6 + k] + float(hand.closing[k]) * step,
                                            hand.dof_lower[k], hand.dof_upper[k])
        pads = []
        for p in trials.reshape(-1, poses.shape[1]):
            d.qpos[:] = pose_to_qpos(hand, p)
            mujoco.mj_kinematics(m, d)
            pads.append(d.site_xpos[sites].copy())
        sd = exact_signed_distance(obj.mesh, np.concatenate(pads)).reshape(
            len(chunk), len(dofs) + 1, len(sites))
        delta = sd[:, 1:] - sd[:, :1]  # (g, closing dofs, pads)
        moved = np.abs(delta) > 1e-6
        presses = moved.any(axis=2) & (np.sum(np.where(moved, delta, 0.0), axis=2) < -1e-4)
        out[start:start + len(chunk)][:, dofs] = np.where(presses, hand.closing[dofs], 0.0)
    return out


class _Simulator:
    """One compiled scene; each grasp moves the fixed hand base and resets the state."""

    def __init__(self, xml: str, config: HoldTestConfig, fingers: dict[str, int]):
        self.config = config
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.base = self.model.body(HAND_BASE).id
        self.obj = self.model.body(OBJECT_BODY).id
        m = self.model
        body_finger = np.full(m.nbody, -2)  # -2: not the hand
        for b in range(m.nbody):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or ""
            if name.startswith(HAND_PREFIX) and name[len(HAND_PREFIX):] in fingers:
                body_finger[b] = fingers[name[len(HAND_PREFIX):]]
        self.geom_finger = body_finger[m.geom_bodyid]
        self.object_geom = m.geom_bodyid == self.obj

    def fingers_touching(self) -> int:
        """Fingers (not the palm) with a contact on the object now."""
        d, touching = self.data, set()
        for c in d.contact[:d.ncon]:
            for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if self.object_geom[a] and self.geom_finger[b] >= 0:
                    touching.add(int(self.geom_finger[b]))
        return len(touching)

    @staticmethod
    def _moved(pos, quat, pos0, quat0) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (m) and rotation (deg) of the object poses ``pos (n, 3)``, ``quat
        (n, 4)`` from ``pos0``, ``quat0``: ``(n,)`` each."""
        return (np.sqrt(np.sum((pos - pos0) ** 2, axis=-1)),
                np.degrees(quat_angle(quat, quat0)))

    def _pull(self, pos0, quat0, steps: int, gone: float, gone_deg: float = np.inf,
              chunk: int = 50) -> tuple[float, float]:
        """Step ``steps`` times; the largest displacement (m) and rotation (deg) of the
        object from ``pos0``, ``quat0`` seen after any step, stopping after the first step
        that takes it more than ``gone`` away or turns it more than ``gone_deg`` (the rest
        of the pull changes nothing).

        The object's pose is recorded at every step and measured once per ``chunk`` steps
        (measuring each step in Python cost 40 % of the step itself); the figures are those
        of measuring every step, as the steps past the first ``gone`` one are discarded.
        """
        m, d, obj = self.model, self.data, self.obj
        pos, quat = np.empty((chunk, 3)), np.empty((chunk, 4))
        max_disp = max_rot = 0.0
        for start in range(0, steps, chunk):
            n = min(chunk, steps - start)
            for k in range(n):
                mujoco.mj_step(m, d)
                pos[k], quat[k] = d.xpos[obj], d.xquat[obj]
            disp, rot = self._moved(pos[:n], quat[:n], pos0, quat0)
            out = np.flatnonzero((disp > gone) | (rot > gone_deg))
            last = int(out[0]) + 1 if len(out) else n
            max_disp = max(max_disp, float(disp[:last].max()))
            max_rot = max(max_rot, float(rot[:last].max()))
            if len(out):
                break
        return max_disp, max_rot

    def run(self, job: dict) -> dict:
        """Squeeze, settle and (``job["pulls"]``) pull one grasp."""
        cfg, m, d = self.config, self.model, self.data
        m.body_pos[self.base] = job["base_pos"]
        m.body_quat[self.base] = job["base_quat"]
        mujoco.mj_resetData(m, d)
        d.qpos[:] = job["qpos"]
        hold, squeeze = np.asarray(job["ctrl0"]), np.asarray(job["ctrl"])
        d.ctrl[:] = hold
        mujoco.mj_forward(m, d)
        start_pos, start_quat = d.xpos[self.obj].copy(), d.xquat[self.obj].copy()
        ramp = max(int(round(cfg.squeeze_ramp / cfg.timestep)), 1)
        for step in range(int(round(cfg.settle_time / cfg.timestep))):
            d.ctrl[:] = hold + min((step + 1) / ramp, 1.0) * (squeeze - hold)
            mujoco.mj_step(m, d)
        disp, rot = (float(v[0]) for v in self._moved(d.xpos[self.obj][None],
                                                      d.xquat[self.obj][None],
                                                      start_pos, start_quat))
        fingers = self.fingers_touching()
        out = {"settle": {"displacement_m": disp, "rotation_deg": rot, "fingers": fingers,
                          "ok": bool(disp < cfg.settle_max_displacement
                                     and rot < cfg.max_rotation_deg
                                     and fingers >= job["min_fingers"])},
               "directions": {}}
        if not job["pulls"] or not (out["settle"]["ok"] or job["pull_unsettled"]):
            return out
        settled = (d.time, d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.ctrl.copy())
        pos0 = d.xpos[self.obj].copy()
        quat0 = d.xquat[self.obj].copy()
        force = cfg.pull_factor * cfg.object_mass
        # a pull that fails decides the grasp; stopping there, it stops at the failure too
        gone, gone_deg = ((cfg.max_displacement, cfg.max_rotation_deg) if job["stop_at_failure"]
                          else (4 * cfg.max_displacement, np.inf))
        for name in DIRECTIONS:
            d.time, d.qpos[:], d.qvel[:], d.act[:], d.ctrl[:] = settled
            d.qacc_warmstart[:] = 0.0
            mujoco.mj_forward(m, d)
            d.xfrc_applied[self.obj, :3] = force * np.asarray(_AXES[name], float)
            max_disp, max_rot = self._pull(pos0, quat0, int(round(cfg.pull_time / cfg.timestep)),
                                           gone, gone_deg)
            d.xfrc_applied[self.obj] = 0.0
            held = bool(max_disp < cfg.max_displacement and max_rot < cfg.max_rotation_deg)
            out["directions"][name] = {"displacement_m": max_disp, "rotation_deg": max_rot,
                                       "held": held}
            if job["stop_at_failure"] and not held:
                break
        return out


_WORKER: _Simulator | None = None


def _init_worker(xml: str, config: HoldTestConfig, fingers: dict[str, int]) -> None:
    global _WORKER
    _WORKER = _Simulator(xml, config, fingers)


def _init_worker_from_file(path: str, config: HoldTestConfig, fingers: dict[str, int]) -> None:
    # Ctrl-C in a terminal reaches the whole process group: the parent handles it and
    # ends the pool; a worker would only print a KeyboardInterrupt traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with open(path, encoding="utf-8") as fh:
        _init_worker(fh.read(), config, fingers)


def _run_job(job: dict) -> dict:
    assert _WORKER is not None
    return _WORKER.run(job)


@contextlib.contextmanager
def _worker_pool(xml: str, config: HoldTestConfig, fingers: dict[str, int], workers: int):
    """``workers`` simulator processes (spawned; None for one, which runs in this process).

    The scene goes to them as a file, not as an argument: a spawned child reads its
    arguments only after importing the parent's main module (seconds), and an argument
    larger than the pipe's buffer blocks the parent until it does, one child after the
    other. With a file the children start side by side while the caller goes on (the
    planner computes the initial penetrations meanwhile).
    """
    if workers <= 1:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="genusgrasp-scene-") as tmp:
        path = Path(tmp) / "scene.xml"
        path.write_text(xml, encoding="utf-8")
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker_from_file,
                      initargs=(str(path), config, fingers)) as pool:
            yield pool


def _jobs(hand, grasps_poses: np.ndarray, directions: np.ndarray, model: mujoco.MjModel,
          config: HoldTestConfig, pulls: bool, min_fingers: np.ndarray,
          pull_unsettled: bool = True, stop_at_failure: bool = False) -> list[dict]:
    lay = hand.layout
    index = scene_index(hand, model)
    qadr = model.jnt_qposadr[model.joint(OBJECT_JOINT).id]
    jobs = []
    for pose, closing, fingers in zip(grasps_poses, directions, min_fingers, strict=True):
        target = np.clip(np.asarray(pose[lay.dofs], np.float64) + config.squeeze * closing,
                         hand.dof_lower, hand.dof_upper)
        qpos, ctrl = hand_state(hand, model, index, pose, target)
        _, ctrl0 = hand_state(hand, model, index, pose)
        qpos[qadr:qadr + 7] = [0, 0, 0, 1, 0, 0, 0]
        jobs.append({"base_pos": np.asarray(pose[lay.translation], float),
                     "base_quat": rotvec_to_quat(np.asarray(pose[lay.rotation], np.float64), np),
                     "qpos": qpos, "ctrl": ctrl, "ctrl0": ctrl0, "pulls": bool(pulls),
                     "pull_unsettled": bool(pull_unsettled),
                     "stop_at_failure": bool(stop_at_failure),
                     "min_fingers": max(int(fingers), int(config.settle_min_fingers))})
    return jobs


def settle_fingers(recorded, config: HoldTestConfig | None = None) -> np.ndarray:
    """Fingers each grasp must still touch with after the squeeze: ``(n,)`` int.

    A grasp keeps every finger its recorded contacts touch (``recorded``, from
    :func:`contact_fingers`), except that one of more than ``settle_spare_above`` (3)
    fingers may lose one, as long as that many still touch; never fewer than
    ``settle_min_fingers`` (2). Barrett (three fingers): every finger; five-finger hand:
    5 -> 4, 4 -> 3, 3 -> 3.
    """
    cfg = config if config is not None else HoldTestConfig()
    rec = np.asarray(recorded, np.int64).reshape(-1)
    spare = int(cfg.settle_spare_above)
    need = np.where(rec > spare, np.maximum(rec - 1, spare), rec)
    return np.maximum(need, int(cfg.settle_min_fingers))


def contact_fingers(hand, contact_geom, contact_mask) -> np.ndarray:
    """Fingers touched by each grasp's recorded contacts: ``(n,)`` int.

    Args:
        hand: the grasps' hand.
        contact_geom: (n, c) int, the primitive of each contact (-1: unknown).
        contact_mask: (n, c) bool, real contacts.
    """
    finger = np.asarray(hand.primitives.finger)
    geom = np.asarray(contact_geom, np.int64)
    mask = np.asarray(contact_mask, bool) & (geom >= 0)
    of = np.where(mask, finger[np.clip(geom, 0, len(finger) - 1)], -1)
    return np.asarray([len(set(row[row >= 0].tolist())) for row in of], np.int64)


def _hand_fingers(hand) -> dict[str, int]:
    """Finger of every named body of the hand model (``hands.body_fingers``)."""
    m = hand.mj_model
    fingers = body_fingers(m)
    return {name: int(fingers[b]) for b in range(m.nbody)
            if (name := mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b))}


def _simulate(xml: str, config: HoldTestConfig, fingers: dict, jobs: list[dict],
              pool, progress: bool, desc: str) -> list[dict]:
    """Run ``jobs`` on ``pool`` (:func:`_worker_pool`), or here when it is None."""
    bar = tqdm(total=len(jobs), desc=desc, unit="grasp", disable=not progress)
    sims: list[dict] = []
    try:
        if pool is None:
            _init_worker(xml, config, fingers)
            for job in jobs:
                sims.append(_run_job(job))
                bar.update()
        else:
            for res in pool.imap(_run_job, jobs):
                sims.append(res)
                bar.update()
    finally:
        bar.close()
    return sims


def validate(grasps, hand, obj, *, protocol="standard", config: HoldTestConfig | None = None,
             friction: float | None = None, indices=None, workers: int = 1,
             pulls: bool = True, progress: bool = True, min_fingers=None,
             pull_unsettled: bool = True, stop_at_failure: bool = False) -> dict:
    """Hold-test grasps in MuJoCo (see the module docstring for the protocol).

    Args:
        grasps: a :class:`~genusgrasp.grasps.GraspSet`, or an (n, size) array of poses.
        hand: the hand the grasps are for.
        obj: the object they grasp.
        protocol: ``"standard"`` or ``"strict"`` (:data:`PROTOCOLS`).
        config: a full protocol (overrides ``protocol``).
        friction: overrides the protocol's tangential friction.
        indices: which grasps (default all).
        workers: worker processes (1 = in this process).
        pulls: run the six pulls; False: the settle check only.
        pull_unsettled: pull grasps that did not settle too (their ``directions`` say
            how each pull went; they do not hold either way); False skips their pulls, as
            the planner's filter does (``directions`` empty).
        stop_at_failure: end a grasp's pulls at the first that fails, as soon as the
            object is ``max_displacement`` away or turned ``max_rotation_deg``: the
            verdicts are the same, ``directions`` holds the pulls run, and the failed
            pull's figures stop at the failure (the planner's filter, which keeps only
            the verdict). False: all six pulls, each until the object is 4 x
            ``max_displacement`` away or the pull ends.
        progress: show a progress bar.
        min_fingers: (n,) fingers each grasp must still touch with after the squeeze
            (at least ``settle_min_fingers``); default: :func:`settle_fingers` of a
            ``GraspSet``'s recorded contacts, or ``settle_min_fingers`` for bare poses.

    Returns:
        ``{"grasps": [per grasp: index, penetration_m, rejected, settle{displacement_m,
        rotation_deg, fingers, ok}, held (None without pulls), directions{...}],
        "summary": {grasps, held, settled, success_rate, mean_penetration_m,
        seconds_per_grasp}, "config": {...}}``.
    """
    config = config if config is not None else protocol_config(protocol)
    if friction is not None:
        if not (np.isfinite(friction) and friction > 0):
            raise UserError(f"friction must be a positive number, got {friction}")
        config = HoldTestConfig(**{**asdict(config), "friction": float(friction)})
    poses = np.asarray(getattr(grasps, "poses", grasps), np.float64)
    if hasattr(grasps, "check_compatible"):
        grasps.check_compatible(hand, obj)
    if poses.ndim != 2 or poses.shape[1] != hand.layout.size:
        raise UserError(f"expected (n, {hand.layout.size}) poses, got {poses.shape}")
    idx = np.arange(len(poses)) if indices is None else np.asarray(indices, int)
    if min_fingers is None and getattr(grasps, "contact_geom", None) is not None:
        min_fingers = settle_fingers(
            contact_fingers(hand, grasps.contact_geom, grasps.contact_mask), config)
    need = (np.zeros(len(poses), np.int64) if min_fingers is None
            else np.asarray(min_fingers, np.int64).reshape(-1))
    if len(need) != len(poses):
        raise UserError(f"min_fingers has {len(need)} entries for {len(poses)} grasps")
    t0 = time.perf_counter()
    if len(idx) == 0:
        return {"grasps": [], "summary": _summary([], 0.0), "config": asdict(config)}
    spec = build_scene(hand, obj, poses[idx[0]], object_mass=config.object_mass,
                       friction=config.friction, torsional_friction=config.torsional_friction,
                       rolling_friction=config.rolling_friction, condim=config.condim,
                       impratio=config.impratio, gravity=False, timestep=config.timestep,
                       parts=convex_decomposition(obj))
    model = spec.compile()
    xml, fingers = spec.to_xml(), _hand_fingers(hand)
    with _worker_pool(xml, config, fingers, min(int(workers), len(idx))) as pool:
        penetration = penetration_depths(hand, obj, poses[idx], config.penetration_spacing)
        run_idx = [i for i, pen in zip(idx, penetration, strict=True)
                   if pen <= config.max_penetration]
        closing = closing_directions_batch(hand, obj, poses[run_idx])
        jobs = _jobs(hand, poses[run_idx], closing.reshape(len(run_idx), hand.layout.size - 6),
                     model, config, pulls, need[run_idx], pull_unsettled, stop_at_failure)
        sims = _simulate(xml, config, fingers, jobs, pool if len(jobs) > 1 else None,
                         progress, "hold test" if pulls else "settle check")
    by_index = dict(zip(run_idx, sims, strict=True))
    records = []
    for i, pen in zip(idx, penetration, strict=True):
        sim = by_index.get(i)
        held = None
        if pulls:
            held = bool(sim is not None and sim["settle"]["ok"]
                        and all(r["held"] for r in sim["directions"].values()))
        records.append({
            "index": int(i),
            "penetration_m": float(pen),
            "rejected": sim is None,
            "settle": sim["settle"] if sim is not None else None,
            "held": held,
            "directions": sim["directions"] if sim is not None else {},
        })
    seconds = time.perf_counter() - t0
    return {"grasps": records, "summary": _summary(records, seconds), "config": asdict(config)}


def _summary(records: list[dict], seconds: float) -> dict:
    n = len(records)
    held = sum(bool(r["held"]) for r in records)
    return {
        "grasps": n,
        "held": int(held),
        "settled": int(sum(bool(r["settle"] and r["settle"]["ok"]) for r in records)),
        "rejected": int(sum(r["rejected"] for r in records)),
        "success_rate": float(held / n) if n else 0.0,
        "mean_penetration_m": float(np.mean([r["penetration_m"] for r in records])) if n else 0.0,
        "seconds_per_grasp": float(seconds / n) if n else 0.0,
    }
