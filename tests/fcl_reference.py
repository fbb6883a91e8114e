"""Slow exact reference for the collision stage: python-fcl on the object mesh.

A test reference, not part of the package: the tests import it as ``fcl_reference`` and
``benchmarks/collision.py`` as ``tests.fcl_reference`` (run from the checkout's root).
python-fcl is a test-only dependency (the ``test`` extra). The hand's primitives are
placed with C MuJoCo (``mj_kinematics``), independently of the MJX kinematics the fast
path uses, and tested against an ``fcl.BVHModel`` of the object's triangles (exact
triangle-primitive tests).

fcl's penetration depth for a mesh against a primitive is reported per triangle contact
(the depth of the primitive through that triangle's plane region), not the depth of the
primitive inside the solid. For shallow contacts with a locally flat surface the two
agree; near edges, thin walls and deep penetrations they differ, and the tests compare
depths there with an exact dense reference instead (dense samples against libigl's exact
signed distance, as :func:`genusgrasp.physics.penetration_depth` does).
"""

from __future__ import annotations

import fcl
import mujoco
import numpy as np
import trimesh

from genusgrasp.geometry import (
    GEOM_BOX,
    GEOM_CAPSULE,
    GEOM_CYLINDER,
    GEOM_SPHERE,
    axis_and_face_samples,
)
from genusgrasp.hands import pose_to_qpos
from genusgrasp.objects import exact_signed_distance


def fcl_geometry(geom_type: int, size) -> object:
    """fcl shape of a MuJoCo primitive (capsule/cylinder axis z, like MuJoCo)."""
    r, h = float(size[0]), float(size[1])
    if geom_type == GEOM_SPHERE:
        return fcl.Sphere(r)
    if geom_type == GEOM_CAPSULE:
        return fcl.Capsule(r, 2 * h)
    if geom_type == GEOM_CYLINDER:
        return fcl.Cylinder(r, 2 * h)
    if geom_type == GEOM_BOX:
        return fcl.Box(2 * float(size[0]), 2 * float(size[1]), 2 * float(size[2]))
    raise ValueError(f"unsupported geom type {geom_type} for the fcl reference")


