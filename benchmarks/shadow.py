"""A hand from another project end to end: the Shadow hand of gymnasium-robotics.

Writes the four-line wrapper of ``assets/hands/README.md`` around the installed package's
files, gives it pads with ``genusgrasp pads``, plans on the mug, runs the full hold test
(standard protocol) on every returned grasp and renders the best four. Writes
``benchmarks/results/shadow.{json,md}``, ``shadow_mug.png`` and the grasp file.

    python benchmarks/shadow.py [--samples 5000 --rounds 4 --particles 200 --iterations 500]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import genusgrasp as gg
from genusgrasp._io import atomic_write_bytes
from genusgrasp.pads import gymnasium_shadow_hand, write_padded_hand

RESULTS = Path(__file__).resolve().parent / "results"


def shadow_files(folder: Path) -> tuple[Path, Path]:
    """``(wrapper, padded copy)`` of the gymnasium-robotics Shadow hand in ``folder``."""
    bare = gymnasium_shadow_hand(folder)
    padded = folder / "shadow_pads.xml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_padded_hand(bare, padded)
    return bare, padded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="mug")
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--particles", type=int, default=200)
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    out = Path(args.out)
    # the hand files name this machine's site-packages: a temporary folder, not results/
    _, padded = shadow_files(Path(tempfile.mkdtemp(prefix="genusgrasp_shadow_")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hand = gg.load_hand(padded)
    obj = gg.load_object(args.object)
    config = gg.PlanConfig().replace(samples_per_round=args.samples, rounds=args.rounds,
                                     particles=args.particles, iterations=args.iterations)
    t0 = time.perf_counter()
    grasps = gg.plan(hand, obj, config, seed=args.seed, progress=not args.quiet,
                     workers=args.workers)
    plan_seconds = time.perf_counter() - t0
    grasps.save(out / "grasps" / f"shadow_{args.object}.npz")
    record = {
        "hand": "shadow (gymnasium-robotics, genusgrasp pads)", "object": args.object,
        "config": {"samples": args.samples, "rounds": args.rounds,
                   "particles": args.particles, "iterations": args.iterations,
                   "seed": args.seed},
        "pads": len(hand.pads.names), "dofs": len(hand.layout.dof_names),
        "closing_groups": [[hand.layout.dof_names[i] for i in g] for g in hand.closing_groups],
        "plan_seconds": plan_seconds,
        "stable_grasps": grasps.history["optimisation"].get("stable_grasps", 0),
        "physics_filter": grasps.history.get("physics"),
        "returned": len(grasps), "message": grasps.message,
    }
    if len(grasps):
        report = gg.validate(grasps, hand, obj, workers=args.workers, progress=not args.quiet)
        record["hold_test"] = report["summary"]
        record["held"] = int(sum(bool(r["held"]) for r in report["grasps"]))
        gg.render_grasps(grasps, hand, obj, list(range(min(4, len(grasps)))),
                         out / f"shadow_{args.object}.png", width=480, height=360)
    atomic_write_bytes(out / "shadow.json", json.dumps(record, indent=2).encode())
    lines = ["# The Shadow hand (gymnasium-robotics) on the " + args.object, "",
             f"Budget: {args.samples} samples x {args.rounds} rounds, {args.particles} "
             f"particles x {args.iterations} iterations, seed {args.seed}.", "",
             "| stable grasps (archive) | survived the physics filter | held the hold test "
             "| plan seconds |", "|---|---|---|---|",
             f"| {record['stable_grasps']} | {record['returned']} | "
             f"{record.get('held', 0)} of {record['returned']} | {plan_seconds:.0f} |", ""]
    atomic_write_bytes(out / "shadow.md", "\n".join(lines).encode())
    print("\n".join(lines))


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
