"""Rigid objects: mesh loading and checking, surface samples, and a signed distance field.

``load_object`` turns a built-in name or a mesh file (OBJ/STL/PLY/OFF) into a
:class:`GraspObject`: a checked, single-body, watertight, outward-oriented mesh in metres,
its genus, centre of mass, GraspIt-style max radius, evenly spread surface samples with
outward normals, and an :class:`ObjectField` - a signed distance grid (negative inside)
that JAX queries by trilinear interpolation (:func:`sdf`, :func:`sdf_gradient`,
:func:`closest`).

Signed distance precompute (measured on this project's 2-core CPU machine, porous_sphere,
13k triangles, 200k query points):

=================================================== ======== ==============================
library                                              seconds  max |error| vs trimesh exact
=================================================== ======== ==============================
libigl 2.6.3 ``signed_distance`` fast winding number 0.86     0.94 mm (sign flips < 0.5 mm)
libigl 2.6.3 ``signed_distance`` pseudonormal        1.15     1.5e-5 mm
point-cloud-utils 0.34 ``signed_distance_to_mesh``   1.40     0.94 mm (same sign flips)
trimesh 5.2.4 ``proximity.signed_distance`` (5k pts) 4.28     reference (~170 s for 200k)
=================================================== ======== ==============================

libigl with pseudonormal signs is used: exact and the fastest exact one. A default grid
(1.5 mm spacing, 3 cm margin, ~0.4-1.8 M nodes) takes a few seconds per object and is
cached under ``cache_dir()/fields`` keyed by mesh hash, spacing and margin.
"""

from __future__ import annotations

import hashlib
import warnings
import zipfile
import zlib
from functools import cache
from pathlib import Path
from typing import NamedTuple

import igl
import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from tqdm.auto import tqdm

from genusgrasp import _jax  # noqa: F401  (JAX settings, before any computation)
from genusgrasp._assets import assets_dir, cache_dir
from genusgrasp._io import atomic_path
from genusgrasp.errors import UserError

BUILTIN_OBJECTS: tuple[str, ...] = (
    "mug",
    "valve_wheel",
    "knot",
    "six_genus_knot",
    "olympic_logo",
    "baby_teether",
    "porous_sphere",
)
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off")
DEFAULT_SPACING = 0.0012  # m, node spacing of the signed distance grid
DEFAULT_MARGIN = 0.03  # m, grid extends this far beyond the mesh bounding box
DEFAULT_SURFACE_SAMPLES = 4096
MAX_EXTENT = 2.0  # m; larger looks like millimetres
MIN_EXTENT = 0.01  # m; smaller looks like kilometres (or a mistake)
_FIELD_VERSION = 1
AUTO_MAX_NODES = 16_000_000  # the automatic grid spacing keeps the field within this


class ObjectError(UserError):
    """A mesh file or object argument that cannot be used (says what is wrong and the fix)."""


class ObjectField(NamedTuple):
    """Signed distance grid, a jittable pytree.

    values: (N,) float32 signed distance in metres (negative inside) of the grid's
        ``nx * ny * nz`` nodes in C order (x slowest), padded with zeros to ``N``, the next
        power of two (at least 2**16): objects of similar size then share one array shape,
        so functions jitted over a field compile once for all of them. Padding is never
        read.
    shape: (3,) int32, the grid's node counts ``(nx, ny, nz)``.
    origin: (3,) float32 world position of node (0, 0, 0).
    spacing: () float32 node spacing in metres.
    """

    values: jax.Array
    shape: jax.Array
    origin: jax.Array
    spacing: jax.Array


def field_bucket(n_nodes: int) -> int:
    """Length of the padded value array of a grid of ``n_nodes`` nodes."""
    return max(1 << 16, 1 << int(np.ceil(np.log2(max(int(n_nodes), 1)))))


def make_field(values, origin, spacing) -> ObjectField:
    """An :class:`ObjectField` from a ``(nx, ny, nz)`` grid of signed distances (metres)."""
    grid = np.asarray(values, np.float32)
    if grid.ndim != 3 or min(grid.shape) < 2:
        raise UserError(f"a field needs a (nx, ny, nz) grid with every n >= 2, got {grid.shape}")
    flat = np.zeros(field_bucket(grid.size), np.float32)
    flat[:grid.size] = grid.ravel()
    return ObjectField(values=jnp.asarray(flat), shape=jnp.asarray(grid.shape, jnp.int32),
                       origin=jnp.asarray(origin, jnp.float32),
                       spacing=jnp.asarray(spacing, jnp.float32))


def field_grid(field: ObjectField) -> np.ndarray:
    """The ``(nx, ny, nz)`` grid of a field (host side)."""
    shape = tuple(int(n) for n in np.asarray(field.shape))
    return np.asarray(field.values)[:int(np.prod(shape))].reshape(shape)


