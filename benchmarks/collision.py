"""Collision labelling speed and agreement: batched JAX vs a loop over python-fcl.

For both built-in hands on all seven objects: labelled hand states per second of
``label_states`` (the batched labeller: broad-phase certificates, the full test on the
undecided states only; compile excluded), of the full test on every state
(``check_batch``, the labeller's reference, same batches) and of the python-fcl reference
loop, the share of states the labeller passed to the full test,
and, for the mug, the knot and the porous sphere, label agreement with fcl on 2,000
near-surface states. ``compile_seconds`` is the first batch's time less a warm batch's:
the first object of a hand compiles, later objects whose arrays have the same shapes
reuse the compiled function. Run from the checkout's root (the python-fcl reference lives under
``tests/``): ``python -m benchmarks.collision [--quick]``.
Writes ``benchmarks/results/collision.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tests.fcl_reference import FclScene

from genusgrasp import collision as C
from genusgrasp import hands, objects
from genusgrasp.cspace import sample_states

REFERENCE_OBJECTS = ("mug", "knot", "porous_sphere")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer states, fewer objects")
    parser.add_argument("--states", type=int, default=20_000)
    parser.add_argument("--fcl-states", type=int, default=500)
    parser.add_argument("--batch", type=int, default=2048)
    args = parser.parse_args()
    names = objects.BUILTIN_OBJECTS if not args.quick else ("mug", "porous_sphere")
    n = args.states if not args.quick else 4096
    rows = []
    for h in ("barrett", "five_finger"):
        hand = hands.load_hand(h)
        fns = C.make_collision(hand)
        for o in names:
            obj = objects.load_object(o)
            arrays = objects.object_arrays(obj)
            poses = sample_states(hand, obj, n, seed=0, near_surface=True,
                                  surface_offset=(-0.004, 0.004), max_tilt=np.pi / 2)
            t0 = time.perf_counter()
            C.label_states(fns, arrays, poses[: args.batch], batch=args.batch)  # compile
            first_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            C.label_states(fns, arrays, poses[: args.batch], batch=args.batch)
            steady_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            col, _ = C.label_states(fns, arrays, poses, batch=args.batch)
            ours_s = time.perf_counter() - t0
            batches = [jnp.asarray(C.pad_rows(poses[i:i + args.batch], args.batch),
                                   jnp.float32) for i in range(0, n, args.batch)]
            jax.block_until_ready(fns.check_batch(arrays, batches[0]))  # compile
            t0 = time.perf_counter()
            full_col = np.concatenate([np.asarray(fns.check_batch(arrays, b).colliding)
                                       for b in batches])[:n]
            full_s = time.perf_counter() - t0
            narrow = np.concatenate([np.asarray(fns.label_batch(arrays, b)[2])
                                     for b in batches])[:n]
            scene = FclScene(hand, obj)
            m = min(args.fcl_states, n)
            t0 = time.perf_counter()
            ref = scene.label(poses[:m])
            fcl_s = time.perf_counter() - t0
            row = {"hand": h, "object": o, "states": n,
                   "ours_states_per_s": n / ours_s, "ours_seconds": ours_s,
                   "full_test_states_per_s": n / full_s,
                   "speedup_over_full_test": full_s / ours_s,
                   "narrow_phase_share": float(narrow.mean()),
                   "labels_equal_full_test": bool(np.array_equal(col, full_col)),
                   "fcl_states_per_s": m / fcl_s, "colliding_fraction": float(col.mean()),
                   # first batch less a warm one: the compile time (0 when an earlier
                   # object's arrays had the same shapes: the object is an argument)
                   "compile_seconds": max(first_s - steady_s, 0.0)}
            if o in REFERENCE_OBJECTS:
                k = 2000
                ref = scene.label(poses[:k]) if k > m else ref
                agree = float((ref["colliding"] == col[:k]).mean())
                deep = ((ref["object_hit"] & (ref["object_depth"] > 1e-3))
                        | (ref["self_depth"] > 1e-3))
                row.update(agreement=agree, deep_missed=int(np.sum(deep & ~col[:k])),
                           reference_states=k)
            row["speedup"] = row["ours_states_per_s"] / row["fcl_states_per_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = Path(__file__).parent / "results" / "collision.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
