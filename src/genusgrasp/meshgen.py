"""Procedural builders for the seven built-in benchmark objects of the paper.

Every object is made from primitives by exact mesh booleans (manifold3d) or, for the
knots whose tube crosses itself, by manifold3d's marching-tetrahedra level set of a
tube distance function. Each builder is deterministic (no randomness is needed; the
``seed`` argument is accepted for a uniform interface and is recorded nowhere), and the
OBJ writer prints a fixed number of digits, so ``python -m genusgrasp.meshgen --out
assets/objects`` rebuilds the committed files byte for byte.

Objects (metres; genus from the Euler characteristic ``chi = V - E + F``,
``genus = (2 - chi) / 2``):

============== ===== ========================================================
name           genus construction
============== ===== ========================================================
mug            1     hollow cylinder cup, open top, torus-segment handle
valve_wheel    5     rim torus + hub cylinder + five spokes
knot           3     trefoil tube, two crossings fused, one passing over
six_genus_knot 6     (2, 5) torus-knot (cinquefoil) tube, all 5 crossings fused
olympic_logo   9     five coplanar rings fused where they overlap
baby_teether   12    ring with eleven finger loops fused on its outside
porous_sphere  31    hollow ball (8 mm shell) pierced by 32 round holes
============== ===== ========================================================
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

import manifold3d as m3d
import numpy as np

from genusgrasp._io import atomic_write_bytes
from genusgrasp.errors import UserError

# paper Table I: triangles and genus
PAPER_TRIANGLES = {
    "mug": 1746,
    "valve_wheel": 2388,
    "knot": 7696,
    "six_genus_knot": 2420,
    "olympic_logo": 2880,
    "baby_teether": 6956,
    "porous_sphere": 11516,
}
EXPECTED_GENUS = {
    "mug": 1,
    "valve_wheel": 5,
    "knot": 3,
    "six_genus_knot": 6,
    "olympic_logo": 9,
    "baby_teether": 12,
    "porous_sphere": 31,
}


# ----------------------------------------------------------------------------- primitives
def _torus(major: float, minor: float, n_major: int, n_minor: int) -> m3d.Manifold:
    """Torus around the z axis, centred at the origin."""
    circle = m3d.CrossSection.circle(minor, n_minor).translate((major, 0.0))
    return m3d.Manifold.revolve(circle, n_major)


def _cylinder(
    radius: float, height: float, segments: int, *, center: bool = False
) -> m3d.Manifold:
    """Cylinder along +z (from z=0, or centred)."""
    return m3d.Manifold.cylinder(height, radius, radius, segments, center)


def _rot_to(axis: np.ndarray) -> np.ndarray:
    """3x4 affine matrix rotating +z onto ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    v = np.cross(z, a)
    c = float(z @ a)
    if np.linalg.norm(v) < 1e-12:
        r = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        r = np.eye(3) + vx + vx @ vx / (1.0 + c)
    return np.hstack([r, np.zeros((3, 1))])


def _tube_level_set(
    curve: np.ndarray, radius: float, edge_length: float
) -> m3d.Manifold:
    """Solid tube of ``radius`` around the closed polyline ``curve`` (k, 3).

    Where the curve passes within ``2 * radius`` of itself the tube is fused.
    """
    a = np.asarray(curve, float)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    ab2 = np.einsum("ij,ij->i", ab, ab)

    def f(x: float, y: float, z: float) -> float:
        p = np.array([x, y, z])
        t = np.clip(((p - a) * ab).sum(1) / ab2, 0.0, 1.0)
        d = p - (a + t[:, None] * ab)
        return radius - math.sqrt(float(np.min(np.einsum("ij,ij->i", d, d))))

    # an irregular offset keeps grid nodes off the curve's symmetry planes (no pinched vertices)
    lo = a.min(0) - radius - edge_length * np.array([2.137, 2.291, 2.419])
    hi = a.max(0) + radius + 2 * edge_length
    return m3d.Manifold.level_set(f, [*lo, *hi], edge_length)


# ----------------------------------------------------------------------------- objects
def build_mug() -> m3d.Manifold:
    r_out, r_in, height, floor = 0.040, 0.0355, 0.095, 0.006
    seg = 64
    cup = _cylinder(r_out, height, seg)
    handle = _torus(0.029, 0.0065, 56, 14).rotate((90.0, 0.0, 0.0)).translate((0.046, 0, 0.050))
    cavity = _cylinder(r_in, height, seg).translate((0, 0, floor))
    body = (cup + handle) - cavity
    return body


def build_valve_wheel() -> m3d.Manifold:
    rim_r, tube = 0.070, 0.008
    rim = _torus(rim_r, tube, 72, 14)
    hub = _cylinder(0.017, 0.026, 32, center=True)
    parts = [rim, hub]
    for k in range(5):
        angle = 360.0 * k / 5 + 90.0
        spoke = _cylinder(0.0055, rim_r, 12).rotate((0.0, 90.0, 0.0)).rotate((0.0, 0.0, angle))
        parts.append(spoke)
    return m3d.Manifold.batch_boolean(parts, m3d.OpType.Add)


def _trefoil_curve(n: int = 720) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    x = np.sin(t) + 2.0 * np.sin(2.0 * t)
    y = np.cos(t) - 2.0 * np.cos(2.0 * t)
    # one crossing (strands at t = pi/12 and 5pi/4) passes over/under, the other two fuse
    def bump(c: float) -> np.ndarray:
        d = np.angle(np.exp(1j * (t - c)))
        return np.exp(-((d / 0.30) ** 2))

    z = 1.15 * (bump(np.pi / 12.0) - bump(5.0 * np.pi / 4.0))
    return 0.018 * np.stack([x, y, z], axis=1)


