"""The physics filter's host-side work, batched against one grasp at a time.

Before a grasp is simulated, the filter (and ``genusgrasp validate``) measures its initial
penetration (``physics.penetration_depths``: dense solid samples of the hand's primitives
against libigl's exact signed distance, culled by the distance field) and which DoFs
squeeze (``physics.closing_directions_batch``). Each libigl call builds its own tree of the
mesh (3-25 ms on the built-in objects), so both send the points of 64 grasps to libigl in
one call, and the penetration's samples are culled by 8 mm blocks before they are placed.

For each committed paper-settings grasp file named (the returned grasps, and the same
grasps with every DoF pushed 0.1 rad further closed, so that some penetrate), in one run:

* penetration: the dense reference (``penetration_depth_dense``, every sample of every
  primitive the field does not prove outside), one grasp at a time with the block culling
  (``penetration_depth``), and batched (``penetration_depths``); the depths must be equal;
* closing directions: one grasp at a time and batched; equal;
* the simulation's share: the filter's squeeze, settle and quick pulls of the returned
  grasps (``validate(config=filter_config(), pull_unsettled=False)``, ``--workers``),
  seconds per grasp.

``python benchmarks/physics_filter.py [--max 100]`` writes
``benchmarks/results/physics_filter.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from genusgrasp import physics as P
from genusgrasp._io import atomic_write_bytes
from genusgrasp.grasps import load_grasps
from genusgrasp.hands import load_hand
from genusgrasp.objects import load_object

RESULTS = Path(__file__).resolve().parent / "results"
PAIRS = (("mug", "barrett"), ("porous_sphere", "barrett"), ("knot", "five_finger"),
         ("olympic_logo", "five_finger"))


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def measure(name: str, hand_name: str, limit: int, workers: int) -> dict:
    grasps = load_grasps(RESULTS / "grasps" / f"{name}_{hand_name}.npz")
    hand, obj = load_hand(hand_name), load_object(name)
    poses = np.asarray(grasps.poses, np.float64)[:limit]
    pushed = poses.copy()
    dofs = hand.layout.dofs
    pushed[:, dofs] = np.minimum(pushed[:, dofs] + 0.1, hand.dof_upper)
    every = np.concatenate([poses, pushed])
    P.penetration_depths(hand, obj, every[:2])  # the field lookup's compile
    dense, t_dense = _timed(lambda: np.asarray(
        [P.penetration_depth_dense(hand, obj, p) for p in every]))
    single, t_single = _timed(lambda: np.asarray(
        [P.penetration_depth(hand, obj, p) for p in every]))
    batched, t_batched = _timed(lambda: P.penetration_depths(hand, obj, every))
    close_one, t_close_one = _timed(lambda: np.asarray(
        [P.closing_directions(hand, obj, p) for p in every]))
    close_all, t_close_all = _timed(lambda: P.closing_directions_batch(hand, obj, every))
    report, t_sim = _timed(lambda: P.validate(
        grasps, hand, obj, config=P.filter_config(), indices=np.arange(len(poses)),
        workers=workers, progress=False, pull_unsettled=False))
    n = len(every)
    ms = 1e3 / n
    return {
        "object": name, "hand": hand_name, "poses": n, "triangles": len(obj.mesh.faces),
        "penetrating": int((dense > 0).sum()),
        "penetration_ms": {"dense": t_dense * ms, "blocked": t_single * ms,
                           "batched": t_batched * ms},
        "penetration_equal": bool(np.array_equal(dense, single)
                                  and np.array_equal(dense, batched)),
        "closing_ms": {"one_at_a_time": t_close_one * ms, "batched": t_close_all * ms},
        "closing_equal": bool(np.array_equal(close_one, close_all)),
        "filter_grasps": len(poses),
        "filter_seconds_per_grasp": t_sim / len(poses),
        "filter_held": int(report["summary"]["held"]),
    }


def markdown(rows: list[dict], meta: dict) -> str:
    out = ["# The physics filter's host-side work: batched against one grasp at a time", "",
           f"{meta['date']}, {meta['cores']} cores; each row's figures come from one run. "
           "Poses: a grasp file's first returned grasps and the same grasps pushed 0.1 rad "
           "closed. Milliseconds per pose; *filter* is the simulation stage's wall time per "
           f"grasp ({meta['workers']} workers), penetration and closing included.", "",
           "| object / hand | triangles | poses (penetrating) | penetration: dense / blocked "
           "/ batched ms | same depths | closing: one / batched ms | same directions | "
           "filter s per grasp (held) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p, c = r["penetration_ms"], r["closing_ms"]
        out.append(
            f"| {r['object']} / {r['hand']} | {r['triangles']} | {r['poses']} "
            f"({r['penetrating']}) | {p['dense']:.1f} / {p['blocked']:.1f} / "
            f"{p['batched']:.1f} | {'yes' if r['penetration_equal'] else 'NO'} | "
            f"{c['one_at_a_time']:.1f} / {c['batched']:.1f} | "
            f"{'yes' if r['closing_equal'] else 'NO'} | "
            f"{r['filter_seconds_per_grasp']:.3f} ({r['filter_held']} of "
            f"{r['filter_grasps']}) |")
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--max", type=int, default=100, help="grasps per file")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args()
    rows = []
    for name, hand_name in PAIRS:
        row = measure(name, hand_name, args.max, args.workers)
        print(json.dumps(row), flush=True)
        rows.append(row)
    meta = {"date": time.strftime("%Y-%m-%d"), "cores": os.cpu_count(),
            "platform": platform.platform(), "workers": args.workers, "max": args.max}
    out = Path(args.out)
    atomic_write_bytes(out / "physics_filter.json",
                       json.dumps({"meta": meta, "records": rows}, indent=1).encode())
    atomic_write_bytes(out / "physics_filter.md", markdown(rows, meta).encode())
    if not all(r["penetration_equal"] and r["closing_equal"] for r in rows):
        raise SystemExit("the batched results differ from the one-at-a-time ones")


if __name__ == "__main__":
    main()
