"""Built-in objects, load-time checks, and the signed distance field against exact distance."""

from __future__ import annotations

import igl
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from conftest import torn_sphere
from genusgrasp import meshgen
from genusgrasp._assets import assets_dir
from genusgrasp.objects import (
    BUILTIN_OBJECTS,
    ObjectError,
    closest,
    exact_signed_distance,
    list_objects,
    load_object,
    repair_spacing,
    sdf,
    sdf_gradient,
)

# one worker runs this module: its session fixtures load every built-in object once
pytestmark = pytest.mark.xdist_group("objects")

N_POINTS = 300

# one compilation each, shared by the tests below (eager calls compile op by op)
_sdf = jax.jit(sdf)
_sdf_gradient = jax.jit(sdf_gradient)
_closest = jax.jit(closest)


@pytest.fixture(scope="session")
def objects():
    return {name: load_object(name, surface_samples=256) for name in BUILTIN_OBJECTS}


@pytest.fixture(scope="session")
def near_points(objects):
    """Per object: points within 2 cm of the surface and their exact signed distance."""
    out = {}
    for k, (name, obj) in enumerate(objects.items()):
        rng = np.random.default_rng(100 + k)
        base, fidx = trimesh.sample.sample_surface(obj.mesh, N_POINTS, seed=200 + k)
        normals = obj.mesh.face_normals[fidx]
        u = rng.uniform(-0.02, 0.02, (N_POINTS, 1))
        p = base + u * normals
        exact = exact_signed_distance(obj.mesh, p)
        # footpoint unique along the normal ray within +-3 mm: away from the medial axis
        ahead = exact_signed_distance(obj.mesh, p + 0.003 * np.sign(u) * normals)
        behind = exact_signed_distance(obj.mesh, p - 0.003 * np.sign(u) * normals)
        regular = (np.abs(np.abs(exact) - np.abs(u[:, 0])) < 1e-4) & (
            np.abs(np.abs(ahead) - np.abs(behind) - 0.006) < 2e-4
        ) & (np.abs(u[:, 0]) > 0.002)
        out[name] = (p, exact, regular)
    return out


def test_builtin_objects(objects):
    for name, obj in objects.items():
        mesh = obj.mesh
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, name
        assert mesh.body_count == 1, name
        assert obj.genus == meshgen.EXPECTED_GENUS[name], name
        assert (2 - mesh.euler_number) // 2 == obj.genus
        paper = meshgen.PAPER_TRIANGLES[name]
        assert abs(len(mesh.faces) - paper) <= 0.3 * paper, (name, len(mesh.faces))
        assert 0.08 <= mesh.extents.max() <= 0.20, (name, mesh.extents)
        assert obj.surface_points.shape == (256, 3) == obj.surface_normals.shape
        np.testing.assert_allclose(np.linalg.norm(obj.surface_normals, axis=1), 1.0, atol=1e-9)
        assert len(obj.hash) == 64 and obj.path is None
        dist = np.linalg.norm(obj.mesh.vertices - obj.center_of_mass, axis=1)
        assert obj.max_radius == pytest.approx(dist.max())
    assert objects["porous_sphere"].genus >= 21


def test_manifold_round_trip():
    """Self-intersection-free: manifold3d accepts the file and its union with itself is the same."""
    import manifold3d as m3d

    for name in BUILTIN_OBJECTS:
        mesh = trimesh.load(assets_dir() / "objects" / f"{name}.obj", force="mesh")
        data = m3d.Mesh(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32))
        solid = m3d.Manifold(data)
        assert solid.status() == m3d.Error.NoError, name
        assert solid.genus() == meshgen.EXPECTED_GENUS[name], name
        assert abs(solid.volume() - mesh.volume) < 1e-3 * mesh.volume, name


def test_rebuild_is_byte_identical():
    committed = (assets_dir() / "objects" / "mug.obj").read_bytes()
    assert meshgen.build_obj("mug") == committed


def test_list_objects():
    rows = list_objects()
    assert [r["name"] for r in rows] == list(BUILTIN_OBJECTS)
    for r in rows:
        assert r["genus"] == meshgen.EXPECTED_GENUS[r["name"]]
        assert r["triangles"] > 0 and 0.08 <= r["extent_m"] <= 0.2


# ----------------------------------------------------------------------------- bad inputs
def _save(mesh: trimesh.Trimesh, path) -> str:
    mesh.export(str(path))
    return str(path)


