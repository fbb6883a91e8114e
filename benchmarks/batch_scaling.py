"""Pairs per hour of ``genusgrasp batch`` with 1 and 2 Ray workers, against plain ``plan()``
calls in one process, in the same run; Ray's overhead per task; a projection to clusters.

    python benchmarks/batch_scaling.py [--objects mug knot ...] [--hand barrett]
        [--samples 1000 --rounds 2 --particles 48 --iterations 100] [--out results/]

Each configuration plans the same pairs (the objects with one hand, seed 0). The plain
loop first plans one warm-up pair, so its figure excludes compilation, and runs again after
the Ray runs: the two bracket the machine's drift during the run, and their mean is the
baseline. Each Ray run starts fresh workers, which compile (from JAX's persistent cache
when it holds the shapes), and their compile seconds are reported. Writes
``results/batch_scaling.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import genusgrasp as gg
from genusgrasp import batch

#: The paper-budget plan's seconds per pair on our 2 cores (results/paper_tables.md:
#: 74-146 s for the Barrett hand over the seven objects, learning + swarm + archive +
#: physics filter); the projection uses their mean.
PAPER_PAIR_SECONDS = (74.0, 146.0)
OBJECTS = 5_000


def _plain(pairs, config) -> dict:
    t0 = time.perf_counter()
    times = []
    for pair in pairs:
        t = time.perf_counter()
        hand, obj = gg.load_hand(pair.hand), gg.load_object(pair.object)
        gg.plan(hand, obj, config, seed=pair.seed, progress=False)
        times.append(time.perf_counter() - t)
    wall = time.perf_counter() - t0
    return {"seconds": wall, "pair_seconds": times, "pairs_per_hour": 3600 * len(pairs) / wall}


def _ray(pairs, config, workers: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="genusgrasp-batch-bench-") as out:
        report = batch.run_batch(pairs, out, config, workers=workers, progress=False)
        rows = list(batch.read_index(out).values())
    assert report.failed == 0, report.failures
    return {"seconds": report.seconds, "pairs_per_hour": 3600 * len(pairs) / report.seconds,
            "workers": report.workers,
            "compile_seconds": sum(w["compile_seconds"] for w in report.workers),
            "task_seconds": sum(r["seconds"]["total"] for r in rows),
            "grasps": report.grasps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+",
                    default=["mug", "knot", "valve_wheel", "baby_teether"])
    ap.add_argument("--hand", default="barrett")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--particles", type=int, default=48)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    config = gg.PlanConfig().replace(samples_per_round=args.samples, rounds=args.rounds,
                                     particles=args.particles, iterations=args.iterations)
    pairs = [batch.Pair(o, args.hand) for o in args.objects]
    print(f"{len(pairs)} pairs: {', '.join(args.objects)} x {args.hand}")

    t = time.perf_counter()
    gg.plan(gg.load_hand(args.hand), gg.load_object(pairs[0].object), config, seed=1,
            progress=False)
    warmup = time.perf_counter() - t
    print(f"warm-up plan (compiles every stage): {warmup:.1f} s")
    before = _plain(pairs, config)
    print(f"plain plan() loop: {before['seconds']:.1f} s, {before['pairs_per_hour']:.0f} "
          "pairs/h")
    runs = {}
    for workers in (1, 2):
        runs[workers] = r = _ray(pairs, config, workers)
        print(f"Ray, {workers} worker(s): {r['seconds']:.1f} s, {r['pairs_per_hour']:.0f} "
              f"pairs/h, compile {r['compile_seconds']:.1f} s in all")
    after = _plain(pairs, config)
    print(f"plain plan() loop again: {after['seconds']:.1f} s")
    seconds = (before["seconds"] + after["seconds"]) / 2
    plain = {"seconds": seconds, "pairs_per_hour": 3600 * len(pairs) / seconds,
             "before": before, "after": after}
    # Ray's cost per task: one worker's wall time beyond its tasks' own time, per pair
    one = runs[1]
    overhead = (one["seconds"] - one["task_seconds"]) / len(pairs)
    # what the task itself costs beyond plain plan(): loading the hand once, compiling
    plan_extra = (one["task_seconds"] - one["compile_seconds"] - plain["seconds"]) / len(pairs)
    speedup = runs[2]["pairs_per_hour"] / one["pairs_per_hour"]
    per_pair = sum(PAPER_PAIR_SECONDS) / 2
    machine_rate = 3600 / per_pair * min(speedup, 2.0)  # pairs per hour on one machine
    projection = {m: OBJECTS / (m * machine_rate) for m in (1, 10, 100)}
    result = {
        "meta": {"date": time.strftime("%Y-%m-%d"), "machine": platform.processor() or
                 platform.machine(), "cpus": os.cpu_count(), "versions":
                 gg.grasps.package_versions() | {"ray": __import__("ray").__version__},
                 "config": {"samples": args.samples, "rounds": args.rounds,
                            "particles": args.particles, "iterations": args.iterations},
                 "objects": args.objects, "hand": args.hand},
        "warmup_seconds": warmup, "plain": plain, "ray": {str(k): v for k, v in runs.items()},
        "ray_overhead_seconds_per_task": overhead,
        "task_extra_seconds_per_pair": plan_extra,
        "two_worker_speedup": speedup,
        "projection": {"paper_pair_seconds": per_pair, "objects": OBJECTS,
                       "pairs_per_hour_per_machine": machine_rate,
                       "hours": {str(k): v for k, v in projection.items()}},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "batch_scaling.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# genusgrasp batch: pairs per hour",
        "",
        f"{len(pairs)} pairs ({', '.join(args.objects)} x {args.hand}), {args.samples} samples"
        f" x {args.rounds} rounds, {args.particles} particles x {args.iterations} iterations;"
        f" {os.cpu_count()} CPUs, {result['meta']['date']}.",
        "",
        "| run | seconds | pairs / hour | compile s (all workers) |",
        "|---|---|---|---|",
        f"| plain `plan()` loop, warm (mean of {before['seconds']:.1f} before and "
        f"{after['seconds']:.1f} after the Ray runs) | {plain['seconds']:.1f} | "
        f"{plain['pairs_per_hour']:.0f} | 0 (warm-up plan before) |",
    ]
    for k, r in runs.items():
        lines.append(f"| Ray, {k} worker{'s' if k > 1 else ''} | {r['seconds']:.1f} | "
                     f"{r['pairs_per_hour']:.0f} | {r['compile_seconds']:.1f} |")
    lines += [
        "",
        f"Ray's own cost per task (one worker's wall time beyond its tasks' time): "
        f"{overhead:.2f} s; a task's time beyond a warm plain `plan()`, compile excluded: "
        f"{plan_extra:.2f} s; two workers against one: {speedup:.2f}x.",
        "",
        f"Projection for {OBJECTS:,} objects at the paper's budget ({per_pair:.0f} s a pair on "
        f"2 cores, {machine_rate:.0f} pairs an hour a machine): "
        + ", ".join(f"{m} machine{'s' if m > 1 else ''} {h:.1f} h"
                    for m, h in projection.items()) + ".",
    ]
    (out / "batch_scaling.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
