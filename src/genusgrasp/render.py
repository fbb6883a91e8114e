"""Offscreen rendering of hands (and, through :func:`render_model`, of any MuJoCo scene).

MuJoCo's GL backend is picked when ``mujoco`` is first imported; on a Linux machine without
a display the package (``genusgrasp/__init__.py``) sets ``MUJOCO_GL=egl`` first unless the
variable is already set.
"""

from __future__ import annotations

import copy
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
from PIL import Image, ImageDraw

from genusgrasp._io import atomic_path
from genusgrasp.errors import UserError
from genusgrasp.hands import Hand, HandError, check_pose, pose_to_qpos, rest_pose
from genusgrasp.scene import HAND_BASE, HAND_PREFIX, KEYFRAME, build_scene


def _ensure_headless_gl() -> None:
    """Use EGL when mujoco was imported (elsewhere) before MUJOCO_GL=egl could take effect."""
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY"):
        return
    if os.environ.get("MUJOCO_GL", "egl").lower() != "egl":
        return
    from mujoco.rendering.classic import gl_context

    if getattr(gl_context, "_MUJOCO_GL", "egl") != "egl":
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext
        gl_context._MUJOCO_GL = "egl"


__all__ = [
    "Marker", "pad_markers", "render_grasp_image", "render_grasps", "render_hand", "render_model",
    "save_png",
]

PAD_RGBA = (0.95, 0.15, 0.1, 1.0)
NORMAL_RGBA = (0.1, 0.85, 0.2, 1.0)


class Marker(NamedTuple):
    """A decoration drawn into the scene (not part of the model)."""

    type: int  # mjtGeom code (sphere, arrow, box, ...)
    size: np.ndarray  # (3,) MuJoCo geom size
    pos: np.ndarray  # (3,) world position
    mat: np.ndarray  # (3, 3) world orientation
    rgba: tuple[float, float, float, float]


