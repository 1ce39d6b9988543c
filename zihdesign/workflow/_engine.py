"""The parallel engine: an in-memory map and file-backed chunks on Dask, or in-process.

Two entry points share one place that creates and tears down a Dask client
(:func:`dask_client`):

* :func:`map_tasks` maps a picklable function over a list of tasks and returns the
  results in task order, exactly what a serial loop returns;
* :func:`run_chunks` runs one function per chunk of runs, writes each finished chunk
  atomically as ``OUT/runs/chunk-NNNNN.parquet`` together with a manifest, and can
  resume: finished chunks are re-checked and kept.

``workers=1`` runs everything in this process without importing Dask (debugging,
tests, small jobs); otherwise an embedded ``dask.distributed.LocalCluster`` with one
single-threaded worker process per core is started, or the existing cluster at
``scheduler="tcp://HOST:PORT"`` (or the environment variable ``ZIHDESIGN_SCHEDULER``)
is used unchanged. Dask re-runs the task of a worker that dies (and, up to
:data:`RETRIES` times, one that raised); the driver writes every chunk exactly once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import secrets
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from zihdesign._core.io import prepare_out, to_jsonable, write_atomic
from zihdesign._core.progress import bar
from zihdesign._core.warnings import warn
from zihdesign.errors import OutputError, SimulationError

__all__ = [
    "CONNECT_TIMEOUT",
    "MANIFEST_NAME",
    "RETRIES",
    "STARTUP_TIMEOUT",
    "Chunk",
    "ChunkRun",
    "chunk_path",
    "dask_client",
    "default_workers",
    "map_tasks",
    "meta_hash",
    "read_chunk",
    "read_manifest",
    "read_stamped",
    "run_chunks",
]

#: The environment variable naming an existing Dask scheduler (``tcp://HOST:PORT``).
SCHEDULER_ENV = "ZIHDESIGN_SCHEDULER"
#: Seconds allowed for the embedded LocalCluster to start.
STARTUP_TIMEOUT = 60.0
#: Seconds allowed for an existing scheduler (``--scheduler``) to answer: a live one
#: answers in milliseconds, so a wrong address fails fast.
CONNECT_TIMEOUT = 10.0
#: Times Dask re-runs a task that raised (a task whose worker died is re-run anyway).
RETRIES = 2
#: The manifest of a chunked run, inside ``OUT/runs/``.
MANIFEST_NAME = "manifest.json"
#: Seconds between rewrites of the manifest while chunks arrive (and one at the end).
MANIFEST_EVERY = 2.0
_MANIFEST_FORMAT = "zihdesign-chunks"
_META_KEY = b"zihdesign.meta"
_CHUNK_KEY = b"zihdesign.chunk"


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _scheduler(scheduler: str | None) -> str | None:
    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address is not None and "://" not in address:
        raise SimulationError(
            f"must be an address like tcp://HOST:PORT, got {address!r}", field="scheduler"
        )
    return address


#: Most local worker processes per core: each is a Python process of ~300 MB, and past a
#: few per core they only compete for it (100,000 asked for were killed by the kernel).
WORKERS_PER_CORE = 4


def _check_workers(workers: int | None) -> int | None:
    if workers is None:
        return None
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise SimulationError(f"must be an integer >= 1, got {workers!r}", field="workers")
    most = WORKERS_PER_CORE * default_workers()
    if workers > most:
        raise SimulationError(
            f"must be <= {most} ({WORKERS_PER_CORE} per core of this machine), got {workers}; "
            "for more, start a cluster and pass --scheduler tcp://HOST:PORT",
            field="workers",
        )
    return int(workers)


def _in_process(workers: int | None, scheduler: str | None) -> bool:
    # an explicit scheduler wins; workers=1 otherwise means "no Dask" even when the
    # environment names a cluster (the debugging switch must always work)
    return scheduler is None and workers == 1


def _local_cluster(cls, workers: int):
    return cls(n_workers=workers, threads_per_worker=1, processes=True,
               dashboard_address=None, silence_logs=logging.ERROR, host="127.0.0.1")


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A ``dask.distributed.Client``, closed (and its cluster stopped) on exit.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the embedded LocalCluster (default: one per core); ignored
        with a scheduler.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing scheduler (default: the environment variable
        ``ZIHDESIGN_SCHEDULER``, else an embedded LocalCluster).

    Raises
    ------
    SimulationError
        The cluster did not start within :data:`STARTUP_TIMEOUT` seconds, or the
        scheduler did not answer within :data:`CONNECT_TIMEOUT` seconds.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    address = _scheduler(scheduler)
    workers = _check_workers(workers) or default_workers()
    # Dask logs every worker start/stop at INFO on stderr; the CLI's output is ours
    for name in ("distributed", "dask"):
        logging.getLogger(name).setLevel(logging.ERROR)
    cluster = client = None
    limit = STARTUP_TIMEOUT if address is None else CONNECT_TIMEOUT
    timeout = f"{limit:g}s"
    with dask.config.set({"distributed.comm.timeouts.connect": timeout,
                          "distributed.scheduler.allowed-failures": 3 + RETRIES,
                          "distributed.worker.daemon": False}):
        try:
            if address is None:
                with warnings.catch_warnings():
                    # the scheduler's HTTP endpoint moves to a free port when 8787 is
                    # taken (another cluster on this machine): nothing to tell the user
                    warnings.filterwarnings("ignore", message="Port .* is already in use")
                    cluster = _local_cluster(LocalCluster, workers)
                client = Client(cluster, timeout=timeout)
            else:
                client = Client(address, timeout=timeout)
                try:
                    # a scheduler without workers would take the tasks and never run them
                    client.wait_for_workers(1, timeout=STARTUP_TIMEOUT)
                except TimeoutError:
                    client.close(timeout=10)
                    raise SimulationError(
                        f"the scheduler at {address} has no workers (none joined within "
                        f"{STARTUP_TIMEOUT:g} s); start one with `dask worker {address} "
                        "--nthreads 1`", field="scheduler") from None
        except OSError as exc:  # includes the TimeoutError of an unreachable scheduler
            if cluster is not None:
                cluster.close()
            where = address or f"a LocalCluster of {workers} workers"
            raise SimulationError(
                f"cannot reach {where} within {limit:g} s ({exc})",
                field="scheduler" if address else "workers",
            ) from None
        try:
            yield client
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=10)
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=10)


def map_tasks(
    func: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
    desc: str = "",
) -> list:
    """``[func(t) for t in tasks]``, computed in parallel, in task order.

    Parameters
    ----------
    func : callable
        A top-level (picklable) function of one task.
    tasks : sequence
        Small picklable objects.
    workers : int, optional
        ``1``: a plain loop in this process (no Dask); default one worker process per
        core in an embedded LocalCluster.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing cluster (default ``ZIHDESIGN_SCHEDULER``).
    progress : bool
        A bar with one step per task on a terminal.
    desc : str
        The bar's text.

    Returns
    -------
    list
        ``func(tasks[i])`` at position ``i``.
    """
    tasks = list(tasks)
    workers = _check_workers(workers)
    local = _in_process(workers, scheduler)  # before the environment's scheduler counts
    address = None if local else _scheduler(scheduler)
    results: list[Any] = [None] * len(tasks)
    with bar(desc or "tasks", len(tasks), progress=progress) as b:
        if local or not tasks:
            for i, t in enumerate(tasks):
                results[i] = func(t)
                b.advance()
            return results
        from dask.distributed import as_completed

        with dask_client(workers, address) as client:
            futures = client.map(func, tasks, pure=False, retries=RETRIES)
            index = {f.key: i for i, f in enumerate(futures)}
            try:
                for fut in as_completed(futures):
                    results[index[fut.key]] = fut.result()
                    b.advance()
            finally:
                client.cancel([f for f in futures if not f.done()])
    return results


# ============================================================================ chunks
@dataclass(frozen=True)
class Chunk:
    """A block of runs handled by one call of the chunk function.

    Attributes
    ----------
    id : int
        The chunk's number (its file is ``chunk-{id:05d}.parquet``).
    runs : tuple of int
        The run ids the chunk's table must hold, one row each.
    info : dict
        Anything else the chunk function needs (e.g. the sweep point).
    """

    id: int
    runs: tuple[int, ...]
    info: Mapping[str, Any]


@dataclass(frozen=True)
class ChunkRun:
    """The outcome of :func:`run_chunks`.

    Attributes
    ----------
    out : Path
        The ``runs`` folder.
    files : tuple of Path
        Every chunk file, in chunk order.
    written, kept : tuple of int
        Chunk ids computed now, and found finished and valid (``resume``).
    runs : int
        Rows over all chunks.
    seconds : float
        Wall time of this call.
    """

    out: Path
    files: tuple[Path, ...]
    written: tuple[int, ...]
    kept: tuple[int, ...]
    runs: int
    seconds: float
    computed: int = 0

    @property
    def manifest(self) -> Path:
        """``runs/manifest.json``."""
        return self.out / MANIFEST_NAME

    @property
    def runs_per_second(self) -> float:
        """Runs computed now per second of wall time."""
        return self.computed / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "out": str(self.out),
            "files": [str(p) for p in self.files],
            "written": list(self.written),
            "kept": list(self.kept),
            "runs": self.runs,
            "seconds": self.seconds,
            "computed": self.computed,
        }

    def __repr__(self) -> str:
        return (f"ChunkRun({self.out}, {len(self.files)} chunks: {len(self.written)} written, "
                f"{len(self.kept)} kept, {self.runs} runs, {self.seconds:.2f} s)")


def _identity(x: Any) -> Any:
    return x


def meta_hash(meta: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``meta`` (what a chunk file is stamped with)."""
    text = json.dumps(to_jsonable(meta), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def chunk_path(folder: Path, chunk_id: int) -> Path:
    """``folder/chunk-{chunk_id:05d}.parquet``."""
    return Path(folder) / f"chunk-{chunk_id:05d}.parquet"


def read_manifest(folder: str | Path) -> dict | None:
    """The manifest in ``folder`` (the ``runs`` folder), or None when there is none.

    Raises
    ------
    OutputError
        The file is not a manifest (unreadable JSON or another format).
    """
    path = Path(folder) / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OutputError(f"{path} is not a readable manifest ({exc})", field="resume") from None
    if not isinstance(doc, dict) or doc.get("format") != _MANIFEST_FORMAT:
        raise OutputError(f"{path} is not a zihdesign chunk manifest", field="resume")
    if not isinstance(doc.get("meta", {}), dict) or not isinstance(doc.get("done", {}), dict):
        raise OutputError(f"{path} is damaged (its meta or done entries are not tables)",
                          field="resume")
    return doc


def _to_table(result: Any):
    import pyarrow as pa

    if isinstance(result, pa.Table):
        return result
    return pa.Table.from_pandas(result, preserve_index=False)


def _parquet_bytes(table, meta_digest: str, chunk_id: int) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    md = dict(table.schema.metadata or {})
    md[_META_KEY] = meta_digest.encode()
    md[_CHUNK_KEY] = str(chunk_id).encode()
    sink = pa.BufferOutputStream()
    pq.write_table(table.replace_schema_metadata(md), sink)
    return sink.getvalue().to_pybytes()


def read_stamped(path: str | Path, meta_digest: str, chunk_id: int):
    """The table of a chunk file stamped for ``meta_digest`` and ``chunk_id``, or None
    (with the reason in a warning) when it is missing, damaged or another job's."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        return None
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for damaged files
        warn(f"{path} is damaged ({type(exc).__name__}); its rows are left out")
        return None
    md = table.schema.metadata or {}
    if md.get(_META_KEY) != meta_digest.encode() or md.get(_CHUNK_KEY) != str(chunk_id).encode():
        warn(f"{path} was written for another campaign or chunk; its rows are left out")
        return None
    return table


def read_chunk(path: str | Path, chunk: Chunk, meta_digest: str, *, run_column: str = "run"):
    """The chunk file's table after checking it belongs to ``chunk`` of this run.

    Returns
    -------
    pyarrow.Table or None
        None (with the reason in a warning) when the file is missing, unreadable,
        stamped for another run or chunk, or its run ids are not exactly ``chunk.runs``.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        return None
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for damaged files
        warn(f"{path} is damaged ({type(exc).__name__}); computing the chunk again")
        return None
    md = table.schema.metadata or {}
    why = None
    if md.get(_META_KEY) != meta_digest.encode() or md.get(_CHUNK_KEY) != str(chunk.id).encode():
        why = "written for another campaign or chunk"
    elif table.num_rows != len(chunk.runs) or run_column not in table.column_names:
        why = f"{table.num_rows} rows, expected {len(chunk.runs)}"
    elif sorted(table.column(run_column).to_pylist()) != sorted(chunk.runs):
        why = "its run ids differ from the chunk's"
    if why is not None:
        warn(f"{path} is not this chunk's result ({why}); computing the chunk again")
        return None
    return table


def _manifest_doc(meta: Mapping[str, Any], digest: str, chunks: Sequence[Chunk],
                  done: Mapping[int, dict]) -> dict:
    return {
        "format": _MANIFEST_FORMAT,
        "version": 1,
        "meta_sha256": digest,
        "meta": to_jsonable(meta),
        "chunks": len(chunks),
        "runs": sum(len(c.runs) for c in chunks),
        "done": {f"{k:05d}": v for k, v in sorted(done.items())},
    }


def _prepare(folder: Path, meta: Mapping[str, Any], digest: str, resume: bool) -> None:
    doc = read_manifest(folder)
    leftovers = sorted(folder.glob("chunk-*.parquet"))
    if doc is None:
        if leftovers and not resume:
            raise OutputError(
                f"{folder} holds chunk files without a manifest; use another -o folder",
                field="resume",
            )
        return
    if doc.get("meta_sha256") != digest:
        old = doc.get("meta") or {}
        diff = sorted(k for k in set(old) | set(to_jsonable(meta))
                      if old.get(k) != to_jsonable(meta).get(k))
        what = ", ".join(diff) or "its settings"
        raise OutputError(
            f"{folder / MANIFEST_NAME} belongs to another campaign (different {what}); "
            "--resume continues only the same spec, seed, runs, chunk and sweep: use "
            "another -o folder",
            field="resume",
        )
    if not resume:
        raise OutputError(
            f"{folder} already holds this campaign's chunks; pass --resume to continue it "
            "or use another -o folder",
            field="resume",
        )


def run_chunks(
    func: Callable[[Any, Chunk], Any],
    payload: Any,
    chunks: Sequence[Chunk],
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = False,
    meta: Mapping[str, Any] | None = None,
    desc: str = "runs",
    run_column: str = "run",
) -> ChunkRun:
    """Run ``func(payload, chunk)`` for every chunk and keep each result as a Parquet file.

    Each result (a pandas DataFrame or pyarrow Table with one row per run, the run ids
    in ``run_column``) is written by this process as ``out_dir/chunk-NNNNN.parquet``
    (a temporary name beside it, then a rename) as soon as it arrives, and the
    manifest ``out_dir/manifest.json`` (``meta``, the chunk count, the finished chunks
    with their row counts) is rewritten atomically after it.

    Parameters
    ----------
    func : callable
        A top-level (picklable) function ``func(payload, chunk) -> table``.
    payload : object
        Small and picklable; sent to the workers once.
    chunks : sequence of Chunk
        Unique ids.
    out_dir : path
        The folder of the chunk files (created).
    workers, scheduler :
        As in :func:`map_tasks`.
    resume : bool
        Keep chunk files whose content checks out (stamp, row count, run ids) and
        compute only the others. Without it, a folder that already holds chunks is an
        error; with it, a manifest of another ``meta`` is an error.
    progress : bool
        A bar counting runs, with runs/s.
    meta : dict
        What identifies the job (spec hash, seed, chunking, ...), JSON-ready.

    Returns
    -------
    ChunkRun

    Raises
    ------
    OutputError
        The folder holds another job's or, without ``resume``, this job's chunks.

    Notes
    -----
    On SIGINT / SIGTERM (KeyboardInterrupt or any BaseException in the driver) nothing
    more is submitted, pending tasks are cancelled, the cluster is torn down, and every
    chunk finished so far stays on disk with its manifest entry; the exception goes on.
    """
    t0 = time.perf_counter()
    workers = _check_workers(workers)  # before anything is written to the folder
    meta = dict(meta or {})
    digest = meta_hash(meta)
    ids = [c.id for c in chunks]
    if len(set(ids)) != len(ids):
        raise SimulationError("chunk ids must be unique", field="chunk")
    folder = prepare_out(out_dir, what="out")
    _prepare(folder, meta, digest, resume)
    mine = {chunk_path(folder, i).name for i in ids}
    for stale in sorted(folder.glob("chunk-*.parquet")):
        if stale.name not in mine:
            # only reachable with resume (otherwise _prepare refused the folder): a file
            # no chunk of this job will write must not be read back as one of its rows
            warn(f"{stale} is not a chunk of this campaign; removing it")
            stale.unlink()
    done: dict[int, dict] = {}
    kept: list[int] = []
    todo: list[Chunk] = []
    for c in chunks:
        table = read_chunk(chunk_path(folder, c.id), c, digest, run_column=run_column) \
            if resume else None
        if table is not None:
            done[c.id] = {"rows": table.num_rows}
            kept.append(c.id)
        else:
            todo.append(c)
    written: list[int] = []
    computed = [0]
    total = sum(len(c.runs) for c in chunks)

    saved = [time.monotonic()]

    def save_manifest() -> None:
        write_atomic(folder / MANIFEST_NAME,
                     json.dumps(_manifest_doc(meta, digest, chunks, done), indent=1))
        saved[0] = time.monotonic()

    def finish(c: Chunk, result: Any, b, started: float) -> None:
        table = _to_table(result)
        got = table.column(run_column).to_pylist() if run_column in table.column_names else []
        if sorted(got) != sorted(c.runs):
            raise SimulationError(
                f"chunk {c.id} returned run ids {got[:5]}..., expected {list(c.runs)[:5]}...",
                field="chunk",
            )
        write_atomic(chunk_path(folder, c.id), _parquet_bytes(table, digest, c.id))
        done[c.id] = {"rows": table.num_rows}
        written.append(c.id)
        if time.monotonic() - saved[0] >= MANIFEST_EVERY:
            save_manifest()
        computed[0] += len(c.runs)
        rate = computed[0] / max(time.perf_counter() - started, 1e-9)
        b.advance(len(c.runs), description=f"{desc} ({rate:,.1f} runs/s)")

    save_manifest()
    local = _in_process(workers, scheduler)  # before the environment's scheduler counts
    address = None if local else _scheduler(scheduler)
    with contextlib.ExitStack() as stack:
        # the manifest is rewritten at most every MANIFEST_EVERY seconds while chunks
        # arrive (a full rewrite per chunk is quadratic in the chunk count) and always at
        # the end, also on an interrupt; a resume trusts the checked files, not it
        stack.callback(save_manifest)
        _run_todo(func, payload, todo, chunks, done, desc, total, progress, local, workers,
                  address, digest, finish)
    files = tuple(chunk_path(folder, i) for i in ids)
    return ChunkRun(folder, files, tuple(written), tuple(kept), total,
                    time.perf_counter() - t0, computed[0])


def _run_todo(func, payload, todo, chunks, done, desc, total, progress, local, workers,
              address, digest, finish) -> None:
    with bar(desc, total, progress=progress) as b:
        b.advance(sum(len(c.runs) for c in chunks if c.id in done))
        started = time.perf_counter()
        if local or not todo:
            for c in todo:
                finish(c, func(payload, c), b, started)
        else:
            from dask.distributed import as_completed

            with dask_client(workers, address) as client:
                # a fresh token per call: a resumed run on a long-lived cluster must not
                # meet the cancelled tasks of the run it continues under the same keys
                token = secrets.token_hex(4)
                # the payload is sent once, as a task of its own, not with every chunk;
                # not scattered: scattered data has no lineage and dies with the worker
                # that holds it, a task's result is computed again elsewhere
                remote = client.submit(_identity, payload, pure=False,
                                       key=f"zihdesign-payload-{digest[:8]}-{token}")
                futures = [client.submit(func, remote, c, pure=False, retries=RETRIES,
                                         key=f"zihdesign-chunk-{digest[:8]}-{token}-{c.id}")
                           for c in todo]
                by_key = {f.key: c for f, c in zip(futures, todo, strict=True)}
                try:
                    for fut in as_completed(futures):
                        finish(by_key[fut.key], fut.result(), b, started)
                finally:
                    # interrupted or failed: stop everything still queued; finished
                    # chunks are on disk already
                    with contextlib.suppress(Exception):
                        client.cancel([f for f in futures if not f.done()], force=True)
