"""Loading a large mesh: a 1.3 M-triangle sphere-like scan, stage by stage.

    python benchmarks/large_mesh.py [--subdivisions 8]

Loads the mesh with ``load_object`` into an empty cache (the first load a user sees),
then again (the field read from the cache), and times the stages of a first load on
their own: reading and checking the mesh (``load_mesh``), the distance field (banded
above ``objects.BANDED_FIELD_FACES`` faces) and the surface samples. Reports the field's
error against the exact signed distance on 20,000 random nodes. Writes
``benchmarks/results/large_mesh.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from genusgrasp import objects
from genusgrasp._io import atomic_write_bytes

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, default=8)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.icosphere(subdivisions=args.subdivisions, radius=0.06)
    mesh.vertices *= 1 + 0.05 * np.sin(7 * mesh.vertices[:, :1] / 0.06)  # not a sphere
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["GENUSGRASP_CACHE"] = str(Path(tmp) / "cache")
        path = Path(tmp) / "scan.stl"
        mesh.export(path)
        t0 = time.perf_counter()
        obj = objects.load_object(path)
        total = time.perf_counter() - t0
        t0 = time.perf_counter()
        objects.load_object(path)
        cached = time.perf_counter() - t0
        stages = {}
        t0 = time.perf_counter()
        *_, checked = objects.load_mesh(path)
        stages["read_and_check"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        objects.build_field(checked, objects.auto_spacing(checked), use_cache=False)
        stages["distance_field"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        objects._even_samples(checked, objects.DEFAULT_SURFACE_SAMPLES, 0)
        stages["surface_samples"] = time.perf_counter() - t0
    field = obj.field
    shape = np.asarray(field.shape)
    sel = rng.integers(0, int(np.prod(shape)), 20_000)
    ijk = np.stack(np.unravel_index(sel, tuple(shape)), axis=-1)
    x = np.asarray(field.origin) + float(field.spacing) * ijk
    exact = objects.exact_signed_distance(obj.mesh, x)
    got = np.asarray(field.values)[sel]
    err = np.abs(got - exact)
    near = np.abs(exact) < 0.0096
    record = {"triangles": int(len(obj.mesh.faces)), "load_seconds": total,
              "cached_load_seconds": cached,
              "stage_seconds": {k: round(v, 2) for k, v in stages.items()},
              "field_nodes": int(np.prod(shape)),
              "max_error_mm_within_9.6mm": float(err[near].max() * 1e3) if near.any() else None,
              "max_error_mm": float(err.max() * 1e3), "mean_error_mm": float(err.mean() * 1e3),
              "sign_flips": int(np.sum(np.sign(got) != np.sign(exact)))}
    print(json.dumps(record, indent=2))
    RESULTS.mkdir(exist_ok=True)
    atomic_write_bytes(RESULTS / "large_mesh.json", json.dumps(record, indent=2).encode())


if __name__ == "__main__":
    main()
