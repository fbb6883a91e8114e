"""How our cost grows with the work, with fitted log-log exponents.

* learning time (one round: sample, label, fit the SVM) against samples per round, on the
  mug, and against triangle count, over the seven built-in objects at 5,000 samples;
* swarm seconds per iteration against particles, vmapped and per-particle loop (the
  measurement of ``pso_loop_vs_vmap.py``);
* nearest-grasp query latency against grasp-set size (single queries, median).

Each curve is measured in one run on this machine; the exponent is the slope of a
least-squares line through log(time) against log(size). Writes
``benchmarks/results/scaling.{json,md}`` and ``scaling_*.png``.

    python benchmarks/scaling.py [--hand barrett] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the sibling benchmark modules

import genusgrasp as gg  # noqa: E402
from genusgrasp._io import atomic_path, atomic_write_bytes  # noqa: E402

RESULTS = HERE / "results"


def exponent(sizes, times) -> float:
    """Slope of log(time) against log(size)."""
    return float(np.polyfit(np.log(np.asarray(sizes, float)),
                            np.log(np.asarray(times, float)), 1)[0])


def learning_seconds(hand, obj, samples: int, seed: int = 0) -> float:
    from genusgrasp import collision, cspace, objects

    fns = collision.make_collision(hand)
    arrays = objects.object_arrays(obj)
    cfg = cspace.CSpaceConfig(samples_per_round=samples, rounds=1,
                              validation_samples=min(samples, 2000))
    cspace.learn_cspace(hand, obj, fns, arrays, cspace.CSpaceConfig(
        samples_per_round=256, rounds=1, validation_samples=256), seed=seed)  # compiles
    result = cspace.learn_cspace(hand, obj, fns, arrays, cfg, seed=seed)
    return float(result.history[0]["seconds"])


def knn_latency(n: int, repeats: int = 1000) -> float:
    from knn_latency import synthetic_set

    grasps = synthetic_set(n)
    queries = synthetic_set(repeats, seed=1).poses
    grasps.nearest(queries[0])
    times = []
    for q in queries:
        t0 = time.perf_counter()
        grasps.nearest(q)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def plot(name: str, title: str, xlabel: str, series: dict[str, tuple[list, list]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=120)
    for label, (x, y) in series.items():
        ax.loglog(x, y, "o-", label=f"{label} (slope {exponent(x, y):.2f})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("seconds")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(RESULTS / f"scaling_{name}.png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="barrett")
    parser.add_argument("--quick", action="store_true", help="fewer, smaller points")
    args = parser.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    hand = gg.load_hand(args.hand)
    out: dict = {"hand": args.hand, "cores": os.cpu_count()}

    samples = [500, 1000, 2000] if args.quick else [1000, 2000, 5000, 10000, 20000]
    mug = gg.load_object("mug")
    t_samples = [learning_seconds(hand, mug, n) for n in samples]
    out["learning_vs_samples"] = {"samples": samples, "seconds": t_samples,
                                  "exponent": exponent(samples, t_samples)}
    print("learning vs samples", list(zip(samples, t_samples, strict=True)), flush=True)

    objects = list(gg.BUILTIN_OBJECTS)[:3] if args.quick else list(gg.BUILTIN_OBJECTS)
    tris, t_tris = [], []
    for name in objects:
        obj = gg.load_object(name)
        tris.append(int(len(obj.mesh.faces)))
        t_tris.append(learning_seconds(hand, obj, 1000 if args.quick else 5000))
    order = np.argsort(tris)
    tris, t_tris = [tris[i] for i in order], [t_tris[i] for i in order]
    out["learning_vs_triangles"] = {"objects": [objects[i] for i in order], "triangles": tris,
                                    "seconds": t_tris, "exponent": exponent(tris, t_tris)}
    print("learning vs triangles", list(zip(tris, t_tris, strict=True)), flush=True)

    from pso_loop_vs_vmap import bench_hand

    counts = [25, 50, 100] if args.quick else [50, 100, 200, 400]
    rows = bench_hand(args.hand, mug, counts, vmap_iters=10 if args.quick else 20,
                      loop_iters=1 if args.quick else 2)
    out["swarm_vs_particles"] = {
        "particles": counts,
        "vmap_s_per_iter": [r["vmap_s_per_iter"] for r in rows],
        "loop_s_per_iter": [r["loop_s_per_iter"] for r in rows],
        "vmap_exponent": exponent(counts, [r["vmap_s_per_iter"] for r in rows]),
        "loop_exponent": exponent(counts, [r["loop_s_per_iter"] for r in rows]),
    }
    print("swarm vs particles", rows, flush=True)

    sizes = [100, 300, 1000, 3000, 10000]
    t_knn = [knn_latency(n, 300 if args.quick else 1000) for n in sizes]
    out["knn_vs_grasps"] = {"grasps": sizes, "seconds": t_knn,
                            "exponent": exponent(sizes, t_knn)}
    print("knn vs grasps", list(zip(sizes, t_knn, strict=True)), flush=True)

    plot("learning", f"one learning round ({args.hand})", "samples / triangles",
         {"vs samples (mug)": (samples, t_samples), "vs triangles (5k samples)": (tris, t_tris)})
    sw = out["swarm_vs_particles"]
    plot("swarm", f"seconds per swarm iteration ({args.hand}, mug)", "particles",
         {"vmapped": (counts, sw["vmap_s_per_iter"]), "loop": (counts, sw["loop_s_per_iter"])})
    plot("knn", "nearest-grasp query (single posture)", "grasps in the set",
         {"jitted brute force": (sizes, t_knn)})

    atomic_write_bytes(RESULTS / "scaling.json", json.dumps(out, indent=2).encode())
    lines = ["# Scaling", "", f"Hand: {args.hand}; {out['cores']} cores. Exponent: slope of "
             "log(time) against log(size).", "",
             "| curve | sizes | seconds | exponent |", "|---|---|---|---|"]
    for key, xs, ys, ex in (
        ("learning round vs samples (mug)", samples, t_samples,
         out["learning_vs_samples"]["exponent"]),
        ("learning round vs triangles", tris, t_tris, out["learning_vs_triangles"]["exponent"]),
        ("swarm s/iter vs particles, vmapped", counts, sw["vmap_s_per_iter"],
         sw["vmap_exponent"]),
        ("swarm s/iter vs particles, loop", counts, sw["loop_s_per_iter"],
         sw["loop_exponent"]),
        ("nearest grasp vs set size", sizes, t_knn, out["knn_vs_grasps"]["exponent"]),
    ):
        lines.append(f"| {key} | {', '.join(map(str, xs))} | "
                     f"{', '.join(f'{y:.3g}' for y in ys)} | {ex:.2f} |")
    atomic_write_bytes(RESULTS / "scaling.md", ("\n".join(lines) + "\n").encode())


if __name__ == "__main__":
    main()