def _frame_z(z: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is the unit vector ``z``."""
    z = np.asarray(z, np.float64)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def pad_markers(pad_pos: np.ndarray, pad_normal: np.ndarray, *, radius: float = 0.004,
                normal_length: float = 0.02) -> list[Marker]:
    """Markers for contact pads: a sphere at each pad and an arrow along its outward normal.

    Args:
        pad_pos: (p, 3) world pad positions.
        pad_normal: (p, 3) world unit outward normals.
        radius: sphere radius (m).
        normal_length: arrow length (m).
    """
    out = []
    for p, n in zip(np.asarray(pad_pos), np.asarray(pad_normal), strict=True):
        mat = _frame_z(n)
        out.append(Marker(int(mujoco.mjtGeom.mjGEOM_SPHERE), np.full(3, radius), p,
                          np.eye(3), PAD_RGBA))
        out.append(Marker(int(mujoco.mjtGeom.mjGEOM_ARROW),
                          np.array([radius * 0.35, radius * 0.35, normal_length]), p, mat,
                          NORMAL_RGBA))
    return out


def save_png(image: np.ndarray, out_png: str | os.PathLike) -> Path:
    """Write an (h, w, 3) uint8 image to ``out_png`` atomically; returns the path."""
    out = Path(out_png)
    if out.suffix.lower() != ".png":
        raise UserError(f"pictures are written as PNG; give a file name ending in .png, "
                        f"not {out.name!r}")
    with atomic_path(out, suffix=".png") as tmp:
        Image.fromarray(np.asarray(image, np.uint8)).save(tmp, format="PNG")
    return out


def render_model(model: mujoco.MjModel, qpos: np.ndarray, *, width: int = 640,
                 height: int = 480, markers: Sequence[Marker] = (),
                 lookat: np.ndarray | None = None, distance: float | None = None,
                 azimuth: float = 135.0, elevation: float = -35.0) -> np.ndarray:
    """Render ``model`` at ``qpos`` with a free camera; returns an (height, width, 3) image.

    Args:
        model: any MuJoCo model (a hand, or a hand-and-object scene).
        qpos: (nq,) joint positions.
        width, height: image size in pixels.
        markers: extra decorations (pads, contacts, arrows).
        lookat: camera target (default: centre of the model's geoms).
        distance: camera distance (default: fits the geoms' bounding box).
        azimuth, elevation: camera angles in degrees (elevation < 0 looks down).
    """
    if int(width) < 16 or int(height) < 16:
        raise UserError(f"image size {width}x{height} is too small; use at least 16x16")
    model = copy.copy(model)
    model.vis.global_.offwidth = max(int(width), model.vis.global_.offwidth)
    model.vis.global_.offheight = max(int(height), model.vis.global_.offheight)
    model.vis.headlight.ambient[:] = 0.35
    model.vis.headlight.diffuse[:] = 0.75
    model.vis.headlight.specular[:] = 0.2
    model.vis.rgba.haze[:] = (0.85, 0.88, 0.92, 1.0)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos, np.float64)
    mujoco.mj_kinematics(model, data)
    visible = model.geom_rgba[:, 3] > 0
    if lookat is None or distance is None:
        pos, rb = data.geom_xpos[visible], model.geom_rbound[visible][:, None]
        lo, hi = (pos - rb).min(0), (pos + rb).max(0)
        lookat = 0.5 * (lo + hi) if lookat is None else lookat
        distance = 1.15 * float(np.linalg.norm(hi - lo)) if distance is None else distance
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance = float(distance)
    cam.azimuth = float(azimuth)
    cam.elevation = float(elevation)
    _ensure_headless_gl()
    renderer = mujoco.Renderer(model, height=int(height), width=int(width))
    try:
        renderer.update_scene(data, camera=cam)
        scene = renderer.scene
        for mk in markers:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], int(mk.type),
                                np.asarray(mk.size, np.float64),
                                np.asarray(mk.pos, np.float64),
                                np.asarray(mk.mat, np.float64).reshape(9),
                                np.asarray(mk.rgba, np.float32))
            scene.ngeom += 1
        image = renderer.render().copy()
    finally:
        renderer.close()
    return image


def render_hand(hand: Hand, pose, out_png: str | os.PathLike, width: int = 640,
                height: int = 480, mark_pads: bool = True, *, closure: float = 0.0,
                azimuth: float = 135.0, elevation: float = -35.0) -> Path:
    """Render a hand to a PNG, its contact pads marked (red dot, green outward normal).

    Args:
        hand: the hand (``hands.load_hand``).
        pose: (size,) pose vector, or None for :func:`hands.rest_pose` at ``closure``.
        out_png: PNG file to write (atomically).
        width, height: image size in pixels.
        mark_pads: draw the pads and their outward normals.
        closure: used when ``pose`` is None: 0 = open, 1 = closed.
        azimuth, elevation: camera angles in degrees.

    Returns:
        The path written.
    """
    if not isinstance(hand, Hand):
        raise HandError(f"hand must be a genusgrasp Hand (hands.load_hand), got {type(hand)!r}")
    pose = rest_pose(hand, closure) if pose is None else check_pose(hand, pose)
    if pose.ndim != 1:
        raise HandError(f"render_hand draws one pose, got an array of shape {pose.shape}")
    qpos = pose_to_qpos(hand, pose)
    markers: list[Marker] = []
    if mark_pads:
        m = hand.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        sid = hand.pads.site_id
        markers = pad_markers(d.site_xpos[sid], d.site_xmat[sid].reshape(-1, 3, 3)[:, :, 2])
    image = render_model(hand.mj_model, qpos, width=width, height=height, markers=markers,
                         azimuth=azimuth, elevation=elevation)
    return save_png(image, out_png)


CONTACT_RGBA = (1.0, 0.85, 0.1, 1.0)


def render_grasp_image(grasps, hand: Hand, obj, index: int, *, width: int = 640,
                       height: int = 480, azimuth: float | None = None,
                       elevation: float | None = None) -> np.ndarray:
    """Render one grasp of a set: the object, the hand at the grasp, pads and contacts.

    Pads are red dots with green outward normals; the contact points on the object
    (``grasps.contact_points`` where ``contact_mask``) are yellow dots. By default the
    camera looks at the hand from its side (see the code); ``azimuth``/``elevation``
    (degrees) override it.

    Returns:
        (height, width, 3) uint8 image.
    """
    pose = np.asarray(grasps.poses[index], np.float64)
    model = build_scene(hand, obj, pose, parts=[]).compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(KEYFRAME).id)
    mujoco.mj_kinematics(model, data)
    sid = [model.site(HAND_PREFIX + name).id for name in hand.pads.names]
    markers = pad_markers(data.site_xpos[sid], data.site_xmat[sid].reshape(-1, 3, 3)[:, :, 2],
                          radius=0.003, normal_length=0.015)
    mask = np.asarray(grasps.contact_mask[index], bool)
    for p in np.asarray(grasps.contact_points[index])[mask]:
        markers.append(Marker(int(mujoco.mjtGeom.mjGEOM_SPHERE), np.full(3, 0.0035), p,
                              np.eye(3), CONTACT_RGBA))
    if azimuth is None or elevation is None:
        # A side view of the hand: along its x axis (across the palm, the fingers curl in
        # the y-z plane), a little from the fingers' side, so the palm hides neither.
        rot = data.xmat[model.body(HAND_BASE).id].reshape(3, 3)
        fwd = rot[:, 0] + 0.25 * rot[:, 1] - 0.15 * rot[:, 2]
        fwd /= np.linalg.norm(fwd)
        azimuth = float(np.degrees(np.arctan2(fwd[1], fwd[0])))
        elevation = float(np.degrees(np.arcsin(np.clip(fwd[2], -1.0, 1.0))))
    return render_model(model, data.qpos, width=width, height=height, markers=markers,
                        azimuth=azimuth, elevation=elevation)


def render_grasps(grasps, hand: Hand, obj, indices, out_png: str | os.PathLike, *,
                  width: int = 640, height: int = 480) -> Path:
    """Render grasps of a set to one PNG: a single image, or a grid for several.

    Args:
        grasps: the :class:`~genusgrasp.grasps.GraspSet`.
        hand, obj: its hand and object.
        indices: grasp indices (one or several).
        out_png: PNG to write (atomically).
        width, height: the size of each grasp's picture; a grid of ``n`` grasps has
            ``ceil(sqrt(n))`` columns of them.

    Returns:
        The path written.
    """
    indices = [int(i) for i in np.atleast_1d(indices)]
    if not indices:
        raise UserError("no grasp to render")
    for i in indices:
        if not 0 <= i < len(grasps):
            raise UserError(f"grasp index {i} is out of range (the set holds {len(grasps)})")
    cols = int(np.ceil(np.sqrt(len(indices))))
    rows = int(np.ceil(len(indices) / cols))
    sheet = Image.new("RGB", (cols * width, rows * height), (255, 255, 255))
    for k, i in enumerate(indices):
        cell = Image.fromarray(render_grasp_image(grasps, hand, obj, i, width=width,
                                                  height=height))
        ImageDraw.Draw(cell).text(
            (8, 8), f"#{i}  epsilon {grasps.epsilon[i]:.3f}  "
                    f"{int(np.sum(grasps.contact_mask[i]))} contacts", fill=(20, 20, 20))
        sheet.paste(cell, ((k % cols) * width, (k // cols) * height))
    return save_png(np.asarray(sheet), out_png)
