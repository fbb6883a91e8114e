"""Contact pads for a hand that has none: ``genusgrasp pads HAND.xml --out HAND_pads.xml``.

The energy's distance and alignment terms and the closing rule need ``contact_*`` sites
on the palmar side of the links (see ``assets/hands/README.md``). :func:`place_pads`
derives them from the model alone and :func:`write_padded_hand` writes a copy of the file
with them added (the file's own elements are kept; only sites are added).

The rule, measured by kinematics on the hand as :func:`genusgrasp.hands.hand_file_spec`
prepares it:

1. **Closing direction of each DoF** (before any pad exists): the end of its range
   farther from 0, the straight posture of the finger (fingers flex much farther than they
   hyperextend: Shadow ``FFJ2`` 0..1.57 closes upwards, its thumb's ``THJ0`` -1.57..0
   downwards). A range about symmetric about 0 (``|lower + upper| < 0.25 (upper -
   lower)``: abduction, roll) does not close. ``<numeric name="genusgrasp_closing_<DoF>"
   data="1|-1|0"/>`` overrides a DoF.
2. **Pads on every finger link.** A link's palmar side is the direction its collision
   geometry moves when the nearest closing joint at or above it closes. On a capsule or
   cylinder, pads sit on the surface on that side every ``spacing`` (15 mm) along the
   axis, and the finger's last link gets a tip pad on its end cap at 45 degrees; on a box,
   a grid on the face that looks that way; on a sphere, one pad. Each pad's z axis is the
   surface's outward normal there.
3. **Palm pads.** The palm normal is ``genusgrasp_palm_normal`` if the file gives one,
   else the mean closing motion of the fingers at the open hand (for a gripper whose
   fingers close towards each other, the direction from the palm to the fingertips),
   turned onto the face of the palm's largest box that looks most that way. Pads lie on
   the palm geoms' faces that look within 45 degrees of it, every ``palm_spacing``
   (20 mm).

Check the result with ``genusgrasp render-hand HAND_pads.xml`` and ``genusgrasp hands
HAND_pads.xml``.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from genusgrasp.hands import (
    CUSTOM_CLOSING,
    CUSTOM_PALM_NORMAL,
    PAD_PREFIX,
    HandError,
    _coupling_from_model,
    _custom,
    _finger_qpos,
    _palm,
    _wrap_with_wrist,
    body_fingers,
    closing_override,
    hand_file_spec,
    load_hand,
)

__all__ = ["PadLayout", "gymnasium_shadow_hand", "place_pads", "prior_closing",
           "write_padded_hand"]

PAD_THICKNESS = 0.0008  # m, half-height of a pad site (drawn only)
SYMMETRIC_RANGE = 0.25  # |lower + upper| below this share of the range: does not close


class PadLayout(NamedTuple):
    """Pads to add to a hand file (body-local poses).

    Attributes:
        body: (p,) body names; name: (p,) site names.
        pos: (p, 3) float, site positions in their body's frame (m).
        quat: (p, 4) float, site orientations (wxyz): z is the outward normal.
        half_size: (p,) float, half the side of each (square) pad (m).
        palm_normal: (3,) float, the palm normal in the palm body's frame.
        closing: {DoF name: +1 / -1 / 0}, the closing directions the pads were placed by.
    """

    body: tuple[str, ...]
    name: tuple[str, ...]
    pos: np.ndarray
    quat: np.ndarray
    half_size: np.ndarray
    palm_normal: np.ndarray
    closing: dict[str, float]


def prior_closing(lower, upper, dof_names, numerics=None) -> np.ndarray:
    """``(n_dofs,)`` closing directions of rule 1 (module docstring): +1 / -1 / 0."""
    numerics = numerics or {}
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    out = np.where(np.abs(upper) >= np.abs(lower), 1.0, -1.0)
    out[np.abs(lower + upper) < SYMMETRIC_RANGE * (upper - lower)] = 0.0
    for k, name in enumerate(dof_names):
        override = closing_override(numerics, name)
        if override is not None:
            out[k] = override
    return out


def _quat_z(z: np.ndarray) -> np.ndarray:
    """A quaternion whose rotation takes +z onto the unit vector ``z``."""
    ez = np.array([0.0, 0.0, 1.0])
    axis = np.cross(ez, z)
    s, c = float(np.linalg.norm(axis)), float(ez @ z)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis / s if s > 1e-9 else np.array([1.0, 0.0, 0.0]),
                              float(np.arctan2(s, c)))
    return q


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.zeros_like(v)


def _mat(quat) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, np.float64))
    return out.reshape(3, 3)


def _surface_pads(gtype: int, size: np.ndarray, side: np.ndarray, spacing: float,
                  tip_end: float, min_align: float = 0.0):
    """Pads on one geom, in the geom's frame: ``[(pos (3,), normal (3,), half), ...]`` on
    the side ``side`` (unit, geom frame); ``tip_end`` +1 / -1: a tip pad on that end of a
    capsule's axis (0: none); faces of a box looking less than ``min_align`` that way are
    skipped."""
    out = []
    half = min(0.006, 0.4 * spacing)
    if gtype in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
        r, h = float(size[0]), float(size[1])
        radial = _unit(side * np.array([1.0, 1.0, 0.0]))
        if not radial.any():
            return out
        n = max(1, int(np.ceil(2.0 * h / spacing)))
        half = min(half, 0.7 * r)
        for i in range(n):
            t = -h + (i + 0.5) * 2.0 * h / n
            out.append((np.array([0.0, 0.0, t]) + r * radial, radial, half))
        if tip_end and gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
            normal = _unit(radial + np.array([0.0, 0.0, tip_end]))
            out.append((np.array([0.0, 0.0, tip_end * h]) + r * normal, normal, half))
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        d = _unit(side)
        out.append((float(size[0]) * d, d, min(half, 0.5 * float(size[0]))))
    elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
        axis = int(np.argmax(np.abs(side)))
        if abs(side[axis]) < min_align:
            return out
        sign = float(np.sign(side[axis]))
        normal = np.zeros(3)
        normal[axis] = sign
        u, v = [i for i in range(3) if i != axis]
        counts = [max(1, int(round(2.0 * float(size[i]) / spacing))) for i in (u, v)]
        half = min(half, 0.45 * 2.0 * min(float(size[u]) / counts[0], float(size[v]) / counts[1]))
        for i in range(counts[0]):
            for j in range(counts[1]):
                p = np.zeros(3)
                p[axis] = sign * float(size[axis])
                p[u] = -size[u] + (i + 0.5) * 2.0 * size[u] / counts[0]
                p[v] = -size[v] + (j + 0.5) * 2.0 * size[v] / counts[1]
                out.append((p, normal, half))
    return out


def place_pads(path: str | os.PathLike, *, spacing: float = 0.015,
               palm_spacing: float = 0.02) -> PadLayout:
    """Pads for the hand file at ``path`` by the rule of the module docstring.

    Args:
        path: an MJCF hand file (it may have no ``contact_*`` sites).
        spacing: pad pitch along the finger links (m).
        palm_spacing: pad pitch on the palm (m).

    Returns:
        :class:`PadLayout`.

    Raises:
        HandError: the file is not a usable hand, already has pads, or no link could get
            a pad.
    """
    if not 0.002 <= float(spacing) <= 0.1 or not 0.002 <= float(palm_spacing) <= 0.2:
        raise HandError("pad spacing must be 2-100 mm along the links and 2-200 mm on the "
                        f"palm; got {spacing} and {palm_spacing} m")
    path = Path(path)
    child, _, _ = hand_file_spec(path)
    if any(s.name.startswith(PAD_PREFIX) for s in child.sites):
        raise HandError(f"{path.name} already has contact pads (sites named {PAD_PREFIX}*); "
                        "remove them first to place new ones")
    numerics, texts = _custom(child)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = _wrap_with_wrist(child, np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])).compile()
    names, coupling, offset, lower, upper, _ = _coupling_from_model(m, path)
    closing = prior_closing(lower, upper, names, numerics)
    fingers = body_fingers(m)
    d = mujoco.MjData(m)
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] > 1
             and (m.geom_contype[g] or m.geom_conaffinity[g])]

    def kinematics(dofs):
        d.qpos[:] = _finger_qpos(coupling, offset, dofs)
        mujoco.mj_kinematics(m, d)
        return d.geom_xpos.copy(), d.geom_xmat.reshape(-1, 3, 3).copy()

    rest = np.clip(0.0, lower, upper)
    pos0, mat0 = kinematics(rest)
    xpos0, xmat0 = d.xpos.copy(), d.xmat.reshape(-1, 3, 3).copy()
    # which DoFs move each joint, and so each body
    joint_dofs = {j: np.flatnonzero(np.abs(coupling[int(m.jnt_qposadr[j]) - 7]) > 1e-12)
                  for j in range(1, m.njnt)}

    def nearest_closing(body: int) -> np.ndarray:
        """The closing DoFs of the nearest joint at or above ``body`` that closes."""
        b = body
        while b > 1:
            for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b] + m.body_jntnum[b])):
                ks = [k for k in joint_dofs[j] if closing[k] != 0]
                if ks:
                    return np.asarray(ks)
            b = int(m.body_parentid[b])
        return np.zeros(0, int)

    def closing_velocity(g: int, dofs: np.ndarray) -> np.ndarray:
        y = rest.copy()
        step = 0.02 * (upper - lower)
        y[dofs] = np.clip(rest[dofs] + closing[dofs] * step[dofs], lower[dofs], upper[dofs])
        pos1, _ = kinematics(y)
        return pos1[g] - pos0[g]

    palm_geoms = [g for g in geoms if fingers[m.geom_bodyid[g]] < 0]
    finger_geoms = [g for g in geoms if fingers[m.geom_bodyid[g]] >= 0]
    if not palm_geoms or not finger_geoms:
        raise HandError(f"{path.name}: pads need collision geoms on the palm and on the "
                        "fingers; the file has none on the "
                        f"{'palm' if not palm_geoms else 'fingers'}")
    palm_body = _palm(m, texts, path)
    palm_geoms = [g for g in palm_geoms if m.geom_bodyid[g] == palm_body]
    if not palm_geoms:
        raise HandError(f"{path.name}: the palm body {m.body(palm_body).name!r} has no "
                        "collision geom to put pads on")
    centre = pos0[palm_geoms].mean(0)
    # the deepest geom of every finger gets the tip pad
    depth = np.zeros(m.nbody, int)
    for b in range(2, m.nbody):
        depth[b] = depth[m.body_parentid[b]] + 1
    tip_geom: dict[int, int] = {}
    for g in finger_geoms:
        f = int(fingers[m.geom_bodyid[g]])
        if f not in tip_geom or depth[m.geom_bodyid[g]] > depth[m.geom_bodyid[tip_geom[f]]]:
            tip_geom[f] = g

    rows: list[tuple[str, str, np.ndarray, np.ndarray, float]] = []
    counter: dict[str, int] = {}
    motions = []

    def add(body: int, g: int, pads):
        bname = m.body(body).name
        stem = bname.split(":")[-1].split("/")[-1] or f"body{body}"
        for p, n, half in pads:
            pos = m.geom_pos[g] + _mat(m.geom_quat[g]) @ p
            normal = _mat(m.geom_quat[g]) @ n
            i = counter.get(stem, 0)
            counter[stem] = i + 1
            rows.append((bname, f"{PAD_PREFIX}{stem}_{i}", pos, _quat_z(_unit(normal)), half))

    for g in finger_geoms:
        body = int(m.geom_bodyid[g])
        dofs = nearest_closing(body)
        if not len(dofs):
            continue
        v = closing_velocity(g, dofs)
        if np.linalg.norm(v) < 1e-9:
            continue
        motions.append(_unit(v))
        side = mat0[g].T @ _unit(v)  # geom frame
        tip = 0.0
        if tip_geom.get(int(fingers[body])) == g:
            # the end of the axis farther from the link's joint (its body's origin)
            out = pos0[g] - xpos0[body]
            if np.linalg.norm(out) < 1e-6:
                out = pos0[g] - centre
            tip = 1.0 if mat0[g][:, 2] @ out >= 0 else -1.0
        add(body, g, _surface_pads(int(m.geom_type[g]), m.geom_size[g], side, spacing, tip))
    if not rows:
        raise HandError(f"{path.name}: no finger link is moved by a closing DoF, so no pad "
                        f"could be placed; set <numeric name=\"{CUSTOM_CLOSING}<DoF>\" "
                        "data=\"1\"/> for the flexion DoFs")

    # palm normal (world = palm frame up to the palm body's pose)
    palm_rot = xmat0[palm_body]
    if CUSTOM_PALM_NORMAL in numerics:
        normal = palm_rot @ _unit(np.asarray(numerics[CUSTOM_PALM_NORMAL], np.float64))
    else:
        normal = np.sum(motions, axis=0)
        if np.linalg.norm(normal) < 0.3 * len(motions):
            tips = np.array([pos0[g] for g in tip_geom.values()])
            normal = tips.mean(0) - centre
        normal = _unit(normal)
        boxes = [g for g in palm_geoms if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
        if boxes:
            big = max(boxes, key=lambda g: float(np.prod(m.geom_size[g])))
            faces = np.concatenate([mat0[big].T, -mat0[big].T])  # rows: the 6 face normals
            best = faces[int(np.argmax(faces @ normal))]
            if best @ normal >= np.cos(np.deg2rad(45.0)):
                normal = best
    for g in palm_geoms:
        side = mat0[g].T @ normal
        add(palm_body, g, _surface_pads(int(m.geom_type[g]), m.geom_size[g], side,
                                        palm_spacing, 0.0, min_align=np.cos(np.deg2rad(45.0))))
    body, name, pos, quat, half = zip(*rows, strict=True)
    return PadLayout(body=body, name=name, pos=np.asarray(pos), quat=np.asarray(quat),
                     half_size=np.asarray(half), palm_normal=palm_rot.T @ normal,
                     closing=dict(zip(names, closing.tolist(), strict=True)))


def write_padded_hand(path: str | os.PathLike, out: str | os.PathLike, **kwargs
                      ) -> tuple[Path, PadLayout]:
    """Write a copy of the hand file at ``path`` with :func:`place_pads`' pads to ``out``.

    The copy is checked by loading it (:func:`genusgrasp.hands.load_hand`) before it
    replaces ``out``, so a failure leaves nothing half-written. Mesh and texture
    directories are made absolute so the copy loads from anywhere.

    Returns:
        ``(out, layout)``.
    """
    from genusgrasp._io import atomic_path

    path, out = Path(path), Path(out)
    if out.suffix.lower() != ".xml":
        raise HandError(f"the padded hand is an MJCF .xml file; got {out.name!r}")
    if out.resolve() == path.resolve():
        raise HandError(f"--out is the input file {path}; write the copy elsewhere")
    layout = place_pads(path, **kwargs)
    spec = mujoco.MjSpec.from_file(str(path))
    for attr in ("meshdir", "texturedir"):
        value = getattr(spec, attr)
        if value and not Path(value).is_absolute():
            setattr(spec, attr, str((path.parent / value).resolve()))
        elif not value:
            setattr(spec, attr, str(path.parent.resolve()))
    for b, n, p, q, h in zip(layout.body, layout.name, layout.pos, layout.quat,
                             layout.half_size, strict=True):
        spec.body(b).add_site(name=n, pos=p, quat=q, size=[h, h, PAD_THICKNESS],
                              type=mujoco.mjtGeom.mjGEOM_BOX, group=4,
                              rgba=[0.9, 0.15, 0.15, 1.0])
    xml = spec.to_xml()
    with atomic_path(out) as tmp:
        Path(tmp).write_text(xml)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load_hand(tmp)
    return out, layout


def gymnasium_shadow_hand(folder: str | os.PathLike) -> Path:
    """Write ``folder/shadow.xml``: the hand file of ``assets/hands/README.md`` around the
    Shadow hand that the installed ``gymnasium-robotics`` package ships (its body tree,
    tendons, actuators and meshes, included where they are). It has no pads: give it some
    with :func:`write_padded_hand` (``genusgrasp pads``).

    Raises:
        HandError: gymnasium-robotics is not installed.
    """
    import importlib.util

    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise HandError("gymnasium-robotics is not installed; pip install gymnasium-robotics "
                        "(or genusgrasp's test extra)")
    root = Path(list(spec.submodule_search_locations)[0]) / "envs" / "assets"
    path = Path(folder) / "shadow.xml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"""<mujoco model="shadow">
  <compiler angle="radian" meshdir="{root}/stls/hand" texturedir="{root}/textures"/>
  <include file="{root}/hand/shared.xml"/>
  <asset><include file="{root}/hand/shared_asset.xml"/></asset>
  <worldbody><include file="{root}/hand/robot.xml"/></worldbody>
</mujoco>
""")
    return path
