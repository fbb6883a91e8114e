"""Many objects, many machines: a manifest of (object, hand) pairs planned as Ray tasks.

``run_batch`` plans every pair of a manifest with :func:`genusgrasp.plan` on a Ray
cluster (a local one by default) and writes a grasp dataset into one folder::

    DIR/index.jsonl             one JSON row per finished pair (done or failed), appended
    DIR/grasps/<pair>.npz       the grasp file of each pair that finished (atomic writes)

Manifest
--------
CSV with a header row, or JSON (a list of objects, or ``{"pairs": [...]}``). Columns:

=========  ========  ===================================================================
column     needed    meaning
=========  ========  ===================================================================
object     yes       a built-in object name or a mesh path (relative to the manifest)
hand       yes       a built-in hand name or an MJCF path (relative to the manifest)
scale      no        scale of the mesh (e.g. 0.001 for millimetres; empty: 1)
seed       no        the plan's seed (empty: the batch's ``seed``)
repair     no        ``true`` to rebuild an open or multi-part mesh (``load_object``)
=========  ========  ===================================================================

Rows
----
Each pair is one task on a worker (a Ray actor). A worker keeps each hand it has loaded
and its compiled functions (``search.search_functions``) across pairs, and is given the
pairs of the hand it last planned first, so a hand compiles once per worker, not once per
pair. An index row holds the pair, its ``config_hash`` (the plan's settings, the seed,
scale and repair, ``hold_test`` and the bytes of the mesh and hand files), ``status``
(``done`` or ``failed``), the one-line ``error`` of a failed pair, the counts
(``candidates``: stable grasps before the physics filter, ``grasps``: returned, having held
it), ``seconds`` (total, load, compile, learning, swarm, physics), the ``worker``, the
``attempts`` and the grasp ``file`` relative to ``DIR``.

Resuming and faults
-------------------
A pair whose latest row is ``done`` with the same ``config_hash`` and whose file exists is
skipped; so is a ``failed`` one unless ``retry_failed``. A pair whose plan raises (a bad
mesh, a hand that does not fit) is recorded as failed with its error and the batch goes
on. A worker process that dies (killed, out of memory) is restarted by Ray and its pair
re-run, up to ``retries`` times (default :data:`RETRIES`); then the pair is recorded as
failed. Rows are appended whole and flushed to disk one at a time, and a torn last row
(a crash mid-write) is ignored on reading, so nothing already finished is lost. Only the
driver writes files: a worker sends its grasp file's bytes back, so the workers' machines
need the manifest's mesh and hand files at the same paths, but no shared output folder.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import math
import os
import socket
import tempfile
import time
import traceback
import warnings
from collections import deque
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from genusgrasp._io import atomic_path, atomic_write_bytes
from genusgrasp.errors import UserError

__all__ = [
    "RETRIES", "BatchError", "BatchReport", "Dataset", "Pair", "config_hash", "connect",
    "export_dataset", "load_dataset", "pending", "read_index", "read_manifest", "run_batch",
]

#: Times a pair is re-run after its worker process died, before it is recorded as failed.
RETRIES = 2
INDEX = "index.jsonl"
GRASP_DIR = "grasps"
_COLUMNS = ("object", "hand", "scale", "seed", "repair")
#: JAX's compile phases: tracing to a jaxpr, lowering to MLIR, XLA's compilation (or, with
#: the persistent cache, only the first two and a load).
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
_INSTALL = 'genusgrasp batch runs on Ray: pip install "genusgrasp[cluster]"'


class BatchError(UserError):
    """A manifest, an output folder or a cluster that cannot be used."""


class Pair(NamedTuple):
    """One row of a manifest: plan ``hand`` on ``object``."""

    object: str  # built-in object name or absolute mesh path
    hand: str  # built-in hand name or absolute MJCF path
    scale: float | None = None
    seed: int = 0
    repair: bool = False

    @property
    def id(self) -> str:
        """The pair's identity in the index (its settings are in ``config_hash``)."""
        scale = "" if self.scale is None else f"|x{self.scale:g}"
        return f"{self.object}|{self.hand}|seed{self.seed}{scale}"

    def stem(self, digest: str) -> str:
        """The grasp file's name (without suffix): object, hand, seed, a digest."""
        def short(ref: str) -> str:
            name = Path(ref).stem if os.sep in ref or "." in ref else ref
            return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:40]
        scale = "" if self.scale is None else f"-x{self.scale:g}"
        return f"{short(self.object)}-{short(self.hand)}-seed{self.seed}{scale}-{digest[:10]}"


