"""Interactive grasping in the browser (the paper's Section IV-C): ``genusgrasp view``.

A local web page, served by `viser <https://viser.studio>`_ (its client ships in the
wheel, so it works offline), shows

- the object;
- the user's hand, drawn from its MJCF (the collision primitives, and the visual meshes
  where the model has them), with a transform gizmo on the wrist and one slider per DoF;
- translucent green, the stable grasp nearest to the user's posture
  (:meth:`GraspSet.nearest <genusgrasp.grasps.GraspSet.nearest>`, jitted), with its
  contacts (yellow points; green segments along the mesh's inward normal, ending at the
  contact, the direction a finger pushes), its index, epsilon, hold-test result and the
  query latency.

"Snap" moves the user's hand onto the shown grasp; "Previous" / "Next" step through the
``k`` nearest; the grasp list (sorted by epsilon, best first) shows any grasp; "Export
scene" writes the shown grasp as a MuJoCo scene (:func:`~genusgrasp.scene.export_scene`)
and "Screenshot" saves what the browser shows as a PNG.

The scene is shared: every browser tab that connects sees the same hand and grasp, and
tabs may connect, disconnect and reconnect at any time. The server binds to 127.0.0.1
unless told otherwise and serves only viser's own page.

Hand drawing: every body of the hand is a scene frame whose world pose comes from
``mujoco.mj_kinematics`` of the hand model at the posture (a few microseconds); a
posture change moves the frames, never re-sends meshes.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
import trimesh

from genusgrasp.errors import UserError
from genusgrasp.geometry import quat_to_rotvec, rotvec_to_quat
from genusgrasp.hands import Hand, check_pose, pose_to_qpos, rest_pose
from genusgrasp.physics import DIRECTIONS

__all__ = ["GraspViewer", "HandGeometry", "body_poses", "hand_geometry", "hold_label"]

USER_RGB = (185, 190, 200)
NEAREST_RGB = (40, 200, 90)
NEAREST_OPACITY = 0.4
OBJECT_RGB = (217, 140, 64)
CONTACT_RGB = (255, 215, 25)
NORMAL_RGB = (25, 215, 50)
NORMAL_LENGTH = 0.02  # m, drawn contact normals
DEFAULT_K = 8  # nearest grasps that Previous / Next step through
PULLS = len(DIRECTIONS)  # pulls of the hold test


class HandGeometry(NamedTuple):
    """The drawable parts of a hand model, each a triangle mesh fixed to one body."""

    geom: np.ndarray  # (g,) int, geom id of each part in hand.mj_model
    body: np.ndarray  # (g,) int, body id of each part
    pos: np.ndarray  # (g, 3) part position in its body's frame
    quat: np.ndarray  # (g, 4) part orientation in its body's frame (w, x, y, z)
    vertices: tuple[np.ndarray, ...]  # g arrays (v_i, 3) float32, in the part's frame
    faces: tuple[np.ndarray, ...]  # g arrays (f_i, 3) uint32
    rgb: np.ndarray  # (g, 3) uint8, the model's colour
    collision: np.ndarray  # (g,) bool, a collision geom (else visual only)


def _geom_mesh(m: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The triangle mesh of geom ``g`` in its own frame (None: not drawable)."""
    t, size = int(m.geom_type[g]), np.asarray(m.geom_size[g], np.float64)
    G = mujoco.mjtGeom
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[16, 8])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=20)
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2.0 * size)
    if t == G.mjGEOM_ELLIPSOID:
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        sphere.vertices = sphere.vertices * size
        return sphere
    if t == G.mjGEOM_MESH:
        k = int(m.geom_dataid[g])
        v0, nv = int(m.mesh_vertadr[k]), int(m.mesh_vertnum[k])
        f0, nf = int(m.mesh_faceadr[k]), int(m.mesh_facenum[k])
        return trimesh.Trimesh(m.mesh_vert[v0:v0 + nv], m.mesh_face[f0:f0 + nf], process=False)
    return None  # planes, height fields, SDFs