class GraspObject(NamedTuple):
    """A loaded, checked rigid object (see module docstring)."""

    name: str
    path: str | None
    mesh: trimesh.Trimesh
    hash: str  # sha256 hex of canonical float64 vertices + int64 faces (after scaling)
    genus: int
    scale: float
    center_of_mass: np.ndarray  # (3,) float64
    max_radius: float  # max distance from centre of mass to a vertex
    surface_points: np.ndarray  # (m, 3) float64
    surface_normals: np.ndarray  # (m, 3) float64, outward unit
    field: ObjectField
    repaired: bool = False  # loaded with repair=True (the mesh was rebuilt or filled)


class SurfaceLeaves(NamedTuple):
    """Object surface samples grouped in equal-size leaves with bounding spheres."""

    points: np.ndarray   # (K, L, 3)
    centre: np.ndarray   # (K, 3)
    radius: np.ndarray   # (K,)
    index: np.ndarray    # (K, L) int, the sample behind each leaf point


class ObjectArrays(NamedTuple):
    """Everything the jitted stages read of an object, as one pytree of arrays.

    Passed as an argument (never closed over), so that a function jitted for a hand
    compiles once and serves every object whose arrays have the same shapes (see
    :class:`ObjectField` on the field's padding; the surface leaves are a power of two).
    """

    field: ObjectField
    center_of_mass: jax.Array  # (3,) float32
    max_radius: jax.Array  # () float32, metres
    leaf_points: jax.Array  # (K, L, 3) float32, surface samples by leaf
    leaf_normals: jax.Array  # (K, L, 3) float32, the mesh's outward face normal at each
    leaf_centre: jax.Array  # (K, 3) float32
    leaf_radius: jax.Array  # (K,) float32


# ----------------------------------------------------------------------------- queries
def sdf_xyz(field: ObjectField, x, y, z) -> jax.Array:
    """:func:`sdf` on coordinate arrays ``x, y, z`` of one shape -> that shape.

    The form the collision kernel uses: XLA's CPU backend vectorises it over the points,
    with the eight corner reads as separate in-bounds gathers (2x faster than one gather of
    eight, 2.5x faster than ``(n, 3)`` points).
    """
    n = field.shape
    h = field.spacing
    dt = field.values.dtype

    def axis(c, o, m):
        c = jnp.asarray(c, dt)
        mf = m.astype(dt)
        ci = jnp.clip(c, o, o + (mf - 1.0) * h)
        q = (ci - o) / h
        i0 = jnp.clip(jnp.floor(q), 0.0, mf - 2.0)
        return q - i0, i0.astype(jnp.int32), c - ci

    fx, ix, ex = axis(x, field.origin[0], n[0])
    fy, iy, ey = axis(y, field.origin[1], n[1])
    fz, iz, ez = axis(z, field.origin[2], n[2])
    sy = n[2]
    sx = n[1] * sy
    base = (ix * n[1] + iy) * sy + iz

    def lerp_x(offset):  # corners (i, offset) and (i + 1, offset); indices clipped above
        lo = field.values.at[base + offset].get(mode="promise_in_bounds")
        hi = field.values.at[base + sx + offset].get(mode="promise_in_bounds")
        return lo + (hi - lo) * fx

    c00, c01, c10, c11 = lerp_x(0), lerp_x(1), lerp_x(sy), lerp_x(sy + 1)
    c0 = c00 + (c10 - c00) * fy
    c1 = c01 + (c11 - c01) * fy
    # outside the grid box: add the distance to the box (a safe sqrt for the gradient)
    s2 = ex * ex + ey * ey + ez * ez
    outside = jnp.where(s2 > 0.0, jnp.sqrt(jnp.where(s2 > 0.0, s2, 1.0)), 0.0)
    return c0 + (c1 - c0) * fz + outside


def interpolation_error(field: ObjectField) -> jax.Array:
    """``sqrt(3) / 2 * spacing``: the largest difference between the trilinear field and
    the true signed distance inside the grid, for exact node values (the trilinear value
    is a convex combination of corner values, each within its distance to the point, and
    ``sum_i w_i |x - c_i| <= sqrt(sum_i w_i |x - c_i|^2) <= sqrt(3) / 2 * spacing``)."""
    return 0.8660254 * field.spacing


