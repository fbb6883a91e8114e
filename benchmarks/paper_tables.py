"""The paper's Tables I and II, reproduced side by side with its published numbers.

For each built-in object and hand, at the paper's settings (5,000 samples x 4 learning
rounds, 200 particles x 500 iterations), this runs :func:`genusgrasp.plan` and reports

* Table I: triangles, genus, seconds per learning round and in total, collision-free
  support vectors;
* Table II: best epsilon at iterations 100..500, optimisation seconds, stable grasps,
  average epsilon;
* the MuJoCo hold-test success rate of a seeded random sample of the stable grasps, and
  the nearest-grasp query latency (median over single queries);

each next to the paper's number (the paper's figures are for the Barrett hand; its
machine: one thread of a 3.4 GHz Core i7). Results go to
``benchmarks/results/paper_tables.{md,json}`` (rewritten atomically after every run, so
an interrupted run keeps what it finished) and one convergence PNG per object.

    python benchmarks/paper_tables.py                     # everything (hours on 2 cores)
    python benchmarks/paper_tables.py --hands barrett --objects mug knot
    python benchmarks/paper_tables.py --quick             # small budget, minutes
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import genusgrasp as gg
from genusgrasp._io import atomic_path, atomic_write_bytes
from genusgrasp.grasps import package_versions

RESULTS = Path(__file__).resolve().parent / "results"

# The paper's Table I and Table II (Barrett hand).
PAPER_TABLE_I = {
    # name: (triangles, genus, [round 1..4 seconds], total seconds, free support vectors)
    "mug": (1746, 1, [9.4, 40.2, 127.3, 279.3], 456.2, 3198),
    "valve_wheel": (2388, 5, [11.4, 42.1, 126.6, 284.5], 464.6, 2983),
    "knot": (7696, 3, [11.5, 44.3, 128.1, 290.0], 474.0, 3039),
    "six_genus_knot": (2420, 6, [11.1, 42.6, 124.8, 281.0], 459.5, 2996),
    "olympic_logo": (2880, 9, [12.2, 45.09, 135.81, 308.3], 501.4, 3191),
    "baby_teether": (6956, 12, [11.3, 42.9, 127.1, 287.0], 468.3, 3023),
    "porous_sphere": (11516, 21, [16.6, 59.7, 174.2, 402.9], 653.4, 4400),
}
PAPER_TABLE_II = {
    # name: ([best epsilon at 100..500], seconds, stable grasps, average epsilon)
    "mug": ([0.155, 0.304, 0.304, 0.311, 0.311], 740.8, 419, 0.102),
    "valve_wheel": ([0.032, 0.033, 0.033, 0.108, 0.108], 792.3, 374, 0.014),
    "knot": ([0.114, 0.127, 0.16, 0.16, 0.2], 899.1, 339, 0.08),
    "six_genus_knot": ([0.078, 0.164, 0.213, 0.267, 0.389], 780.6, 281, 0.05),
    "olympic_logo": ([0.022, 0.025, 0.032, 0.032, 0.032], 917.7, 95, 0.006),
    "baby_teether": ([0.104, 0.164, 0.181, 0.299, 0.299], 909.5, 484, 0.082),
    "porous_sphere": ([0.191, 0.2, 0.2, 0.216, 0.216], 1017.3, 383, 0.071),
}
PAPER_QUERY_MS = 20.0


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }


def query_latency_ms(grasps, repeats: int = 500, seed: int = 0) -> float | None:
    """Median latency of single nearest-grasp queries (after one warm-up)."""
    if len(grasps) == 0:
        return None
    rng = np.random.default_rng(seed)
    lo, hi = grasps.poses.min(0), grasps.poses.max(0)
    queries = rng.uniform(lo, hi, size=(repeats, grasps.poses.shape[1]))
    grasps.nearest(queries[0])
    times = []
    for q in queries:
        t0 = time.perf_counter()
        grasps.nearest(q)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def run_one(hand_name: str, object_name: str, config, args) -> dict:
    hand = gg.load_hand(hand_name)
    obj = gg.load_object(object_name)
    warmup = None
    if not args.cold:
        # compile every jitted stage at the run's shapes first (a short plan: one learning
        # round, one swarm chunk); the timed plan then measures the algorithm, not XLA
        t0 = time.perf_counter()
        gg.plan(hand, obj, config.replace(rounds=1, iterations=config.search.sync_every),
                seed=args.seed + 1, progress=False)
        warmup = time.perf_counter() - t0
    t0 = time.perf_counter()
    grasps = gg.plan(hand, obj, config, seed=args.seed, progress=not args.quiet,
                     workers=args.workers)
    wall = time.perf_counter() - t0
    learning = grasps.history.get("learning", [])
    opt = grasps.history.get("optimisation", {})
    record = {
        "object": object_name,
        "hand": hand_name,
        "triangles": int(len(obj.mesh.faces)),
        "genus": int(obj.genus),
        "learning_round_seconds": [float(r["seconds"]) for r in learning],
        "learning_seconds": float(sum(r["seconds"] for r in learning)),
        "support_vectors": int(learning[-1]["support_vectors"]) if learning else 0,
        "free_support_vectors": int(learning[-1]["free_support_vectors"]) if learning else 0,
        "validation_accuracy": float(learning[-1]["accuracy"]) if learning else None,
        "best_epsilon_at": dict(zip([str(i) for i in opt.get("iterations", [])],
                                    opt.get("best_epsilon", []), strict=False)),
        "best_epsilon_trace": opt.get("best_epsilon_trace", []),
        "closure_iteration": opt.get("closure_iteration"),
        "leader_epsilon_trace": opt.get("leader_epsilon_trace", []),
        "optimisation_seconds": float(opt.get("seconds", 0.0)),
        "archive_seconds": float(opt.get("archive_seconds", 0.0)),
        "refine": opt.get("refine"),
        "polish": opt.get("polish"),
        "warmup_seconds": warmup,
        "plan_config": dataclasses.asdict(config),
        "stable_states": int(opt.get("stable_states", 0)),
        "distinct_stable_grasps": int(opt.get("stable_grasps", 0)),
        "physics": grasps.history.get("physics"),
        "stable_grasps": int(len(grasps)),
        "best_epsilon": float(grasps.epsilon.max()) if len(grasps) else 0.0,
        "average_epsilon": float(np.mean(grasps.epsilon)) if len(grasps) else 0.0,
        "plan_wall_seconds": wall,
        "message": grasps.message,
        "query_median_ms": query_latency_ms(grasps),
    }
    if len(grasps) and args.hold_sample != 0:
        rng = np.random.default_rng(args.seed)
        n = len(grasps) if args.hold_sample < 0 else min(args.hold_sample, len(grasps))
        idx = np.sort(rng.choice(len(grasps), n, replace=False))
        report = gg.validate(grasps, hand, obj, indices=idx, workers=args.workers,
                             progress=not args.quiet)
        record["hold_test"] = report["summary"]
    else:
        record["hold_test"] = None
    out = RESULTS / "grasps" / f"{object_name}_{hand_name}.npz"
    grasps.save(out)
    record["grasp_file"] = str(out.relative_to(RESULTS.parent.parent))
    return record


def _fmt(x, spec=".3g") -> str:
    if x is None:
        return "-"
    return format(x, spec)


def _closure(record: dict) -> str:
    if "closure_iteration" not in record:
        return "-"
    at = record["closure_iteration"]
    return "never" if at is None else str(at)


def _refit_note(records: list[dict]) -> list[str]:
    """A paragraph naming the rows whose SVC refit differs, when ``--append`` mixed runs
    from before and after ``CSpaceConfig.svm_refit`` (a record without it refit on all)."""
    refit = {}
    for r in records:
        mode = r.get("plan_config", {}).get("cspace", {}).get("svm_refit", "all")
        refit.setdefault(mode, []).append(f"{r['object']} / {r['hand']}")
    if len(refit) < 2:
        return []
    parts = [f"`svm_refit={mode!r}` for {', '.join(rows)}" for mode, rows in refit.items()]
    return ["Rows from different runs (`--append`), whose learning stage differs: "
            + "; ".join(parts) + ". `'support'` refits each later round on the previous "
            "support vectors and the new samples, `'all'` (the paper's) on every sample.", ""]


def _run_of(meta: dict) -> dict:
    """A record's ``run``: the date and platform of the run in ``meta``."""
    return {"date": meta["date"], "platform": meta["machine"]["platform"]}


