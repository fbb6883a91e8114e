"""Planning on a scanned-style mesh from the command line, as a user would.

    python benchmarks/scan_plan.py [--hand barrett]

The mesh is the torn sphere of ``tests/conftest.py::torn_sphere`` (8 cm, five holes, open). It runs
``genusgrasp plan`` on it without ``--repair`` (it must be refused, naming ``--repair``),
then with ``--repair`` at the tests' small budget (1000 samples x 2 rounds, 32 particles
x 60 iterations), then ``genusgrasp validate`` (the hold test, standard protocol) on the
file it wrote. Each command runs in a fresh process with an empty cache, so its seconds
include compilation, the repair and the convex decomposition. Writes
``benchmarks/results/scan_plan.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from genusgrasp._io import atomic_write_bytes

RESULTS = Path(__file__).resolve().parent / "results"
BUDGET = ["--samples", "1000", "--rounds", "2", "--particles", "32", "--iterations", "60"]


def torn_sphere() -> trimesh.Trimesh:
    """An icosphere of 4 cm radius with five patches around random face normals torn out."""
    rng = np.random.default_rng(0)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    centres = sphere.face_normals[rng.choice(len(sphere.faces), 5, replace=False)]
    keep = np.all(sphere.face_normals @ centres.T < 0.97, axis=1)
    return trimesh.Trimesh(sphere.vertices, sphere.faces[keep])


def run(args: list[str], env: dict) -> tuple[int, str, str, float]:
    t0 = time.perf_counter()
    script = Path(sys.executable).with_name("genusgrasp")  # the installed console script
    proc = subprocess.run([str(script), *args], env=env,
                          capture_output=True, text=True)
    return proc.returncode, proc.stdout, proc.stderr, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="barrett")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, GENUSGRASP_CACHE=str(Path(tmp) / "cache"),
                   MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        scan, out = Path(tmp) / "scan.ply", Path(tmp) / "scan.npz"
        mesh = torn_sphere()
        mesh.export(scan)
        common = ["plan", "--object", str(scan), "--hand", args.hand, "--out", str(out),
                  *BUDGET, "--quiet"]
        code, _, err, _ = run(common, env)
        refused = {"exit": code, "message": err.strip().splitlines()[-1] if err.strip() else "",
                   "names_repair": "--repair" in err, "wrote_file": out.exists()}
        print("without --repair:", refused, flush=True)
        code, stdout, err, plan_s = run([*common, "--repair"], env)
        if code != 0:
            raise SystemExit(f"plan --repair failed (exit {code}):\n{err[-2000:]}")
        repair_line = next((ln for ln in err.splitlines() if "rebuilt the mesh" in ln), "")
        code, stdout, err, validate_s = run(["validate", str(out), "--json", "--quiet"], env)
        if code != 0:
            raise SystemExit(f"validate failed (exit {code}):\n{err[-2000:]}")
        summary = json.loads(stdout)["summary"]
    record = {"mesh": {"triangles": int(len(mesh.faces)), "watertight": bool(mesh.is_watertight),
                       "holes": 5},
              "hand": args.hand, "budget": BUDGET, "without_repair": refused,
              "repair_warning": repair_line.split("UserWarning: ")[-1],
              "plan_seconds": round(plan_s, 1), "returned": summary["grasps"],
              "held": summary["held"], "validate_seconds": round(validate_s, 1)}
    print(json.dumps(record, indent=2))
    RESULTS.mkdir(exist_ok=True)
    atomic_write_bytes(RESULTS / "scan_plan.json", json.dumps(record, indent=2).encode())


if __name__ == "__main__":
    main()
