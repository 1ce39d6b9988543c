"""Output sets stay consistent under kills and concurrent runs (issue 9, part 1).

Real ``python -m zihdesign simulate`` processes write into one OUT that already holds
a complete older set; they are sent SIGINT / SIGTERM at chosen moments of the save,
or run two at a time. Afterwards OUT must hold either the old set or the new one,
complete, with every sha256 matching simulation.json, and no staging or temp file.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
from _cli import EXAMPLES, ROOT, env, run_subprocess

from zihdesign._core.io import LOCK_NAME, STAGING_PREFIX, check_outputs

SPEC = EXAMPLES / "auv_k1.toml"  # linear and fast; 40000 attempts by default
OLD_STEPS = 500
NEW_STEPS = 30_000  # ~9 MB of trajectories: the save takes a measurable while


def start(out: Path, steps: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "zihdesign", "simulate", str(SPEC), "-o", str(out),
         "--steps", str(steps), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT,
    )


@pytest.fixture(scope="module")
def old_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("old") / "out"
    res = run_subprocess(["simulate", SPEC, "-o", out, "--steps", OLD_STEPS])
    assert res.code == 0, res.stderr
    return out


def fresh_copy(old_set: Path, dest: Path) -> Path:
    shutil.copytree(old_set, dest)
    return dest


def digests(out: Path) -> dict:
    return json.loads((out / "simulation.json").read_text(encoding="utf-8"))["outputs"]


def assert_consistent(out: Path) -> int:
    """OUT is one complete set: returns its number of steps."""
    leftovers = [p.name for p in out.iterdir()
                 if p.name.startswith(STAGING_PREFIX) or p.name.endswith(".tmp")]
    assert not leftovers, leftovers
    names = {p.name for p in out.iterdir()} - {LOCK_NAME}
    assert names == {"simulation.json", "trajectories.npz", "consensus.png"}, names
    summary = json.loads((out / "simulation.json").read_text(encoding="utf-8"))
    check_outputs(out, summary, "simulation.json")  # raises if a file does not belong
    import numpy as np

    with np.load(out / "trajectories.npz", allow_pickle=False) as z:
        assert z["success"].shape[-1] == summary["dos"]["steps"] + 1
    return int(summary["dos"]["steps"])


def wait_for(pred, timeout: float, poll: float = 0.002) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return False


def holds_lock(out: Path, proc: subprocess.Popen) -> bool:
    try:
        return (out / LOCK_NAME).read_text().startswith(f"{proc.pid} ")
    except FileNotFoundError:
        return False


def staging_exists(out: Path) -> bool:
    try:
        return any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
    except FileNotFoundError:
        return False


# moment: (what to wait for, extra delay in seconds after it)
MOMENTS = {
    "lock taken": ("lock", 0.0),
    "computing": ("lock", 0.8),
    "staging begins": ("staging", 0.0),
    "staging + 30 ms": ("staging", 0.03),
    "staging + 200 ms": ("staging", 0.2),
}
SIGNALS = {"SIGINT": (signal.SIGINT, 130), "SIGTERM": (signal.SIGTERM, 143)}


@dataclass(frozen=True)
class Kill:
    returncode: int
    stderr: str
    before: dict
    out: Path


def _kill_once(out: Path, sig: str, moment: str) -> Kill:
    before = digests(out)
    signum, _code = SIGNALS[sig]
    what, delay = MOMENTS[moment]
    proc = start(out, NEW_STEPS)
    try:
        if what == "staging":
            assert wait_for(lambda: staging_exists(out) or proc.poll() is not None, 90)
        else:
            assert wait_for(lambda: holds_lock(out, proc) or proc.poll() is not None, 90)
        time.sleep(delay)
        proc.send_signal(signum)
        _stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return Kill(proc.returncode, stderr, before, out)


@pytest.fixture(scope="module")
def kills(old_set, tmp_path_factory) -> dict[tuple[str, str], Kill]:
    """Every (signal, moment) kill, run concurrently to keep the suite short: each one
    waits for its own process's staging folder, so the moments stay what they say."""
    root = tmp_path_factory.mktemp("kills")
    cases = [(sig, moment) for sig in SIGNALS for moment in MOMENTS]
    # a test runner started in the background ignores SIGINT, and its children would
    # inherit that: give them Python's usual Ctrl-C handling for these runs
    old_handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with ThreadPoolExecutor(max_workers=len(cases)) as pool:
            futures = {
                case: pool.submit(_kill_once, fresh_copy(old_set, root / f"{i}"), *case)
                for i, case in enumerate(cases)
            }
            return {case: f.result() for case, f in futures.items()}
    finally:
        signal.signal(signal.SIGINT, old_handler)


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS)
@pytest.mark.parametrize("moment", MOMENTS)
def test_kill_during_save(kills, sig, moment):
    k = kills[(sig, moment)]
    _signum, code = SIGNALS[sig]
    assert k.returncode in (code, 0), (k.returncode, k.stderr)
    assert "Traceback" not in k.stderr
    if k.returncode == code:
        lines = k.stderr.strip().splitlines()
        assert lines and lines[-1].startswith("error: ") and sig in lines[-1], k.stderr
    steps = assert_consistent(k.out)
    if steps == OLD_STEPS:
        assert digests(k.out) == k.before  # the old set, untouched
    else:
        assert steps == NEW_STEPS
    # the lock is free again
    fd = os.open(k.out / LOCK_NAME, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        os.close(fd)


@pytest.mark.slow
def test_kills_hit_both_sides_of_the_publish(kills):
    """The moments are not all too early or too late: some kills leave the old set and
    some runs had already published (or finished) the new one."""
    steps = [assert_consistent(k.out) for k in kills.values()]
    assert OLD_STEPS in steps
    for sig, (_signum, code) in SIGNALS.items():  # each signal really interrupts runs
        assert sum(k.returncode == code for (s, _m), k in kills.items() if s == sig) >= 2


def test_sigkill_leftovers_are_cleaned_by_the_next_run(old_set, tmp_path):
    """SIGKILL cannot be handled: its staging folder is removed by the next run."""
    out = fresh_copy(old_set, tmp_path / "out")
    proc = start(out, NEW_STEPS)
    try:
        assert wait_for(lambda: staging_exists(out) or proc.poll() is not None, 60)
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert assert_consistent_or_staging(out) in (OLD_STEPS, NEW_STEPS)
    res = run_subprocess(["simulate", SPEC, "-o", out, "--steps", OLD_STEPS + 1])
    assert res.code == 0, res.stderr
    assert assert_consistent(out) == OLD_STEPS + 1


def assert_consistent_or_staging(out: Path) -> int:
    """After SIGKILL the set is whole, though a staging folder may remain."""
    summary = json.loads((out / "simulation.json").read_text(encoding="utf-8"))
    check_outputs(out, summary, "simulation.json")
    return int(summary["dos"]["steps"])


def wait_for_holder(out: Path, proc: subprocess.Popen) -> None:
    assert wait_for(lambda: holds_lock(out, proc), 60, poll=0.01), "no lock taken"


def test_second_run_fails_at_once_naming_the_holder(old_set, tmp_path):
    """While one simulate writes into OUT, a second simulate and a design into the same
    OUT (started together) fail at once with one line naming the holder."""
    out = fresh_copy(old_set, tmp_path / "out")
    long_steps = 2 * NEW_STEPS  # outlasts the two others' start-up on a loaded machine
    first = start(out, long_steps)
    others: list[subprocess.Popen] = []
    try:
        wait_for_holder(out, first)
        t0 = time.monotonic()
        others = [
            subprocess.Popen([sys.executable, "-m", "zihdesign", *map(str, args)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env(), cwd=ROOT)
            for args in (["simulate", SPEC, "-o", out, "--steps", 700],
                         ["design", SPEC, "-o", out])
        ]
        results = [(p.wait(timeout=60), p.communicate()[1]) for p in others]
        still_running = first.poll() is None
        first.communicate(timeout=120)
    finally:
        for p in (first, *others):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert still_running, "the first run must outlast the other two"
    assert time.monotonic() - t0 < 60
    for code, stderr in results:
        lines = stderr.strip().splitlines()
        assert code == 2 and len(lines) == 1, stderr
        assert "in use by another zihdesign run" in lines[0]
        assert str(first.pid) in lines[0] and f"--steps {long_steps}" in lines[0]
    assert first.returncode == 0
    assert assert_consistent(out) == long_steps


def test_wait_runs_one_after_the_other(old_set, tmp_path):
    out = fresh_copy(old_set, tmp_path / "out")
    first = start(out, NEW_STEPS, "--wait")
    try:
        wait_for_holder(out, first)
        second = run_subprocess(["simulate", SPEC, "-o", out, "--steps", 700, "--wait"],
                                timeout=120)
        first.communicate(timeout=90)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0 and second.code == 0, second.stderr
    assert "waiting for" in second.stderr
    assert assert_consistent(out) == 700  # the second run published last