def test_missing_and_garbage(tmp_path):
    with pytest.raises(ObjectError, match="neither a built-in"):
        load_object(tmp_path / "nope.obj")
    bad = tmp_path / "garbage.stl"
    bad.write_bytes(b"\x00\xff garbage \x13" * 10)
    with pytest.raises(ObjectError, match="garbage.stl"):
        load_object(bad)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(ObjectError, match="empty"):
        load_object(empty)
    with pytest.raises(ObjectError, match="format"):
        load_object(__file__)


def test_bad_meshes(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    two = trimesh.util.concatenate([sphere, sphere.copy().apply_translation([0.2, 0, 0])])
    with pytest.raises(ObjectError, match="2 separate components"):
        load_object(_save(two, tmp_path / "two.obj"), resolution=0.01)

    box = trimesh.creation.box([0.1, 0.1, 0.1])
    box.update_faces(np.arange(len(box.faces)) != 0)
    open_path = _save(box, tmp_path / "open.obj")
    with pytest.raises(ObjectError, match="repair=True"):
        load_object(open_path, resolution=0.01)
    with pytest.warns(UserWarning, match="repaired"):
        fixed = load_object(open_path, repair=True, resolution=0.01, surface_samples=16)
    assert fixed.mesh.is_watertight and fixed.genus == 0

    inverted = sphere.copy()
    inverted.invert()
    with pytest.warns(UserWarning, match="inward"):
        obj = load_object(_save(inverted, tmp_path / "inv.obj"), resolution=0.01,
                          surface_samples=16)
    assert obj.mesh.volume > 0

    v = np.vstack([sphere.vertices, sphere.vertices[:1]])  # an extra face on one vertex twice
    f = np.vstack([sphere.faces, [[0, 1, len(v) - 1]]])
    path = tmp_path / "degenerate.obj"
    lines = [f"v {a} {b} {c}" for a, b, c in v] + [f"f {a+1} {b+1} {c+1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match="degenerate"):
        obj = load_object(path, resolution=0.01, surface_samples=16)
    assert len(obj.mesh.faces) == len(sphere.faces)

    mm = sphere.copy().apply_scale(1000.0)
    mm_path = _save(mm, tmp_path / "mm.stl")
    with pytest.raises(ObjectError, match="scale="):
        load_object(mm_path)
    assert load_object(mm_path, scale=0.001, resolution=0.01, surface_samples=16).scale == 0.001
    tiny = sphere.copy().apply_scale(1e-3)
    with pytest.raises(ObjectError, match="scale="):
        load_object(_save(tiny, tmp_path / "tiny.ply"))

    nan_path = tmp_path / "nan.obj"
    lines = [f"v {a} {b} {c}" for a, b, c in sphere.vertices]
    lines[3] = "v nan 0 0"
    lines += [f"f {a+1} {b+1} {c+1}" for a, b, c in sphere.faces]
    nan_path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ObjectError, match="NaN"):
        load_object(nan_path)


# ----------------------------------------------------------------------------- field
def test_field_accuracy(objects, near_points):
    for name, obj in objects.items():
        p, exact, regular = near_points[name]
        d = np.asarray(_sdf(obj.field, jnp.asarray(p)))
        err = np.abs(d - exact)
        assert np.quantile(err, 0.99) <= 5e-4, (name, np.quantile(err, 0.99))
        assert err.max() <= 2e-3, (name, err.max())
        assert regular.sum() > N_POINTS // 5, name
        cp, n = (np.asarray(a) for a in _closest(obj.field, jnp.asarray(p)))
        foot, _, _ = trimesh.proximity.closest_point(obj.mesh, p)
        direction = (p - foot) * np.sign(exact)[:, None]
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        angle = np.degrees(np.arccos(np.clip(np.sum(direction * n, axis=1), -1, 1)))[regular]
        assert np.quantile(angle, 0.95) <= 10.0, (name, np.quantile(angle, 0.95))
        on_surface = np.abs(exact_signed_distance(obj.mesh, cp[regular]))
        assert np.quantile(on_surface, 0.95) <= 5e-4, (name, np.quantile(on_surface, 0.95))


def test_field_outside_box_and_jit(objects):
    """Outside the grid box the field is the exact distance to within 5 %; vmapped batches
    give the flat batch's values; ``closest`` is ``p - sdf(p) * n(p)`` with the gradient's
    unit normal; the gradient is the trilinear field's (central differences)."""
    field = objects["mug"].field
    far = jnp.array([[1.0, 0.0, 0.0], [0.0, -0.7, 0.2]])
    d = np.asarray(_sdf(field, far))
    exact = exact_signed_distance(objects["mug"].mesh, np.asarray(far))
    np.testing.assert_allclose(d, exact, rtol=0.05)
    pts = jnp.asarray(np.random.default_rng(0).uniform(-0.1, 0.1, (64, 3)))
    ref = np.asarray(_sdf(field, pts))
    batched = jax.jit(jax.vmap(lambda q: sdf(field, q)))(pts.reshape(8, 8, 3)).reshape(-1)
    np.testing.assert_allclose(batched, ref, atol=1e-6)
    g = np.asarray(_sdf_gradient(field, pts), np.float64)
    cp, n = (np.asarray(a, np.float64) for a in _closest(field, pts))
    unit = g / np.linalg.norm(g, axis=1, keepdims=True)
    np.testing.assert_allclose(n, unit, atol=1e-5)
    np.testing.assert_allclose(cp, np.asarray(pts) - ref[:, None] * unit, atol=1e-6)
    # central differences of the trilinear field agree with its analytic gradient
    h = 1e-4
    fd = np.stack([(np.asarray(_sdf(field, pts + h * e)) - np.asarray(_sdf(field, pts - h * e)))
                   / (2 * h) for e in jnp.eye(3)], axis=1)
    assert np.mean(np.linalg.norm(g - fd, axis=1) < 0.05) > 0.9
    with pytest.raises(ValueError, match="shape"):
        sdf(field, jnp.zeros((3,)))


def _trilinear(grid, origin, spacing, p):
    """Reference: trilinear interpolation of a 3-D grid, points inside its box (NumPy)."""
    q = (p - origin) / spacing
    i0 = np.clip(np.floor(q), 0, np.array(grid.shape) - 2).astype(int)
    f = q - i0
    out = np.zeros(len(p))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                     * (f[:, 2] if dz else 1 - f[:, 2]))
                out += w * grid[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
    return out


def test_padded_field_reads_the_grid(objects):
    """The flat, padded value array is the grid in C order: the field's interpolation
    equals a direct 3-D trilinear reference, and the padding is never read."""
    from genusgrasp.objects import field_bucket, field_grid, make_field

    field = objects["mug"].field
    grid = field_grid(field)
    n = grid.size
    assert field.values.shape == (field_bucket(n),) and field_bucket(n) >= n
    assert field_bucket(n) & (field_bucket(n) - 1) == 0  # a power of two
    origin, spacing = np.asarray(field.origin, np.float64), float(field.spacing)
    upper = origin + (np.array(grid.shape) - 1) * spacing
    pts = np.random.default_rng(2).uniform(origin, upper, (500, 3))
    ref = _trilinear(grid.astype(np.float64), origin, spacing, pts)
    np.testing.assert_allclose(np.asarray(_sdf(field, jnp.asarray(pts, jnp.float32))), ref,
                               atol=2e-6)
    poisoned = field._replace(values=field.values.at[n:].set(np.nan))
    assert np.all(np.isfinite(np.asarray(_sdf(poisoned, jnp.asarray(pts, jnp.float32)))))
    again = make_field(grid, origin, spacing)
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(field.values))
    with pytest.raises(ValueError, match="grid"):
        make_field(np.zeros((4, 4)), origin, spacing)