# --------------------------------------------------------------------------- manifest


def _flag(text: str, where: str) -> bool:
    value = text.strip().lower()
    if value in ("", "0", "false", "no"):
        return False
    if value in ("1", "true", "yes"):
        return True
    raise BatchError(f"{where}: repair must be true or false, got {text!r}")


def _ref(value: Any, column: str, builtin: tuple[str, ...], base: Path, where: str) -> str:
    text = str(value).strip() if value is not None else ""
    if not text:
        raise BatchError(f"{where}: the {column} is empty; give a built-in {column} name "
                         f"({', '.join(builtin)}) or a file path")
    if text in builtin:
        return text
    path = Path(text).expanduser()
    return str(path if path.is_absolute() else (base / path).resolve())


def _row_pair(row: dict, where: str, base: Path, seed: int) -> Pair:
    from genusgrasp.hands import BUILTIN_HANDS
    from genusgrasp.objects import BUILTIN_OBJECTS

    unknown = sorted(set(row) - set(_COLUMNS))
    if unknown:
        raise BatchError(f"{where}: unknown column(s) {', '.join(map(repr, unknown))}; the "
                         f"columns are {', '.join(_COLUMNS)}")
    scale, text = None, row.get("scale")
    if text is not None and str(text).strip() != "":
        try:
            scale = float(text)
        except (TypeError, ValueError):
            raise BatchError(f"{where}: scale {text!r} is not a number") from None
        if not (math.isfinite(scale) and scale > 0):
            raise BatchError(f"{where}: scale must be a positive number, got {text!r}")
    text = row.get("seed")
    if text is not None and str(text).strip() != "":
        if isinstance(text, bool) or (isinstance(text, float) and not text.is_integer()):
            raise BatchError(f"{where}: seed {text!r} is not an integer")
        try:
            seed = int(str(text).strip()) if not isinstance(text, (int, float)) else int(text)
        except ValueError:
            raise BatchError(f"{where}: seed {text!r} is not an integer") from None
    repair = row.get("repair")
    repair = repair if isinstance(repair, bool) else _flag(str(repair or ""), where)
    return Pair(object=_ref(row.get("object"), "object", BUILTIN_OBJECTS, base, where),
                hand=_ref(row.get("hand"), "hand", BUILTIN_HANDS, base, where),
                scale=scale, seed=seed, repair=repair)


def read_manifest(path: str | os.PathLike, *, seed: int = 0) -> list[Pair]:
    """The pairs of a CSV or JSON manifest (see the module docstring).

    Args:
        path: ``.csv`` or ``.json`` file.
        seed: the seed of rows that give none.

    Returns:
        The pairs in file order. Relative paths are resolved against the manifest's folder.

    Raises:
        BatchError: an unreadable file, a missing or unknown column, a value that is not a
        number, or a pair listed twice (the message names the row).
    """
    path = Path(path)
    if not path.is_file():
        raise BatchError(f"manifest {str(path)!r} does not exist")
    base = path.resolve().parent
    text = path.read_text(encoding="utf-8-sig")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BatchError(f"manifest {path}: not valid JSON ({exc})") from None
        rows = data.get("pairs") if isinstance(data, dict) else data
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise BatchError(f"manifest {path}: give a JSON list of objects with the keys "
                             f"{', '.join(_COLUMNS)}, or {{\"pairs\": [...]}}")
        numbered = [(f"{path.name} pair {i + 1}", r) for i, r in enumerate(rows)]
    elif path.suffix.lower() == ".csv":
        reader = csv.DictReader(io.StringIO(text))
        fields = [f.strip() for f in (reader.fieldnames or [])]
        missing = [c for c in ("object", "hand") if c not in fields]
        if missing:
            raise BatchError(f"manifest {path}: the header row lacks the column(s) "
                             f"{', '.join(missing)}; it must name object and hand (and may "
                             "name scale, seed, repair)")
        numbered = []
        for i, raw in enumerate(reader):
            if None in raw:
                raise BatchError(f"{path.name} row {i + 2}: more values than header columns")
            row = {k.strip(): v for k, v in raw.items() if k is not None}
            if all(v is None or not str(v).strip() for v in row.values()):
                continue  # a blank line
            numbered.append((f"{path.name} row {i + 2}", row))
    else:
        raise BatchError(f"manifest {str(path)!r} must be a .csv or .json file")
    if not numbered:
        raise BatchError(f"manifest {path} lists no pairs")
    pairs, seen = [], {}
    for where, row in numbered:
        pair = _row_pair(row, where, base, seed)
        if pair.id in seen:
            raise BatchError(f"{where} repeats {seen[pair.id]} ({pair.id}); give it another "
                             "seed or remove it")
        seen[pair.id] = where
        pairs.append(pair)
    return pairs


