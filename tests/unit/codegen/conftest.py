"""Helpers of the C-export tests: build an exported library with the system compiler and
run its host program ``zih_sim`` (skipped only when no C compiler exists)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

#: Seconds any compiler or host-program call may take before the test fails.
TIMEOUT = 240


def compiler() -> str:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc/gcc) on PATH: .ci/run installs gcc")
    if shutil.which("make") is None:
        pytest.skip("no make on PATH: .ci/run installs it with gcc")
    return cc


def make(folder: Path, *targets: str) -> subprocess.CompletedProcess:
    """``make TARGETS`` in ``folder`` with the system compiler; fails the test on error."""
    cc = compiler()
    proc = subprocess.run(["make", "-s", f"CC={cc}", *targets], cwd=folder,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, f"make {' '.join(targets)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def sim_input(x0: np.ndarray, success: np.ndarray) -> str:
    """The stdin of zih_sim: ``N r steps``, the states (repr: exact), the flags 1..steps."""
    n, r = x0.shape
    steps = success.shape[0] - 1
    lines = [f"{n} {r} {steps}"]
    lines += [" ".join(repr(float(v)) for v in row) for row in x0]
    lines.append(" ".join("1" if s else "0" for s in success[1:]))
    return "\n".join(lines) + "\n"


def run_sim(program: Path, x0: np.ndarray, success: np.ndarray,
            *flags: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run ``program -s [flags]``: symbols (steps, N) for attempts 1..steps, final states
    (N, r), and (N, 2) final ``beta(n)`` and ``chi`` of each agent."""
    proc = subprocess.run([str(program), "-s", *flags], input=sim_input(x0, success),
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    sym, states, enc = [], [], []
    for line in proc.stdout.splitlines():
        if line.startswith("s "):
            sym.append([int(v) for v in line.split()[2:]])
        elif line.startswith("b "):
            enc.append([float(v) for v in line.split()[2:]])
        else:
            states.append([float(v) for v in line.split()])
    return (np.array(sym, dtype=np.int64).reshape(-1, x0.shape[0]), np.array(states),
            np.array(enc))


def executed(sim) -> np.ndarray:
    """(steps+1,) bool: the attempts the Python run executed (got through, before the floor
    stopped the encoder, before a divergence)."""
    s = np.asarray(sim.success)[0].copy()
    s[0] = False
    halted = int(np.asarray(sim.halted_at).reshape(-1)[0])
    diverged = int(np.asarray(sim.diverged_at).reshape(-1)[0])
    j = np.arange(s.shape[0])
    if halted >= 0:
        s &= j < halted
    if diverged >= 0:
        s &= j < diverged
    return s
