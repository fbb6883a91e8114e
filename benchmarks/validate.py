"""Hold-test success rate, penetration and cost of the grasps that ``plan`` finds.

Reads the grasp files that ``benchmarks/paper_tables.py`` wrote (paper settings) from
``benchmarks/results/grasps/`` — or plans anew with ``--plan`` — and runs the MuJoCo hold
test (:func:`genusgrasp.validate`) on every grasp (or a seeded random sample of ``--max``
grasps per file) under both protocols, standard (DexGraspBench's contact settings, the
default) and strict (MuJoCo's defaults). Writes ``benchmarks/results/validate.{json,md}``.

    python benchmarks/validate.py [--max 0] [--workers 2] [--objects ...] [--hands ...]
    python benchmarks/validate.py --hands five_finger --append  # keep the other rows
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


def _protocol_row(report: dict, grasps) -> dict:
    """One protocol's figures: the summary, failed pulls, held share by epsilon."""
    worst: dict[str, int] = {}
    for r in report["grasps"]:
        if not r["held"] and not r["rejected"]:
            for d, v in r["directions"].items():
                if not v["held"]:
                    worst[d] = worst.get(d, 0) + 1
    eps = np.asarray([grasps.epsilon[r["index"]] for r in report["grasps"]])
    held = np.asarray([bool(r["held"]) for r in report["grasps"]], bool)
    median = float(np.median(eps))
    upper = eps >= median
    return {**report["summary"], "failed_directions": worst, "median_epsilon": median,
            "success_rate_upper_epsilon": float(held[upper].mean()),
            "success_rate_lower_epsilon": float(held[~upper].mean()) if (~upper).any()
            else None,
            "max_penetration_m": float(max(r["penetration_m"] for r in report["grasps"]))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=list(gg.BUILTIN_OBJECTS))
    parser.add_argument("--hands", nargs="+", default=["barrett", "five_finger"])
    parser.add_argument("--max", type=int, default=0, help="grasps per file (0: all)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plan", action="store_true",
                        help="plan at paper settings where no grasp file exists")
    parser.add_argument("--append", action="store_true",
                        help="keep the rows of other object/hand pairs already in the JSON")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    json_path = RESULTS / "validate.json"
    rows = json.loads(json_path.read_text()) if args.append and json_path.is_file() else []
    rows = [r for r in rows if not (r["hand"] in args.hands and r["object"] in args.objects)]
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
            row = {"object": name, "hand": hand_name}
            for protocol in ("standard", "strict"):
                report = gg.validate(grasps, hand, obj, protocol=protocol, indices=idx,
                                     workers=args.workers, progress=not args.quiet)
                row[protocol] = _protocol_row(report, grasps)
                s = report["summary"]
                print(f"{name:15s} {hand_name:12s} {protocol:8s} held {s['held']:4d}/"
                      f"{s['grasps']:<4d} ({s['success_rate'] * 100:5.1f} %)  mean pen "
                      f"{s['mean_penetration_m'] * 1e3:.2f} mm  "
                      f"{s['seconds_per_grasp']:.2f} s/grasp", flush=True)
            rows.append(row)
    order = {n: i for i, n in enumerate(gg.BUILTIN_OBJECTS)}
    rows.sort(key=lambda r: (r["hand"] != "barrett", r["hand"], order.get(r["object"], 99)))
    atomic_write_bytes(json_path, json.dumps(rows, indent=2).encode())
    lines = ["# Hold test of the planned grasps", "",
             "Every grasp the planner returned (paper settings), under the standard protocol "
             "(DexGraspBench's MuJoCo contact settings: impratio 10, friction 0.6 / 0.02 / "
             "1e-4) and the strict one (MuJoCo's defaults: impratio 1, the hand file's "
             "torsional friction).", "",
             "| object | hand | grasps | held, standard | held, strict | settled (standard) "
             "| held, eps >= median / below (standard) | rejected (> 1 cm) "
             "| mean penetration mm | s per grasp | failed pulls (standard) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st, sc = r.get("standard"), r.get("strict")
        if not st:
            lines.append(f"| {r['object']} | {r['hand']} | 0 | - | - | - | - | - | - | - | - |")
            continue
        lines.append(
            f"| {r['object']} | {r['hand']} | {st['grasps']} | {st['held']} "
            f"({st['success_rate'] * 100:.0f} %) | {sc['held']} ({sc['success_rate'] * 100:.0f} %) "
            f"| {st['settled']} | {_pct(st['success_rate_upper_epsilon'])} / "
            f"{_pct(st['success_rate_lower_epsilon'])} (median {st['median_epsilon']:.3g}) | "
            f"{st['rejected']} | {st['mean_penetration_m'] * 1e3:.2f} | "
            f"{st['seconds_per_grasp']:.2f} | "
            f"{', '.join(f'{k}: {v}' for k, v in sorted(st['failed_directions'].items()))} |")
    atomic_write_bytes(RESULTS / "validate.md", ("\n".join(lines) + "\n").encode())


if __name__ == "__main__":
    main()