def distance_lower_bound_xyz(field: ObjectField, x, y, z, values=None) -> jax.Array:
    """A lower bound on the object's true signed distance at ``x, y, z`` from the field:
    ``sdf_xyz - e`` inside the grid box, ``(sdf_xyz - e) / sqrt(2)`` outside it, with
    ``e = sqrt(3) / 2 * spacing`` (coordinate arrays of one shape -> that shape).

    Why it holds, for a grid of exact signed distances (the built-in fields and every field
    of a mesh with at most ``BANDED_FIELD_FACES`` faces; beyond the band of a banded field the
    closest-point transform may overestimate the distance slightly, which this does not
    cover):

    - inside a cell, the trilinear value is a convex combination of the eight corner
      values, each within its distance to the point of the true (1-Lipschitz) signed
      distance, so it is within ``sum_i w_i |x - c_i| <= sqrt(3) / 2 * spacing`` of it;
    - outside the box, :func:`sdf_xyz` adds the distance ``d`` to the box to the value at
      the nearest box point ``b``; every object point ``o`` lies in the box, so
      ``|x - o|^2 >= d^2 + |b - o|^2``, the true distance is at least
      ``(d + dist(b)) / sqrt(2)``, and ``dist(b) >= sdf(b) - e`` (``b`` lies outside
      the object, the grid's margin is positive).

    With it, every true distance in a ball ``B(c, R)`` is at least ``lb(c) - R``, and every
    field value there at least ``lb(c) - R - e``: the batched collision labeller's free
    certificate (``collision._certify``).
    ``values``: ``sdf_xyz(field, x, y, z)`` when already read.
    """
    f = sdf_xyz(field, x, y, z) if values is None else values
    e = interpolation_error(field).astype(f.dtype)
    h = field.spacing.astype(f.dtype)
    lo = field.origin.astype(f.dtype)
    hi = lo + (field.shape.astype(f.dtype) - 1.0) * h
    inside = ((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
              & (z >= lo[2]) & (z <= hi[2]))
    return jnp.where(inside, f - e, (f - e) * 0.70710677)


def _sdf_one(values: jax.Array, shape: jax.Array, origin: jax.Array, spacing: jax.Array,
             p: jax.Array):
    return sdf_xyz(ObjectField(values, shape, origin, spacing), p[0], p[1], p[2])


def _field_args(field: ObjectField, points):
    return field.values, field.shape, field.origin, field.spacing, points.astype(
        field.values.dtype)


_AXES = (None, None, None, None, 0)


def _check_points(points) -> jax.Array:
    points = jnp.asarray(points)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise UserError(f"points must have shape (n, 3), got {points.shape}")
    return points


def sdf(field: ObjectField, points) -> jax.Array:
    """Signed distance (negative inside) at ``points: (n, 3)`` -> ``(n,)``.

    Trilinear in the grid; outside the grid box, the distance from the point to the box is
    added to the value at the nearest box point. Jittable and vmappable.
    """
    points = _check_points(points).astype(field.values.dtype)
    return sdf_xyz(field, points[:, 0], points[:, 1], points[:, 2])


_grad_one = jax.grad(_sdf_one, argnums=4)


def sdf_gradient(field: ObjectField, points) -> jax.Array:
    """Gradient of :func:`sdf` (outward, unnormalised, exact for the trilinear field).

    points: (n, 3) -> (n, 3).
    """
    points = _check_points(points)
    return jax.vmap(_grad_one, in_axes=_AXES)(*_field_args(field, points))


def closest(field: ObjectField, points) -> tuple[jax.Array, jax.Array]:
    """Closest surface points and outward unit normals for ``points: (n, 3)``.

    Returns:
        (closest points (n, 3), unit outward normals (n, 3)): ``p - sdf(p) * n(p)``.
    """
    points = _check_points(points)
    fn = jax.vmap(jax.value_and_grad(_sdf_one, argnums=4), in_axes=_AXES)
    d, g = fn(*_field_args(field, points))
    n = g / jnp.maximum(jnp.linalg.norm(g, axis=-1, keepdims=True), 1e-12)
    return points - d[:, None] * n, n


# ----------------------------------------------------------------------------- field build
def exact_signed_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact signed distance (negative inside) via libigl, ``points: (n, 3)`` -> ``(n,)``."""
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    out = np.empty(len(pts))
    chunk = 262144
    for s in range(0, len(pts), chunk):
        out[s : s + chunk] = igl.signed_distance(
            pts[s : s + chunk], v, f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
        )[0]
    return out


def banded_signed_distance(mesh: trimesh.Trimesh, lo: np.ndarray, spacing: float,
                           counts: np.ndarray, band: int = 8) -> np.ndarray:
    """The signed distance grid of a large mesh, exact near the surface.

    Nodes within ``band`` nodes (8: 9.6 mm at the default spacing, more than a finger
    primitive's radius, so the collision test reads exact values) of the surface get the
    exact signed distance (libigl) and
    their closest surface points. Every other node takes the closest point of its nearest
    band node (scipy's Euclidean distance transform) and its distance to that point, with
    the sign of that band node: the closest-point transform, which overestimates the true
    distance slightly and only far from the surface (the band's closest points are exact).
    The reference is :func:`exact_signed_distance` on every node
    (``tests/test_objects.py::test_banded_field_matches_the_exact_field``).

    Returns:
        ``counts``-shaped float32 array (negative inside).
    """
    from scipy import ndimage

    counts = np.asarray(counts, int)
    area = float(mesh.area)
    n_samples = int(min(max(8 * area / spacing ** 2, 1000), 20_000_000))
    samples, _ = trimesh.sample.sample_surface(mesh, n_samples, seed=0)
    pts = np.vstack([np.asarray(mesh.vertices), samples])
    cell = np.clip(np.rint((pts - lo) / spacing).astype(int), 0, counts - 1)
    near = np.zeros(tuple(counts), bool)
    near[cell[:, 0], cell[:, 1], cell[:, 2]] = True
    near = ndimage.binary_dilation(near, structure=np.ones((3, 3, 3), bool),
                                   iterations=int(band))  # every node within band nodes
    idx = np.flatnonzero(near)
    ijk = np.stack(np.unravel_index(idx, tuple(counts)), axis=-1)
    x = lo + spacing * ijk
    v = np.ascontiguousarray(mesh.vertices, np.float64)
    f = np.ascontiguousarray(mesh.faces, np.int64)
    sd = np.empty(len(x))
    closest_pts = np.empty((len(x), 3))
    for s in range(0, len(x), 1 << 20):
        out = igl.signed_distance(np.ascontiguousarray(x[s:s + (1 << 20)]), v, f,
                                  igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
        sd[s:s + (1 << 20)], closest_pts[s:s + (1 << 20)] = out[0], out[2]
    values = np.empty(tuple(counts), np.float32)
    values.reshape(-1)[idx] = sd
    slot = np.full(tuple(counts), -1, np.int64)
    slot.reshape(-1)[idx] = np.arange(len(idx))
    _, nearest = ndimage.distance_transform_edt(~near, return_indices=True)
    far = ~near
    src = slot[nearest[0][far], nearest[1][far], nearest[2][far]]
    far_x = lo + spacing * np.stack(np.nonzero(far), axis=-1)
    dist = np.linalg.norm(far_x - closest_pts[src], axis=1)
    values[far] = np.where(sd[src] < 0, -dist, dist)
    return values


#: Mesh files at least this large (or loaded with ``repair``) show a progress bar of the
#: load stages from the start; smaller ones show it once the mesh turns out to have more
#: than ``BANDED_FIELD_FACES`` faces (a 1.3 M-triangle STL is 65 MB).
LARGE_FILE_BYTES = 5_000_000

#: Meshes with more faces than this get :func:`banded_signed_distance` (exact near the
#: surface) instead of the exact distance at every node.
BANDED_FIELD_FACES = 100_000


def build_field(
    mesh: trimesh.Trimesh,
    spacing: float = DEFAULT_SPACING,
    margin: float = DEFAULT_MARGIN,
    *,
    mesh_hash: str | None = None,
    use_cache: bool = True,
) -> ObjectField:
    """Precompute (or load from cache) the signed distance grid of ``mesh``: exact at
    every node, or for a mesh of more than ``BANDED_FIELD_FACES`` faces exact near the
    surface (:func:`banded_signed_distance`).

    Args:
        mesh: watertight, outward-oriented mesh in metres.
        spacing: node spacing in metres.
        margin: grid padding beyond the bounding box, metres.
        mesh_hash: cache key of the mesh (computed when not given).
        use_cache: read/write ``cache_dir()/fields``.
    """
    if not (np.isfinite(spacing) and spacing > 0):
        raise ObjectError(f"field resolution must be a positive spacing in metres, got {spacing}")
    if not (np.isfinite(margin) and margin >= 0):
        raise ObjectError(f"field margin must be >= 0 metres, got {margin}")
    lo = mesh.bounds[0] - margin
    counts = np.ceil((mesh.bounds[1] + margin - lo) / spacing).astype(int) + 1
    if int(np.prod(counts)) > 64_000_000:
        raise ObjectError(
            f"a {spacing} m grid over this object needs {counts.tolist()} nodes; pass a "
            "coarser resolution= (--resolution on the command line; spacing in metres)"
        )
    key = mesh_hash or mesh_content_hash(mesh)
    path = cache_dir() / "fields" / f"{key[:32]}_{spacing:.6g}_{margin:.6g}_v{_FIELD_VERSION}.npz"
    values = None
    if use_cache and path.exists():
        try:
            with np.load(path) as data:
                values = data["values"]
                if values.shape != tuple(counts):
                    values = None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            warnings.warn(f"the cached distance field {path} is damaged "
                          f"({type(exc).__name__}); recomputing it", stacklevel=2)
            values = None
    if values is None:
        if len(mesh.faces) > BANDED_FIELD_FACES:
            values = banded_signed_distance(mesh, lo, spacing, counts)
        else:
            axes = [lo[k] + spacing * np.arange(counts[k]) for k in range(3)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            values = exact_signed_distance(mesh, grid).reshape(counts).astype(np.float32)
        if use_cache:
            with atomic_path(path) as tmp:
                np.savez(tmp, values=values)
    return make_field(values, lo, spacing)


# ----------------------------------------------------------------------------- loading
def mesh_content_hash(mesh: trimesh.Trimesh) -> str:
    """sha256 hex over canonical float64 vertices then int64 faces (C order bytes)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def mesh_genus(mesh: trimesh.Trimesh) -> int:
    """Genus of a closed single-body mesh from its Euler characteristic."""
    return int((2 - int(mesh.euler_number)) // 2)


def _resolve(name_or_path) -> tuple[str, Path, bool]:
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_OBJECTS:
        return name_or_path, assets_dir() / "objects" / f"{name_or_path}.obj", True
    path = Path(name_or_path)
    if not path.exists():
        raise ObjectError(
            f"object {str(name_or_path)!r} is neither a built-in name "
            f"({', '.join(BUILTIN_OBJECTS)}) nor an existing file; check the path"
        )
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ObjectError(
            f"{path}: unsupported mesh format {path.suffix!r}; convert it to one of "
            f"{', '.join(MESH_SUFFIXES)}"
        )
    return path.stem, path, False


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds on garbage files
        raise ObjectError(
            f"{path}: could not read it as a mesh ({type(exc).__name__}: {exc}); "
            "check that the file is a valid OBJ/STL/PLY/OFF"
        ) from exc
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if vertices.ndim != 2 or len(vertices) == 0 or faces.ndim != 2 or len(faces) == 0:
        raise ObjectError(f"{path}: the mesh is empty (no triangles); check the file")
    return vertices, faces


def repair_spacing(mesh: trimesh.Trimesh) -> float:
    """Grid spacing of :func:`repair_mesh`: 1/128 of the largest extent, at least 0.5 mm
    (about 2 million winding-number evaluations, a few seconds)."""
    return max(float(mesh.extents.max()) / 128.0, 5e-4)


def repair_mesh(mesh: trimesh.Trimesh, spacing: float, *, path="mesh") -> trimesh.Trimesh:
    """One watertight solid from an open, multi-part or self-intersecting mesh.

    A mesh that only has small holes is closed by filling them. Otherwise the solid is
    rebuilt: the generalized winding number (Jacobson et al. 2013; libigl's fast
    approximation) is evaluated on a grid of ``spacing`` metres around the mesh, its 0.5
    level set is extracted by marching cubes, and the largest closed component is kept.
    Inside is where the surface winds around a point more than half way, so holes are
    bridged, overlapping parts are united and inner faces vanish. The rebuilt vertices
    that lie within one grid cell of the original surface then move onto it
    (:func:`_snap_to_surface`), so the user's surface is kept wherever it exists and only
    holes and seams are new. The warning gives the share of vertices kept on the original
    and the measured distances from the original vertices to the repaired surface (a torn
    noisy sphere: 93 % kept, 0.10 mm on average, against 0.16 mm for the bare level set).
    Features thinner than the spacing may be lost.

    Raises:
        ObjectError: nothing solid is left (the mesh encloses no volume anywhere).
    """
    filled = mesh.copy()
    filled.merge_vertices()
    trimesh.repair.fill_holes(filled)
    trimesh.repair.fix_winding(filled)
    if filled.is_watertight and int(filled.body_count) == 1 and filled.volume > 0:
        warnings.warn(f"{path}: repaired the mesh (filled its holes)", stacklevel=3)
        return filled
    pad = 2 * spacing
    lo, hi = mesh.bounds[0] - pad, mesh.bounds[1] + pad
    n = np.ceil((hi - lo) / spacing).astype(int) + 1
    xs, ys, zs = (lo[k] + spacing * np.arange(n[k]) for k in range(3))
    gz, gy, gx = np.meshgrid(zs, ys, xs, indexing="ij")  # x fastest, as libigl expects
    grid = np.stack([gx, gy, gz], axis=-1).reshape(-1, 3)
    v = np.ascontiguousarray(mesh.vertices, np.float64)
    f = np.ascontiguousarray(mesh.faces, np.int64)
    winding = np.abs(igl.fast_winding_number(v, f, grid))
    if winding.max() < 0.5:
        raise ObjectError(f"{path}: repair found no enclosed volume (the surface winds "
                          "around no point); it is not the surface of a solid")
    verts, faces, _ = igl.marching_cubes(0.5 - winding, grid, int(n[0]), int(n[1]),
                                         int(n[2]), 0.0)
    solid = trimesh.Trimesh(verts, faces, process=True)
    parts = [p for p in solid.split(only_watertight=True) if p.volume != 0]
    if not parts:
        raise ObjectError(f"{path}: repair could not build a closed surface; fix the mesh "
                          "in a mesh editor")
    solid = max(parts, key=lambda p: abs(p.volume))
    if solid.volume < 0:
        solid.invert()
    solid, kept = _snap_to_surface(solid, v, f, spacing)
    sample = v if len(v) <= 20_000 else v[np.random.default_rng(0).choice(len(v), 20_000)]
    d2, _, _ = igl.point_mesh_squared_distance(sample, solid.vertices, solid.faces)
    err = np.sqrt(d2)
    warnings.warn(
        f"{path}: rebuilt the mesh as one watertight solid (winding-number remesh on a "
        f"{spacing * 1000:.2g} mm grid, {len(solid.faces)} triangles, dropped "
        f"{len(parts) - 1} small parts, {kept:.0%} of its vertices on the original "
        f"surface); original vertices are {np.mean(err) * 1000:.2g} mm from it on average, "
        f"{np.max(err) * 1000:.2g} mm at most", stacklevel=3)
    return solid


def _snap_to_surface(solid: trimesh.Trimesh, v: np.ndarray, f: np.ndarray, spacing: float
                     ) -> tuple[trimesh.Trimesh, float]:
    """Move the rebuilt surface's vertices onto the original surface where it is there.

    A vertex moves to its closest original point when that point is within one grid
    ``spacing`` and its face faces the same way as the rebuilt surface (up to the
    original's overall orientation, which a broken scan may have reversed): so contacts,
    normals and the distance field follow the user's surface, and only holes, seams and
    overlaps keep the level set's surface. A move that would flip a rebuilt face or
    squash it to a sliver (which convex decomposition cannot take) is undone. Returns the
    mesh and the share of its vertices that moved onto the original.

    Args:
        solid: the watertight rebuilt mesh, outward-oriented.
        v, f: ``(nv, 3)`` vertices and ``(nf, 3)`` faces of the original mesh.
    """
    x = np.asarray(solid.vertices, np.float64)
    d2, face, target = igl.point_mesh_squared_distance(x, v, f)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    fn = np.cross(e1, e2)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    agree = np.einsum("ij,ij->i", fn[face], np.asarray(solid.vertex_normals))
    near = np.sqrt(d2) <= spacing
    orient = -1.0 if near.any() and np.median(agree[near]) < 0 else 1.0
    move = near & (orient * agree > 0.5)
    faces = np.asarray(solid.faces)
    before = np.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]])
    small = 1e-3 * spacing ** 2  # twice the area of a face that has become a sliver
    for _ in range(8):
        y = np.where(move[:, None], target, x)
        n = np.cross(y[faces[:, 1]] - y[faces[:, 0]], y[faces[:, 2]] - y[faces[:, 0]])
        area = np.linalg.norm(n, axis=1)
        bad = (np.einsum("ij,ij->i", n, before) <= 0) | (
            (area < small) & (area < np.linalg.norm(before, axis=1)))
        if not bad.any():
            break
        move[faces[bad].ravel()] = False
    y = np.where(move[:, None], target, x)
    return trimesh.Trimesh(y, faces, process=False), float(np.mean(move))


def extent_text(mesh: trimesh.Trimesh) -> str:
    return " x ".join(f"{e:.3g}" for e in mesh.extents) + " m"


def auto_spacing(mesh: trimesh.Trimesh, margin: float = DEFAULT_MARGIN) -> float:
    """The field's default spacing, ``DEFAULT_SPACING``, coarsened for a large object just
    enough that its grid has at most ``AUTO_MAX_NODES`` nodes."""
    size = np.asarray(mesh.extents, np.float64) + 2 * margin
    spacing = DEFAULT_SPACING
    while np.prod(np.ceil(size / spacing) + 1) > AUTO_MAX_NODES:
        spacing *= 1.05
    return float(spacing)


def _drop_degenerate_faces(path: Path, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Drop faces with a repeated vertex, and zero-area faces unless the surface needs them.

    A face with a repeated vertex bounds nothing. A zero-area face with three distinct
    vertices (a sliver along a T-junction, common in CAD exports) can be what closes the
    surface: dropping it would open a watertight mesh, so such faces are then kept (they
    have no area, so they are never sampled, and the signed distance ignores them).
    """
    f = mesh.faces
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    area_tol = (1e-6 * max(float(mesh.scale), 1e-12)) ** 2
    sliver = (mesh.area_faces <= area_tol) & ~repeated
    if not (repeated.any() or sliver.any()):
        return mesh
    closed = bool(mesh.is_watertight)
    if sliver.any():
        trial = mesh.copy()
        trial.update_faces(~(repeated | sliver))
        if closed and not trial.is_watertight:
            warnings.warn(f"{path}: kept {int(sliver.sum())} zero-area faces that close the "
                          "surface (dropping them would open the mesh)", stacklevel=4)
            sliver = np.zeros_like(sliver)
    drop = repeated | sliver
    if not drop.any():
        return mesh
    warnings.warn(f"{path}: dropped {int(drop.sum())} degenerate (zero-area) faces",
                  stacklevel=4)
    mesh.update_faces(~drop)
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise ObjectError(f"{path}: every face is degenerate; the mesh is empty")
    return mesh


def _check_and_fix(
    path: Path, vertices: np.ndarray, faces: np.ndarray, scale: float, repair: bool
) -> trimesh.Trimesh:
    if not np.all(np.isfinite(vertices)):
        bad = int(np.sum(~np.isfinite(vertices).all(axis=1)))
        raise ObjectError(f"{path}: {bad} vertices are NaN or infinite; fix or remove them")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ObjectError(f"{path}: faces index missing vertices; the file is corrupt")
    vertices = vertices * scale
    mesh = trimesh.Trimesh(vertices, faces, process=True, validate=False)
    mesh = _drop_degenerate_faces(path, mesh)
    if len(mesh.faces) == 0:
        raise ObjectError(f"{path}: the mesh is empty (no triangles); check the file")
    extent = float(mesh.extents.max())
    hint = "" if scale == 1.0 else f" after scale={scale}"
    if extent > MAX_EXTENT:
        raise ObjectError(
            f"{path}: largest extent is {extent:.4g} m{hint}, which looks like millimetres; "
            "genusgrasp works in metres - pass scale=0.001 (or the right factor)"
        )
    if extent < MIN_EXTENT:
        raise ObjectError(
            f"{path}: largest extent is {extent:.4g} m{hint}, smaller than 1 cm - it looks "
            "like kilometres or a tiny model; pass scale= to convert it to metres"
        )
    n_bodies = int(mesh.body_count)
    if n_bodies != 1 or not mesh.is_watertight:
        if not repair:
            what = (f"has {n_bodies} separate components" if n_bodies != 1 else
                    "is not watertight (it has holes or non-manifold edges)")
            raise ObjectError(
                f"{path}: the mesh {what}; genusgrasp grasps one closed rigid body: pass "
                "repair=True (--repair on the command line) to rebuild it as one watertight "
                "solid, or fix it in a mesh editor")
        mesh = repair_mesh(mesh, repair_spacing(mesh), path=path)
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
        if not mesh.is_winding_consistent:
            raise ObjectError(f"{path}: could not make the face winding consistent; fix it")
        warnings.warn(f"{path}: made the face winding consistent", stacklevel=3)
    if mesh.volume < 0:
        mesh.invert()
        warnings.warn(f"{path}: faces pointed inward; inverted them to face outward",
                      stacklevel=3)
    if not mesh.volume > 0:
        raise ObjectError(f"{path}: the mesh encloses no volume; check the file")
    return mesh


def _even_samples(mesh: trimesh.Trimesh, count: int, seed: int):
    """``count`` surface points spread by farthest-point selection from 3x random samples.

    The selection runs on coordinate columns, updating the squared distances in place
    (no temporaries of the candidate set per step): 0.2 s for 4,096 of 12,288 candidates.
    """
    pts, fidx = trimesh.sample.sample_surface(mesh, 3 * count, seed=seed)
    rng = np.random.default_rng(seed)
    cols = [np.ascontiguousarray(pts[:, k], np.float64) for k in range(3)]
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = rng.integers(len(pts))
    dist = np.full(len(pts), np.inf)
    step, tmp = np.empty(len(pts)), np.empty(len(pts))
    for k in range(count):
        if k:
            chosen[k] = int(np.argmax(dist))
        c = chosen[k]
        np.subtract(cols[0], cols[0][c], out=step)
        np.multiply(step, step, out=step)
        for col in cols[1:]:
            np.subtract(col, col[c], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            np.add(step, tmp, out=step)
        np.minimum(dist, step, out=dist)
    return np.asarray(pts[chosen], np.float64), np.asarray(mesh.face_normals[fidx[chosen]])


def load_mesh(name_or_path, *, scale: float | None = None, repair: bool = False
              ) -> tuple[str, Path, bool, trimesh.Trimesh]:
    """The checked (and, with ``repair``, rebuilt) mesh of an object, without its distance
    field: ``(name, path, builtin, mesh)``. ``mesh_content_hash`` of it is the object's
    hash, so a grasp file's object can be checked before the field is built."""
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise ObjectError(f"scale must be a positive finite number, got {scale!r}")
    name, path, builtin = _resolve(name_or_path)
    factor = 1.0 if scale is None else float(scale)
    vertices, faces = _read_mesh(path)
    return name, path, builtin, _check_and_fix(path, vertices, faces, factor, repair)


def load_object(
    name_or_path,
    *,
    scale: float | None = None,
    repair: bool = False,
    resolution: float | None = None,
    seed: int = 0,
    surface_samples: int = DEFAULT_SURFACE_SAMPLES,
    margin: float = DEFAULT_MARGIN,
    expect_hash: str | None = None,
    progress: bool = True,
) -> GraspObject:
    """Load and check a built-in object or a mesh file.

    Args:
        name_or_path: one of ``BUILTIN_OBJECTS`` or a path to an OBJ/STL/PLY/OFF file.
        scale: multiply vertices by this (e.g. 0.001 for a file in millimetres).
        repair: rebuild an open or multi-part mesh as one watertight solid
            (:func:`repair_mesh`).
        resolution: signed distance grid spacing in metres (default 1.2 mm, coarsened
            for objects whose grid would exceed ``AUTO_MAX_NODES`` nodes).
        seed: seed of the surface samples.
        surface_samples: number of surface samples (fixed count).
        margin: grid padding beyond the bounding box in metres.
        expect_hash: when given, the mesh's content hash must equal it (checked before
            the distance field is built, e.g. for a grasp file's object).
        progress: show the load stages of a large file, a repair or a large mesh.

    Raises:
        ObjectError: any unusable input; the message names the file and the fix.
    """
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise ObjectError(f"scale must be a positive finite number, got {scale!r}")
    if int(surface_samples) < 1:
        raise ObjectError(f"surface_samples must be >= 1, got {surface_samples}")
    _, path, _ = _resolve(name_or_path)
    bar = tqdm(total=3, desc=f"loading {path.name}", unit="stage", leave=False,
               disable=not progress or (path.stat().st_size < LARGE_FILE_BYTES and not repair))
    bar.set_postfix_str("reading and checking" + (", repair" if repair else ""))
    name, path, builtin, mesh = load_mesh(name_or_path, scale=scale, repair=repair)
    factor = 1.0 if scale is None else float(scale)
    if progress and len(mesh.faces) > BANDED_FIELD_FACES and bar.disable:
        bar.close()  # a small file of many triangles: show the stages still to come
        bar = tqdm(total=3, desc=f"loading {path.name}", unit="stage", leave=False)
    bar.set_description_str(f"loading {path.name} ({len(mesh.faces)} triangles)")
    bar.update()
    bar.set_postfix_str("distance field")
    digest = mesh_content_hash(mesh)
    if expect_hash is not None and digest != expect_hash:
        raise ObjectError(f"{path} now holds another mesh than expected (its content hash "
                          "differs); plan again with this object")
    if resolution is None:
        spacing = auto_spacing(mesh, margin)
        if spacing > DEFAULT_SPACING:
            warnings.warn(f"{path}: a {extent_text(mesh)} object; its distance field uses a "
                          f"{spacing * 1000:.2g} mm grid instead of "
                          f"{DEFAULT_SPACING * 1000:.2g} mm (resolution=, --resolution on the "
                          "command line, to choose)", stacklevel=2)
    else:
        spacing = float(resolution)
    field = build_field(mesh, spacing, margin, mesh_hash=digest)
    bar.update()
    bar.set_postfix_str("surface samples")
    com = np.asarray(mesh.center_mass, dtype=np.float64)
    max_radius = float(np.max(np.linalg.norm(mesh.vertices - com, axis=1)))
    points, normals = _even_samples(mesh, int(surface_samples), seed)
    bar.update()
    bar.close()
    return GraspObject(
        name=name,
        path=None if builtin else str(Path(path).resolve()),
        mesh=mesh,
        hash=digest,
        genus=mesh_genus(mesh),
        scale=factor,
        center_of_mass=com,
        max_radius=max_radius,
        surface_points=points,
        surface_normals=normals,
        field=field,
        repaired=bool(repair),
    )


@cache
def _builtin_summary(name: str, mtime: float) -> dict:
    del mtime
    path = assets_dir() / "objects" / f"{name}.obj"
    mesh = trimesh.load(str(path), force="mesh", process=True)
    return {
        "name": name,
        "genus": mesh_genus(mesh),
        "triangles": int(len(mesh.faces)),
        "extent_m": float(mesh.extents.max()),
    }


def list_objects() -> list[dict]:
    """Built-in objects: dicts with name, genus, triangles, extent_m (no fields built)."""
    out = []
    for name in BUILTIN_OBJECTS:
        path = assets_dir() / "objects" / f"{name}.obj"
        out.append(dict(_builtin_summary(name, path.stat().st_mtime)))
    return out


# ----------------------------------------------------------------------------- device arrays
def surface_leaves(points: np.ndarray, leaf_size: int = 32) -> SurfaceLeaves:
    """Split surface samples into equal-size leaves by recursive median splits (host side).

    The number of leaves is a power of two; the sample set is padded by repeating samples.

    Args:
        points: (m, 3) float, surface samples.
        leaf_size: samples per leaf.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise UserError("the object has no surface samples; reload it with load_object")
    n_leaves = 1
    while n_leaves * leaf_size < len(pts):
        n_leaves *= 2
    total = n_leaves * leaf_size
    idx = np.concatenate([np.arange(len(pts)), np.arange(total - len(pts)) % len(pts)])

    def split(ids: np.ndarray, k: int) -> list[np.ndarray]:
        if k == 1:
            return [ids]
        p = pts[ids]
        axis = int(np.argmax(p.max(0) - p.min(0)))
        order = ids[np.argsort(p[:, axis], kind="stable")]
        half = len(order) // 2
        return split(order[:half], k // 2) + split(order[half:], k // 2)

    index = np.stack(split(idx, n_leaves))
    leaves = pts[index]
    lo, hi = leaves.min(1), leaves.max(1)
    centre = (lo + hi) / 2
    radius = np.linalg.norm(leaves - centre[:, None], axis=-1).max(1)
    return SurfaceLeaves(points=leaves, centre=centre, radius=radius, index=index)


def object_arrays(obj: GraspObject, leaf_size: int = 32) -> ObjectArrays:
    """The :class:`ObjectArrays` of a loaded object (surface samples in leaves of
    ``leaf_size``, the collision stage's setting)."""
    if not isinstance(obj, GraspObject):
        raise UserError(f"obj must be a GraspObject (from load_object), got {type(obj)!r}")
    leaves = surface_leaves(obj.surface_points, leaf_size)
    f32 = jnp.float32
    return ObjectArrays(
        field=obj.field,
        center_of_mass=jnp.asarray(np.asarray(obj.center_of_mass), f32),
        max_radius=jnp.asarray(float(obj.max_radius), f32),
        leaf_points=jnp.asarray(leaves.points, f32),
        leaf_normals=jnp.asarray(np.asarray(obj.surface_normals)[leaves.index], f32),
        leaf_centre=jnp.asarray(leaves.centre, f32),
        leaf_radius=jnp.asarray(leaves.radius, f32),
    )
