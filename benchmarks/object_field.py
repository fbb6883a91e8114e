"""Signed distance field of the built-in objects: precompute time, query speed, accuracy.

Run: ``PYTHONPATH=src python benchmarks/object_field.py [names...]``. Precompute is timed
with the disk cache bypassed; queries are a jitted 100k-point batch after warm-up.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from genusgrasp.objects import (
    BUILTIN_OBJECTS,
    DEFAULT_MARGIN,
    DEFAULT_SPACING,
    build_field,
    closest,
    exact_signed_distance,
    load_object,
    sdf,
)

BATCH = 100_000
N_ACC = 2000


def main(names: list[str]) -> None:
    sdf_j = jax.jit(sdf)
    closest_j = jax.jit(closest)
    print(f"spacing {DEFAULT_SPACING * 1e3:.2f} mm, margin {DEFAULT_MARGIN * 1e2:.0f} cm, "
          f"device {jax.devices()[0].platform}")
    print(f"{'object':15s} {'tris':>6s} {'nodes':>9s} {'build s':>8s} {'sdf Mpt/s':>10s} "
          f"{'closest Mpt/s':>13s} {'err p99 mm':>10s} {'err max mm':>10s}")
    for k, name in enumerate(names):
        obj = load_object(name, surface_samples=64)
        t0 = time.perf_counter()
        field = build_field(obj.mesh, DEFAULT_SPACING, DEFAULT_MARGIN, use_cache=False)
        build_s = time.perf_counter() - t0
        rng = np.random.default_rng(k)
        lo, hi = obj.mesh.bounds
        pts = jnp.asarray(rng.uniform(lo - 0.02, hi + 0.02, (BATCH, 3)), jnp.float32)
        sdf_j(field, pts).block_until_ready()
        closest_j(field, pts)[0].block_until_ready()
        reps = 10
        t0 = time.perf_counter()
        for _ in range(reps):
            sdf_j(field, pts).block_until_ready()
        sdf_rate = reps * BATCH / (time.perf_counter() - t0) / 1e6
        t0 = time.perf_counter()
        for _ in range(reps):
            closest_j(field, pts)[0].block_until_ready()
        cl_rate = reps * BATCH / (time.perf_counter() - t0) / 1e6
        base, fidx = trimesh.sample.sample_surface(obj.mesh, N_ACC, seed=k)
        near = base + obj.mesh.face_normals[fidx] * rng.uniform(-0.02, 0.02, (N_ACC, 1))
        approx = np.asarray(sdf(field, jnp.asarray(near)))
        err = np.abs(approx - exact_signed_distance(obj.mesh, near))
        nodes = int(np.prod(np.asarray(field.shape)))
        print(f"{name:15s} {len(obj.mesh.faces):6d} {nodes:9d} {build_s:8.2f} "
              f"{sdf_rate:10.1f} {cl_rate:13.1f} {np.quantile(err, 0.99) * 1e3:10.3f} "
              f"{err.max() * 1e3:10.3f}")


if __name__ == "__main__":
    main(sys.argv[1:] or list(BUILTIN_OBJECTS))