def hand_geometry(hand: Hand) -> HandGeometry:
    """The hand's drawable parts: every collision geom, and every visual geom of groups
    0-2 (MuJoCo's visible groups) with a non-zero alpha; planes and height fields are
    skipped."""
    m = hand.mj_model
    rows: list[tuple] = []
    for g in range(m.ngeom):
        collision = bool(m.geom_contype[g] or m.geom_conaffinity[g])
        if not collision and (m.geom_group[g] > 2 or m.geom_rgba[g, 3] <= 0.0):
            continue
        mesh = _geom_mesh(m, g)
        if mesh is None:
            continue
        rgb = np.clip(np.asarray(m.geom_rgba[g, :3]) * 255.0, 0, 255).astype(np.uint8)
        rows.append((g, int(m.geom_bodyid[g]), np.array(m.geom_pos[g]), np.array(m.geom_quat[g]),
                     np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32),
                     rgb, collision))
    if not rows:
        raise UserError(f"the {hand.name} hand has no geom that can be drawn")
    geom, body, pos, quat, verts, faces, rgb, coll = zip(*rows, strict=True)
    return HandGeometry(np.asarray(geom, int), np.asarray(body, int), np.stack(pos),
                        np.stack(quat), tuple(verts), tuple(faces), np.stack(rgb),
                        np.asarray(coll, bool))


