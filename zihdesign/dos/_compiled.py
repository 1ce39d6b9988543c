"""The compiled (numba) one-run sampler of the sustained attack, and longest loss runs.

:meth:`SustainedAttack._run` is the reference: scalar Python arithmetic on uniforms drawn
in blocks, a few microseconds per attack period, which at the paper's attack and 40,000
attempts is about 1 ms a run, as long as the compiled simulation of the run itself. This
module runs the same loop in compiled code on the same doubles: ``uniform(lo, hi)`` is
``lo + (hi - lo) * u``, the additions and the ``ceil`` are IEEE operations that numba
performs exactly as Python does (no fast-math, no contraction), so the pattern is the
same bit for bit (tested against the reference). The caller draws the doubles with
``Generator.random(m)`` in blocks and feeds them in; the loop reports when it needs
more, so the run consumes exactly the prefix of the stream the reference consumes.

numba is imported here only; :mod:`zihdesign.dos._models` imports this module inside a
function, when the compiled path is chosen.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["longest_failure_runs", "sustained_fill"]


@numba.njit(cache=True, nogil=True)
def _fill(u, pos, t, attack_next, out, a_lo, a_rng, f_lo, f_rng, covers):  # pragma: no cover
    # compiled; covered through sustained_fill against the reference sampler.
    # State between calls: ``t`` (the current time in periods T), ``attack_next`` (the
    # next draw is an attack duration starting at t) and the read position in ``u``.
    n = out.shape[0]
    m = u.shape[0]
    while True:
        if attack_next:
            if pos == m:
                return pos, t, attack_next, False
            e = t + (a_lo + a_rng * u[pos])
            pos += 1
            if t < n:
                lo = min(max(math.ceil(t), 0), n)
                hi = min(max(math.ceil(e), 0), n) if e < n else n
                for k in range(lo, hi):
                    out[k] = False
            t = e
            attack_next = False
        else:
            if not t < n:
                return pos, t, attack_next, True
            if pos == m:
                return pos, t, attack_next, False
            b = t + (f_lo + f_rng * u[pos])
            pos += 1
            if covers:
                g = float(math.ceil(t))
                if not g < b:
                    b = g + 1.0
            t = b
            attack_next = True


def sustained_fill(n: int, a_lo: float, a_rng: float, f_lo: float, f_rng: float,
                   start_attack: bool, covers: bool, rng: np.random.Generator,
                   block: int) -> np.ndarray:
    """The sustained attack's pattern of ``n`` attempts, from ``rng``'s doubles.

    Same arguments as the reference loop (durations in periods T, ranges as ``lo`` and
    ``hi - lo``); ``block`` doubles are drawn at a time (the pattern does not depend on
    it).
    """
    out = np.ones(n, dtype=np.bool_)
    pos, t, attack_next, done = 0, 0.0, bool(start_attack), False
    u = np.empty(0)
    while not done:
        if pos == u.shape[0]:
            u, pos = rng.random(block), 0
        pos, t, attack_next, done = _fill(u, pos, t, attack_next, out, a_lo, a_rng, f_lo,
                                          f_rng, covers)
    return out


@numba.njit(cache=True, nogil=True)
def _longest(success, out):  # pragma: no cover - compiled; tested against the numpy form
    runs, n = success.shape
    for i in range(runs):
        best = 0
        cur = 0
        for k in range(n):
            if success[i, k]:
                cur = 0
            else:
                cur += 1
                if cur > best:
                    best = cur
        out[i] = best


def longest_failure_runs(success: np.ndarray) -> np.ndarray:
    """Longest run of False per row of a C-contiguous ``(runs, n)`` bool array, compiled
    (one pass; the numpy form, :func:`zihdesign.dos.longest_failure_run`, needs an int64
    cumulative maximum per row)."""
    out = np.zeros(success.shape[0], dtype=np.int64)
    _longest(np.ascontiguousarray(success, dtype=np.bool_), out)
    return out