def build_knot() -> m3d.Manifold:
    return _tube_level_set(_trefoil_curve(), 0.0085, 0.0039)


def _cinquefoil_curve(n: int = 900) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    r = 2.0 + np.cos(5.0 * t)
    return 0.022 * np.stack([r * np.cos(2.0 * t), r * np.sin(2.0 * t), 0.0 * t], axis=1)


def build_six_genus_knot() -> m3d.Manifold:
    return _tube_level_set(_cinquefoil_curve(), 0.0070, 0.0072)


def build_olympic_logo() -> m3d.Manifold:
    ring_r, tube = 0.025, 0.0036
    dx = 2.4 * ring_r
    centres = [(-dx, 0.0), (0.0, 0.0), (dx, 0.0), (-dx / 2, -ring_r), (dx / 2, -ring_r)]
    rings = [_torus(ring_r, tube, 36, 8).translate((cx, cy, 0.0)) for cx, cy in centres]
    return m3d.Manifold.batch_boolean(rings, m3d.OpType.Add)


def build_baby_teether() -> m3d.Manifold:
    ring_r, tube = 0.048, 0.0085
    loop_r, loop_tube = 0.0175, 0.0050
    parts = [_torus(ring_r, tube, 72, 14)]
    for k in range(11):
        angle = 360.0 * k / 11
        loop = (
            _torus(loop_r, loop_tube, 28, 8)
            .rotate((90.0, 0.0, 0.0))
            .translate((ring_r + loop_r, 0.0, 0.0))
            .rotate((0.0, 0.0, angle))
        )
        parts.append(loop)
    return m3d.Manifold.batch_boolean(parts, m3d.OpType.Add)


def _sphere_directions() -> np.ndarray:
    """32 well-spread unit vectors: icosahedron vertices (12) + dodecahedron vertices (20)."""
    phi = (1.0 + 5.0**0.5) / 2.0
    ico = []
    for a in (-1.0, 1.0):
        for b in (-phi, phi):
            ico += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    dod = [(x, y, z) for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)]
    for a in (-phi, phi):
        for b in (-1.0 / phi, 1.0 / phi):
            dod += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    d = np.array(ico + dod, float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def build_porous_sphere() -> m3d.Manifold:
    r_out, r_in, hole_r = 0.060, 0.052, 0.0127
    shell = m3d.Manifold.sphere(r_out, 96) - m3d.Manifold.sphere(r_in, 96)
    holes = []
    for direction in _sphere_directions():
        cyl = _cylinder(hole_r, 0.03, 20).translate((0.0, 0.0, 0.040))
        holes.append(cyl.transform(_rot_to(direction)))
    return shell - m3d.Manifold.batch_boolean(holes, m3d.OpType.Add)


BUILDERS: dict[str, Callable[[], m3d.Manifold]] = {
    "mug": build_mug,
    "valve_wheel": build_valve_wheel,
    "knot": build_knot,
    "six_genus_knot": build_six_genus_knot,
    "olympic_logo": build_olympic_logo,
    "baby_teether": build_baby_teether,
    "porous_sphere": build_porous_sphere,
}


# ----------------------------------------------------------------------------- output
def build_arrays(name: str, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Build object ``name`` and return (vertices (v, 3) float64, faces (f, 3) int64).

    Args:
        name: one of ``BUILDERS``.
        seed: accepted for a uniform interface; the builders are deterministic.

    Raises:
        ValueError: unknown name, or a build whose genus or manifoldness is wrong.
    """
    del seed
    if name not in BUILDERS:
        raise UserError(f"unknown object {name!r}; choose one of {sorted(BUILDERS)}")
    solid = BUILDERS[name]()
    if solid.status() != m3d.Error.NoError or solid.is_empty():
        raise ValueError(f"building {name!r} failed: {solid.status()}")
    parts = solid.decompose()
    if len(parts) != 1:
        raise ValueError(f"building {name!r} gave {len(parts)} components, expected 1")
    if solid.genus() != EXPECTED_GENUS[name]:
        raise ValueError(f"building {name!r} gave genus {solid.genus()}, "
                         f"expected {EXPECTED_GENUS[name]}")
    mesh = solid.to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    if len(np.unique(np.round(verts, 9), axis=0)) != len(verts):
        raise ValueError(f"building {name!r} gave coincident vertices (pinched surface)")
    # rest the object on nothing in particular: centre its bounding box at the origin
    verts = verts - 0.5 * (verts.min(0) + verts.max(0))
    return verts, faces


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, name: str) -> bytes:
    """Wavefront OBJ text with a fixed format (nanometre digits), so builds compare bytewise."""
    lines = [f"# genusgrasp built-in object: {name}", f"o {name}"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in np.round(vertices, 9) + 0.0]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode("ascii")


def build_obj(name: str, seed: int = 0) -> bytes:
    """OBJ bytes of built-in object ``name``."""
    vertices, faces = build_arrays(name, seed)
    return obj_bytes(vertices, faces, name)


def main(argv: list[str] | None = None) -> int:
    """Rebuild the built-in objects: ``python -m genusgrasp.meshgen --out assets/objects``."""
    parser = argparse.ArgumentParser(
        prog="python -m genusgrasp.meshgen", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", default="assets/objects", help="output folder")
    parser.add_argument("--only", nargs="*", default=None, help="object names (default: all)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    out = Path(args.out)
    for name in args.only or list(BUILDERS):
        data = build_obj(name, args.seed)
        atomic_write_bytes(out / f"{name}.obj", data)
        (out / f"{name}.obj").chmod(0o644)
        n_tri = data.count(b"\nf ")
        print(f"{name}: {n_tri} triangles -> {out / (name + '.obj')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
