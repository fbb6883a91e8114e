"""Slow exact reference for the collision stage: python-fcl on the object mesh.

python-fcl is a test-only dependency (the ``test`` extra): it is imported lazily, when a
:class:`FclScene` is built. The hand's primitives are placed with C MuJoCo
(``mj_kinematics``), independently of the MJX kinematics the fast path uses, and tested
against an ``fcl.BVHModel`` of the object's triangles (exact triangle-primitive tests).

fcl's penetration depth for a mesh against a primitive is reported per triangle contact
(the depth of the primitive through that triangle's plane region), not the depth of the
primitive inside the solid. For shallow contacts with a locally flat surface the two
agree; near edges, thin walls and deep penetrations they differ. :func:`sampled_depth`
is an independent exact depth: dense samples of the primitive against the mesh's exact
signed distance (libigl), used where the fcl contact depth is unreliable.
"""

from __future__ import annotations

import numpy as np

GEOM_SPHERE, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_BOX = 2, 3, 5, 6


def _fcl():
    try:
        import fcl
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "python-fcl is needed for the collision reference: pip install 'genusgrasp[test]'"
        ) from exc
    return fcl


def fcl_geometry(geom_type: int, size) -> object:
    """fcl shape of a MuJoCo primitive (capsule/cylinder axis z, like MuJoCo)."""
    fcl = _fcl()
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
        import mujoco

        fcl = _fcl()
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
        from genusgrasp import hands

        qpos = np.asarray(hands.pose_to_qpos(self.hand, np.asarray(pose, np.float64)),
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
        primitive-mesh distance, when asked and nothing overlaps; else 0).
        """
        fcl = self.fcl
        self.place(pose)
        depths = [self._depth(self.mesh_obj, g) for g in self.geoms]
        hit = max(depths) >= 0
        self_depth = -1.0
        for a, b in self.self_pairs:
            self_depth = max(self_depth, self._depth(self.geoms[a], self.geoms[b]))
        dist = 0.0
        if distance and not hit:
            dist = np.inf
            for g in self.geoms:
                res = fcl.DistanceResult()
                dist = min(dist, fcl.distance(self.mesh_obj, g, fcl.DistanceRequest(), res))
        return {"object_hit": bool(hit), "object_depth": max(0.0, max(depths)),
                "self_depth": self_depth, "distance": float(dist)}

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

    def sampled_depth(self, pose, spacing: float = 5e-4) -> float:
        """Exact depth from dense samples: max over primitive points of ``-sd_mesh(point)``.

        Samples each primitive's solid on a grid of ``spacing`` (capsule/sphere: points
        of the solid; box: the solid grid) and takes the deepest point inside the mesh by
        libigl's exact signed distance; 0 when no sample is inside.
        """
        from genusgrasp.objects import exact_signed_distance

        pos, mat = self.place(pose)
        pts = []
        for t, s, p, m in zip(self.types, self.sizes, pos, mat, strict=True):
            r, h = float(s[0]), float(s[1])
            if t == GEOM_BOX:
                ax = [np.arange(-e, e + 1e-12, spacing) for e in s]
            else:
                hz = 0.0 if t == GEOM_SPHERE else h
                ax = [np.arange(-r, r + 1e-12, spacing), np.arange(-r, r + 1e-12, spacing),
                      np.arange(-hz - r, hz + r + 1e-12, spacing)]
            g = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
            if t == GEOM_SPHERE:
                g = g[np.linalg.norm(g, axis=-1) <= r]
            elif t in (GEOM_CAPSULE, GEOM_CYLINDER):
                zc = np.clip(g[:, 2], -h, h)
                rad = np.linalg.norm(g - np.stack([0 * zc, 0 * zc, zc], -1), axis=-1)
                g = g[rad <= r] if t == GEOM_CAPSULE else g[(np.hypot(g[:, 0], g[:, 1]) <= r)
                                                             & (np.abs(g[:, 2]) <= h)]
            pts.append(g @ m.T + p)
        pts = np.concatenate(pts)
        # only points near the mesh matter
        lo, hi = self.tri_mesh.bounds
        near = np.all((pts >= lo) & (pts <= hi), axis=1)
        if not near.any():
            return 0.0
        sd = exact_signed_distance(self.tri_mesh, pts[near])
        return float(max(0.0, -sd.min()))