def test_object_arrays_are_fixed_shape(objects):
    """Objects of similar size give arrays of one shape (what lets the jitted stages
    serve them all with one compilation)."""
    from genusgrasp.objects import object_arrays

    a = object_arrays(objects["mug"])
    n = len(objects["mug"].surface_points)
    leaves = a.leaf_points.shape[0]
    assert a.leaf_points.shape[1:] == (32, 3)
    assert leaves * 32 >= n > leaves * 16 and leaves & (leaves - 1) == 0  # a power of two
    assert a.center_of_mass.shape == (3,) and a.max_radius.shape == ()
    np.testing.assert_allclose(np.asarray(a.max_radius), objects["mug"].max_radius, rtol=1e-6)
    with pytest.raises(ValueError, match="GraspObject"):
        object_arrays("mug")


def test_damaged_field_cache_is_recomputed(tmp_path, monkeypatch):
    """A truncated cache entry warns and is rebuilt, the same field as before."""
    from genusgrasp import objects

    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path))
    mesh = trimesh.creation.box((0.05, 0.04, 0.03))
    first = objects.build_field(mesh, 0.005, 0.01)
    (entry,) = (tmp_path / "fields").iterdir()
    entry.write_bytes(entry.read_bytes()[:100])
    with pytest.warns(UserWarning, match="damaged"):
        again = objects.build_field(mesh, 0.005, 0.01)
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(first.values))
    with np.load(entry) as data:  # rewritten whole
        assert data["values"].size == int(np.prod(np.asarray(first.shape)))


