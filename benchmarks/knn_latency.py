"""Nearest-grasp query latency: the paper's run-time stage (Section V-A, < 20 ms).

Median and 99th-percentile latency of ``GraspSet.nearest`` for single queries and for
batches of 1,000 postures, over sets of 100, 1,000 and 10,000 grasps of a 10-entry
(Barrett-sized) pose vector, after one warm-up call per shape. Latency is wall time
from the call to the host-side result (``nearest`` returns numpy arrays).

    python benchmarks/knn_latency.py [--repeats 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from genusgrasp.grasps import GraspSet

PAPER_MS = 20.0


def synthetic_set(n: int, n_dofs: int = 4, n_pads: int = 7, seed: int = 0) -> GraspSet:
    """A set of ``n`` random grasps with a Barrett-like layout (content is irrelevant)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    poses = np.concatenate([rng.uniform(-0.15, 0.15, (n, 3)),
                            axis * rng.uniform(0, np.pi, (n, 1)),
                            rng.uniform(0, 2.4, (n, n_dofs))], axis=1)
    return GraspSet(
        poses=poses, qpos=np.zeros((n, 1)), epsilon=rng.uniform(0, 0.3, n),
        contact_points=np.zeros((n, n_pads, 3)), contact_normals=np.zeros((n, n_pads, 3)),
        contact_mask=np.zeros((n, n_pads), bool),
        metadata={"hand": {"name": "synthetic", "dof_lower": [0.0] * n_dofs,
                           "dof_upper": [2.4] * n_dofs},
                  "object": {"name": "synthetic", "max_radius": 0.1}},
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2000, help="single-query repeats")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    for n in (100, 1000, 10000):
        grasps = synthetic_set(n)
        singles = synthetic_set(args.repeats, seed=1).poses
        grasps.nearest(singles[0])
        times = np.empty(args.repeats)
        for r in range(args.repeats):
            t0 = time.perf_counter()
            grasps.nearest(singles[r])
            times[r] = time.perf_counter() - t0
        batch = synthetic_set(1000, seed=2).poses
        grasps.nearest(batch)
        btimes = np.empty(max(20, args.repeats // 50))
        for r in range(len(btimes)):
            t0 = time.perf_counter()
            grasps.nearest(batch)
            btimes[r] = time.perf_counter() - t0
        rows.append({
            "grasps": n,
            "single_median_ms": float(np.median(times) * 1e3),
            "single_p99_ms": float(np.percentile(times, 99) * 1e3),
            "batch1000_median_ms": float(np.median(btimes) * 1e3),
            "batch1000_p99_ms": float(np.percentile(btimes, 99) * 1e3),
            "speedup_vs_paper_20ms": PAPER_MS / float(np.median(times) * 1e3),
        })
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'grasps':>7} {'single median':>14} {'single p99':>11} {'batch-1000 median':>18} "
          f"{'batch p99':>10} {'x under 20 ms':>14}")
    for r in rows:
        print(f"{r['grasps']:>7} {r['single_median_ms']:>11.4f} ms {r['single_p99_ms']:>8.4f} ms "
              f"{r['batch1000_median_ms']:>15.3f} ms {r['batch1000_p99_ms']:>7.3f} ms "
              f"{r['speedup_vs_paper_20ms']:>13.0f}x")


if __name__ == "__main__":
    main()