class FclScene:
    """An object mesh and a hand's primitives in python-fcl, for exact reference labels.

    Args:
        hand: ``hands.Hand``.
        obj: ``objects.GraspObject``.
        max_contacts: contacts fcl reports per (primitive, mesh) pair.
    """

    def __init__(self, hand, obj, max_contacts: int = 64):
        self.fcl = fcl
        self.hand = hand
        mesh = obj.mesh
        bvh = fcl.BVHModel()
        bvh.beginModel(len(mesh.vertices), len(mesh.faces))
        bvh.addSubModel(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))
        bvh.endModel()
        self.mesh_obj = fcl.CollisionObject(bvh, fcl.Transform())
        prim = hand.primitives
        self.geom_id = np.asarray(prim.geom_id, dtype=int)
        self.types = np.asarray(prim.type, dtype=int)
        self.sizes = np.asarray(prim.size, dtype=np.float64)
        self.geoms = [fcl.CollisionObject(fcl_geometry(t, s), fcl.Transform())
                      for t, s in zip(self.types, self.sizes, strict=True)]
        self.self_pairs = np.asarray(prim.self_pairs, dtype=int).reshape(-1, 2)
        self.model = hand.mj_model
        self.data = mujoco.MjData(self.model)
        self.mujoco = mujoco
        self.max_contacts = int(max_contacts)
        self.tri_mesh = mesh

    def place(self, pose) -> tuple[np.ndarray, np.ndarray]:
        """Place the primitives for ``pose (size,)``; returns world (pos (g,3), mat (g,3,3))."""
        qpos = np.asarray(pose_to_qpos(self.hand, np.asarray(pose, np.float64)),
                          dtype=np.float64)
        self.data.qpos[:] = qpos
        self.mujoco.mj_kinematics(self.model, self.data)
        pos = np.array(self.data.geom_xpos[self.geom_id])
        mat = np.array(self.data.geom_xmat[self.geom_id]).reshape(-1, 3, 3)
        for g, p, m in zip(self.geoms, pos, mat, strict=True):
            g.setTransform(self.fcl.Transform(m, p))
        return pos, mat

    def _depth(self, a, b) -> float:
        fcl = self.fcl
        req = fcl.CollisionRequest(num_max_contacts=self.max_contacts, enable_contact=True)
        res = fcl.CollisionResult()
        if fcl.collide(a, b, req, res) == 0:
            return -1.0
        return max([0.0] + [float(c.penetration_depth) for c in res.contacts])

    def state(self, pose, *, distance: bool = False) -> dict:
        """Exact test of one hand state.

        Returns a dict: ``object_hit`` (bool, any primitive overlaps the mesh),
        ``object_depth`` (largest fcl contact depth, 0 if none), ``self_depth`` (largest
        fcl contact depth over the self pairs, -1 if none touch), ``distance`` (smallest
        primitive-mesh distance, when asked and nothing overlaps; else 0),
        ``self_distance`` (smallest self-pair distance, when asked and none touch; else 0).
        """
        fcl = self.fcl
        self.place(pose)
        depths = [self._depth(self.mesh_obj, g) for g in self.geoms]
        hit = max(depths) >= 0
        self_depth = -1.0
        for a, b in self.self_pairs:
            self_depth = max(self_depth, self._depth(self.geoms[a], self.geoms[b]))
        dist = 0.0
        self_dist = 0.0
        if distance and not hit:
            dist = np.inf
            for g in self.geoms:
                res = fcl.DistanceResult()
                dist = min(dist, fcl.distance(self.mesh_obj, g, fcl.DistanceRequest(), res))
        if distance and self_depth < 0:
            self_dist = np.inf
            for a, b in self.self_pairs:
                res = fcl.DistanceResult()
                self_dist = min(self_dist, fcl.distance(self.geoms[a], self.geoms[b],
                                                        fcl.DistanceRequest(), res))
        return {"object_hit": bool(hit), "object_depth": max(0.0, max(depths)),
                "self_depth": self_depth, "distance": float(dist),
                "self_distance": float(self_dist)}

    def label(self, poses, tolerance: float = 2e-4, *, distance: bool = False) -> dict:
        """Reference labels of many states (a Python loop over :meth:`state`).

        Returns a dict of arrays (n,): ``colliding`` (object contact deeper than
        ``tolerance`` or self contact deeper than ``tolerance``), ``object_hit``,
        ``object_depth``, ``self_depth``, ``distance``.
        """
        rows = [self.state(p, distance=distance) for p in np.asarray(poses)]
        out = {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}
        if rows:
            out["colliding"] = ((out["object_hit"] & (out["object_depth"] > tolerance))
                                | (out["self_depth"] > tolerance))
        return out

    def exact_depth(self, pose, spacing: float = 5e-4, box_spacing: float = 1e-3,
                    surface_samples: int = 100_000) -> float:
        """The fast path's depth, computed exactly-ish without the grid and with dense samples.

        Same definition as ``collision``: the largest of (a) ``r - sd(p)`` over points ``p``
        of each capsule/sphere axis (``spacing``), (b) ``-sd(x)`` over box surface points
        (``box_spacing``), with ``sd`` libigl's exact signed distance of the mesh, and (c)
        ``-sd_primitive(y)`` over ``surface_samples`` mesh surface samples ``y``; 0 if none
        is positive.
        """
        if getattr(self, "_dense", None) is None:
            self._dense = np.asarray(trimesh.sample.sample_surface(
                self.tri_mesh, surface_samples, seed=0)[0])
        pos, mat = self.place(pose)
        pts, rad = [], []
        depth = 0.0
        for t, s, p, m in zip(self.types, self.sizes, pos, mat, strict=True):
            q, rr = axis_and_face_samples(t, s, box_spacing if t == GEOM_BOX else spacing)
            pts.append(q @ m.T + p)
            rad.append(rr)
            # (c) mesh samples against this primitive's exact signed distance
            loc = (self._dense - p) @ m
            depth = max(depth, float(-_np_sdf(t, s, loc).min()))
        pts, rad = np.concatenate(pts), np.concatenate(rad)
        lo, hi = self.tri_mesh.bounds
        near = np.all((pts >= lo - rad[:, None]) & (pts <= hi + rad[:, None]), axis=1)
        if near.any():
            sd = exact_signed_distance(self.tri_mesh, pts[near])
            depth = max(depth, float((rad[near] - sd).max()))
        return max(depth, 0.0)


def _np_sdf(t: int, s, p: np.ndarray) -> np.ndarray:
    """Exact signed distance of a primitive (NumPy, float64), points in its frame."""
    r, h = float(s[0]), float(s[1])
    if t == GEOM_SPHERE:
        return np.linalg.norm(p, axis=-1) - r
    if t == GEOM_CAPSULE:
        q = p.copy()
        q[:, 2] -= np.clip(p[:, 2], -h, h)
        return np.linalg.norm(q, axis=-1) - r
    if t == GEOM_CYLINDER:
        dr = np.hypot(p[:, 0], p[:, 1]) - r
        dz = np.abs(p[:, 2]) - h
        return np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)) + np.minimum(np.maximum(dr, dz), 0)
    q = np.abs(p) - np.asarray(s, dtype=np.float64)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
