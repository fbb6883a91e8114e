"""The hill-climb from the best grasps (``ArchiveConfig.polish_rounds``) against the
paper-settings run without it.

Written when the hill-climb was off by default: *without* is a ``paper_tables.json`` row
planned without it. Since it runs by default, ``paper_tables.md`` gives the same
comparison in its *eps before polish* column.

Plans each object with the Barrett hand at the paper's settings, seed 0, with
``--rounds`` polish rounds after the local refinement; everything before the polish is the
plan ``benchmarks/paper_tables.py`` records (same seed, same code), so the best epsilon
before the polish is that run's archive's. Then hold-tests (standard protocol) the ten
returned grasps of largest epsilon. Writes ``benchmarks/results/polish.{json,md}``,
with the paper's best epsilon and the ``paper_tables.json`` row's returned grasps and best
epsilon beside.

    python benchmarks/polish.py [--rounds 10] [--objects knot mug ...] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import genusgrasp as gg
from genusgrasp._io import atomic_write_bytes
from paper_tables import PAPER_TABLE_II

RESULTS = Path(__file__).resolve().parent / "results"


def measure(hand, name: str, rounds: int, workers: int, top: int = 10) -> dict:
    obj = gg.load_object(name, progress=False)
    t0 = time.perf_counter()
    grasps = gg.plan(hand, obj, gg.PlanConfig().replace(polish_rounds=rounds), seed=0,
                     progress=False, workers=workers)
    wall = time.perf_counter() - t0
    polish = grasps.history["optimisation"].get("polish", {})
    order = np.argsort(-grasps.epsilon)[:top]
    report = gg.validate(grasps.poses[order], hand, obj, workers=workers, progress=False)
    return {
        "returned": len(grasps),
        "best": float(grasps.epsilon.max()) if len(grasps) else 0.0,
        "wall": wall,
        "distinct": grasps.history["optimisation"]["stable_grasps"],
        "polish": {k: polish.get(k) for k in (
            "rounds", "seconds", "stable_states", "new_grasps", "best_epsilon_before",
            "best_epsilon", "best_epsilon_per_round")},
        "top10_eps": [round(float(e), 4) for e in grasps.epsilon[order]],
        "top10_held": [bool(r["held"]) for r in report["grasps"]],
    }


def markdown(results: dict, rounds: int) -> str:
    tables = RESULTS / "paper_tables.json"
    rows = {}
    if tables.exists():
        rows = {r["object"]: r for r in json.loads(tables.read_text())["records"]
                if r["hand"] == "barrett"}
    lines = [
        "# The hill-climb from the best grasps (Barrett hand, paper settings, seed 0)",
        "",
        f"`plan --polish {rounds}`: after the local refinement, each round perturbs the 8 "
        "best grasps into 128 neighbours (2 mm, 0.03 rad, 0.02 rad a DoF; fingers opened "
        "0.1 rad and closed again) and judges every one, so a duplicate with a larger exact "
        "epsilon replaces its grasp. *Without* is the `paper_tables.json` row (the same "
        "plan up to the polish). The ten returned grasps of largest epsilon were "
        "hold-tested (standard protocol).",
        "",
        "| object | best eps, paper | best eps without | archive best before polish | "
        "best eps with | returned without / with | polish s | top 10 held |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        row = rows.get(name, {})
        paper = PAPER_TABLE_II[name][0][-1] if name in PAPER_TABLE_II else None
        p = r["polish"]
        lines.append(
            f"| {name} | {paper if paper is not None else '-'} | "
            f"{row.get('best_epsilon', float('nan')):.3f} | "
            f"{p['best_epsilon_before']:.3f} | {r['best']:.3f} | "
            f"{(row.get('physics') or {}).get('kept', '-')} / {r['returned']} | "
            f"{p['seconds']:.1f} | {sum(r['top10_held'])} of {len(r['top10_held'])} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--objects", nargs="+",
                        default=["knot", "mug", "six_genus_knot", "baby_teether"])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    hand = gg.load_hand("barrett")
    results = {}
    for name in args.objects:
        results[name] = measure(hand, name, args.rounds, args.workers)
        print(name, json.dumps(results[name]), flush=True)
    atomic_write_bytes(RESULTS / "polish.json",
                       json.dumps({"rounds": args.rounds, "results": results},
                                  indent=1).encode())
    atomic_write_bytes(RESULTS / "polish.md", markdown(results, args.rounds).encode())


if __name__ == "__main__":
    main()
