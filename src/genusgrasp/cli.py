"""The ``genusgrasp`` command.

Every sub-command reports bad input as one line on stderr and exits with status 2;
nothing prints a traceback for a user error (``errors.UserError``, a file that cannot be
read or written, running out of memory). Anything else is a bug and keeps its traceback.
Output paths and numeric flags are checked before any work starts, so a typo never costs a
run. Ctrl-C prints one line and exits with status 130; a file being written is left as it
was. Heavy modules are imported inside the sub-commands, so ``genusgrasp objects`` and
``--help`` answer at once.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from genusgrasp.errors import UserError

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
#: Seconds the main thread has to unwind after Ctrl-C before the process is ended for it
#: (it may be inside a long native call, an XLA compilation, that Python cannot interrupt).
INTERRUPT_GRACE_S = 1.0

_command = "genusgrasp"  # the running command's name, for the interrupt message
_told = threading.Lock()  # taken by whoever prints the interrupt message
MAX_IMAGE_SIDE = 8192  # pixels


class CommandError(UserError):
    """A user error of the command line: printed as one line, exit status 2."""


def _check_out(path: str, suffixes: tuple[str, ...], flag: str = "--out") -> Path:
    """The output file ``path``, checked before any work: a file name (not a folder, no
    trailing slash) with one of ``suffixes``, in an existing, writable folder."""
    if path.endswith(("/", "\\")):
        raise CommandError(f"{flag} {path!r} ends with a slash; give a file name ending in "
                           f"{' or '.join(suffixes)}")
    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise CommandError(f"{flag} {path!r} must end in {' or '.join(suffixes)}")
    if out.is_dir():
        raise CommandError(f"{flag} {path!r} is a folder; give a file name inside it")
    _check_folder(out.parent if str(out.parent) else Path("."), flag, path)
    if out.exists() and not os.access(out.resolve(), os.W_OK):
        raise CommandError(f"{flag} {path!r} exists and is not writable")
    return out


def _check_folder(folder: Path, flag: str, given: str) -> None:
    if not folder.exists():
        raise CommandError(f"{flag} {given!r}: the folder {str(folder)!r} does not exist; "
                           "create it first")
    if not folder.is_dir():
        raise CommandError(f"{flag} {given!r}: {str(folder)!r} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CommandError(f"{flag} {given!r}: the folder {str(folder)!r} is not writable")


def _check_out_folder(given: str, flag: str, what: str) -> Path:
    """The output folder ``given``, checked before any work: a folder that is writable,
    or one that does not exist yet in a writable folder (it is created later)."""
    out = Path(given)
    if out.exists() and not out.is_dir():
        raise CommandError(f"{flag} {given!r} is a file; give a folder for {what}")
    if out.exists():
        _check_folder(out, flag, given)
    else:
        _check_folder(out.parent if str(out.parent) else Path("."), flag, given)
    return out


def _check_positive(args, *flags: str, maximum: int | None = None) -> None:
    """Integer flags that must be >= 1 (and <= ``maximum``), checked before any work."""
    for flag in flags:
        value = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if value is None:
            continue
        if value < 1:
            raise CommandError(f"{flag} must be at least 1, got {value}")
        if maximum is not None and value > maximum:
            raise CommandError(f"{flag} must be at most {maximum}, got {value}")


def _print_table(rows: list[dict], columns: list[tuple[str, str]]) -> None:
    """Print ``rows`` as an aligned text table with the given (key, header) columns."""
    cells = [[h for _, h in columns]]
    for row in rows:
        cells.append([_fmt(row.get(k)) for k, _ in columns])
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    for j, r in enumerate(cells):
        print("  ".join(c.rjust(w) if j and _numeric(c) else c.ljust(w)
                        for c, w in zip(r, widths, strict=True)).rstrip())
        if j == 0:
            print("  ".join("-" * w for w in widths))


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------- listings


def cmd_objects(args) -> int:
    from genusgrasp.objects import list_objects

    rows = list_objects()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        _print_table(rows, [("name", "object"), ("genus", "genus"),
                            ("triangles", "triangles"), ("extent_m", "extent (m)")])
    return 0


def cmd_hands(args) -> int:
    from genusgrasp.hands import BUILTIN_HANDS, describe_hand, load_hand

    names = args.hand or None
    rows = [describe_hand(load_hand(h)) for h in (names or BUILTIN_HANDS)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if not names:
        _print_table(rows, [("name", "hand"), ("dofs", "DoFs"), ("pads", "pads"),
                            ("primitives", "primitives"), ("size_m", "size (m)")])
        return 0
    for row in rows:
        print(f"{row['name']} ({row['path']}): {row['dofs']} DoFs, {row['pads']} pads, "
              f"{row['primitives']} collision primitives, {len(row['fingers'])} fingers, "
              f"grasps use >= {row['min_fingers']}")
        print(f"  palm: {row['palm']['body']}; {len(row['palm']['pads'])} pads")
        for f in row["fingers"]:
            print(f"  finger {f['index']}: {', '.join(f['bodies'])}; {len(f['pads'])} pads")
        signs = {1: "closes up", -1: "closes down", 0: "-"}
        _print_table([{"dof": d["name"], "range": f"{d['lower']:.3g}..{d['upper']:.3g}",
                       "closing": signs[d["closing"]], "finger": d["finger"]}
                      for d in row["dof"]],
                     [("dof", "DoF"), ("range", "range"), ("closing", "closing"),
                      ("finger", "finger")])
        print("  closing groups: " + "; ".join(" + ".join(g) for g in row["closing_groups"]))
        for note in row["notes"]:
            print(f"  note: {note}")
    return 0


def cmd_pads(args) -> int:
    from genusgrasp.pads import write_padded_hand

    out = _check_out(args.out, (".xml",))
    if Path(args.hand).exists() and out.resolve() == Path(args.hand).resolve():
        raise CommandError("--out is the input file; write the padded copy elsewhere")
    path, layout = write_padded_hand(args.hand, out, spacing=args.spacing,
                                     palm_spacing=args.palm_spacing)
    bodies = {}
    for b in layout.body:
        bodies[b] = bodies.get(b, 0) + 1
    if args.json:
        print(json.dumps({"out": str(path), "pads": len(layout.name), "per_body": bodies,
                          "palm_normal": layout.palm_normal.round(6).tolist(),
                          "closing": layout.closing}, indent=2))
        return 0
    print(f"wrote {path}: {len(layout.name)} pads on {len(bodies)} bodies, palm normal "
          f"{np.round(layout.palm_normal, 3).tolist()} (palm body frame)")
    print(f"check it with `genusgrasp hands {path}` and `genusgrasp render-hand {path} "
          "--out hand.png`")
    return 0


# --------------------------------------------------------------------------- planning


def _load_pair(object_ref: str, hand_ref: str, scale: float | None, *, repair: bool = False,
               resolution: float | None = None, progress: bool = True):
    from genusgrasp.hands import load_hand
    from genusgrasp.objects import load_object

    return load_hand(hand_ref), load_object(object_ref, scale=scale, repair=repair,
                                            resolution=resolution, progress=progress)


def print_summary(grasps) -> None:
    """Print the Table I and Table II figures of a run."""
    hist = grasps.history
    print(f"\n{grasps.hand_name} hand on {grasps.object_name}: "
          f"{len(grasps)} stable grasps")
    learning = hist.get("learning", [])
    if learning:
        print("\nConfiguration-space learning (paper's Table I)")
        _print_table(learning, [("round", "round"), ("samples", "samples"),
                                ("seconds", "seconds"), ("support_vectors", "SVs"),
                                ("free_support_vectors", "free SVs"),
                                ("accuracy", "val. accuracy")])
    opt = hist.get("optimisation", {})
    if opt:
        print("\nParticle swarm (paper's Table II)")
        rows = [{"iteration": it, "best_epsilon": be}
                for it, be in zip(opt.get("iterations", []), opt.get("best_epsilon", []),
                                  strict=False)]
        _print_table(rows, [("iteration", "iteration"), ("best_epsilon", "best epsilon")])
        print(f"optimisation seconds: {_fmt(opt.get('seconds'))}   "
              f"stable states: {_fmt(opt.get('stable_states'))}   "
              f"distinct stable grasps: {opt.get('stable_grasps', len(grasps))}   "
              f"average epsilon: {_fmt(opt.get('average_epsilon'))}")
        if "closure_iteration" in opt:
            at = opt["closure_iteration"]
            print("swarm's best particle in force closure "
                  + ("never" if at is None else f"from iteration {at}"))
    phys = hist.get("physics")
    if phys:
        test = ("held all six pulls" if phys.get("hold_test") else
                "settled in the squeeze and held six quick pulls")
        print(f"physics ({phys.get('protocol')} protocol): {phys.get('kept')} of "
              f"{phys.get('candidates')} {test} ({_fmt(phys.get('seconds'))} s)")
    if grasps.message:
        print(f"\nnote: {grasps.message}")


def _plan_config(args):
    from genusgrasp.planner import PlanConfig

    overrides = {}
    for flag, field in (("samples", "samples_per_round"), ("rounds", "rounds"),
                        ("particles", "particles"), ("iterations", "iterations"),
                        ("refine", "refine_rounds"), ("polish", "polish_rounds")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides[field] = value
    return PlanConfig().replace(**overrides)


def _check_plan_flags(args) -> None:
    _check_positive(args, "--samples", "--rounds", "--particles", "--workers")
    if getattr(args, "samples", None) is not None and args.samples < 2:
        raise CommandError(f"--samples must be at least 2, got {args.samples}")
    if getattr(args, "iterations", None) is not None and args.iterations < 0:
        raise CommandError(f"--iterations must be >= 0, got {args.iterations}")
    for flag in ("refine", "polish"):
        value = getattr(args, flag, None)
        if value is not None and value < 0:
            raise CommandError(f"--{flag} must be >= 0, got {value}")
    for flag in ("scale", "resolution"):
        value = getattr(args, flag, None)
        if value is not None and not (np.isfinite(value) and value > 0):
            raise CommandError(f"--{flag} must be a positive number, got {value}")


def _reach_check(hand, obj, config) -> None:
    from genusgrasp.planner import reach_message

    message = reach_message(hand, obj, config.search)
    if message:
        raise CommandError(message)


def cmd_plan(args) -> int:
    from genusgrasp.planner import plan

    _check_plan_flags(args)
    out = _check_out(args.out, (".npz",))
    config = _plan_config(args)
    hand, obj = _load_pair(args.object, args.hand, args.scale, repair=args.repair,
                           resolution=args.resolution, progress=not args.quiet)
    _reach_check(hand, obj, config)
    grasps = plan(hand, obj, config, seed=args.seed, progress=not args.quiet,
                  hold_test=args.hold_test, workers=args.workers)
    grasps.save(out)
    print_summary(grasps)
    print(f"\nwrote {out}")
    if len(grasps) == 0:
        print(f"genusgrasp plan: no stable grasp found: {grasps.message}", file=sys.stderr)
        return 1
    return 0


def cmd_demo(args) -> int:
    from genusgrasp.planner import demo_config, plan

    if args.view:
        _check_port(args)
    out = _check_out_folder(args.out_dir, "--out-dir", "the results")
    hand, obj = _load_pair(args.object, args.hand, None)
    _reach_check(hand, obj, demo_config())
    grasps = plan(hand, obj, demo_config(), seed=args.seed, progress=not args.quiet)
    grasps.save(out / "grasps.npz")
    print_summary(grasps)
    print(f"\nwrote {out / 'grasps.npz'}")
    if len(grasps):
        from genusgrasp.render import render_grasps

        render_grasps(grasps, hand, obj, grasps.best(4), out / "grasps.png")
        print(f"wrote {out / 'grasps.png'}")
        if args.view:
            _serve(grasps, hand, obj, args.host, args.port, out, "grasps")
    elif args.view:
        print("nothing to view: the run found no stable grasp")
    return 0


# --------------------------------------------------------------------------- using a set


def _load_set(path: str, need_grasps: bool = True):
    from genusgrasp.grasps import load_grasps

    grasps = load_grasps(path)
    if need_grasps and len(grasps) == 0:
        raise CommandError(f"{path} holds no stable grasps: {grasps.message or 'plan again'}")
    return grasps


def _hand_and_object_of(grasps):
    """Load the hand and object a grasp set was made for, checking their hashes (the
    object's before its distance field is built)."""
    from genusgrasp.hands import load_hand
    from genusgrasp.objects import load_object

    hmeta, ometa = grasps.metadata["hand"], grasps.metadata["object"]
    hand = load_hand(hmeta.get("path") or hmeta["name"])
    grasps.check_compatible(hand, None)
    extra = {key: ometa[key] for key in ("resolution", "surface_samples") if key in ometa}
    obj = load_object(ometa.get("path") or ometa["name"], scale=ometa.get("scale"),
                      repair=bool(ometa.get("repair", False)), expect_hash=ometa.get("hash"),
                      **extra)
    grasps.check_compatible(hand, obj)
    return hand, obj


def _parse_posture(text: str, grasps, seed: int) -> np.ndarray:
    size = grasps.poses.shape[1]
    if text == "random":
        rng = np.random.default_rng(seed)
        lo, hi = grasps.poses.min(axis=0), grasps.poses.max(axis=0)
        return rng.uniform(lo, hi)
    path = Path(text)
    try:
        if path.suffix == ".npy" and path.is_file():
            posture = np.load(path, allow_pickle=False)
        elif path.suffix == ".json" and path.is_file():
            posture = np.asarray(json.loads(path.read_text()), dtype=float)
        else:
            posture = np.asarray(json.loads(text), dtype=float)
    except (ValueError, TypeError, OSError) as exc:
        raise CommandError(
            f"--posture must be a JSON list of {size} numbers (or a list of such lists), a "
            f".json/.npy file or 'random' ({type(exc).__name__}: {exc})") from None
    if posture.ndim not in (1, 2) or posture.shape[-1] != size or posture.size == 0:
        raise CommandError(
            f"--posture has shape {posture.shape}; the {grasps.hand_name} hand's pose vectors "
            f"have {size} entries (wrist translation 3, rotation vector 3, {size - 6} DoFs), "
            "one per posture")
    if not np.all(np.isfinite(posture)):
        raise CommandError("--posture contains NaN or inf values")
    return posture


def cmd_query(args) -> int:
    grasps = _load_set(args.file)
    posture = _parse_posture(args.posture, grasps, args.seed)
    if args.k < 1 or args.k > len(grasps):
        raise CommandError(f"--k must be between 1 and {len(grasps)}")
    grasps.nearest(posture, k=args.k)  # compile once before timing
    t0 = time.perf_counter()
    idx, dist = grasps.nearest(posture, k=args.k)
    latency = time.perf_counter() - t0
    rows = [{"query": q, "rank": r + 1, "index": int(i), "distance": float(d),
             "epsilon": float(grasps.epsilon[i]), "pose": grasps.poses[i].round(5).tolist()}
            for q, (qi, qd) in enumerate(zip(np.atleast_2d(idx), np.atleast_2d(dist),
                                             strict=True))
            for r, (i, d) in enumerate(zip(qi, qd, strict=True))]
    n_queries = len(np.atleast_2d(posture))
    if args.json:
        print(json.dumps({"latency_ms": latency * 1e3, "queries": n_queries,
                          "neighbours": rows}, indent=2))
    else:
        columns = [("rank", "rank"), ("index", "index"), ("distance", "distance"),
                   ("epsilon", "epsilon")]
        _print_table(rows, ([("query", "query")] if n_queries > 1 else []) + columns)
        print(f"query latency: {latency * 1e3:.3f} ms for {n_queries} "
              f"posture{'s' if n_queries > 1 else ''} over {len(grasps)} grasps")
    return 0


def _indices(args, grasps) -> list[int]:
    if args.index is not None:
        if not 0 <= args.index < len(grasps):
            raise CommandError(
                f"--index {args.index} is out of range: the file holds {len(grasps)} grasps "
                f"(0..{len(grasps) - 1})")
        return [args.index]
    if args.best < 1:
        raise CommandError(f"--best must be at least 1, got {args.best}")
    return [int(i) for i in grasps.best(args.best)]


def cmd_show(args) -> int:
    from genusgrasp.render import render_grasps

    out = _check_out(args.out, (".png",))
    _check_positive(args, "--width", "--height", maximum=MAX_IMAGE_SIDE)
    grasps = _load_set(args.file)
    idx = _indices(args, grasps)
    hand, obj = _hand_and_object_of(grasps)
    render_grasps(grasps, hand, obj, idx, out, width=args.width, height=args.height)
    print(f"wrote {args.out} ({len(idx)} grasp{'s' if len(idx) > 1 else ''})")
    return 0


def cmd_export(args) -> int:
    from genusgrasp.scene import export_scene

    out = _check_out(args.out, (".xml",))
    grasps = _load_set(args.file)
    if not 0 <= args.index < len(grasps):
        raise CommandError(
            f"--index {args.index} is out of range: the file holds {len(grasps)} grasps")
    hand, obj = _hand_and_object_of(grasps)
    export_scene(hand, obj, grasps.poses[args.index], out)
    print(f"wrote {args.out}")
    return 0


def _check_port(args) -> None:
    if not 0 <= args.port <= 65535:
        raise CommandError(f"--port must be between 0 and 65535, got {args.port}")


def _serve(grasps, hand, obj, host: str, port: int, out_dir: Path, name: str) -> None:
    """Serve the interactive page until Ctrl-C."""
    from genusgrasp.viewer import GraspViewer

    viewer = GraspViewer(grasps, hand, obj, host=host, port=port, out_dir=out_dir, name=name)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: serving on {host}: anyone who can reach this machine can open the "
              "page", file=sys.stderr)
    print(f"genusgrasp view: {len(grasps)} grasps of the {grasps.hand_name} hand on "
          f"{grasps.object_name} at {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:  # the way to stop serving, not an interruption of work
        _told.acquire(blocking=False)  # handled here: the interrupt watcher stands down
        print("genusgrasp view: stopped", flush=True)
    finally:
        viewer.close()


def cmd_view(args) -> int:
    _check_port(args)
    grasps = _load_set(args.file)
    out_dir = Path(args.out_dir)
    _check_folder(out_dir, "--out-dir", args.out_dir)
    hand, obj = _hand_and_object_of(grasps)
    _serve(grasps, hand, obj, args.host, args.port, out_dir, Path(args.file).stem)
    return 0


def cmd_validate(args) -> int:
    from genusgrasp.physics import validate

    _check_positive(args, "--workers")
    if args.write:
        _check_out(args.file, (".npz",), flag="--write")
    grasps = _load_set(args.file)
    hand, obj = _hand_and_object_of(grasps)
    report = validate(grasps, hand, obj, protocol=args.protocol, workers=args.workers,
                      progress=not args.quiet, friction=args.friction)
    if args.write:
        grasps.replace(history={**grasps.history, "validation": report}).save(args.file)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        summary = report["summary"]
        print(f"{args.protocol} protocol: held {summary['held']} of {summary['grasps']} grasps "
              f"({summary['success_rate'] * 100:.1f} %), mean penetration "
              f"{summary['mean_penetration_m'] * 1e3:.2f} mm")
    return 0


def cmd_render_hand(args) -> int:
    from genusgrasp.hands import load_hand
    from genusgrasp.render import render_hand

    out = _check_out(args.out, (".png",))
    if not (np.isfinite(args.closure) and 0.0 <= args.closure <= 1.0):
        raise CommandError(f"--closure must be between 0 and 1, got {args.closure}")
    hand = load_hand(args.hand)
    render_hand(hand, None, out, closure=args.closure)
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- batch


def cmd_batch(args) -> int:
    from genusgrasp import batch

    _check_plan_flags(args)
    if args.retries < 0:
        raise CommandError(f"--retries must be >= 0, got {args.retries}")
    out = _check_out_folder(args.out, "--out", "the dataset")
    pairs = batch.read_manifest(args.manifest, seed=args.seed)
    config = _plan_config(args)
    started = False
    if batch.pending(pairs, out, config, args.hold_test, args.retry_failed)[0]:
        started = batch.connect(args.address, args.workers)
    try:
        report = batch.run_batch(pairs, out, config, workers=args.workers,
                                 address=args.address, hold_test=args.hold_test,
                                 retry_failed=args.retry_failed, retries=args.retries,
                                 progress=not args.quiet)
    except KeyboardInterrupt:
        _interrupted_line(f"genusgrasp {args.command}")  # claimed: the watcher stands down
        raise
    finally:
        if started:
            import ray

            ray.shutdown()
    if args.json:
        print(json.dumps(report._asdict(), indent=2))
    elif report.message:
        print(report.message)
    else:
        print(f"\n{report.out_dir}: {report.done} pairs done, {report.failed} failed, "
              f"{report.skipped} skipped (already done) of {report.pairs}")
        _print_table([{"candidates": report.candidates, "grasps": report.grasps,
                       "seconds": report.seconds, "per_second": report.grasps_per_second}],
                     [("candidates", "stable candidates"), ("grasps", "grasps (held)"),
                      ("seconds", "seconds"), ("per_second", "grasps / s")])
        print()
        _print_table(report.workers, [("worker", "worker"), ("pairs", "pairs"),
                                      ("busy_seconds", "busy s"),
                                      ("compile_seconds", "compile s"),
                                      ("utilisation", "utilisation")])
        for row in report.failures:
            print(f"failed: {row['id']}: {row['error']}", file=sys.stderr)
    return 1 if report.failed else 0


def cmd_dataset(args) -> int:
    from genusgrasp import batch

    out = _check_out(args.out, (".npz", ".parquet")) if args.out else None
    data = batch.load_dataset(args.dir)
    rows = []
    for i, row in enumerate(data.pairs):
        mine = data.pair == i
        pulls = data.pulls_held[mine]
        rows.append({"object": Path(row["pair"]["object"]).stem, "hand":
                     Path(row["pair"]["hand"]).stem, "seed": row["pair"]["seed"],
                     "grasps": int(mine.sum()),
                     "held": int((pulls == 6).sum()) if (pulls >= 0).any() else "-",
                     "best": float(data.epsilon[mine].max()) if mine.any() else 0.0,
                     "file": row["file"]})
    if args.json:
        print(json.dumps({"pairs": rows, "grasps": int(len(data.pair)),
                          "failed": [{"id": r["id"], "error": r.get("error", "")}
                                     for r in data.failed]}, indent=2))
    else:
        _print_table(rows, [("object", "object"), ("hand", "hand"), ("seed", "seed"),
                            ("grasps", "grasps"), ("held", "hold test"),
                            ("best", "best epsilon"), ("file", "file")])
        print(f"{len(data.pair)} grasps in {len(rows)} pairs; {len(data.failed)} pairs failed")
        for row in data.failed:
            print(f"failed: {row['id']}: {row.get('error', '')}")
    if out is not None:
        batch.export_dataset(data, out)
        if not args.json:
            print(f"wrote {out}")
    return 0


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    from genusgrasp.batch import RETRIES  # a light module: no JAX, no Ray
    parser = argparse.ArgumentParser(
        prog="genusgrasp",
        description="Stable grasps of multi-fingered hands on objects of any genus "
                    "(configuration-space learning + particle swarm, in JAX).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("objects", help="list the built-in objects")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_objects)

    p = sub.add_parser("hands", help="list the built-in hands, or describe hand files: "
                                     "fingers, closing groups and signs, pads")
    p.add_argument("hand", nargs="*", help="hand names or MJCF paths (default: the built-in "
                                           "hands, as a table)")
    p.add_argument("--json", action="store_true", help="print JSON (every hand in full)")
    p.set_defaults(func=cmd_hands)

    p = sub.add_parser("pads", help="write a copy of a hand file with contact pads on "
                                    "every finger link and the palm")
    p.add_argument("hand", help="MJCF hand file without contact_* sites")
    p.add_argument("--out", required=True, help="MJCF file to write (.xml)")
    p.add_argument("--spacing", type=float, default=0.015,
                   help="pad pitch along the finger links in metres (default 0.015)")
    p.add_argument("--palm-spacing", type=float, default=0.02,
                   help="pad pitch on the palm in metres (default 0.02)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_pads)

    def add_view_address(p) -> None:
        p.add_argument("--host", default="127.0.0.1",
                       help="interface to serve the page on (default 127.0.0.1: this "
                            "machine only)")
        p.add_argument("--port", type=int, default=8080,
                       help="TCP port (default 8080; a busy port moves on to the next free "
                            "one, 0 takes any free port)")

    def add_plan_budget(p, defaults: str) -> None:
        p.add_argument("--samples", type=int, help=f"samples per learning round ({defaults})")
        p.add_argument("--rounds", type=int, help="learning rounds")
        p.add_argument("--particles", type=int, help="swarm size")
        p.add_argument("--iterations", type=int, help="swarm iterations")
        p.add_argument("--refine", type=int, metavar="ROUNDS",
                       help="most rounds of local refinement after the swarm (default 20, "
                            "until the archive holds 256 grasps; 0: none)")
        p.add_argument("--polish", type=int, metavar="ROUNDS",
                       help="rounds of hill-climbing from the 8 best grasps after the "
                            "refinement (default 10; 0: none)")

    def add_hold_test(p) -> None:
        p.add_argument("--hold-test", action="store_true",
                       help="keep only grasps that hold all six pulls of the hold test")

    p = sub.add_parser("plan", help="run Algorithm 1: learn the configuration space, "
                                    "search it, keep the stable grasps")
    p.add_argument("--object", required=True, help="built-in object name or mesh path")
    p.add_argument("--hand", required=True, help="built-in hand name or MJCF path")
    add_plan_budget(p, "paper: 5000 samples, 4 rounds, 200 particles, 500 iterations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scale", type=float, help="scale the mesh by this factor (e.g. 0.001 "
                                               "for a mesh in millimetres)")
    p.add_argument("--repair", action="store_true",
                   help="rebuild an open or multi-part mesh as one watertight solid "
                        "(a scan, a CAD export with gaps)")
    p.add_argument("--resolution", type=float,
                   help="distance-field spacing in metres (default 0.0012, coarser for "
                        "large objects)")
    p.add_argument("--out", required=True, help="grasp file to write (.npz)")
    add_hold_test(p)
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes for the physics filter")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("demo", help="a small run on a built-in object and hand; writes "
                                    "grasps.npz and grasps.png")
    p.add_argument("--object", default="mug")
    p.add_argument("--hand", default="barrett")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default=".", help="folder for grasps.npz and grasps.png")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--view", action="store_true",
                   help="open the grasps in the interactive page when the run ends")
    add_view_address(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("query", help="the stable grasps nearest to a hand posture")
    p.add_argument("file", help="grasp file (.npz)")
    p.add_argument("--posture", required=True,
                   help="JSON list, .json or .npy file with a pose vector, or 'random'")
    p.add_argument("--k", type=int, default=1, help="number of neighbours")
    p.add_argument("--seed", type=int, default=0, help="seed for --posture random")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_query)

    p = sub.add_parser("view", help="interactive page: move the hand, see the nearest "
                                    "stable grasp (open the printed address in a browser)")
    p.add_argument("file", help="grasp file (.npz)")
    add_view_address(p)
    p.add_argument("--out-dir", default=".",
                   help="folder for exported scenes and screenshots (default: here)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("show", help="render grasps to a PNG")
    p.add_argument("file", help="grasp file (.npz)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--index", type=int, help="one grasp by index")
    g.add_argument("--best", type=int, default=1, help="the N best grasps, as a grid")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("export", help="write a self-contained MuJoCo scene of one grasp")
    p.add_argument("file", help="grasp file (.npz)")
    p.add_argument("--index", type=int, required=True)
    p.add_argument("--out", required=True, help="MJCF file to write (.xml)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("validate", help="hold test of every grasp in MuJoCo")
    p.add_argument("file", help="grasp file (.npz)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--protocol", choices=("standard", "strict"), default="standard",
                   help="contact settings: standard (DexGraspBench's) or strict (MuJoCo's "
                        "defaults)")
    p.add_argument("--friction", type=float, default=None,
                   help="tangential friction (default: the protocol's, 0.6)")
    p.add_argument("--write", action="store_true", help="store the results in the file")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("batch", help="plan every (object, hand) pair of a manifest on Ray "
                                     "workers into a resumable grasp dataset")
    p.add_argument("manifest", help="CSV or JSON: object, hand[, scale, seed, repair] per row")
    p.add_argument("--out", required=True, help="dataset folder (index.jsonl, grasps/)")
    p.add_argument("--address", help="join the Ray cluster at auto or HOST:PORT (default: "
                                     "start a local one)")
    p.add_argument("--workers", type=int, help="worker processes (default: the cluster's "
                                               "CPUs)")
    add_plan_budget(p, "paper: 5000 samples, 4 rounds, 200 particles, 500 iterations")
    p.add_argument("--seed", type=int, default=0, help="seed of rows that give none")
    add_hold_test(p)
    p.add_argument("--retry-failed", action="store_true",
                   help="re-run the pairs recorded as failed")
    p.add_argument("--retries", type=int, default=RETRIES,
                   help="re-runs of a pair whose worker died, before it is recorded as "
                        f"failed (default {RETRIES})")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("dataset", help="list a batch folder's grasps; export them as one "
                                       "table")
    p.add_argument("dir", help="folder written by genusgrasp batch")
    p.add_argument("--out", help="write all grasps to this .npz or .parquet file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("render-hand", help="render a hand alone to a PNG, pads marked")
    p.add_argument("hand", help="built-in hand name or MJCF path")
    p.add_argument("--closure", type=float, default=0.0,
                   help="0 = open, 1 = fully closed (fraction of each DoF's range)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.set_defaults(func=cmd_render_hand)
    return parser


#: What the interrupt line says of the files, per command (default: nothing changed).
_INTERRUPT_NOTE = {"genusgrasp batch": "the pairs finished so far are in the index; run the "
                                       "same command again to go on"}


def _interrupted_line(name: str) -> bool:
    """Print the one interrupt line, once, whichever thread gets there first; False if
    it was already printed or the interrupt handled."""
    if not _told.acquire(blocking=False):
        return False
    note = _INTERRUPT_NOTE.get(name, "no file was written or changed")
    print(f"\n{name}: interrupted; {note}", file=sys.stderr, flush=True)
    return True


#: Seconds after which a Ctrl-C that arrived inside a finaliser is delivered again.
_RESEND_S = 0.05


def _in_finaliser(frame) -> bool:
    """Whether ``frame`` runs inside a garbage-collector callback or a ``__del__`` method.

    An exception raised there never reaches the program: the interpreter prints it as
    "Exception ignored in ..." with its traceback and carries on (JAX's
    ``_xla_gc_callback`` runs on every collection, so Ctrl-C lands in it now and then).
    """
    import gc

    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks} - {None}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _on_sigint(signum: int, frame) -> None:
    """Ctrl-C: :class:`KeyboardInterrupt`, as Python's own handler raises it, except inside
    a finaliser (:func:`_in_finaliser`), where it would be printed and lost; there the
    signal is sent again ``_RESEND_S`` later, by when the finaliser has returned."""
    if _in_finaliser(frame):
        threading.Timer(_RESEND_S, os.kill, (os.getpid(), signal.SIGINT)).start()
        return
    raise KeyboardInterrupt


def _watch_interrupts() -> None:
    """End the process promptly on Ctrl-C even while the main thread is in native code.

    Python raises KeyboardInterrupt only when the main thread returns to the interpreter;
    an XLA compilation can keep it away for minutes. The signal's number is also written
    to a pipe (``signal.set_wakeup_fd``) that a daemon thread reads: if the main thread
    has not finished within ``INTERRUPT_GRACE_S``, the thread prints the interrupt line
    and ends the process. Files are written atomically, so none is left half-written.
    Python's handler is replaced by :func:`_on_sigint` (a Ctrl-C is never printed as an
    ignored exception); a SIGINT the process was started to ignore stays ignored.
    """
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not if ignored
        signal.signal(signal.SIGINT, _on_sigint)
    read, write = os.pipe()
    os.set_blocking(write, False)
    signal.set_wakeup_fd(write)

    def watch() -> None:
        while True:
            if signal.SIGINT in os.read(read, 64):
                time.sleep(INTERRUPT_GRACE_S)
                if _interrupted_line(_command):  # else the main thread has handled it
                    os._exit(EXIT_INTERRUPTED)

    threading.Thread(target=watch, name="genusgrasp-interrupt", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    global _command
    args = build_parser().parse_args(argv)
    name = _command = f"genusgrasp {args.command}"
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        # CommandError and the library's errors (ObjectError, HandError, GraspFileError,
        # ...): the message says what is wrong and what to do.
        print(f"{name}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # a file that cannot be read or written
        where = f" {exc.filename!r}" if getattr(exc, "filename", None) else ""
        print(f"{name}: cannot use{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print(f"{name}: out of memory; use fewer samples, particles or pixels",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        _interrupted_line(name)
        return EXIT_INTERRUPTED


def entry() -> None:
    """The console script: :func:`main`, then exit with its status.

    After Ctrl-C the process ends with ``os._exit`` once the message is out: the
    interrupted stage may have left XLA compiler threads running, and tearing the
    interpreter down around them can crash (a segfault instead of exit status 130).
    Every file is written atomically, so nothing half-written remains.
    """
    _watch_interrupts()
    code = main()
    if code == EXIT_INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