def test_a_large_mesh_field_is_cached_too(tmp_path, monkeypatch):
    """The banded field of a mesh over ``BANDED_FIELD_FACES`` faces is built once, then
    read from the cache (a 1.3 M-triangle mesh spends most of its load time building it)."""
    from genusgrasp import objects

    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path))
    monkeypatch.setattr(objects, "BANDED_FIELD_FACES", 10)
    mesh = trimesh.creation.box((0.05, 0.04, 0.03))
    first = objects.build_field(mesh, 0.005, 0.01)

    def rebuilt(*args, **kwargs):
        raise AssertionError("the banded field was rebuilt instead of read from the cache")

    monkeypatch.setattr(objects, "banded_signed_distance", rebuilt)
    again = objects.build_field(mesh, 0.005, 0.01)
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(first.values))


def test_damaged_decomposition_cache_is_recomputed(tmp_path, monkeypatch):
    from genusgrasp.scene import convex_decomposition

    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path))
    path = tmp_path / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(path)
    obj = load_object(path)
    parts = convex_decomposition(obj)
    (entry,) = (tmp_path / "coacd").iterdir()
    entry.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.warns(UserWarning, match="damaged"):
        again = convex_decomposition(obj)
    assert len(again) == len(parts)


def test_a_relative_mesh_path_is_stored_absolute(tmp_path, monkeypatch):
    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path / "cache"))
    trimesh.creation.box((0.05, 0.04, 0.03)).export(tmp_path / "block.stl")
    monkeypatch.chdir(tmp_path)
    obj = load_object("block.stl")
    assert obj.path == str(tmp_path / "block.stl")
    monkeypatch.chdir("/")
    assert load_object(obj.path).hash == obj.hash


def _sliver_box() -> trimesh.Trimesh:
    """A closed box with a T-junction closed by one zero-area face (as CAD exports have)."""
    box = trimesh.creation.box((0.06, 0.05, 0.04))
    v, f = np.asarray(box.vertices), [list(t) for t in box.faces]
    u, w, x = f[0]
    m = len(v)
    v = np.vstack([v, 0.5 * (v[u] + v[w])])
    f[0:1] = [[u, m, x], [m, w, x], [u, w, m]]  # split edge u-w; the sliver closes it
    return trimesh.Trimesh(v, np.asarray(f), process=False)


def test_zero_area_faces_that_close_the_mesh_are_kept(tmp_path, monkeypatch):
    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path / "cache"))
    mesh = _sliver_box()
    assert mesh.is_watertight and (mesh.area_faces < 1e-15).sum() == 1
    path = tmp_path / "cad.obj"
    mesh.export(path)
    with pytest.warns(UserWarning, match="kept 1 zero-area faces"):
        obj = load_object(path, resolution=0.005, surface_samples=64)
    assert obj.mesh.is_watertight and obj.genus == 0
    assert obj.mesh.volume == pytest.approx(0.06 * 0.05 * 0.04, rel=1e-9)


def _scan(seed: int = 0) -> trimesh.Trimesh:
    """A scanned-style sphere: noisy, with five holes torn in it."""
    return torn_sphere(noise=0.01, seed=seed)


