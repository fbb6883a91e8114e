"""Hold-test success rate, penetration and cost of the grasps that ``plan`` finds.

Reads the grasp files that ``benchmarks/paper_tables.py`` wrote (paper settings) from
``benchmarks/results/grasps/`` — or plans anew with ``--plan`` — and runs the MuJoCo hold
test (:func:`genusgrasp.validate`) on every grasp, or on a seeded random sample of
``--max`` grasps per file. Writes ``benchmarks/results/validate.{json,md}``.

    python benchmarks/validate.py [--max 100] [--workers 2] [--objects ...] [--hands ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import genusgrasp as gg
from genusgrasp._io import atomic_write_bytes

RESULTS = Path(__file__).resolve().parent / "results"


def _pct(x) -> str:
    return "-" if x is None else f"{x * 100:.0f} %"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=list(gg.BUILTIN_OBJECTS))
    parser.add_argument("--hands", nargs="+", default=["barrett", "five_finger"])
    parser.add_argument("--max", type=int, default=100, help="grasps per file (0: all)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plan", action="store_true",
                        help="plan at paper settings where no grasp file exists")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    rows = []
    for hand_name in args.hands:
        hand = gg.load_hand(hand_name)
        for name in args.objects:
            path = RESULTS / "grasps" / f"{name}_{hand_name}.npz"
            obj = gg.load_object(name)
            if path.is_file():
                grasps = gg.load_grasps(path, hand=hand, obj=obj)
            elif args.plan:
                grasps = gg.plan(hand, obj, seed=args.seed, progress=not args.quiet)
                grasps.save(path)
            else:
                print(f"skip {name}/{hand_name}: no {path} (run paper_tables.py or --plan)")
                continue
            if len(grasps) == 0:
                rows.append({"object": name, "hand": hand_name, "grasps": 0})
                continue
            idx = np.arange(len(grasps))
            if args.max and len(idx) > args.max:
                idx = np.sort(np.random.default_rng(args.seed).choice(idx, args.max,
                                                                       replace=False))
            report = gg.validate(grasps, hand, obj, indices=idx, workers=args.workers,
                                 progress=not args.quiet)
            s = report["summary"]
            fails = [r for r in report["grasps"] if not r["held"] and not r["rejected"]]
            worst = {}
            for r in fails:
                for d, v in r["directions"].items():
                    if not v["held"]:
                        worst[d] = worst.get(d, 0) + 1
            eps = np.asarray([grasps.epsilon[r["index"]] for r in report["grasps"]])
            held = np.asarray([r["held"] for r in report["grasps"]], bool)
            median = float(np.median(eps))
            upper = eps >= median
            rows.append({"object": name, "hand": hand_name, **s,
                         "failed_directions": worst,
                         "median_epsilon": median,
                         "success_rate_upper_epsilon": float(held[upper].mean()),
                         "success_rate_lower_epsilon": float(held[~upper].mean())
                         if (~upper).any() else None,
                         "mean_epsilon_held": float(eps[held].mean()) if held.any() else None,
                         "mean_epsilon_failed": float(eps[~held].mean())
                         if (~held).any() else None,
                         "max_penetration_m": float(max(r["penetration_m"]
                                                        for r in report["grasps"]))})
            print(f"{name:15s} {hand_name:12s} held {s['held']:4d}/{s['grasps']:<4d} "
                  f"({s['success_rate'] * 100:5.1f} %)  mean pen "
                  f"{s['mean_penetration_m'] * 1e3:.2f} mm  {s['seconds_per_grasp']:.2f} s/grasp",
                  flush=True)
    atomic_write_bytes(RESULTS / "validate.json", json.dumps(rows, indent=2).encode())
    lines = ["# Hold test of the planned grasps", "",
             "| object | hand | tested | held | success | success, eps >= median / below "
             "| rejected (> 1 cm) | mean penetration mm | max penetration mm | s per grasp "
             "| failed pulls |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if not r.get("grasps"):
            lines.append(f"| {r['object']} | {r['hand']} | 0 | - | - | - | - | - | - | - | - |")
            continue
        lines.append(
            f"| {r['object']} | {r['hand']} | {r['grasps']} | {r['held']} | "
            f"{r['success_rate'] * 100:.1f} % | "
            f"{_pct(r['success_rate_upper_epsilon'])} / {_pct(r['success_rate_lower_epsilon'])} "
            f"(median {r['median_epsilon']:.3g}) | {r['rejected']} | "
            f"{r['mean_penetration_m'] * 1e3:.2f} | {r['max_penetration_m'] * 1e3:.2f} | "
            f"{r['seconds_per_grasp']:.2f} | "
            f"{', '.join(f'{k}: {v}' for k, v in sorted(r['failed_directions'].items()))} |")
    atomic_write_bytes(RESULTS / "validate.md", ("\n".join(lines) + "\n").encode())


if __name__ == "__main__":
    main()
