"""The ``genusgrasp`` command.

Every sub-command reports bad input as one line on stderr and exits with status 2;
nothing prints a traceback for a user error. Heavy modules are imported inside the
sub-commands, so ``genusgrasp objects`` and ``--help`` answer at once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

EXIT_USAGE = 2


class CommandError(Exception):
    """A user error: printed as one line, exit status 2."""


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
    from genusgrasp.hands import list_hands

    rows = list_hands()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        _print_table(rows, [("name", "hand"), ("dofs", "DoFs"), ("pads", "pads"),
                            ("primitives", "primitives"), ("size_m", "size (m)")])
    return 0


# --------------------------------------------------------------------------- planning


def _load_pair(object_ref: str, hand_ref: str, scale: float | None):
    from genusgrasp.hands import load_hand
    from genusgrasp.objects import load_object

    return load_hand(hand_ref), load_object(object_ref, scale=scale)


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
        test = "held all six pulls" if phys.get("hold_test") else "settled in the squeeze"
        print(f"physics ({phys.get('protocol')} protocol): {phys.get('kept')} of "
              f"{phys.get('candidates')} {test} ({_fmt(phys.get('seconds'))} s)")
    if grasps.message:
        print(f"\nnote: {grasps.message}")


def _plan_config(args):
    from genusgrasp.planner import PlanConfig

    overrides = {}
    for flag, field in (("samples", "samples_per_round"), ("rounds", "rounds"),
                        ("particles", "particles"), ("iterations", "iterations")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides[field] = value
    return PlanConfig().replace(**overrides)


def cmd_plan(args) -> int:
    from genusgrasp.planner import plan

    hand, obj = _load_pair(args.object, args.hand, args.scale)
    grasps = plan(hand, obj, _plan_config(args), seed=args.seed, progress=not args.quiet,
                  hold_test=args.hold_test, workers=args.workers)
    grasps.save(args.out)
    print_summary(grasps)
    print(f"\nwrote {args.out}")
    return 0


def cmd_demo(args) -> int:
    from genusgrasp.planner import demo_config, plan

    hand, obj = _load_pair(args.object, args.hand, None)
    grasps = plan(hand, obj, demo_config(), seed=args.seed, progress=not args.quiet)
    out = Path(args.out_dir)
    grasps.save(out / "grasps.npz")
    print_summary(grasps)
    print(f"\nwrote {out / 'grasps.npz'}")
    if len(grasps):
        from genusgrasp.render import render_grasps

        render_grasps(grasps, hand, obj, grasps.best(4), out / "grasps.png")
        print(f"wrote {out / 'grasps.png'}")
    return 0


# --------------------------------------------------------------------------- using a set


def _load_set(path: str, need_grasps: bool = True):
    from genusgrasp.grasps import load_grasps

    grasps = load_grasps(path)
    if need_grasps and len(grasps) == 0:
        raise CommandError(f"{path} holds no stable grasps: {grasps.message or 'plan again'}")
    return grasps


def _hand_and_object_of(grasps):
    """Load the hand and object a grasp set was made for, checking their hashes."""
    from genusgrasp.hands import load_hand
    from genusgrasp.objects import load_object

    hmeta, ometa = grasps.metadata["hand"], grasps.metadata["object"]
    hand = load_hand(hmeta.get("path") or hmeta["name"])
    obj = load_object(ometa["path"] or ometa["name"], scale=ometa["scale"])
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
    except (ValueError, OSError) as exc:
        raise CommandError(
            f"--posture must be a JSON list of {size} numbers, a .json/.npy file or 'random' "
            f"({exc})") from None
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
    rows = [{"rank": r + 1, "index": int(i), "distance": float(d),
             "epsilon": float(grasps.epsilon[i]), "pose": grasps.poses[i].round(5).tolist()}
            for r, (i, d) in enumerate(zip(np.atleast_2d(idx)[0], np.atleast_2d(dist)[0],
                                           strict=True))]
    if args.json:
        print(json.dumps({"latency_ms": latency * 1e3, "neighbours": rows}, indent=2))
    else:
        _print_table(rows, [("rank", "rank"), ("index", "index"), ("distance", "distance"),
                            ("epsilon", "epsilon")])
        print(f"query latency: {latency * 1e3:.3f} ms over {len(grasps)} grasps")
    return 0


def _indices(args, grasps) -> list[int]:
    if args.index is not None:
        if not 0 <= args.index < len(grasps):
            raise CommandError(
                f"--index {args.index} is out of range: the file holds {len(grasps)} grasps "
                f"(0..{len(grasps) - 1})")
        return [args.index]
    return [int(i) for i in grasps.best(max(1, args.best))]


def cmd_show(args) -> int:
    from genusgrasp.render import render_grasps

    grasps = _load_set(args.file)
    idx = _indices(args, grasps)
    hand, obj = _hand_and_object_of(grasps)
    render_grasps(grasps, hand, obj, idx, args.out, width=args.width, height=args.height)
    print(f"wrote {args.out} ({len(idx)} grasp{'s' if len(idx) > 1 else ''})")
    return 0


def cmd_export(args) -> int:
    from genusgrasp.scene import export_scene

    grasps = _load_set(args.file)
    if not 0 <= args.index < len(grasps):
        raise CommandError(
            f"--index {args.index} is out of range: the file holds {len(grasps)} grasps")
    hand, obj = _hand_and_object_of(grasps)
    export_scene(hand, obj, grasps.poses[args.index], args.out)
    print(f"wrote {args.out}")
    return 0


def cmd_validate(args) -> int:
    from genusgrasp.physics import validate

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

    hand = load_hand(args.hand)
    render_hand(hand, None, args.out, closure=args.closure)
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="genusgrasp",
        description="Stable grasps of multi-fingered hands on objects of any genus "
                    "(configuration-space learning + particle swarm, in JAX).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("objects", help="list the built-in objects")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_objects)

    p = sub.add_parser("hands", help="list the built-in hands")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_hands)

    def add_plan_budget(p, defaults: str) -> None:
        p.add_argument("--samples", type=int, help=f"samples per learning round ({defaults})")
        p.add_argument("--rounds", type=int, help="learning rounds")
        p.add_argument("--particles", type=int, help="swarm size")
        p.add_argument("--iterations", type=int, help="swarm iterations")

    p = sub.add_parser("plan", help="run Algorithm 1: learn the configuration space, "
                                    "search it, keep the stable grasps")
    p.add_argument("--object", required=True, help="built-in object name or mesh path")
    p.add_argument("--hand", required=True, help="built-in hand name or MJCF path")
    add_plan_budget(p, "paper: 5000 samples, 4 rounds, 200 particles, 500 iterations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scale", type=float, help="scale the mesh by this factor (e.g. 0.001 "
                                               "for a mesh in millimetres)")
    p.add_argument("--out", required=True, help="grasp file to write (.npz)")
    p.add_argument("--hold-test", action="store_true",
                   help="keep only grasps that hold all six pulls of the hold test")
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
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("query", help="the stable grasps nearest to a hand posture")
    p.add_argument("file", help="grasp file (.npz)")
    p.add_argument("--posture", required=True,
                   help="JSON list, .json or .npy file with a pose vector, or 'random'")
    p.add_argument("--k", type=int, default=1, help="number of neighbours")
    p.add_argument("--seed", type=int, default=0, help="seed for --posture random")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_query)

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

    p = sub.add_parser("render-hand", help="render a hand alone to a PNG, pads marked")
    p.add_argument("hand", help="built-in hand name or MJCF path")
    p.add_argument("--closure", type=float, default=0.0,
                   help="0 = open, 1 = fully closed (fraction of each DoF's range)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.set_defaults(func=cmd_render_hand)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"genusgrasp {args.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, FileNotFoundError) as exc:
        # The library's errors (ObjectError, HandError, GraspFileError, ...) are
        # ValueErrors whose message says what is wrong and what to do.
        print(f"genusgrasp {args.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
