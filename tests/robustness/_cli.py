"""Helpers of the robustness suite: run the CLI in-process or as a real subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
#: Every case must end within this many seconds (the issue's per-input budget).
TIME_CAP = 60.0


@dataclass(frozen=True)
class Outcome:
    code: int
    stdout: str
    stderr: str
    seconds: float


def run_inprocess(args: list[str], capfd) -> Outcome:
    """``zihdesign ARGS`` through the console-script entry point, in this process.

    ``capfd`` captures the file descriptors, so C-level prints (CasADi, IPOPT) are seen
    as well as Python's.
    """
    from zihdesign.cli import main

    capfd.readouterr()
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    seconds = time.perf_counter() - t0
    out, err = capfd.readouterr()
    code = info.value.code
    return Outcome(code if isinstance(code, int) else 0, out, err, seconds)


def env() -> dict[str, str]:
    """The environment of a subprocess: this checkout's package first on the path."""
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [e.get("PYTHONPATH")])])
    e.setdefault("MPLBACKEND", "Agg")
    return e


def run_subprocess(args: list[str], *, timeout: float = TIME_CAP, cwd=ROOT) -> Outcome:
    """``python -m zihdesign ARGS`` as a real process (a hang fails the test).

    The working directory is this checkout: ``python -m`` puts it first on sys.path.
    """
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "zihdesign", *map(str, args)],
        capture_output=True, text=True, timeout=timeout, env=env(), cwd=cwd,
    )
    return Outcome(res.returncode, res.stdout, res.stderr, time.perf_counter() - t0)


def assert_one_line(res: Outcome, codes: set[int], *, contains: str | None = None) -> None:
    """The contract of every failing command: status in ``codes``, one stderr line, no
    traceback anywhere, within the time cap."""
    assert res.code in codes, (res.code, res.stderr[-2000:])
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr[-2000:]
    assert lines[0].startswith("error: "), lines
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout
    assert res.seconds < TIME_CAP
    if contains is not None:
        assert contains in lines[0], lines[0]
