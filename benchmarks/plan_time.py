"""Whole-plan time of two versions of genusgrasp, run one after the other on one machine.

The grasps-that-hold work (contacts from geometry, auto-grasp, the stability rule, the
physics filter, the refinement and the hill-climb) was to cost at most 1.5x the plan of
the version it started from, commit ``b16a059``. Plan times differ by 2x between our
machines, so both versions are timed on the same machine in the same session: each runs
``benchmarks/paper_tables.py --hold-sample 0`` (paper settings, seed 0, a warm-up plan
first, so compilation is excluded; no hold test after the plan) from its own checkout::

    git worktree add /tmp/before b16a059
    (cd /tmp/before && PYTHONPATH=src python benchmarks/paper_tables.py --hold-sample 0 \\
        --out /tmp/time_before)
    PYTHONPATH=src python benchmarks/paper_tables.py --hold-sample 0 --out /tmp/time_now
    python benchmarks/plan_time.py /tmp/time_before/paper_tables.json \\
        /tmp/time_now/paper_tables.json

This script reads the two runs' ``paper_tables.json`` and writes
``benchmarks/results/plan_time.{json,md}``: per object and hand, each version's
``plan()`` wall time, its stages, its returned grasps, and the ratio. With ``--append``
(two runs of some rows only, e.g. ``--hands five_finger --objects porous_sphere``) the
other rows of the existing ``plan_time.json`` stay; every row carries the date its pair
was timed on, and both versions of a row are always from the same session.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from genusgrasp._io import atomic_write_bytes

RESULTS = Path(__file__).resolve().parent / "results"
LIMIT = 1.5  # the allowed ratio


def _row(rec: dict) -> dict:
    opt = rec.get("optimisation_seconds", 0.0)
    phys = (rec.get("physics") or {}).get("seconds", 0.0)
    return {"plan_s": rec["plan_wall_seconds"], "learning_s": rec.get("learning_seconds", 0.0),
            "optimisation_s": opt, "physics_s": phys,
            "returned": rec.get("stable_grasps", 0)}


def _pair(rec: dict) -> tuple[str, str]:
    return rec["hand"], rec["object"]


def compare(before: dict, now: dict) -> list[dict]:
    old = {_pair(r): r for r in before["records"]}
    rows = []
    for rec in sorted(now["records"], key=_pair):
        if _pair(rec) not in old:
            continue
        a, b = _row(old[_pair(rec)]), _row(rec)
        rows.append({"hand": rec["hand"], "object": rec["object"], "before": a, "now": b,
                     "ratio": b["plan_s"] / a["plan_s"],
                     "date": now.get("meta", {}).get("date", "")})
    return rows


def merged(old_rows: list[dict], new_rows: list[dict], old_date: str) -> list[dict]:
    """``old_rows`` (rows without a date get ``old_date``, their file's) with the pairs of
    ``new_rows`` replaced or added, sorted like :func:`compare`'s."""
    fresh = {_pair(r) for r in new_rows}
    rows = [{**r, "date": r.get("date") or old_date} for r in old_rows
            if _pair(r) not in fresh]
    return sorted(rows + new_rows, key=_pair)


def markdown(rows: list[dict]) -> str:
    dates = sorted({r.get("date", "") for r in rows})
    per_row = len(dates) > 1  # rows timed in different sessions: a date column
    when = (f"one session ({dates[0]})" if len(dates) == 1 else
            "one session per row (its date is in the last column)")
    out = ["# Whole-plan time: this version against the version the grasps-that-hold work "
           "started from", "",
           f"Both versions of a row run on one machine in {when}, paper settings, seed 0, "
           "compiled beforehand, no hold test after the plan. *Before* returned the archive's "
           "stable grasps, judged on pad contacts, without the physics filter; *now* "
           "returns the grasps that pass the physics filter. Seconds; the target is a ratio "
           f"of at most {LIMIT}.", "",
           "| object / hand | plan s: before -> now | ratio | learning s | optimisation s "
           "| physics filter s (now) | returned: before -> now |"
           + (" timed on |" if per_row else ""),
           "|---|---|---|---|---|---|---|" + ("---|" if per_row else "")]
    for r in rows:
        a, b = r["before"], r["now"]
        out.append(f"| {r['object']} / {r['hand']} | {a['plan_s']:.0f} -> {b['plan_s']:.0f} | "
                   f"{r['ratio']:.2f}{'' if r['ratio'] <= LIMIT else ' (over)'} | "
                   f"{a['learning_s']:.0f} -> {b['learning_s']:.0f} | "
                   f"{a['optimisation_s']:.0f} -> {b['optimisation_s']:.0f} | "
                   f"{b['physics_s']:.0f} | {a['returned']} -> {b['returned']} |"
                   + (f" {r.get('date', '')} |" if per_row else ""))
    if rows:
        worst = max(rows, key=lambda r: r["ratio"])
        out += ["", f"Largest ratio: {worst['ratio']:.2f} ({worst['object']} / "
                f"{worst['hand']}); {sum(r['ratio'] <= LIMIT for r in rows)} of {len(rows)} "
                f"rows within {LIMIT}."]
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", help="paper_tables.json of the earlier version")
    parser.add_argument("now", help="paper_tables.json of this version")
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--hands", nargs="+", help="compare these hands only")
    parser.add_argument("--objects", nargs="+", help="compare these objects only")
    parser.add_argument("--append", action="store_true",
                        help="keep the other rows of the existing plan_time.json")
    args = parser.parse_args()
    before, now = (json.loads(Path(p).read_text()) for p in (args.before, args.now))
    rows = [r for r in compare(before, now)
            if (not args.hands or r["hand"] in args.hands)
            and (not args.objects or r["object"] in args.objects)]
    first = lambda d: d.get("meta", {}).get("date", "")  # noqa: E731
    meta = {"date": time.strftime("%Y-%m-%d"), "before_date": first(before),
            "now_date": first(now), "before_meta": before.get("meta", {}),
            "now_meta": now.get("meta", {})}
    out = Path(args.out)
    old_path = out / "plan_time.json"
    if args.append and old_path.is_file():
        old = json.loads(old_path.read_text())
        rows = merged(old["rows"], rows, old.get("meta", {}).get("date", ""))
        meta["earlier"] = old.get("meta", {})
    atomic_write_bytes(out / "plan_time.json",
                       json.dumps({"meta": meta, "rows": rows}, indent=1).encode())
    text = markdown(rows)
    atomic_write_bytes(out / "plan_time.md", text.encode())
    print(text)


if __name__ == "__main__":
    main()