# --------------------------------------------------------------------------- index


def _file_digest(ref: str, kind: str) -> str:
    """sha256 of the file a reference names (a built-in's asset file), or "" if none."""
    from genusgrasp._assets import assets_dir

    path = Path(ref)
    if not path.is_absolute():
        path = assets_dir() / kind / (f"{ref}.obj" if kind == "objects" else f"{ref}.xml")
    try:
        stat = path.stat()
    except OSError:
        return ""
    return _digest(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=4096)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    """sha256 of a file's bytes, kept while its modification time and size stay."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def config_hash(pair: Pair, config, hold_test: bool = False) -> str:
    """A digest of everything that decides a pair's result: the plan's settings, the
    pair's seed, scale and repair, ``hold_test``, and the mesh and hand files' bytes."""
    from genusgrasp.grasps import _jsonable

    blob = json.dumps({
        "pair": pair._asdict(), "config": _jsonable(dataclasses.asdict(config)),
        "hold_test": bool(hold_test), "object_file": _file_digest(pair.object, "objects"),
        "hand_file": _file_digest(pair.hand, "hands"),
    }, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def read_index(out_dir: str | os.PathLike) -> dict[str, dict]:
    """The latest index row of each pair id in ``out_dir/index.jsonl`` ({} if none).

    A row that does not parse (a run killed while appending it) is skipped."""
    path = Path(out_dir) / INDEX
    if not path.is_file():
        return {}
    rows: dict[str, dict] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("id"), str):
            rows[row["id"]] = row
    return rows


def _append_row(out_dir: Path, row: dict) -> None:
    """Append one row with one write, flushed to disk."""
    line = (json.dumps(row, sort_keys=True) + "\n").encode()
    path = out_dir / INDEX
    if path.is_file() and path.stat().st_size:
        with open(path, "rb") as fh:  # a torn last row: start on a fresh line
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                line = b"\n" + line
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- worker


def _plan_pair(hands: dict, pair: Pair, config, hold_test: bool) -> dict:
    """Plan one pair in this process; the result row, with the grasp file's bytes under
    ``"data"`` (None when it failed). ``hands`` caches loaded hands by reference."""
    import jax

    from genusgrasp.hands import load_hand
    from genusgrasp.objects import load_object
    from genusgrasp.planner import plan

    compiled = [0.0]

    def listen(event, duration, **_):
        if event in _COMPILE_EVENTS:
            compiled[0] += duration

    t0 = time.perf_counter()
    row: dict[str, Any] = {"status": "failed", "error": "", "candidates": 0, "grasps": 0,
                           "data": None}
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        if pair.hand not in hands:
            hands[pair.hand] = load_hand(pair.hand)
        obj = load_object(pair.object, scale=pair.scale, repair=pair.repair)
        t_load = time.perf_counter() - t0
        grasps = plan(hands[pair.hand], obj, config, seed=pair.seed, progress=False,
                      hold_test=hold_test)
        with tempfile.TemporaryDirectory(prefix="genusgrasp-batch-") as tmp:
            data = grasps.save(Path(tmp) / "grasps.npz").read_bytes()
        hist = grasps.history
        phys = hist.get("physics", {})
        opt = hist.get("optimisation", {})
        row.update(status="done", message=grasps.message, data=data, grasps=len(grasps),
                   candidates=int(opt.get("stable_grasps", 0)),
                   best_epsilon=float(grasps.epsilon.max()) if len(grasps) else 0.0,
                   seconds={"load": t_load,
                            "learning": float(sum(r.get("seconds", 0.0)
                                                  for r in hist.get("learning", []))),
                            "swarm": float(opt.get("seconds", 0.0)),
                            "physics": float(phys.get("seconds", 0.0))})
    except UserError as exc:
        row["error"] = str(exc)
    except OSError as exc:  # a file that cannot be read
        where = f" {exc.filename!r}" if exc.filename else ""
        row["error"] = f"cannot read{where}: {exc.strerror or exc}"
    except MemoryError:
        row["error"] = "out of memory; plan it with fewer samples or particles"
    except Exception as exc:  # a bug: keep the traceback in the row
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc()
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    row.setdefault("seconds", {})
    row["seconds"].update(total=time.perf_counter() - t0, compile=compiled[0])
    row["error"] = " ".join(str(row["error"]).split())  # one line
    return row


class _Worker:
    """The Ray actor behind each worker: plans pairs, keeping hands and compiled code."""

    def __init__(self) -> None:
        self.hands: dict = {}

    def where(self) -> tuple[str, int]:
        return socket.gethostname(), os.getpid()

    def plan(self, pair: Pair, config, hold_test: bool) -> dict:
        row = _plan_pair(self.hands, pair, config, hold_test)
        row["worker"] = "{}:{}".format(*self.where())
        return row


# --------------------------------------------------------------------------- driver


class BatchReport(NamedTuple):
    """What a batch run did (``BatchReport._asdict()`` is its JSON)."""

    out_dir: str
    pairs: int  # in the manifest
    skipped: int  # already done with the same configuration (or failed, not retried)
    done: int  # planned in this run
    failed: int  # recorded as failed in this run
    candidates: int  # stable grasps before the physics filter, this run
    grasps: int  # grasps returned (held the physics filter), this run
    seconds: float  # wall time of this run
    grasps_per_second: float
    workers: list  # per worker: worker, pairs, busy_seconds, compile_seconds, utilisation
    failures: list  # per failed pair: id, error
    message: str  # "" or why nothing ran


def _ray():
    try:
        import ray
    except ImportError:
        raise BatchError(_INSTALL) from None
    return ray


def connect(address: str | None = None, workers: int | None = None) -> bool:
    """Start a local Ray instance with ``workers`` CPUs, or join the cluster at ``address``
    (``"auto"``: the one ``ray start`` runs here). True if this call started Ray (the
    caller then calls ``ray.shutdown()``), False if it was already running."""
    ray = _ray()
    if ray.is_initialized():
        return False
    try:
        if address:
            ray.init(address=address, logging_level="warning", log_to_driver=False)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                     logging_level="warning", log_to_driver=False)
    except ConnectionError as exc:
        raise BatchError(f"cannot join the Ray cluster at {address!r}: {exc}; start one "
                         "with `ray start --head` or leave out --address") from None
    return True


def pending(pairs: list[Pair], out_dir: str | os.PathLike, config, hold_test: bool = False,
            retry_failed: bool = False) -> tuple[list[tuple[Pair, str]], int]:
    """The pairs still to plan, with their ``config_hash``, and the count skipped."""
    out_dir = Path(out_dir)
    index = read_index(out_dir)
    todo, skipped = [], 0
    for pair in pairs:
        digest = config_hash(pair, config, hold_test)
        row = index.get(pair.id)
        if row is not None and row.get("config_hash") == digest:
            done = row.get("status") == "done" and (out_dir / str(row.get("file"))).is_file()
            if done or (row.get("status") == "failed" and not retry_failed):
                skipped += 1
                continue
        todo.append((pair, digest))
    return todo, skipped


def run_batch(pairs: list[Pair], out_dir: str | os.PathLike, config=None, *,
              workers: int | None = None, address: str | None = None,
              hold_test: bool = False, retry_failed: bool = False, retries: int = RETRIES,
              progress: bool = True, on_dispatch=None) -> BatchReport:
    """Plan every pair not done yet on Ray workers, writing ``out_dir`` (module docstring).

    Args:
        pairs: the manifest's pairs (:func:`read_manifest`).
        out_dir: the dataset folder (created if missing).
        config: ``PlanConfig`` of every plan (default: the paper's budget).
        workers: worker processes (default: the cluster's CPUs).
        address: a Ray cluster to join; None starts a local one (unless Ray is running).
        hold_test: ``plan(..., hold_test=True)``: keep grasps that hold all six 2 s pulls.
        retry_failed: re-run pairs recorded as failed with the same configuration.
        retries: re-runs of a pair whose worker died before it is recorded as failed.
        progress: a progress bar across pairs.
        on_dispatch: ``f(pair, worker_host, worker_pid)``, called as a pair is sent to a
            worker (monitoring; the tests' fault injection).

    Returns:
        :class:`BatchReport`.
    """
    from genusgrasp.planner import PlanConfig

    config = config if config is not None else PlanConfig()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BatchError(f"--out {str(out)!r} is a file; give a folder for the dataset")
    (out / GRASP_DIR).mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise BatchError(f"--out {str(out)!r} is not writable")
    todo, skipped = pending(pairs, out, config, hold_test, retry_failed)
    if not todo:
        failed = sum(r.get("status") == "failed" for r in read_index(out).values())
        note = (f" ({failed} recorded as failed; --retry-failed re-runs them)"
                if failed else "")
        return BatchReport(str(out), len(pairs), skipped, 0, 0, 0, 0, 0.0, 0.0, [], [],
                           f"nothing to do: all {len(pairs)} pairs are already in "
                           f"{out / INDEX} with this configuration{note}")
    ray = _ray()
    started = connect(address, workers)
    try:
        return _run(ray, todo, out, config, len(pairs), skipped, workers, hold_test,
                    retries, progress, on_dispatch)
    finally:
        if started:
            ray.shutdown()


#: Seconds a worker may take to start or restart (a new process importing JAX) before the
#: batch gives up on it.
START_TIMEOUT = 600.0


def _answer(ray, pool: list, w: int, actor) -> tuple[str, int]:
    """Host and pid of worker ``w`` once it answers. While Ray restarts it, it is briefly
    unavailable; one that is gone for good is replaced by a new worker."""
    deadline = time.monotonic() + START_TIMEOUT
    while True:
        try:
            return tuple(ray.get(pool[w].where.remote(), timeout=START_TIMEOUT))
        except ray.exceptions.RayActorError as exc:
            if time.monotonic() > deadline:
                raise BatchError(f"a Ray worker did not start within {START_TIMEOUT:.0f} s "
                                 f"({type(exc).__name__}); check the cluster's logs") from None
            if isinstance(exc, ray.exceptions.ActorUnavailableError):
                time.sleep(0.5)  # restarting
            else:
                pool[w] = actor.remote()


def _run(ray, todo, out, config, n_pairs, skipped, workers, hold_test, retries, progress,
         on_dispatch) -> BatchReport:
    from tqdm.auto import tqdm

    cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    if workers and workers > cpus:  # an actor beyond the CPUs would never be scheduled
        warnings.warn(f"the Ray cluster has {cpus} CPUs; running {cpus} workers, not "
                      f"{workers}", stacklevel=3)
    n_workers = max(1, min(workers or cpus, cpus, len(todo)))
    actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(_Worker)
    pool = [actor.remote() for _ in range(n_workers)]
    queues: dict[str, deque] = {}
    for pair, digest in todo:
        queues.setdefault(pair.hand, deque()).append((pair, digest, 1))
    last_hand: list[str | None] = [None] * n_workers
    where: list[tuple[str, int] | None] = [None] * n_workers
    running: dict = {}
    stats: dict[str, dict] = {}
    done = failed = candidates = grasps = 0
    failures: list[dict] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(todo), desc="pairs", unit="pair", disable=not progress)

    def next_job(w: int):
        hand = last_hand[w]
        if hand not in queues:
            busy = {last_hand[v] for v, _, _ in running.values()}
            hand = max(queues, key=lambda h: (h not in busy, len(queues[h])))
        job = queues[hand].popleft()
        if not queues[hand]:
            del queues[hand]
        return job

    def dispatch(w: int) -> None:
        pair, digest, attempt = next_job(w)
        last_hand[w] = pair.hand
        if where[w] is None:  # a new worker, or one Ray restarts: wait until it answers
            where[w] = _answer(ray, pool, w, actor)
        if on_dispatch is not None:
            on_dispatch(pair, *where[w])
        ref = pool[w].plan.remote(pair, config, hold_test)
        running[ref] = (w, (pair, digest, attempt), time.time())

    def record(pair: Pair, digest: str, attempt: int, row: dict) -> None:
        nonlocal done, failed, candidates, grasps
        data = row.pop("data", None)
        row.update(id=pair.id, pair=pair._asdict(), config_hash=digest, attempts=attempt,
                   hold_test=bool(hold_test), finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        if row["status"] == "done":
            name = f"{GRASP_DIR}/{pair.stem(digest)}.npz"
            atomic_write_bytes(out / name, data)
            row["file"] = name
            done += 1
            candidates += row["candidates"]
            grasps += row["grasps"]
        else:
            failed += 1
            failures.append({"id": pair.id, "error": row["error"]})
        _append_row(out, row)
        bar.update(1)
        bar.set_postfix(done=done, failed=failed, grasps=grasps)

    try:
        for w in range(n_workers):
            if queues:
                dispatch(w)
        while running:
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
            for ref in ready:
                w, (pair, digest, attempt), began = running.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # not a worker death: no retry
                    row = {"status": "failed", "error": " ".join(str(exc).split())[:500],
                           "seconds": {"total": time.time() - began}}
                except ray.exceptions.RayError as exc:  # the worker died: killed, OOM
                    where[w] = None  # Ray restarts it, with another process
                    if attempt <= retries:
                        queues.setdefault(pair.hand, deque()).appendleft(
                            (pair, digest, attempt + 1))
                        last_hand[w] = pair.hand
                    else:
                        row = {"status": "failed", "seconds": {"total": time.time() - began},
                               "error": f"its worker died on all {attempt} attempts "
                                        f"(killed or out of memory): "
                                        f"{type(exc).__name__}"}
                        record(pair, digest, attempt, row)
                    if queues:
                        dispatch(w)
                    continue
                s = stats.setdefault(row.get("worker", f"worker {w}"),
                                     {"pairs": 0, "busy_seconds": 0.0, "compile_seconds": 0.0})
                s["pairs"] += 1
                s["busy_seconds"] += row["seconds"].get("total", 0.0)
                s["compile_seconds"] += row["seconds"].get("compile", 0.0)
                record(pair, digest, attempt, row)
                if queues:
                    dispatch(w)
    finally:
        bar.close()
        for worker in pool:  # ends the workers' processes, and any pair still running
            ray.kill(worker)
    wall = time.perf_counter() - t0
    per_worker = [{"worker": k, **v, "utilisation": v["busy_seconds"] / wall if wall else 0.0}
                  for k, v in sorted(stats.items())]
    return BatchReport(str(out), n_pairs, skipped, done, failed, candidates, grasps, wall,
                       grasps / wall if wall else 0.0, per_worker, failures, "")


# --------------------------------------------------------------------------- dataset


class Dataset(NamedTuple):
    """All grasps of a batch folder as one table, one row per grasp.

    Arrays padded to the widest hand (NaN) and the most contacts (mask False):
    ``poses`` (n, P), ``qpos`` (n, Q), ``pose_size`` (n,), ``epsilon`` (n,),
    ``pulls_held`` (n,) (-1: not run), ``settle`` (n, 3), ``contact_points`` and
    ``contact_normals`` (n, C, 3), ``contact_mask`` (n, C); ``pair`` (n,) indexes
    ``pairs``, the index rows of the pairs that are done (object, hand, seed, scale, file).
    """

    pair: np.ndarray
    grasp: np.ndarray  # (n,) the grasp's index in its pair's file
    poses: np.ndarray
    qpos: np.ndarray
    pose_size: np.ndarray
    epsilon: np.ndarray
    pulls_held: np.ndarray
    settle: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    contact_mask: np.ndarray
    pairs: list  # index rows of the done pairs
    failed: list  # index rows of the failed pairs


def _pad(arrays: list[np.ndarray], width: tuple[int, ...], fill) -> np.ndarray:
    out = []
    for a in arrays:
        pad = [(0, 0)] + [(0, w - s) for s, w in zip(a.shape[1:], width, strict=True)]
        out.append(np.pad(a, pad, constant_values=fill))
    return np.concatenate(out) if out else np.zeros((0, *width))


def load_dataset(out_dir: str | os.PathLike) -> Dataset:
    """Every grasp of every done pair in ``out_dir`` (see :class:`Dataset`)."""
    from genusgrasp.grasps import load_grasps

    out = Path(out_dir)
    if not (out / INDEX).is_file():
        raise BatchError(f"{str(out)!r} holds no {INDEX}; give the folder a batch wrote")
    rows = list(read_index(out).values())
    done = [r for r in rows if r.get("status") == "done"]
    sets = []
    for row in done:
        path = out / str(row.get("file"))
        if not path.is_file():
            raise BatchError(f"{path} is listed in {out / INDEX} but missing; run the batch "
                             "again to re-plan it")
        sets.append(load_grasps(path))
    if not sets:
        width_p = width_q = contacts = 0
    else:
        width_p = max(g.poses.shape[1] for g in sets)
        width_q = max(g.qpos.shape[1] for g in sets)
        contacts = max(g.contact_mask.shape[1] for g in sets)
    n = [len(g) for g in sets]
    return Dataset(
        pair=np.repeat(np.arange(len(sets)), n).astype(np.int64),
        grasp=np.concatenate([np.arange(k) for k in n]).astype(np.int64) if sets
        else np.zeros(0, np.int64),
        poses=_pad([g.poses for g in sets], (width_p,), np.nan),
        qpos=_pad([g.qpos for g in sets], (width_q,), np.nan),
        pose_size=np.repeat([g.poses.shape[1] for g in sets], n).astype(np.int64),
        epsilon=_pad([g.epsilon for g in sets], (), 0.0),
        pulls_held=_pad([np.asarray(g.pulls_held, np.int64) for g in sets], (), -1)
        .astype(np.int64),
        settle=_pad([g.settle for g in sets], (3,), np.nan),
        contact_points=_pad([g.contact_points for g in sets], (contacts, 3), 0.0),
        contact_normals=_pad([g.contact_normals for g in sets], (contacts, 3), 0.0),
        contact_mask=_pad([g.contact_mask for g in sets], (contacts,), False).astype(bool),
        pairs=done, failed=[r for r in rows if r.get("status") == "failed"])


def export_dataset(data: Dataset, path: str | os.PathLike) -> Path:
    """Write ``data`` to ``path`` atomically: ``.npz`` (the arrays, plus ``object``,
    ``hand``, ``seed`` per row and ``pairs`` as JSON) or ``.parquet`` (one row per grasp,
    ragged columns as lists; needs pyarrow, in the ``cluster`` extra)."""
    path = Path(path)
    pairs = data.pairs
    per_row = {
        "object": np.array([pairs[p]["pair"]["object"] for p in data.pair], dtype=str),
        "hand": np.array([pairs[p]["pair"]["hand"] for p in data.pair], dtype=str),
        "seed": np.array([pairs[p]["pair"]["seed"] for p in data.pair], dtype=np.int64),
        "scale": np.array([pairs[p]["pair"]["scale"] or 1.0 for p in data.pair], np.float64),
    }
    arrays = {k: v for k, v in data._asdict().items() if isinstance(v, np.ndarray)}
    if path.suffix.lower() == ".npz":
        with atomic_path(path) as tmp:
            np.savez_compressed(tmp, **arrays, **per_row,
                                pairs=np.array(json.dumps(pairs, sort_keys=True)))
        return path
    if path.suffix.lower() != ".parquet":
        raise BatchError(f"--out {str(path)!r} must end in .npz or .parquet")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise BatchError('writing Parquet needs pyarrow: pip install "genusgrasp[cluster]", '
                         "or write .npz") from None
    n = len(data.pair)
    table = {**per_row, "pair": data.pair, "grasp": data.grasp, "epsilon": data.epsilon,
             "pulls_held": data.pulls_held,
             "pose": [data.poses[i, :data.pose_size[i]].tolist() for i in range(n)],
             "qpos": [data.qpos[i][np.isfinite(data.qpos[i])].tolist() for i in range(n)],
             "settle": data.settle.tolist(),
             "contact_points": [data.contact_points[i][data.contact_mask[i]].tolist()
                                for i in range(n)],
             "contact_normals": [data.contact_normals[i][data.contact_mask[i]].tolist()
                                 for i in range(n)]}
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(table), tmp)
    return path
