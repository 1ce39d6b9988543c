"""Campaigns on real Dask clusters (issue 12, item 6).

A two-worker LocalCluster; an external ``dask scheduler`` and ``dask worker`` started as
separate processes on 127.0.0.1 and used through ``--scheduler`` (and
``ZIHDESIGN_SCHEDULER``); a worker killed with SIGKILL mid-campaign while a second one
lives; SIGTERM to ``zihdesign campaign`` and then ``--resume``. Each asserts every run
id exactly once and rows equal to an uninterrupted in-process (serial) run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from _cli import ROOT, env
from campaign_data import auv_campaign_spec

import zihdesign as z
from zihdesign.workflow import map_tasks

pytestmark = pytest.mark.slow

def _spec_text(sizes: dict) -> str:
    return auv_campaign_spec("AUV campaign cluster test", seed=11, **sizes)


#: A campaign of many chunks (60, some 5 s in one process): the interruptions below
#: freeze the process that computes (SIGSTOP) before they check what is left, so the
#: tests do not depend on how fast a chunk is.
SLOW = {"steps": 4000, "runs": 1200, "chunk": 20}
FAST = {"steps": 150, "runs": 16, "chunk": 3}
TIMES = ["wall_time", "baseline_wall_time"]
DEADLINE = 120.0


def _rows(c) -> pd.DataFrame:
    rows = c.runs_table()
    return rows.drop(columns=[t for t in TIMES if t in rows.columns])


def _spec(tmp: Path, sizes: dict) -> Path:
    p = tmp / f"spec-{sizes['steps']}-{sizes['runs']}.toml"
    p.write_text(_spec_text(sizes))
    return p


@pytest.fixture(scope="module")
def fast(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fast")
    spec = _spec(tmp, FAST)
    return spec, _rows(z.campaign(spec, out=tmp / "serial", workers=1))


@pytest.fixture(scope="module")
def slow(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("slow")
    spec = _spec(tmp, SLOW)
    return spec, _rows(z.campaign(spec, out=tmp / "serial", workers=1))


def _exactly_once(rows: pd.DataFrame, runs: int) -> None:
    assert sorted(rows["run"].tolist()) == list(range(runs))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout=20)


@contextlib.contextmanager
def external_cluster(n_workers: int):
    """``dask scheduler`` and ``n_workers`` x ``dask worker`` processes on 127.0.0.1.

    Yields the address, the worker processes and a function that starts one more.
    """
    from dask.distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env(),
             "cwd": ROOT}
    procs = [subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
         "--port", str(port), "--no-dashboard"], **quiet)]
    workers: list[subprocess.Popen] = []

    def add_worker() -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
             "--nthreads", "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
            **quiet)
        procs.append(p)
        workers.append(p)
        return p

    try:
        for _ in range(n_workers):
            add_worker()
        with Client(address, timeout=60) as client:
            client.wait_for_workers(n_workers, timeout=90)
        yield address, workers, add_worker
    finally:
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGCONT)
            _kill(p)


def _wait_registered(address: str, n: int) -> None:
    from dask.distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(n, timeout=90)


def _chunks_on_disk(out: Path) -> int:
    return len(list((out / "runs").glob("chunk-*.parquet")))


def _cli(*args, timeout=DEADLINE) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zihdesign", *map(str, args)],
                          capture_output=True, text=True, env=env(), cwd=ROOT,
                          timeout=timeout)


def _wait_for_chunks(folder: Path, n: int, proc: subprocess.Popen) -> None:
    t0 = time.monotonic()
    while len(list(folder.glob("chunk-*.parquet"))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < DEADLINE, "no chunk was written in time"
        time.sleep(0.05)


def _square(x):
    return x * x


def test_map_tasks_on_a_local_cluster_equals_the_serial_loop():
    tasks = list(range(-7, 13))
    assert map_tasks(_square, tasks, workers=2) == [t * t for t in tasks]


def test_two_worker_local_cluster_gives_the_serial_rows(fast, tmp_path):
    spec, ref = fast
    c = z.campaign(spec, out=tmp_path, workers=2, chunk=5)
    rows = _rows(c)
    _exactly_once(rows, FAST["runs"])
    pd.testing.assert_frame_equal(rows, ref)


def test_external_scheduler_through_the_cli_and_the_environment(fast, tmp_path, monkeypatch):
    spec, ref = fast
    with external_cluster(1) as (address, _, _):
        res = _cli("campaign", spec, "-o", tmp_path / "cli", "--scheduler", address, "--json")
        assert res.returncode == 0, res.stderr
        doc = json.loads(res.stdout)
        assert len(doc["chunks"]["written"]) == -(-FAST["runs"] // FAST["chunk"])
        rows = _rows(z.Campaign.load(tmp_path / "cli"))
        _exactly_once(rows, FAST["runs"])
        pd.testing.assert_frame_equal(rows, ref)
        monkeypatch.setenv("ZIHDESIGN_SCHEDULER", address)
        c = z.campaign(spec, out=tmp_path / "env", chunk=7)
        pd.testing.assert_frame_equal(_rows(c), ref)


def test_a_worker_killed_mid_campaign_loses_and_duplicates_nothing(slow, tmp_path):
    spec, ref = slow
    total = -(-SLOW["runs"] // SLOW["chunk"])
    with external_cluster(1) as (address, workers, add_worker):
        first = workers[0]
        proc = subprocess.Popen(
            [sys.executable, "-m", "zihdesign", "campaign", str(spec), "-o", str(tmp_path),
             "--scheduler", address, "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT)
        try:
            _wait_for_chunks(tmp_path / "runs", 1, proc)
            # freeze the only worker in the middle of its tasks: nothing progresses
            os.kill(first.pid, signal.SIGSTOP)
            time.sleep(1.0)  # results already sent are written by the driver
            frozen = _chunks_on_disk(tmp_path)
            time.sleep(1.0)
            assert _chunks_on_disk(tmp_path) == frozen < total
            # a second worker joins, then the first dies holding its task(s)
            add_worker()
            _wait_registered(address, 2)
            os.kill(first.pid, signal.SIGKILL)
            assert first.wait(timeout=20) == -signal.SIGKILL
            _, err = proc.communicate(timeout=DEADLINE)
        finally:
            _kill(proc)
        assert proc.returncode == 0, err
    rows = _rows(z.Campaign.load(tmp_path))
    _exactly_once(rows, SLOW["runs"])
    pd.testing.assert_frame_equal(rows, ref)


def test_sigterm_then_resume_completes_without_duplicates(slow, tmp_path):
    spec, ref = slow
    total = -(-SLOW["runs"] // SLOW["chunk"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "zihdesign", "campaign", str(spec), "-o", str(tmp_path),
         "--workers", "1", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT)
    try:
        _wait_for_chunks(tmp_path / "runs", 2, proc)
        os.kill(proc.pid, signal.SIGSTOP)  # freeze it: what is on disk now stays
        frozen = _chunks_on_disk(tmp_path)
        assert 2 <= frozen < total
        proc.send_signal(signal.SIGTERM)
        os.kill(proc.pid, signal.SIGCONT)
        _, err = proc.communicate(timeout=DEADLINE)
    finally:
        _kill(proc)
    assert proc.returncode == 143, err
    # a chunk whose rename had begun may have landed; nothing else was written
    kept = _chunks_on_disk(tmp_path)
    assert kept in (frozen, frozen + 1)
    assert f"stopped: {kept} finished chunk files kept" in err
    assert "continue with --resume" in err
    leftovers = [p.name for p in (tmp_path / "runs").iterdir() if p.name.startswith(".")]
    assert leftovers == []
    man = json.loads((tmp_path / "runs" / "manifest.json").read_text())
    assert len(man["done"]) in (kept, kept - 1)  # the manifest follows each chunk file
    res = _cli("campaign", spec, "-o", tmp_path, "--workers", "1", "--resume", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert len(doc["chunks"]["kept"]) == kept
    assert len(doc["chunks"]["written"]) == total - kept
    rows = _rows(z.Campaign.load(tmp_path))
    _exactly_once(rows, SLOW["runs"])
    pd.testing.assert_frame_equal(rows, ref)