def test_repair_rebuilds_a_scan_and_two_overlapping_parts(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GENUSGRASP_CACHE", str(tmp_path / "cache"))
    scan = tmp_path / "scan.ply"
    _scan().export(scan)
    with pytest.raises(ObjectError, match="--repair"):
        load_object(scan)
    capsys.readouterr()
    with pytest.warns(UserWarning, match="rebuilt the mesh as one watertight solid"):
        obj = load_object(scan, repair=True, resolution=0.005, surface_samples=64)
    shown = capsys.readouterr().err  # every stage of a repair shows on the progress bar
    for stage in ("reading and checking, repair", "distance field", "surface samples"):
        assert stage in shown
    assert obj.mesh.is_watertight and obj.genus == 0
    assert obj.mesh.volume == pytest.approx(4 / 3 * np.pi * 0.04 ** 3, rel=0.1)
    # the original surface is kept where it exists: most rebuilt vertices lie on it, and
    # the original vertices are closer to the result than the remesh grid alone allows
    original = _scan()
    on, _, _ = igl.point_mesh_squared_distance(obj.mesh.vertices, original.vertices,
                                               original.faces)
    assert np.mean(np.sqrt(on) < 1e-7) > 0.85
    back, _, _ = igl.point_mesh_squared_distance(original.vertices, obj.mesh.vertices,
                                                 obj.mesh.faces)
    assert np.mean(np.sqrt(back)) < 0.2 * repair_spacing(original)
    parts = trimesh.util.concatenate([trimesh.creation.box((0.06, 0.02, 0.02)),
                                      trimesh.creation.box((0.02, 0.06, 0.02))])
    cross = tmp_path / "cross.stl"
    parts.export(cross)
    with pytest.raises(ObjectError, match="2 separate components"):
        load_object(cross)
    with pytest.warns(UserWarning, match="rebuilt"):
        obj = load_object(cross, repair=True, resolution=0.005, surface_samples=64)
    assert obj.mesh.body_count == 1 and obj.genus == 0
    union = 2 * 0.06 * 0.02 * 0.02 - 0.02 ** 3
    assert obj.mesh.volume == pytest.approx(union, rel=0.1)


def test_repair_keeps_no_slivers_of_its_own(monkeypatch):
    """Moving vertices onto the original surface must not squash rebuilt faces into
    slivers: CoACD aborts the process (a C++ assertion) on a mesh that has them."""
    from genusgrasp import objects

    scan = _scan()
    spacing = 2 * repair_spacing(scan)  # 38k faces, not 153k: the move made slivers at both
    with pytest.warns(UserWarning):
        snapped = objects.repair_mesh(scan, spacing)
    monkeypatch.setattr(objects, "_snap_to_surface", lambda solid, v, f, s: (solid, 0.0))
    with pytest.warns(UserWarning):
        level_set = objects.repair_mesh(scan, spacing)
    np.testing.assert_array_equal(snapped.faces, level_set.faces)
    sliver = 1e-3 * spacing ** 2 / 2
    assert np.sum(snapped.area_faces < sliver) <= np.sum(level_set.area_faces < sliver)

    def cross(m):
        t = m.triangles
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    assert np.all(np.einsum("ij,ij->i", cross(snapped), cross(level_set)) > 0)  # no flips


def test_large_objects_get_a_coarser_grid(tmp_path, monkeypatch):
    from genusgrasp import objects

    big = trimesh.creation.box((0.6, 0.5, 0.4))
    spacing = objects.auto_spacing(big)
    nodes = np.prod(np.ceil((big.extents + 2 * objects.DEFAULT_MARGIN) / spacing) + 1)
    assert spacing > objects.DEFAULT_SPACING and nodes <= objects.AUTO_MAX_NODES
    assert objects.auto_spacing(trimesh.creation.box((0.1, 0.1, 0.1))) == \
        objects.DEFAULT_SPACING


def test_banded_field_matches_the_exact_field():
    """The large-mesh field (exact near the surface, closest-point transform beyond) against
    the exact signed distance at every node: identical within the band, no sign flip, and
    never more than 2 mm off anywhere."""
    from genusgrasp import objects

    torus = trimesh.creation.torus(0.05, 0.015, major_sections=64, minor_sections=32)
    spacing, margin = 0.003, 0.03
    lo = torus.bounds[0] - margin
    counts = np.ceil((torus.bounds[1] + margin - lo) / spacing).astype(int) + 1
    banded = objects.banded_signed_distance(torus, lo, spacing, counts, band=4)
    axes = [lo[k] + spacing * np.arange(counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    exact = objects.exact_signed_distance(torus, grid).reshape(counts)
    err = np.abs(banded - exact)
    assert np.all(np.sign(banded) == np.sign(exact))
    assert err[np.abs(exact) < 4 * spacing].max() < 1e-6
    assert err.max() < 2e-3
    assert np.all(np.abs(banded) >= np.abs(exact) - 1e-6)  # an upper bound beyond the band