def body_poses(hand: Hand, pose, data: mujoco.MjData | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """World poses of the hand's bodies at ``pose`` (host-side ``mj_kinematics``).

    Args:
        hand: the hand.
        pose: (size,) pose vector.
        data: scratch ``MjData`` of ``hand.mj_model`` to reuse (optional).

    Returns:
        ``(xpos (nbody, 3), xquat (nbody, 4))``, copies.
    """
    m = hand.mj_model
    d = mujoco.MjData(m) if data is None else data
    d.qpos[:] = pose_to_qpos(hand, np.asarray(pose, np.float64))
    mujoco.mj_kinematics(m, d)
    return d.xpos.copy(), d.xquat.copy()


def hold_label(pulls_held: int, pulls: int = PULLS) -> str:
    """The hold-test result of one grasp in words."""
    if pulls_held < 0:
        return "not hold-tested"
    return f"held {pulls_held}/{pulls} pulls" if pulls_held >= pulls else \
        f"failed ({pulls_held}/{pulls} pulls held)"


class _DrawnHand:
    """One hand in the viser scene: a frame per body, the parts as its child meshes."""

    def __init__(self, scene, root: str, geometry: HandGeometry, *, rgb=None,
                 opacity: float | None = None, show_collision: bool = True) -> None:
        self._geometry = geometry
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # the poses drawn
        self._frames = {}
        self._parts = []
        for b in np.unique(geometry.body):
            self._frames[int(b)] = scene.add_frame(f"{root}/body_{b}", show_axes=False)
        for i, b in enumerate(geometry.body):
            color = tuple(int(c) for c in (geometry.rgb[i] if rgb is None else rgb))
            self._parts.append(scene.add_mesh_simple(
                f"{root}/body_{b}/part_{i}", geometry.vertices[i], geometry.faces[i],
                color=color, opacity=opacity, position=geometry.pos[i],
                wxyz=geometry.quat[i], cast_shadow=False, receive_shadow=False,
                visible=bool(show_collision or not geometry.collision[i])))

    def move(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Put the bodies at these world poses, sending only the frames that moved."""
        last = self._last
        for b, frame in self._frames.items():
            if last is None or not np.array_equal(last[0][b], xpos[b]):
                frame.position = xpos[b]
            if last is None or not np.array_equal(last[1][b], xquat[b]):
                frame.wxyz = xquat[b]
        self._last = (xpos, xquat)

    def show_collision(self, show: bool) -> None:
        for part, collision in zip(self._parts, self._geometry.collision, strict=True):
            if collision:
                part.visible = bool(show)


class GraspViewer:
    """The interactive page of one grasp set (see the module docstring).

    Args:
        grasps: a non-empty :class:`~genusgrasp.grasps.GraspSet`.
        hand, obj: its hand and object (checked against the set's metadata).
        host: interface to bind (127.0.0.1: this machine only).
        port: TCP port (0: any free port; a busy port moves on to the next free one).
        k: how many nearest grasps Previous / Next step through.
        out_dir: folder for exported scenes and screenshots.
        name: the grasp file's stem, used in the names of written files.

    The server starts at construction; :attr:`url` is its address. Call :meth:`close`
    (or use the viewer as a context manager) to stop it.
    """

    def __init__(self, grasps, hand: Hand, obj, *, host: str = "127.0.0.1", port: int = 8080,
                 k: int = DEFAULT_K, out_dir: str | Path = ".", name: str = "grasps") -> None:
        import viser

        if len(grasps) == 0:
            raise UserError(f"the grasp set holds no stable grasps: "
                            f"{grasps.message or 'plan again'}")
        grasps.check_compatible(hand, obj)
        self.grasps, self.hand, self.obj = grasps, hand, obj
        self.k = int(min(max(int(k), 1), len(grasps)))
        self.out_dir, self.name = Path(out_dir), str(name)
        self._lock = threading.RLock()
        self._quiet = False  # set while the server itself moves the widgets
        self._data = mujoco.MjData(hand.mj_model)
        self._shots = 0
        self._shown = -1
        self.timing: dict[str, float] = {}

        grasps.nearest(grasps.poses[0], k=self.k)  # compile the query before serving
        with contextlib.redirect_stdout(io.StringIO()):  # viser's own address banner
            self.server = viser.ViserServer(host=host, port=int(port), label="genusgrasp",
                                            verbose=False)
        try:
            self._build_scene()
            self._build_gui()
            self.set_posture(self.start_posture())
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- set-up

    @property
    def url(self) -> str:
        host = self.server.get_host()
        host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{host}:{self.server.get_port()}"

    def start_posture(self) -> np.ndarray:
        """The opening posture: the best grasp's wrist, backed off along the palm normal
        by half the object's radius, fingers open."""
        best = self.grasps.poses[int(self.grasps.best(1)[0])]
        pose = rest_pose(self.hand)
        lay = self.hand.layout
        rot = trimesh.transformations.quaternion_matrix(
            rotvec_to_quat(best[lay.rotation], np))[:3, :3]
        pose[lay.translation] = best[lay.translation] - rot[:, 2] * 0.5 * self.obj.max_radius
        pose[lay.rotation] = best[lay.rotation]
        return pose

    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.add_light_hemisphere("/light")
        mesh = self.obj.mesh
        scene.add_mesh_simple("/object", np.asarray(mesh.vertices, np.float32),
                              np.asarray(mesh.faces, np.uint32), color=OBJECT_RGB,
                              cast_shadow=False, receive_shadow=False)
        geometry = hand_geometry(self.hand)
        has_visual = bool(np.any(~geometry.collision))
        self.user = _DrawnHand(scene, "/user_hand", geometry, rgb=None if has_visual
                               else USER_RGB, show_collision=not has_visual)
        self.ghost = _DrawnHand(scene, "/nearest_grasp", geometry, rgb=NEAREST_RGB,
                                opacity=NEAREST_OPACITY, show_collision=not has_visual)
        self._has_visual = has_visual
        span = 2.0 * max(self.obj.max_radius, 0.05)
        self.gizmo = scene.add_transform_controls("/wrist", scale=0.5 * span,
                                                  depth_test=False)
        self.gizmo.on_update(lambda _event: self._from_widgets())
        self.contact_points = scene.add_point_cloud(
            "/contacts/points", np.zeros((1, 3), np.float32), CONTACT_RGB,
            point_size=0.006, point_shape="circle")
        self.contact_normals = scene.add_line_segments(
            "/contacts/normals", np.zeros((1, 2, 3), np.float32), NORMAL_RGB,
            thickness=0.0012)
        self.server.initial_camera.position = tuple(
            np.asarray(self.obj.center_of_mass) + np.array([1.2, -1.2, 0.9]) * span)
        self.server.initial_camera.look_at = tuple(np.asarray(self.obj.center_of_mass))

    def _build_gui(self) -> None:
        gui, lay, hand = self.server.gui, self.hand.layout, self.hand
        gui.add_markdown(f"**{hand.name}** hand on **{self.obj.name}**, "
                         f"{len(self.grasps)} stable grasps. Drag the wrist gizmo or a slider; "
                         f"the green hand is the nearest stable grasp.")
        with gui.add_folder("Hand posture"):
            self.sliders = []
            for k, dof in enumerate(lay.dof_names):
                lo, hi = float(hand.dof_lower[k]), float(hand.dof_upper[k])
                slider = gui.add_slider(dof, min=lo, max=hi, step=(hi - lo) / 200.0,
                                        initial_value=lo)
                slider.on_update(lambda _event: self._from_widgets())
                self.sliders.append(slider)
            gui.add_button("Open the fingers").on_click(lambda _event: self._open())
            if self._has_visual:
                box = gui.add_checkbox("Collision geometry", initial_value=False)
                box.on_update(lambda event: self._collision(event.target.value))
        with gui.add_folder("Nearest stable grasp"):
            self.info = gui.add_markdown("")
            gui.add_button("Snap").on_click(lambda _event: self.snap())
            gui.add_button("Previous").on_click(lambda _event: self.step(-1))
            gui.add_button("Next").on_click(lambda _event: self.step(+1))
        with gui.add_folder("All grasps"):
            order = self.grasps.best(len(self.grasps))
            self._labels = {self._label(int(i)): int(i) for i in order}
            self.grasp_list = gui.add_dropdown("Grasp (best first)",
                                               options=tuple(self._labels))
            self.grasp_list.on_update(lambda event: self._from_list(event.target.value))
        with gui.add_folder("Save"):
            gui.add_button("Export scene").on_click(lambda _event: self._guarded(self.export))
            gui.add_button("Screenshot").on_click(
                lambda event: self._guarded(lambda: self.screenshot(event.client)))
            self.saved = gui.add_markdown("")

    def _label(self, i: int) -> str:
        held = int(self.grasps.pulls_held[i])
        flag = "not tested" if held < 0 else ("held" if held >= PULLS else "failed")
        return f"#{i}  eps {self.grasps.epsilon[i]:.4f}  {flag}"

    # ----------------------------------------------------------------- state

    @property
    def posture(self) -> np.ndarray:
        """(size,) the user's hand posture."""
        return self._posture.copy()

    @property
    def shown(self) -> int:
        """Index of the grasp drawn as the translucent hand."""
        return self._shown

    @property
    def neighbours(self) -> np.ndarray:
        """(k,) indices of the grasps nearest to the posture, nearest first."""
        return self._neighbours.copy()

    def set_posture(self, pose) -> int:
        """Move the user's hand (gizmo and sliders too) to ``pose``, its DoFs clipped to
        their ranges, and show the nearest stable grasp; returns its index."""
        pose = check_pose(self.hand, pose)
        if pose.ndim != 1:
            raise UserError("set_posture takes one pose vector")
        lay = self.hand.layout
        pose = pose.copy()
        pose[lay.dofs] = np.clip(pose[lay.dofs], self.hand.dof_lower, self.hand.dof_upper)
        with self._lock:
            self._quiet = True
            try:
                with self.server.atomic():
                    self.gizmo.position = pose[lay.translation]
                    self.gizmo.wxyz = rotvec_to_quat(pose[lay.rotation], np)
                    for slider, value in zip(self.sliders, pose[lay.dofs], strict=True):
                        slider.value = float(value)
            finally:
                self._quiet = False
            return self._update(pose)

    def _from_widgets(self) -> None:
        """A client moved the gizmo or a slider: read the posture off the widgets."""
        lay = self.hand.layout
        pose = np.empty(lay.size)
        with self._lock:
            if self._quiet:  # the server itself is moving the widgets (set_posture)
                return
            pose[lay.translation] = self.gizmo.position
            pose[lay.rotation] = quat_to_rotvec(np.asarray(self.gizmo.wxyz, np.float64), np)
            pose[lay.dofs] = [s.value for s in self.sliders]
            self._update(pose)

    def _update(self, pose: np.ndarray) -> int:
        """The posture changed: redraw the user's hand, query, show the nearest."""
        t0 = time.perf_counter()
        self._posture = np.asarray(pose, np.float64).copy()
        with self.server.atomic():
            self.user.move(*body_poses(self.hand, self._posture, self._data))
            t1 = time.perf_counter()
            idx, dist = self.grasps.nearest(self._posture, k=self.k)
            t2 = time.perf_counter()
            self._neighbours, self._distances, self._rank = np.asarray(idx), dist, 0
            if int(idx[0]) != self._shown:  # the same grasp stays drawn as it is
                self._draw_shown(int(idx[0]))
        self.server.flush()
        t3 = time.perf_counter()
        self.timing = {"query_ms": (t2 - t1) * 1e3, "update_ms": (t3 - t0) * 1e3}
        self._write_info()
        return self._shown

    def _draw_shown(self, index: int) -> None:
        self._shown = int(index)
        g = self.grasps
        self.ghost.move(*body_poses(self.hand, g.poses[index], self._data))
        mask = np.asarray(g.contact_mask[index], bool)
        points = np.asarray(g.contact_points[index], np.float32)[mask]
        normals = np.asarray(g.contact_normals[index], np.float32)[mask]
        visible = len(points) > 0
        self.contact_points.visible = self.contact_normals.visible = visible
        if visible:
            self.contact_points.points = points  # one colour each, set at creation
            self.contact_normals.points = np.stack([points - NORMAL_LENGTH * normals, points],
                                                   axis=1)

    def _write_info(self) -> None:
        g, i = self.grasps, self._shown
        if self._rank >= 0:
            where = (f"nearest {self._rank + 1} of {self.k}, distance "
                     f"{self._distances[self._rank]:.3f}")
        else:
            where = "picked from the list"
        t = self.timing
        self.info.content = (
            f"**Grasp #{i}** ({where})  \n"
            f"epsilon {g.epsilon[i]:.4f}, {int(np.sum(g.contact_mask[i]))} contacts  \n"
            f"hold test: {hold_label(int(g.pulls_held[i]))}  \n"
            f"query {t.get('query_ms', 0.0):.3f} ms, update {t.get('update_ms', 0.0):.1f} ms")

    # ----------------------------------------------------------------- actions

    def show(self, index: int) -> None:
        """Draw grasp ``index`` as the translucent hand (without moving the user's)."""
        if not 0 <= int(index) < len(self.grasps):
            raise UserError(f"grasp index {index} is out of range: the set holds "
                            f"{len(self.grasps)} grasps")
        with self._lock:
            self._show(int(index), rank=-1)

    def step(self, delta: int) -> int:
        """Show the next (``+1``) or previous (``-1``) of the ``k`` nearest grasps."""
        with self._lock:
            rank = (max(self._rank, 0) + int(delta)) % self.k
            self._show(int(self._neighbours[rank]), rank)
            return self._shown

    def _show(self, index: int, rank: int) -> None:
        """Draw grasp ``index``, send it, and describe it (``rank`` among the nearest,
        -1 when picked from the list)."""
        with self.server.atomic():
            self._draw_shown(index)
        self.server.flush()
        self._rank = rank
        self._write_info()

    def snap(self) -> int:
        """Move the user's hand onto the shown grasp; returns its index."""
        with self._lock:
            shown = self._shown
            self.set_posture(self.grasps.poses[shown])
            return shown

    def export(self, path: str | Path | None = None) -> Path:
        """Write the shown grasp as a MuJoCo scene (default: ``out_dir/NAME_grasp_I.xml``)."""
        from genusgrasp.scene import export_scene

        with self._lock:
            i = self._shown
        path = Path(path) if path is not None else self.out_dir / f"{self.name}_grasp_{i}.xml"
        export_scene(self.hand, self.obj, self.grasps.poses[i], path)
        self.saved.content = f"wrote {path}"
        return path

    def screenshot(self, client=None, path: str | Path | None = None, *,
                   width: int = 960, height: int = 720) -> Path:
        """Save what a browser shows (default: the first connected client) as a PNG."""
        from genusgrasp.render import save_png

        if client is None:
            clients = list(self.server.get_clients().values())
            if not clients:
                raise UserError("no browser is connected: open the page first")
            client = clients[0]
        image = client.get_render(height=int(height), width=int(width), transport_format="png")
        with self._lock:
            self._shots += 1
            path = Path(path) if path is not None else \
                self.out_dir / f"{self.name}_view_{self._shots}.png"
        save_png(np.asarray(image)[..., :3], path)
        self.saved.content = f"wrote {path}"
        return path

    def _guarded(self, action: Callable[[], Path]) -> None:
        """Run a button's action; a failure is shown on the page, never raised."""
        try:
            action()
        except (UserError, OSError, TimeoutError) as exc:
            self.saved.content = f"could not save: {exc}"

    def _open(self) -> None:
        pose = self.posture
        pose[self.hand.layout.dofs] = rest_pose(self.hand)[self.hand.layout.dofs]
        self.set_posture(pose)

    def _from_list(self, label: str) -> None:
        if label in self._labels:
            self.show(self._labels[label])

    def _collision(self, show: bool) -> None:
        self.user.show_collision(show)
        self.ghost.show_collision(show)

    # ----------------------------------------------------------------- life

    def close(self) -> None:
        """Stop the server."""
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()

    def __enter__(self) -> GraspViewer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C)."""
        try:
            while True:
                time.sleep(1.0)
        finally:
            self.close()
