"""DoS attack models: each turns (runs, n_attempts, T, rng) into boolean success patterns.

Every model is a frozen dataclass validated in ``__post_init__``. ``sample_batch`` is
vectorized over runs (and over attempts wherever the model allows); ``sample`` is the
first row of a one-run batch, so the same seed gives the same pattern either way.
Times of attacks are handled in units of the sampling period T, where attempt k sits
at the integer k and an attack ``[s, e)`` kills the attempts ``ceil(s) .. ceil(e) - 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from zihdesign.dos._base import DosModel
from zihdesign.dos._pattern import _run_position, failure_runs
from zihdesign.dos._validate import (
    GRID_EPS,
    ceil_grid,
    check_T,
    choice,
    duration_range,
    integer,
    probability,
    real,
)
from zihdesign.errors import DosError

__all__ = [
    "PAPER_VB_FAILED",
    "Bernoulli",
    "BoundedLosses",
    "DosModel",
    "FailedInstants",
    "GilbertElliott",
    "NoDos",
    "Periodic",
    "SustainedAttack",
]

#: Failed attempts of the paper's Section V-B low-level (~5 %) scenario.
PAPER_VB_FAILED: tuple[int, ...] = (10, 30, 45, 70, 85, 105, 125, 145, 165, 185)




#: Bytes of one block of rows of a (runs x attempts) intermediate (random numbers, counts,
#: cumulative sums): patterns are assembled a block of rows at a time, so the only
#: O(runs x attempts) array is the bool result (10,000 x 40,000 used to peak at 7.2 GB
#: of float64 draws and int64 counts).
_BLOCK_BYTES = 1 << 26
#: A sustained attack without ``free_covers_attempt`` may have at most this many attack
#: and free periods per sampling period on average (see ``SustainedAttack._periods_bound``).
MAX_PERIODS_PER_ATTEMPT = 64


def _row_blocks(runs: int, n: int, itemsize: int = 8) -> list[tuple[int, int]]:
    """Consecutive row ranges ``[r0, r1)`` whose ``(r1 - r0, n)`` blocks fit ``_BLOCK_BYTES``."""
    step = max(1, _BLOCK_BYTES // (itemsize * max(n, 1)))
    return [(r0, min(runs, r0 + step)) for r0 in range(0, runs, step)]


def _draw_success(rng: np.random.Generator, runs: int, n: int, p: float) -> np.ndarray:
    """``rng.random((runs, n)) >= p`` drawn a block of rows at a time.

    The generator's doubles come out in the same (row-major) order as one big draw, so
    the pattern is the same for a given seed; only a block of float64 is ever alive.
    """
    out = np.empty((runs, n), dtype=bool)
    for r0, r1 in _row_blocks(runs, n):
        np.greater_equal(rng.random((r1 - r0, n)), p, out=out[r0:r1])
    return out


def _fill_intervals(
    runs: int, n: int, rows: list[np.ndarray], first: list[np.ndarray], stop: list[np.ndarray]
) -> np.ndarray:
    """Success array from failed index ranges ``[first, stop)`` (disjoint within a row)."""
    if not rows:
        return np.ones((runs, n), dtype=bool)
    r = np.concatenate(rows).astype(np.int64)
    a = np.clip(np.concatenate(first), 0, n).astype(np.int64)
    b = np.clip(np.concatenate(stop), 0, n).astype(np.int64)
    keep = a < b
    r, a, b = r[keep], a[keep], b[keep]
    order = np.argsort(r, kind="stable")
    r, a, b = r[order], a[order], b[order]
    out = np.empty((runs, n), dtype=bool)
    for r0, r1 in _row_blocks(runs, n + 1):
        lo, hi = np.searchsorted(r, [r0, r1])
        base = (r[lo:hi] - r0) * (n + 1)
        size = (r1 - r0) * (n + 1)
        # A difference array turns each range into +1 at its start and -1 past its end, so
        # one cumulative sum marks every covered attempt without a loop over ranges.
        diff = np.bincount(base + a[lo:hi], minlength=size) - np.bincount(
            base + b[lo:hi], minlength=size
        )
        covered = np.cumsum(diff.reshape(r1 - r0, n + 1)[:, :n], axis=1)
        np.less_equal(covered, 0, out=out[r0:r1])
    return out


def _tile(row: np.ndarray, runs: int) -> np.ndarray:
    return np.tile(row, (runs, 1))


# --------------------------------------------------------------------------- NoDos
@dataclass(frozen=True)
class NoDos(DosModel):
    """No attack: every attempt succeeds."""

    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "none"
    random: ClassVar[bool] = False

    def _batch(self, runs, n, T, rng):
        return np.ones((runs, n), dtype=bool)

    def omega(self, T: float) -> int:
        return 0

    def success_fraction(self, T: float) -> float:
        """1: every attempt succeeds."""
        return 1.0


# --------------------------------------------------------------------------- instants
@dataclass(frozen=True)
class FailedInstants(DosModel):
    """An explicit list of failed attempts, e.g. the paper's Section V-B scenario.

    Parameters
    ----------
    fail : tuple of int
        Indices k >= 1 of the attempts that fail (stored sorted). Attempt 0 cannot fail:
        the paper starts from a successful exchange (v0 = 0). Sampling with
        ``n_attempts <= max(fail)`` is an error rather than a silent truncation.
    """

    fail: tuple[int, ...]
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "instants"
    random: ClassVar[bool] = False

    def __post_init__(self) -> None:
        where = f"{self._where}.fail"
        if isinstance(self.fail, (str, bytes, dict)) or not hasattr(self.fail, "__iter__"):
            raise DosError(f"must be a list of attempt indices k >= 1, got {self.fail!r}",
                           field=where)
        ks = [integer(k, f"{where}[{i}]") for i, k in enumerate(self.fail)]
        for i, k in enumerate(ks):
            if k < 1:
                raise DosError(
                    f"attempt {k} cannot fail: attempts are k >= 1 because attempt 0 is "
                    "always successful (the paper's convention v0 = 0)",
                    field=f"{where}[{i}]",
                )
        seen: dict[int, int] = {}
        for i, k in enumerate(ks):
            if k in seen:
                raise DosError(f"attempt {k} is listed twice (also at [{seen[k]}])",
                               field=f"{where}[{i}]")
            seen[k] = i
        object.__setattr__(self, "fail", tuple(sorted(ks)))

    def _batch(self, runs, n, T, rng):
        if self.fail and self.fail[-1] >= n:
            raise DosError(
                f"attempt {self.fail[-1]} is listed as failed but only attempts "
                f"0..{n - 1} exist; use n_attempts >= {self.fail[-1] + 1} or shorten the list",
                field=f"{self._where}.fail",
            )
        row = np.ones(n, dtype=bool)
        row[list(self.fail)] = False
        return _tile(row, runs)

    def omega(self, T: float) -> int:
        if not self.fail:
            return 0
        row = np.ones(self.fail[-1] + 2, dtype=bool)
        row[list(self.fail)] = False
        return int(failure_runs(row)[1].max())

    def success_fraction(self, T: float) -> float:
        """1 in the long run: finitely many attempts fail."""
        return 1.0


# --------------------------------------------------------------------------- sustained
@dataclass(frozen=True)
class SustainedAttack(DosModel):
    """The paper's sustained attack: alternating attack-free and attack periods.

    Durations in seconds are drawn independently and uniformly from ``free`` and
    ``attack``; attempt ``k`` fails iff ``kT`` lies in an attack period ``[s, s + d)``.
    The paper's cases are ``attack=(0, 95), free=(0, 5)`` (~95 % DoS) and
    ``attack=(0, 9), free=(0, 1)`` (~90 %, at most 180 consecutive losses at T = 0.05 s).

    Parameters
    ----------
    attack : (lo, hi)
        Range of attack durations in seconds, ``0 <= lo <= hi``.
    free : (lo, hi)
        Range of attack-free durations in seconds, ``0 <= lo <= hi`` and ``hi > 0``.
    start : {"free", "attack"}
        Which period begins at t = 0. With ``"attack"`` attempt 0 still succeeds.
    free_covers_attempt : bool
        If True (default), an attack-free period that would fall between two attempts is
        stretched to contain the next attempt (it then ends at the attempt after it).
        This is what makes "attacks of at most 9 s" mean "at most 180 consecutive
        losses" as in the paper: otherwise two attacks separated by less than T can merge
        into one longer run. The stretch changes the failed fraction by well under 0.1 %
        in the paper's cases.
    """

    attack: tuple[float, float]
    free: tuple[float, float]
    start: str = "free"
    free_covers_attempt: bool = True
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "sustained"

    def __post_init__(self) -> None:
        w = self._where
        object.__setattr__(
            self, "attack", duration_range(self.attack, f"{w}.attack", need_positive_hi=False)
        )
        object.__setattr__(
            self, "free", duration_range(self.free, f"{w}.free", need_positive_hi=True)
        )
        choice(self.start, f"{w}.start", ("free", "attack"))
        if not isinstance(self.free_covers_attempt, bool):
            raise DosError(f"must be true or false, got {self.free_covers_attempt!r}",
                           field=f"{w}.free_covers_attempt")

    def _batch(self, runs, n, T, rng):
        self._periods_bound(n, T)
        a_lo, a_hi = self.attack[0] / T, self.attack[1] / T
        f_lo, f_hi = self.free[0] / T, self.free[1] / T
        t = np.zeros(runs)
        rows, first, stop = [], [], []
        all_rows = np.arange(runs)

        def attack_from(s: np.ndarray) -> np.ndarray:
            e = s + rng.uniform(a_lo, a_hi, runs)
            live = s < n
            rows.append(all_rows[live])
            first.append(np.ceil(s[live]))
            stop.append(np.ceil(e[live]))
            return e

        if self.start == "attack":
            t = attack_from(t)
        # One pass per attack period, vectorized over runs; with free_covers_attempt every
        # pass moves each run past at least one attempt, so there are at most n passes.
        while (t < n).any():
            b = t + rng.uniform(f_lo, f_hi, runs)
            if self.free_covers_attempt:
                g = np.ceil(t)  # first attempt at or after the start of the free period
                b = np.where(g < b, b, g + 1.0)
            t = attack_from(b)
        return _fill_intervals(runs, n, rows, first, stop)

    def _periods_bound(self, n: int, T: float) -> None:
        """Refuse ranges whose patterns would need far more periods than attempts.

        With ``free_covers_attempt`` every free period holds an attempt, so a pattern of
        n attempts has at most n + 1 periods. Without it, periods much shorter than T
        make ~n T / (mean attack + mean free) passes, unbounded as both means go to 0.
        """
        if self.free_covers_attempt:
            return
        period = (sum(self.attack) + sum(self.free)) / 2
        if period * MAX_PERIODS_PER_ATTEMPT < T:
            raise DosError(
                f"attack and free periods average {period:.3g} s together, under T/"
                f"{MAX_PERIODS_PER_ATTEMPT} = {T / MAX_PERIODS_PER_ATTEMPT:.3g} s: a pattern "
                f"of {n} attempts would need ~{n * T / max(period, 1e-300):.3g} periods; "
                "lengthen the ranges or set free_covers_attempt = true",
                field=f"{self._where}.free",
            )

    def _run(self, n, T, rng, compiled=False):
        """:meth:`_batch` for one run, with scalar arithmetic and the uniforms drawn in
        blocks: ``uniform(lo, hi)`` is ``lo + (hi - lo) * next_double`` and ``random(m)``
        yields the same doubles as m single draws, so the pattern is the same (tested);
        the batch form costs a dozen numpy calls per attack period (~10 ms a run at
        40,000 attempts of the paper's attack), this a few microseconds a period, and
        the compiled loop (``compiled=True``, :mod:`zihdesign.dos._compiled`) a few
        nanoseconds on the same doubles."""
        self._periods_bound(n, T)
        a_lo, a_hi = self.attack[0] / T, self.attack[1] / T
        f_lo, f_hi = self.free[0] / T, self.free[1] / T
        a_rng, f_rng = a_hi - a_lo, f_hi - f_lo
        if compiled:
            from zihdesign.dos._compiled import sustained_fill  # deferred: loads numba

            # two doubles a period; ~5 % more than the mean need, so one block usually does
            periods = n / max((a_lo + a_hi + f_lo + f_hi) / 2, 1 / MAX_PERIODS_PER_ATTEMPT)
            block = int(min(max(2.1 * periods + 16, 256), 1 << 20))
            return sustained_fill(n, a_lo, a_rng, f_lo, f_rng, self.start == "attack",
                                  self.free_covers_attempt, rng, block)
        block: list[float] = []
        pos = 0

        def draw() -> float:
            nonlocal block, pos
            if pos == len(block):
                block, pos = rng.random(256).tolist(), 0
            pos += 1
            return block[pos - 1]

        out = np.ones(n, dtype=bool)

        def attack_from(s: float) -> float:
            e = s + (a_lo + a_rng * draw())
            if s < n:
                out[min(max(math.ceil(s), 0), n):min(max(math.ceil(e), 0), n)] = False
            return e

        t = 0.0
        if self.start == "attack":
            t = attack_from(t)
        while t < n:
            b = t + (f_lo + f_rng * draw())
            if self.free_covers_attempt:
                g = float(math.ceil(t))
                b = b if g < b else g + 1.0
            t = attack_from(b)
        return out

    def omega(self, T: float) -> int | None:
        T = check_T(T)
        if self.attack[1] == 0:
            return 0
        if self.free_covers_attempt or self.free[0] >= T:
            return ceil_grid(self.attack[1] / T)
        return None

    def attacked_fraction(self) -> float:
        """Long-run fraction of time under attack, mean(attack) / (mean(attack) + mean(free))."""
        ma, mf = sum(self.attack) / 2, sum(self.free) / 2
        return ma / (ma + mf)

    def success_fraction(self, T: float) -> float:
        """mean(free) / (mean(attack) + mean(free)), the ranges' means (renewal theory).

        The time fraction free of attack; the attempts sample time uniformly in the long
        run, so it is also their success fraction when free periods are not stretched.
        ``free_covers_attempt`` stretches a free period that holds no attempt until it
        holds one, which only adds successes: the figure is then a lower bound (close
        when free periods are long against T), so the attempts predicted from it are an
        upper bound.
        """
        return 1.0 - self.attacked_fraction()


# --------------------------------------------------------------------------- bounded
@dataclass(frozen=True)
class BoundedLosses(DosModel):
    """At most ``max_consecutive`` (Omega) consecutive losses: Assumption A4 directly.

    Parameters
    ----------
    max_consecutive : int
        Omega >= 0.
    mode : {"random", "worst"}
        ``"worst"``: runs of exactly Omega losses, each followed by one success — the
        most attempts an attacker can kill while respecting A4 (failed fraction
        Omega / (Omega + 1)). ``"random"``: each attempt fails with probability ``p``,
        but the attempt after Omega consecutive losses is forced to succeed.
    p : float
        Failure probability of ``"random"`` mode, in [0, 1] (``p = 1`` gives ``"worst"``).
    """

    max_consecutive: int
    mode: str = "random"
    p: float = 0.5
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "bounded"

    def __post_init__(self) -> None:
        w = self._where
        object.__setattr__(
            self, "max_consecutive", integer(self.max_consecutive, f"{w}.max_consecutive", lo=0)
        )
        choice(self.mode, f"{w}.mode", ("random", "worst"))
        object.__setattr__(self, "p", probability(self.p, f"{w}.p"))

    @property
    def random(self) -> bool:  # type: ignore[override]
        return self.mode == "random"

    def _batch(self, runs, n, T, rng):
        period = self.max_consecutive + 1
        if self.mode == "worst":
            return _tile(np.arange(n) % period == 0, runs)
        success = np.empty((runs, n), dtype=bool)
        for r0, r1 in _row_blocks(runs, n):  # rows are independent; draws in row order
            s = rng.random((r1 - r0, n)) >= self.p
            s[:, 0] = True
            # Cutting a run after Omega losses restarts the count, so within each raw run
            # of failures exactly the positions Omega+1, 2(Omega+1), ... are forced to succeed.
            s |= _run_position(s) % period == 0
            success[r0:r1] = s
        return success

    def omega(self, T: float) -> int:
        return self.max_consecutive

    def success_fraction(self, T: float) -> float:
        """``1 / (Omega + 1)`` (worst) or ``(1 - p) / (1 - p^(Omega+1))`` (random).

        In random mode the length j of the current run of losses is a Markov chain on
        0..Omega (j -> j + 1 with probability p, -> 0 otherwise, Omega -> 0 surely);
        its stationary law is proportional to ``p^j``, and an attempt succeeds exactly
        when the chain is at 0.
        """
        om = self.max_consecutive
        if self.mode == "worst" or self.p == 1.0:
            return 1.0 / (om + 1)
        p = self.p
        return (1.0 - p) / (1.0 - p ** (om + 1))


# --------------------------------------------------------------------------- bernoulli
@dataclass(frozen=True)
class Bernoulli(DosModel):
    """Independent losses: each attempt k >= 1 fails with probability ``p``."""

    p: float
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "bernoulli"

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", probability(self.p, f"{self._where}.p"))

    def _batch(self, runs, n, T, rng):
        return _draw_success(rng, runs, n, self.p)

    def omega(self, T: float) -> int | None:
        return 0 if self.p == 0 else None

    def success_fraction(self, T: float) -> float:
        """``1 - p``."""
        return 1.0 - self.p


# --------------------------------------------------------------------------- gilbert-elliott
def _geometric(rng: np.random.Generator, p: float, size: tuple[int, int], cap: int) -> np.ndarray:
    if p == 0:  # the state is absorbing: its sojourn outlasts the horizon
        return np.full(size, cap, dtype=np.int64)
    return rng.geometric(p, size)


@dataclass(frozen=True)
class GilbertElliott(DosModel):
    """Two-state Markov (Gilbert–Elliott) channel, one step per attempt.

    Parameters
    ----------
    p_gb : float
        Probability of moving good -> bad at each attempt.
    p_bg : float
        Probability of moving bad -> good at each attempt.
    loss_good, loss_bad : float
        Loss probability of an attempt in the good / bad state.
    start : {"good", "bad", "stationary"}
        State of attempt 0 (its transmission succeeds regardless).
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0
    start: str = "good"
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "gilbert-elliott"

    def __post_init__(self) -> None:
        w = self._where
        for key in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            object.__setattr__(self, key, probability(getattr(self, key), f"{w}.{key}"))
        choice(self.start, f"{w}.start", ("good", "bad", "stationary"))
        if self.start == "stationary" and self.p_gb + self.p_bg == 0:
            raise DosError(
                "the chain has no unique stationary law when p_gb = p_bg = 0; "
                "use start = 'good' or 'bad'",
                field=f"{w}.start",
            )

    def stationary_bad(self) -> float:
        """Stationary probability of the bad state, p_gb / (p_gb + p_bg)."""
        s = self.p_gb + self.p_bg
        return self.p_gb / s if s else float(self.start == "bad")

    def _batch(self, runs, n, T, rng):
        if self.start == "good":
            bad0 = np.zeros(runs, dtype=bool)
        elif self.start == "bad":
            bad0 = np.ones(runs, dtype=bool)
        else:
            bad0 = rng.random(runs) < self.stationary_bad()
        mean_pair = sum(1.0 / p if p else float(n) for p in (self.p_gb, self.p_bg))
        m = int(min(n + 1, math.ceil(1.25 * n / mean_pair) + 4))
        # Sojourns in each state are geometric, so the chain is built from whole sojourns
        # (drawn in chunks) instead of stepping attempt by attempt.
        pos = np.zeros(runs, dtype=np.int64)
        flips = []
        while (pos < n).any():
            g = _geometric(rng, self.p_gb, (runs, m), n + 1)
            b = _geometric(rng, self.p_bg, (runs, m), n + 1)
            first = np.where(bad0[:, None], b, g)
            second = np.where(bad0[:, None], g, b)
            seq = np.stack([first, second], axis=2).reshape(runs, 2 * m)
            cum = pos[:, None] + np.cumsum(seq, axis=1)
            flips.append(cum)
            pos = cum[:, -1]
        at = np.minimum(np.concatenate(flips, axis=1), n)
        bad = np.empty((runs, n), dtype=bool)
        for r0, r1 in _row_blocks(runs, n + 1):  # per row: a block's counts at a time
            rows = np.arange(r1 - r0)[:, None] * (n + 1)
            size = (r1 - r0) * (n + 1)
            counts = np.bincount((rows + at[r0:r1]).ravel(), minlength=size)
            parity = np.cumsum(counts.reshape(r1 - r0, n + 1)[:, :n], axis=1) % 2 == 1
            np.logical_xor(bad0[r0:r1, None], parity, out=bad[r0:r1])
        lg, lb = self.loss_good, self.loss_bad
        if lg in (0.0, 1.0) and lb in (0.0, 1.0):
            return np.where(bad, lb == 0.0, lg == 0.0)
        out = np.empty((runs, n), dtype=bool)
        for r0, r1 in _row_blocks(runs, n):  # the same doubles, in the same order
            np.greater_equal(
                rng.random((r1 - r0, n)), np.where(bad[r0:r1], lb, lg), out=out[r0:r1]
            )
        return out

    def omega(self, T: float) -> int | None:
        bad_reachable = self.p_gb > 0 or self.start != "good"
        if self.loss_good == 0 and (self.loss_bad == 0 or not bad_reachable):
            return 0
        return None

    def success_fraction(self, T: float) -> float:
        """``(1 - pi_b)(1 - loss_good) + pi_b (1 - loss_bad)``, pi_b the stationary
        probability of the bad state (the start state when the chain never moves)."""
        b = self.stationary_bad()
        return (1.0 - b) * (1.0 - self.loss_good) + b * (1.0 - self.loss_bad)


# --------------------------------------------------------------------------- periodic
@dataclass(frozen=True)
class Periodic(DosModel):
    """Attacks of ``duration`` seconds every ``period`` seconds, from ``offset`` on.

    Attack ``j`` occupies ``[offset + j period, offset + j period + duration)``.

    Parameters
    ----------
    period : float
        Seconds between attack starts, > 0.
    duration : float
        Seconds each attack lasts, ``0 < duration < period``.
    offset : float
        Start of the first attack in seconds, >= 0.
    """

    period: float
    duration: float
    offset: float = 0.0
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "periodic"
    random: ClassVar[bool] = False

    def __post_init__(self) -> None:
        w = self._where
        period = real(self.period, f"{w}.period", what="a period in seconds")
        duration = real(self.duration, f"{w}.duration", what="a duration in seconds")
        offset = real(self.offset, f"{w}.offset", what="an offset in seconds")
        if period <= 0:
            raise DosError(f"must be > 0 s, got {period:g}", field=f"{w}.period")
        if not 0 < duration < period:
            raise DosError(
                f"needs 0 < duration < period = {period:g}, got {duration:g} (duration = "
                "period would be an attack that never stops)",
                field=f"{w}.duration",
            )
        if offset < 0:
            raise DosError(f"must be >= 0 s, got {offset:g}", field=f"{w}.offset")
        for key, v in (("period", period), ("duration", duration), ("offset", offset)):
            object.__setattr__(self, key, v)

    def _batch(self, runs, n, T, rng):
        # Phases in units of T, snapped near period boundaries so that float error in kT
        # never shifts an attempt from one attack period into the gap.
        u = np.arange(n) - self.offset / T
        per, dur = self.period / T, self.duration / T
        phase = np.mod(u, per)
        phase = np.where(phase > per - GRID_EPS, 0.0, phase)
        failed = (u > -GRID_EPS) & (phase < dur - GRID_EPS)
        return _tile(~failed, runs)

    def omega(self, T: float) -> int | None:
        T = check_T(T)
        if self.period - self.duration >= T:
            return ceil_grid(self.duration / T)
        return None

    def attacked_fraction(self) -> float:
        """Long-run fraction of time under attack, duration / period."""
        return self.duration / self.period

    def success_fraction(self, T: float) -> float:
        """The fraction of the attempts of one period that fall outside the attack.

        Exact when the period is a whole number of sampling periods (the pattern then
        repeats every period); otherwise ``1 - duration / period``, the time fraction
        that the attempts sample in the long run.
        """
        T = check_T(T)
        per = self.period / T
        m = round(per)
        if m >= 1 and abs(per - m) <= GRID_EPS * max(1.0, per):
            offset = self.offset / T
            start = math.ceil(offset - GRID_EPS)
            row = self._batch(1, start + m, T, None)[0, start:]
            return float(np.count_nonzero(row)) / m
        return 1.0 - self.attacked_fraction()