def _runs_note(records: list[dict], meta: dict) -> list[str]:
    """A paragraph naming each run's rows, when ``--append`` mixed runs on different
    machines or days: their times compare only within a run (a record without ``run``
    is from the run of ``meta``, the file it was read from)."""
    here = _run_of(meta)
    runs: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        run = r.get("run", here)
        runs.setdefault((run["date"], run["platform"]), []).append(r)
    if len(runs) < 2:
        return []
    parts = []
    for (date, where), rows in runs.items():
        pairs = sorted({x["hand"] for x in rows})
        parts.append(f"the {', '.join(pairs)} rows ({len(rows)}) on {date}, {where}")
    return ["Rows from different runs (`--append`): " + "; ".join(parts) + ". The machines "
            "differ in speed, so compare times only between rows of one run.", ""]


def _refilter_note(records: list[dict]) -> list[str]:
    """A paragraph naming the rows whose grasp files ``--refilter`` re-filtered: their
    returned, held and epsilon figures are of today's filter, the rest of the row (and the
    plan and physics seconds) of the run that planned them."""
    rows = [r for r in records if (r.get("physics") or {}).get("refiltered_from") is not None]
    if not rows:
        return []
    pulls = sorted({r["physics"].get("pull_seconds") for r in rows} - {None})
    return [f"{len(rows)} rows were re-filtered (`--refilter`) with quick pulls of "
            f"{', '.join(f'{s:g}' for s in pulls)} s: their returned, held and epsilon figures "
            "are what `plan()` returns from the same search with that filter; their stable "
            "states, distinct grasps and all times are of the run that planned them.", ""]


