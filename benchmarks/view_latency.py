"""Interactive page latency: from a posture change to the nearest grasp's hand on the wire.

Serves ``genusgrasp view`` in this process on a grasp file (default: the paper-settings
Barrett grasps of the mug in ``results/grasps/``), connects a headless Chromium to it
(selenium; Debian's ``chromium`` and ``chromium-driver``), then changes the hand's
posture ``--repeats`` times the way a client's slider message does (the slider's update
callback, on the server) and measures, for each change:

- ``query``: the jitted nearest-neighbour call alone (``grasps._nearest`` on the stored
  pose array, host result), right after each update (the browser still drawing it);
  ``query_alone`` the same call 500 times with the page idle, each after a 2 ms sleep;
  ``query_back_to_back`` 500 calls in a row (the process awake); and
  ``numpy_sum_after_sleep``, a sum of 130 numbers after the same 2 ms sleep: what waking
  from the sleep costs on the machine itself, with no JAX involved;
- ``nearest``: ``GraspSet.nearest`` with its input checks (what the page calls);
- ``update``: the page's whole reaction, from the callback's entry to the flush of the
  scene messages: the user's hand (host ``mj_kinematics``), the query, the translucent
  hand, the contacts and the panel text;
- ``sent``: from the callback's entry to the last websocket frame of the update handed
  to the socket (``ServerConnection.send`` returned) on the server's event loop; also
  split by whether the shown grasp changed (the translucent hand and the contacts are
  re-sent) or not.

The headless browser renders with SwiftShader on the same two cores, so it competes
with the server for CPU: the figures are an upper bound for a browser on its own GPU.

Medians and 99th percentiles in milliseconds, against the paper's interactive budget
(20 ms) and the query's (0.1 ms); writes ``results/view_latency.json``.

    python benchmarks/view_latency.py [FILE.npz] [--repeats 300] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

import jax
import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
PAPER_MS, QUERY_MS = 20.0, 0.1


def _browser(url: str):
    os.environ.setdefault("SE_OFFLINE", "true")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        raise SystemExit("needs Debian's chromium and chromium-driver "
                         "(apt-get install -y chromium chromium-driver)")
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--use-gl=swiftshader",
                "--enable-unsafe-swiftshader", "--window-size=640,480"):
        options.add_argument(arg)
    driver = webdriver.Chrome(options=options, service=Service(shutil.which("chromedriver")))
    driver.get(url)
    deadline = time.monotonic() + 60
    while "Grasp #" not in driver.find_element(By.TAG_NAME, "body").text:
        if time.monotonic() > deadline:
            raise SystemExit("the page did not load")
        time.sleep(0.1)
    return driver


def _stats(ms: np.ndarray) -> dict:
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(np.mean(ms))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", nargs="?", default=str(RESULTS / "grasps" / "mug_barrett.npz"))
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    from websockets.asyncio.server import ServerConnection

    from genusgrasp.cli import _hand_and_object_of
    from genusgrasp.grasps import _nearest, load_grasps
    from genusgrasp.viewer import GraspViewer

    sent: list[float] = []
    original_send = ServerConnection.send

    async def timed_send(self, message, *a, **k):
        await original_send(self, message, *a, **k)
        sent.append(time.perf_counter())

    ServerConnection.send = timed_send

    grasps = load_grasps(args.file)
    hand, obj = _hand_and_object_of(grasps)
    viewer = GraspViewer(grasps, hand, obj, port=0, out_dir=RESULTS)
    driver = _browser(viewer.url)
    try:
        rng = np.random.default_rng(args.seed)
        lay = hand.layout
        lo, hi = hand.dof_lower, hand.dof_upper
        entries = {"query": [], "nearest": [], "update": [], "sent": []}
        changed = []
        batch = np.zeros((1, lay.size), np.float32)
        for r in range(args.repeats + 10):  # the first 10 warm up
            # a posture near a random grasp, reached by moving one slider (one message)
            base = grasps.poses[rng.integers(len(grasps))].copy()
            base[lay.translation] += rng.normal(0, 0.01, 3)
            viewer.set_posture(base)
            time.sleep(0.05)
            k = int(rng.integers(len(viewer.sliders)))
            value = float(rng.uniform(lo[k], hi[k]))
            before = viewer.shown
            sent.clear()
            t0 = time.perf_counter()
            viewer.sliders[k].value = value  # the slider's update callback
            t1 = time.perf_counter()
            deadline = t1 + 1.0
            while time.perf_counter() < deadline:  # the update's frames leave in ~ms
                time.sleep(0.002)
                if sent and time.perf_counter() - sent[-1] > 0.02:
                    break
            if not sent:
                raise SystemExit("no websocket frame was sent for a posture change")
            posture = viewer.posture
            batch[0] = posture
            t2 = time.perf_counter()
            out = _nearest(grasps._index, grasps._inv_scale, batch, viewer.k)
            jax.block_until_ready(out)
            np.asarray(out[0])
            t3 = time.perf_counter()
            grasps.nearest(posture, k=viewer.k)
            t4 = time.perf_counter()
            if r >= 10:
                changed.append(viewer.shown != before)
                entries["update"].append((t1 - t0) * 1e3)
                entries["sent"].append((max(sent) - t0) * 1e3)
                entries["query"].append((t3 - t2) * 1e3)
                entries["nearest"].append((t4 - t3) * 1e3)
        def query_ms(sleep_s: float) -> list[float]:
            out_ms = []
            for posture in grasps.poses[rng.integers(len(grasps), size=500)] + 0.001:
                if sleep_s:
                    time.sleep(sleep_s)
                batch[0] = posture
                t0 = time.perf_counter()
                out = _nearest(grasps._index, grasps._inv_scale, batch, viewer.k)
                np.asarray(out[0])
                np.asarray(out[1])
                out_ms.append((time.perf_counter() - t0) * 1e3)
            return out_ms

        # the query alone, the page idle between calls; the same calls back to back (the
        # process awake); and the machine's own cost of waking from the 2 ms sleep: a
        # 130-number numpy sum right after it
        entries["query_alone"] = query_ms(0.002)
        entries["query_back_to_back"] = query_ms(0.0)
        wake, numbers = [], np.arange(130.0)
        for _ in range(500):
            time.sleep(0.002)
            t0 = time.perf_counter()
            numbers.sum()
            wake.append((time.perf_counter() - t0) * 1e3)
        entries["numpy_sum_after_sleep"] = wake
    finally:
        driver.quit()
        viewer.close()
        ServerConnection.send = original_send

    result = {
        "meta": {"date": time.strftime("%Y-%m-%d"), "machine": platform.machine(),
                 "cpus": os.cpu_count(), "file": Path(args.file).name,
                 "grasps": len(grasps), "hand": grasps.hand_name,
                 "object": grasps.object_name, "repeats": args.repeats,
                 "jax": jax.__version__},
        "budget_ms": {"update": PAPER_MS, "query": QUERY_MS},
        **{name: _stats(np.asarray(v)) for name, v in entries.items()},
        "shown_grasp_changed": {
            "share": float(np.mean(changed)),
            "sent": _stats(np.asarray(entries["sent"])[np.asarray(changed)]),
            "sent_unchanged": _stats(np.asarray(entries["sent"])[~np.asarray(changed)]),
        },
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "view_latency.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"{result['meta']['hand']} on {result['meta']['object']}, {len(grasps)} grasps, "
          f"{args.repeats} posture changes, a headless Chromium connected")
    for name in ("query_alone", "query_back_to_back", "numpy_sum_after_sleep", "query",
                 "nearest", "update", "sent"):
        s = result[name]
        print(f"  {name:21s} median {s['median_ms']:8.3f} ms   p99 {s['p99_ms']:8.3f} ms")
    ch = result["shown_grasp_changed"]
    print(f"  the shown grasp changed in {ch['share']:.0%} of the changes: sent median "
          f"{ch['sent']['median_ms']:.3f} ms then, {ch['sent_unchanged']['median_ms']:.3f} ms "
          "otherwise")
    print(f"budgets: posture change to the client {PAPER_MS} ms (the paper's), "
          f"query {QUERY_MS} ms")


if __name__ == "__main__":
    main()
