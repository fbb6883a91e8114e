"""Hand states per second: batched MJX kinematics (jit + vmap) vs a loop over C MuJoCo.

Three MJX figures: ``hands.batched_kinematics`` (pose -> qpos, ``mjx.kinematics``, then the
pads' and primitives' frames: what every stage calls); bare ``mjx.kinematics`` on qpos
returning the bodies' positions only (the floor: XLA drops the geom and site frames nobody
reads; ``bare_ratio`` is ours over it in time); and ``mjx.kinematics`` on qpos returning
every geom and site frame it computes (``bare_frames_ratio``: what the pose conversion and
the selection of the pads' and primitives' frames add).

Run: ``PYTHONPATH=src python benchmarks/kinematics.py [--batches 200 1000 5000]``.
Compilation is excluded (one warm-up call per batch shape); each figure is the best of
``--repeats`` timed calls. The C loop runs mj_kinematics once per state, single-threaded.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import mujoco.mjx as mjx
import numpy as np

from genusgrasp import hands as H


def random_poses(hand, n, seed=0):
    rng = np.random.default_rng(seed)
    rot = rng.normal(size=(n, 3))
    dofs = rng.uniform(hand.dof_lower, hand.dof_upper, size=(n, len(hand.dof_lower)))
    return np.concatenate([rng.uniform(-0.3, 0.3, (n, 3)), rot, dofs], axis=1)


def c_loop(hand, poses):
    m = hand.mj_model
    d = mujoco.MjData(m)
    qpos = H.pose_to_qpos(hand, poses)
    sid, gid = hand.pads.site_id, hand.primitives.geom_id
    pad = np.empty((len(poses), len(sid), 3))
    geom = np.empty((len(poses), len(gid), 3))
    for i in range(len(poses)):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        pad[i] = d.site_xpos[sid]
        geom[i] = d.geom_xpos[gid]
    return pad, geom


def best_time(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hands", nargs="+", default=["barrett", "five_finger"])
    ap.add_argument("--batches", nargs="+", type=int, default=[200, 1000, 5000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args(argv)
    rows = []
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, mujoco {mujoco.__version__}")
    print(f"{'hand':12s} {'batch':>6s} {'MJX states/s':>14s} {'bare MJX':>10s} "
          f"{'bare, frames':>13s} {'C loop states/s':>16s} {'ratio':>7s} {'compile s':>10s}")
    for name in args.hands:
        hand = H.load_hand(name)
        fk = H.batched_kinematics(hand)
        mx = mjx.put_model(hand.mj_model)
        d0 = mjx.make_data(mx)
        bare = jax.jit(jax.vmap(lambda q, mx=mx, d0=d0: mjx.kinematics(mx, d0.replace(
            qpos=q)).xpos))

        def all_frames(q, mx=mx, d0=d0):
            d = mjx.kinematics(mx, d0.replace(qpos=q))
            return d.geom_xpos, d.geom_xmat, d.site_xpos, d.site_xmat

        bare_frames = jax.jit(jax.vmap(all_frames))
        for b in args.batches:
            poses = random_poses(hand, b)
            x = jnp.asarray(poses, jnp.float32)
            t = time.perf_counter()
            jax.block_until_ready(fk(x))
            compile_s = time.perf_counter() - t
            t_mjx = best_time(lambda x=x, fk=fk: jax.block_until_ready(fk(x)), args.repeats)
            t_c = best_time(lambda poses=poses, hand=hand: c_loop(hand, poses), args.repeats)
            qpos = jnp.asarray(H.pose_to_qpos(hand, poses), jnp.float32)
            jax.block_until_ready(bare(qpos))
            t_bare = best_time(lambda q=qpos, f=bare: jax.block_until_ready(f(q)), args.repeats)
            jax.block_until_ready(bare_frames(qpos))
            t_frames = best_time(lambda q=qpos, f=bare_frames: jax.block_until_ready(f(q)),
                                 args.repeats)
            row = {"hand": name, "batch": b, "mjx_states_per_s": b / t_mjx,
                   "bare_mjx_states_per_s": b / t_bare, "bare_ratio": t_mjx / t_bare,
                   "bare_frames_states_per_s": b / t_frames,
                   "bare_frames_ratio": t_mjx / t_frames,
                   "c_loop_states_per_s": b / t_c, "ratio": t_c / t_mjx, "compile_s": compile_s}
            rows.append(row)
            print(f"{name:12s} {b:6d} {row['mjx_states_per_s']:14.0f} "
                  f"{row['bare_mjx_states_per_s']:10.0f} "
                  f"{row['bare_frames_states_per_s']:13.0f} "
                  f"{row['c_loop_states_per_s']:16.0f} {row['ratio']:7.2f} {compile_s:10.1f}")
    if args.json:
        from genusgrasp._io import atomic_write_bytes

        atomic_write_bytes(args.json, json.dumps(rows, indent=2).encode())
    return rows


if __name__ == "__main__":
    main()
