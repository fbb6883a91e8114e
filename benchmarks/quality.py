"""Throughput of the grasp-quality measures: exact Qhull epsilon (host) vs batched JAX estimate.

Run: ``PYTHONPATH=src python benchmarks/quality.py [--sets 400] [--contacts 6] [--batch 4096]``.
Contact sets are random points on a sphere / cube / torus with inward normals, padded to a
fixed number of rows (the swarm's shape); both measures see the same sets.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from genusgrasp import quality as q


def random_sets(seed: int, n: int, p: int):
    """n contact sets of p rows (3..p active) on analytic shapes, centre of mass at 0."""
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, p, 3))
    nrm = np.zeros((n, p, 3))
    nrm[..., 2] = 1.0
    mask = np.zeros((n, p), bool)
    for i in range(n):
        k = int(rng.integers(min(3, p), p + 1))
        d = rng.standard_normal((k, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        if i % 2:  # sphere of radius 5 cm
            pts[i, :k], nrm[i, :k] = 0.05 * d, -d
        else:  # cube of half side 4 cm: project onto the dominant face
            ax = np.argmax(np.abs(d), axis=1)
            s = np.sign(d[np.arange(k), ax])
            pts[i, :k] = rng.uniform(-0.04, 0.04, (k, 3))
            pts[i, np.arange(k), ax] = 0.04 * s
            nrm[i, np.arange(k)] = 0.0
            nrm[i, np.arange(k), ax] = -s
        mask[i, :k] = True
    return pts, nrm, mask


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sets", type=int, default=400, help="contact sets for the exact measure")
    ap.add_argument("--contacts", type=int, default=6, help="rows (pads) per set")
    ap.add_argument("--batch", type=int, default=4096, help="sets per estimate batch")
    ap.add_argument("--directions", type=int, default=512)
    args = ap.parse_args()

    radius = 0.07
    pts, nrm, mask = random_sets(0, max(args.sets, args.batch), args.contacts)

    t = time.perf_counter()
    eps, fc = q.epsilon_exact_batch(pts[: args.sets], nrm[: args.sets], mask[: args.sets],
                                    np.zeros(3), radius)
    exact_s = time.perf_counter() - t

    dirs = q.wrench_directions(args.directions, seed=0)
    results = {}
    for label, steps in (("estimate", 24), ("estimate_no_refine", 0)):
        f = jax.jit(jax.vmap(lambda p, n, m, s=steps: q.epsilon_estimate(
            p, n, m, jnp.zeros(3), radius, dirs, refine_starts=16, refine_steps=s)))
        xs = (jnp.asarray(pts[: args.batch], jnp.float32),
              jnp.asarray(nrm[: args.batch], jnp.float32), jnp.asarray(mask[: args.batch]))
        t = time.perf_counter()
        est = f(*xs).block_until_ready()
        compile_s = time.perf_counter() - t
        reps = 3
        t = time.perf_counter()
        for _ in range(reps):
            est = f(*xs).block_until_ready()
        run_s = (time.perf_counter() - t) / reps
        e = np.asarray(est)[: args.sets]
        results[label] = {
            "per_second": args.batch / run_s,
            "compile_s": compile_s,
            "decision_agreement": float(((e > 0) == fc).mean()),
        }

    report = {
        "device": jax.devices()[0].device_kind,
        "contacts_per_set": args.contacts,
        "directions": args.directions,
        "exact_per_second": args.sets / exact_s,
        "exact_force_closure_fraction": float(fc.mean()),
        **results,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
