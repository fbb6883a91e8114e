"""Seconds per PSO iteration: per-particle Python loop vs one jitted, vmapped swarm step.

Both run the same algorithm on the same energy (Eq. 1) and first-contact clamp
(``pso.run_loop`` vs ``pso.run``), for each hand on one object, at 50, 100, 200 and 400
particles. Particles start from collision-free sampled states. Compile time is excluded
(one warm-up of each path first). The loop is timed over a few iterations only (it is slow).

Usage::

    PYTHONPATH=src python benchmarks/pso_loop_vs_vmap.py [--object mug]
        [--hands barrett five_finger]
        [--particles 50 100 200 400] [--vmap-iterations 20] [--loop-iterations 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from genusgrasp import collision, cspace, hands, objects, pso, search


def free_particles(hand, obj, col, arrays, n, seed=0):
    """``n`` collision-free sampled states (oversampling until there are enough)."""
    out = []
    k = 0
    while sum(len(o) for o in out) < n:
        poses = np.asarray(cspace.sample_states(hand, obj, max(4 * n, 256), seed + k))
        colliding, _ = collision.label_states(col, arrays, poses.astype(np.float32))
        out.append(poses[~np.asarray(colliding)])
        k += 1
        if k > 50:
            raise RuntimeError("could not sample enough collision-free states")
    return np.concatenate(out)[:n].astype(np.float32)


def bench_hand(hand_name, obj, particle_counts, vmap_iters, loop_iters, seed=0):
    hand = hands.load_hand(hand_name)
    fns = search.search_functions(hand)
    arrays = objects.object_arrays(obj)
    params = search.search_params(hand, obj, arrays, search.SearchConfig())
    swarm = fns.swarm
    rows = []
    pool = free_particles(hand, obj, fns.collision, arrays, max(particle_counts), seed)
    key = jax.random.PRNGKey(seed)
    init_key, run_key = jax.random.split(key)
    for n in particle_counts:
        parts = jnp.asarray(pool[:n])
        state = swarm.init(init_key, parts, params)
        # vmapped: warm-up compiles the scan chunk of this length and shape
        warm, _ = pso.run(swarm, run_key, state, params, vmap_iters, chunk=vmap_iters)
        jax.block_until_ready(warm.positions)
        t0 = time.perf_counter()
        out, _ = pso.run(swarm, run_key, state, params, vmap_iters, chunk=vmap_iters)
        jax.block_until_ready(out.positions)
        t_vmap = (time.perf_counter() - t0) / vmap_iters
        # loop: warm-up compiles the one-particle energy and clamp (one iteration, 1 particle)
        one = pso.SwarmState(*(np.asarray(a)[:1] for a in state[:5]),
                             np.asarray(state.global_position), np.asarray(state.global_energy),
                             np.asarray(state.iteration))
        pso.run_loop(swarm, run_key, init_key, None, params, 1, state=one)
        t0 = time.perf_counter()
        pso.run_loop(swarm, run_key, init_key, None, params, loop_iters, state=state)
        t_loop = (time.perf_counter() - t0) / loop_iters
        row = {"hand": hand_name, "object": obj.name, "particles": n,
               "loop_s_per_iter": t_loop, "vmap_s_per_iter": t_vmap,
               "speedup": t_loop / t_vmap, "vmap_iterations": vmap_iters,
               "loop_iterations": loop_iters}
        rows.append(row)
        print(f"  {hand_name:12s} n={n:4d} loop {t_loop:9.4f} s/it  vmap {t_vmap:8.5f} s/it  "
              f"x{t_loop / t_vmap:7.1f}", file=sys.stderr, flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="mug")
    ap.add_argument("--hands", nargs="+", default=["barrett", "five_finger"])
    ap.add_argument("--particles", nargs="+", type=int, default=[50, 100, 200, 400])
    ap.add_argument("--vmap-iterations", type=int, default=20)
    ap.add_argument("--loop-iterations", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    obj = objects.load_object(args.object)
    rows = []
    for h in args.hands:
        rows.extend(bench_hand(h, obj, args.particles, args.vmap_iterations,
                               args.loop_iterations, args.seed))
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(),
                          "devices": [str(d) for d in jax.devices()], "rows": rows}, indent=2))
    else:
        print(f"{'hand':12s} {'object':10s} {'particles':>9s} {'loop s/it':>10s} "
              f"{'vmap s/it':>10s} {'speed-up':>9s}")
        for r in rows:
            print(f"{r['hand']:12s} {r['object']:10s} {r['particles']:9d} "
                  f"{r['loop_s_per_iter']:10.4f} {r['vmap_s_per_iter']:10.5f} "
                  f"{r['speedup']:9.1f}")


if __name__ == "__main__":
    main()