def write_markdown(records: list[dict], meta: dict) -> str:
    lines = [
        "# The paper's Tables I and II, side by side",
        "",
        f"Run on {meta['date']} on {meta['machine']['cores']} cores "
        f"({meta['machine']['processor']}, {meta['machine']['platform']}); settings: "
        f"{meta['config']['samples_per_round']} samples x {meta['config']['rounds']} rounds, "
        f"{meta['config']['particles']} particles x {meta['config']['iterations']} "
        "iterations, seed "
        f"{meta['seed']}. Paper: GraspIt on one thread of a 3.4 GHz Core i7, Barrett hand. "
        "Each cell is *ours / paper's*; speed-ups are paper seconds over ours. "
        + ("Times are measured after a short warm-up plan that JIT-compiled every stage at "
           "the run's shapes (its wall time is `warmup_seconds` in the JSON; the paper's "
           "GraspIt is compiled ahead of time)." if meta.get("warm", True) else
           "Times include JIT compilation (--cold)."),
        "",
        *_refit_note(records),
        *_runs_note(records, meta),
        *_refilter_note(records),
        "## Table I: configuration-space learning",
        "",
        "| object | hand | tris | genus | s per round (ours) | s per round (paper) | "
        "total s | speed-up | free SVs | val. accuracy |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        p = PAPER_TABLE_I.get(r["object"])
        ours = ", ".join(f"{s:.1f}" for s in r["learning_round_seconds"])
        lines.append(
            f"| {r['object']} | {r['hand']} | {r['triangles']} / {p[0]} | {r['genus']} / "
            f"{p[1]}{'+' if r['object'] == 'porous_sphere' else ''} | {ours} | "
            f"{', '.join(str(s) for s in p[2])} | {r['learning_seconds']:.1f} / {p[3]} | "
            f"{p[3] / max(r['learning_seconds'], 1e-9):.1f}x | {r['free_support_vectors']} / "
            f"{p[4]} | {_fmt(r['validation_accuracy'])} |")
    lines += [
        "",
        "## Table II: optimisation",
        "",
        "Stable states are the paper's count (every stable state the search met, duplicates "
        "included); distinct ones are de-duplicated; returned ones also passed the physics filter"
        " (squeezed and settled without losing a finger, or only one of four or more, then six "
        "quick 1 s pulls); held ones then held all six 2 s pulls of the hold test (standard "
        "protocol). Epsilons are on the contacts where the hand's geometry really touches. "
        "*Closure at* is the first iteration (checked every sync) at which the swarm's best "
        "particle is in force closure by the energy's own estimate. *Refined* is how many of "
        "the distinct grasps the local refinement after the swarm added, *polished* how many "
        "the hill-climb from the best grasps added after it, and *eps before polish* the best "
        "epsilon the hill-climb started from (their times are in *opt. s*; the best eps "
        "@100..500 are the swarm's).",
        "",
        "| object | hand | best eps @100 | @200 | @300 | @400 | @500 | opt. s | speed-up | "
        "closure at | stable states | distinct | refined | polished | returned | held | "
        "eps before polish | best eps | avg eps | query ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        p = PAPER_TABLE_II.get(r["object"])
        cells = []
        for k, it in enumerate(("100", "200", "300", "400", "500")):
            cells.append(f"{_fmt(r['best_epsilon_at'].get(it))} / {p[0][k]}")
        hold, polish = r.get("hold_test"), r.get("polish") or {}
        hold_cell = (f"{hold['held']} ({hold['success_rate'] * 100:.0f} %)" if hold else "-")
        lines.append(
            f"| {r['object']} | {r['hand']} | " + " | ".join(cells)
            + f" | {r['optimisation_seconds']:.1f} / {p[1]} | "
            f"{p[1] / max(r['optimisation_seconds'], 1e-9):.1f}x | "
            f"{_closure(r)} | {r.get('stable_states', '-')} / {p[2]} | "
            f"{r.get('distinct_stable_grasps', '-')} | "
            f"{_fmt((r.get('refine') or {}).get('new_grasps'), 'd')} | "
            f"{_fmt(polish.get('new_grasps'), 'd')} | "
            f"{r['stable_grasps']} | {hold_cell} | "
            f"{_fmt(polish.get('best_epsilon_before'))} | {_fmt(r.get('best_epsilon'))} / "
            f"{max(p[0])} | {r['average_epsilon']:.3f} / {p[3]} | "
            f"{_fmt(r['query_median_ms'])} / {PAPER_QUERY_MS} |")
    lines += [
        "",
        "## Throughput: held grasps per second of the whole plan",
        "",
        "Wall seconds of `plan()` (learning, swarm, archive, local refinement, hill-climb, "
        "physics filter; compiled beforehand) and the grasps of it that held the full hold test, "
        "per second.",
        "",
        "| object | hand | plan s | learning s | swarm s | archive s | refine s | polish s "
        "| physics s | returned | held | held per s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        hold = r.get("hold_test") or {}
        wall = r.get("plan_wall_seconds")
        held = hold.get("held")
        phys = (r.get("physics") or {}).get("seconds")
        refine = (r.get("refine") or {}).get("seconds")
        polish = (r.get("polish") or {}).get("seconds")
        swarm = (r["optimisation_seconds"] - r.get("archive_seconds", 0.0) - (refine or 0.0)
                 - (polish or 0.0))
        rate = held / wall if wall and held is not None else None
        lines.append(
            f"| {r['object']} | {r['hand']} | {_fmt(wall, '.1f')} | "
            f"{r['learning_seconds']:.1f} | {swarm:.1f} | "
            f"{_fmt(r.get('archive_seconds'), '.1f')} | {_fmt(refine, '.1f')} | "
            f"{_fmt(polish, '.1f')} | {_fmt(phys, '.1f')} | {r['stable_grasps']} | "
            f"{_fmt(held, 'd')} | "
            f"{_fmt(rate, '.2f')} |")
    short = [r for r in records if r["hand"] == "barrett" and (
        r.get("stable_states", 0) < PAPER_TABLE_II[r["object"]][2]
        or r["average_epsilon"] < PAPER_TABLE_II[r["object"]][3]
        or r["learning_seconds"] > PAPER_TABLE_I[r["object"]][3] / 10
        or r["optimisation_seconds"] > PAPER_TABLE_II[r["object"]][1] / 10)]
    lines += ["", "## Where we fall short of the paper (Barrett hand)", ""]
    if not short:
        lines.append("Nowhere: for every object run with the Barrett hand, the stable-state "
                     "count and the average epsilon are at least the paper's, and learning "
                     "and optimisation take at most a tenth of its time.")
    for r in short:
        pI, pII = PAPER_TABLE_I[r["object"]], PAPER_TABLE_II[r["object"]]
        why = []
        if r.get("stable_states", 0) < pII[2]:
            why.append(f"{r.get('stable_states', 0)} stable states < {pII[2]}")
        if r["average_epsilon"] < pII[3]:
            why.append(f"average epsilon {r['average_epsilon']:.3f} < {pII[3]}")
        if r["learning_seconds"] > pI[3] / 10:
            why.append(f"learning {r['learning_seconds']:.0f} s > {pI[3] / 10:.0f} s")
        if r["optimisation_seconds"] > pII[1] / 10:
            why.append(f"optimisation {r['optimisation_seconds']:.0f} s > "
                       f"{pII[1] / 10:.0f} s")
        lines.append(f"- {r['object']}: " + "; ".join(why) + ".")
    lines.append("")
    return "\n".join(lines)


def plot_convergence(records: list[dict], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name in sorted({r["object"] for r in records}):
        fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
        for r in (r for r in records if r["object"] == name):
            trace = r.get("best_epsilon_trace") or []
            if trace:
                its, eps = zip(*trace, strict=True)
                ax.step(its, eps, where="post", label=f"ours, {r['hand']}")
            else:
                its = [int(k) for k in r["best_epsilon_at"]]
                ax.plot(its, list(r["best_epsilon_at"].values()), "o-",
                        label=f"ours, {r['hand']}")
        ax.plot([100, 200, 300, 400, 500], PAPER_TABLE_II[name][0], "k--", marker="s",
                label="paper (Barrett)")
        ax.set_xlabel("iteration")
        ax.set_ylabel("best epsilon")
        ax.set_title(name)
        ax.legend(fontsize=7)
        fig.tight_layout()
        with atomic_path(out_dir / f"convergence_{name}.png") as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)


def refilter(json_path: Path, out_dir: Path, workers: int, quiet: bool) -> None:
    """Apply today's physics filter of ``plan()`` to the grasp files of a finished run.

    The filter is ``plan()``'s last stage and deterministic, so the grasps that pass it,
    out of a file written by an earlier filter that it refines (every grasp in the file
    settled), are exactly what ``plan()`` returns now from the same search. Each file is
    rewritten to them, and its record's returned, held and epsilon figures are updated.
    """
    from genusgrasp.physics import filter_config

    data = json.loads(json_path.read_text())
    for rec in data["records"]:
        path = RESULTS.parent.parent / rec["grasp_file"]
        if not path.is_file():
            continue
        grasps = gg.load_grasps(path)
        hand, obj = gg.load_hand(rec["hand"]), gg.load_object(rec["object"])
        before = len(grasps)
        if before:
            # a GraspSet's recorded contacts give each grasp's fingers (physics.settle_fingers)
            report = gg.validate(grasps, hand, obj, config=filter_config(), workers=workers,
                                 progress=not quiet)
            keep = np.flatnonzero([bool(r["held"]) for r in report["grasps"]])
            physics = {**(rec.get("physics") or {}), "kept": int(len(keep)),
                       "pull_seconds": filter_config().pull_time,
                       "refiltered_from": before}
            grasps = grasps.select(keep).replace(
                history={**grasps.history, "physics": physics})
            grasps.save(path)
            rec["physics"] = physics
        rec["stable_grasps"] = int(len(grasps))
        rec["best_epsilon"] = float(grasps.epsilon.max()) if len(grasps) else 0.0
        rec["average_epsilon"] = float(np.mean(grasps.epsilon)) if len(grasps) else 0.0
        rec["hold_test"] = (gg.validate(grasps, hand, obj, workers=workers,
                                        progress=not quiet)["summary"] if len(grasps) else None)
        print(f"{rec['object']} / {rec['hand']}: {before} -> {len(grasps)} grasps, hold "
              f"{rec['hold_test']['success_rate'] if rec['hold_test'] else '-'}", flush=True)
    atomic_write_bytes(json_path, json.dumps(data, indent=2).encode())
    atomic_write_bytes(out_dir / "paper_tables.md",
                       write_markdown(data["records"], data["meta"]).encode())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=list(gg.BUILTIN_OBJECTS))
    parser.add_argument("--hands", nargs="+", default=["barrett", "five_finger"])
    parser.add_argument("--quick", action="store_true",
                        help="small budget (1000 samples x 2 rounds, 48 particles x 100 its)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hold-sample", type=int, default=-1,
                        help="hold-test this many returned grasps per run (-1: all, 0: none)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(RESULTS), help="results folder")
    parser.add_argument("--append", action="store_true",
                        help="keep the records of other object/hand pairs already in the JSON")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--cold", action="store_true",
                        help="no warm-up plan: the timed run includes JIT compilation")
    parser.add_argument("--refilter", action="store_true",
                        help="no planning: apply today's physics filter to the grasp files "
                             "of the last run and update its tables")
    args = parser.parse_args()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.refilter:
        refilter(out_dir / "paper_tables.json", out_dir, args.workers, args.quiet)
        return
    config = gg.demo_config() if args.quick else gg.PlanConfig()
    json_path = out_dir / "paper_tables.json"
    records: list[dict] = []
    if args.append and json_path.is_file():
        old = json.loads(json_path.read_text())
        records = old["records"]
        for r in records:  # rows written before rows carried their run: the file's run
            r.setdefault("run", _run_of(old["meta"]))
    meta = {
        "date": datetime.date.today().isoformat(),
        "machine": machine(),
        "versions": package_versions(),
        "seed": args.seed,
        "warm": not args.cold,
        "config": {"samples_per_round": config.cspace.samples_per_round,
                   "rounds": config.cspace.rounds, "particles": config.search.particles,
                   "iterations": config.search.iterations},
        "quick": args.quick,
    }
    for hand in args.hands:
        for name in args.objects:
            print(f"== {name} / {hand}", flush=True)
            rec = run_one(hand, name, config, args)
            rec["run"] = _run_of(meta)
            records = [r for r in records if (r["object"], r["hand"]) != (name, hand)]
            records.append(rec)
            order = {n: i for i, n in enumerate(gg.BUILTIN_OBJECTS)}
            records.sort(key=lambda r: (r["hand"] != "barrett", r["hand"],
                                        order.get(r["object"], 99)))
            atomic_write_bytes(json_path, json.dumps({"meta": meta, "records": records},
                                                     indent=2).encode())
            atomic_write_bytes(out_dir / "paper_tables.md",
                               write_markdown(records, meta).encode())
            plot_convergence(records, out_dir)
            print(f"   {rec['stable_grasps']} stable grasps, learning "
                  f"{rec['learning_seconds']:.1f} s, optimisation "
                  f"{rec['optimisation_seconds']:.1f} s, hold "
                  f"{rec['hold_test']['success_rate'] if rec['hold_test'] else '-'}",
                  flush=True)


if __name__ == "__main__":
    main()
