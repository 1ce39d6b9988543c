"""The De Persis–Tesi (2015) frequency/duration DoS model: generator and checker.

An attack signal satisfies, for all ``0 <= tau <= t``,

* frequency: ``n(tau, t) <= eta + (t - tau) / tau_D`` (``n`` = number of off->on
  transitions in ``[tau, t)``), and
* duration: ``|Xi(tau, t)| <= kappa + (t - tau) / T_D`` (``Xi`` = attacked time),

with ``T_D > 1`` and ``tau_D > T``. The paper's Remark 1 calls ``1/T_D + T/tau_D`` the
level of DoS: 0 is no attack, 1 an attack that can always be active.

Both bounds are token buckets: the frequency bound is a bucket of ``eta`` tokens refilled
at rate ``1/tau_D`` that every attack start empties by one token; the duration bound is
a backlog ``W(t) = sup_tau [|Xi(tau, t)| - (t - tau)/T_D]`` that grows at ``1 - 1/T_D``
during attacks, drains at ``1/T_D`` otherwise, and must stay ``<= kappa``. The generator
keeps both per run, so each attack is placed in O(1) without rescanning the history.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from zihdesign._core.warnings import warn
from zihdesign.dos._base import DosModel
from zihdesign.dos._models import _fill_intervals
from zihdesign.dos._pattern import DosPattern, failure_runs
from zihdesign.dos._validate import GRID_EPS, check_T, choice, real
from zihdesign.errors import DosError

__all__ = ["PersisTesi", "PersisTesiFigures", "persis_tesi_figures", "persis_tesi_omega"]


@dataclass(frozen=True)
class PersisTesi(DosModel):
    """Attacks that satisfy the De Persis–Tesi frequency and duration bounds.

    Attacks are whole sampling cells: an attack kills attempts ``k_s .. k_e - 1`` and
    occupies ``[k_s T, k_e T)``, the same intervals :meth:`DosPattern.attack_intervals`
    reports, so every generated pattern passes :func:`persis_tesi_figures` with the
    default ``convention="cells"`` (and hence also with ``"instants"``). Two attacks
    are separated by at least one successful attempt, so each run of losses is one
    attack.

    Parameters
    ----------
    eta : float
        Frequency slack, >= 0 (an attack is only possible when ``eta >= 1``).
    tau_D : float
        Average dwell time between attack starts, seconds, > T.
    kappa : float
        Duration slack, seconds, >= 0 (an attack of one cell needs ``kappa >= T (1 - 1/T_D)``).
    T_D : float
        Duration ratio, > 1 (at most a fraction 1/T_D of a long window is attacked).
    mode : {"greedy", "random"}
        ``"greedy"``: each attack starts at the first attempt both budgets allow and
        lasts as long as the duration budget allows (deterministic, the most aggressive
        signal of this shape). ``"random"``: the start is delayed past that first
        allowed attempt by a uniform number of attempts in ``0 .. ceil(tau_D / T)``, and
        the length is uniform among the lengths the budget allows.
    """

    eta: float
    tau_D: float
    kappa: float
    T_D: float
    mode: str = "greedy"
    _where: str = field(default="dos", repr=False, compare=False)
    name: ClassVar[str] = "persis-tesi"

    def __post_init__(self) -> None:
        w = self._where
        eta = real(self.eta, f"{w}.eta")
        tau_D = real(self.tau_D, f"{w}.tau_D", what="a time in seconds")
        kappa = real(self.kappa, f"{w}.kappa", what="a time in seconds")
        T_D = real(self.T_D, f"{w}.T_D")
        if eta < 0:
            raise DosError(f"must be >= 0, got {eta:g}", field=f"{w}.eta")
        if tau_D <= 0:
            raise DosError(f"must be > 0 s (and > the sampling period T), got {tau_D:g}",
                           field=f"{w}.tau_D")
        if kappa < 0:
            raise DosError(f"must be >= 0 s, got {kappa:g}", field=f"{w}.kappa")
        if T_D <= 1:
            raise DosError(
                f"must be > 1, got {T_D:g} (T_D <= 1 lets the attack be active all the time)",
                field=f"{w}.T_D",
            )
        choice(self.mode, f"{w}.mode", ("greedy", "random"))
        for key, v in (("eta", eta), ("tau_D", tau_D), ("kappa", kappa), ("T_D", T_D)):
            object.__setattr__(self, key, v)

    @property
    def random(self) -> bool:  # type: ignore[override]
        return self.mode == "random"

    def level(self, T: float) -> float:
        """The level of DoS of Remark 1, ``1/T_D + T/tau_D``."""
        return 1.0 / self.T_D + check_T(T) / self.tau_D

    def _check_T(self, T: float) -> None:
        if self.tau_D <= T:
            raise DosError(
                f"must exceed the sampling period T = {T:g} s (the model needs tau_D > T), "
                f"got {self.tau_D:g}",
                field=f"{self._where}.tau_D",
            )

    def _batch(self, runs, n, T, rng):
        self._check_T(T)
        tau = self.tau_D / T
        kap = self.kappa / T
        td = self.T_D
        grow = 1.0 - 1.0 / td
        if self.eta < 1 or kap < grow - GRID_EPS:
            warn(f"persis-tesi budgets allow no attack (needs eta >= 1 and kappa >= "
                 f"T (1 - 1/T_D) = {T * grow:g} s; got eta = {self.eta:g}, kappa = "
                 f"{self.kappa:g} s): the pattern has no failures")
            return np.ones((runs, n), dtype=bool)
        # Greedy is deterministic: build one run and copy it.
        m = runs if self.mode == "random" else 1
        c = np.ones(m)  # earliest allowed start; attempt 0 always succeeds
        tokens = np.full(m, self.eta)  # frequency bucket at time c
        backlog = np.zeros(m)  # duration backlog W at time c
        extra_max = math.ceil(tau)
        rows_all = np.arange(m)
        rows, first, stop = [], [], []
        while (c < n).any():
            wait_tok = np.ceil(np.maximum(0.0, (1.0 - tokens) * tau) - GRID_EPS)
            wait_dur = np.ceil(np.maximum(0.0, (backlog - (kap - grow)) * td) - GRID_EPS)
            h = c + np.maximum(np.maximum(wait_tok, wait_dur), 0.0)
            if self.mode == "random":
                h = h + rng.integers(0, extra_max + 1, m)
            dt = h - c
            tokens = np.minimum(self.eta, tokens + dt / tau) - 1.0
            backlog = np.maximum(0.0, backlog - dt / td)
            longest = np.maximum(1.0, np.floor((kap - backlog) / grow + GRID_EPS))
            if self.mode == "random":
                length = np.floor(rng.random(m) * longest) + 1.0
            else:
                length = longest
            live = h < n
            rows.append(rows_all[live])
            first.append(h[live])
            stop.append((h + length)[live])
            backlog = backlog + length * grow
            # One attack-free cell after each attack, so consecutive attacks stay apart.
            c = h + length + 1.0
            tokens = np.minimum(self.eta, tokens + 1.0 / tau)
            backlog = np.maximum(0.0, backlog - 1.0 / td)
        out = _fill_intervals(m, n, rows, first, stop)
        return out if m == runs else np.tile(out, (runs, 1))

    def omega(self, T: float) -> int:
        """Longest attack this generator can place: ``floor(kappa T_D / ((T_D - 1) T))``.

        For any De Persis–Tesi signal (not only this generator's) see
        :func:`persis_tesi_omega`.
        """
        T = check_T(T)
        return max(0, math.floor(self.kappa * self.T_D / ((self.T_D - 1.0) * T) + GRID_EPS))

    def success_fraction(self, T: float) -> None:
        """None: the model has no closed-form success fraction.

        The duration bound only guarantees that at least ``1 - 1/T_D`` of a long window
        is free of attack (a lower bound, which the generator's frequency budget and
        random delays can exceed by any amount).
        """
        return None


def persis_tesi_omega(eta: float, tau_D: float, kappa: float, T_D: float, T: float) -> int | None:
    """Bound on consecutive losses of *any* DoS signal within the De Persis–Tesi class.

    If attempts ``k0 .. k0+m-1`` all fail, every gap in the attacked set inside
    ``[k0 T, (k0+m-1) T]`` lies between two neighbouring attempts and ends with an
    off->on transition, so with ``L = (m-1) T`` the two bounds give
    ``L - (eta + L/tau_D) T <= kappa + L/T_D``, i.e.
    ``m <= 1 + (kappa + eta T) / (T (1 - 1/T_D - T/tau_D))``.

    Returns
    -------
    int or None
        That bound on m, or None when the level ``1/T_D + T/tau_D >= 1`` (then an
        attacker can kill every attempt).
    """
    eta = real(eta, "dos.eta")
    tau_D = real(tau_D, "dos.tau_D")
    kappa = real(kappa, "dos.kappa")
    T_D = real(T_D, "dos.T_D")
    T = check_T(T)
    if tau_D <= 0 or T_D <= 0:
        raise DosError("tau_D and T_D must be > 0", field="dos.tau_D")
    slack = 1.0 - 1.0 / T_D - T / tau_D
    if slack <= 0:
        return None
    return 1 + math.floor(max(0.0, kappa + eta * T) / (T * slack) + GRID_EPS)


@dataclass(frozen=True)
class PersisTesiFigures:
    """De Persis–Tesi figures of a pattern (see :func:`persis_tesi_figures`).

    Attributes
    ----------
    T : float
        Sampling period, s.
    horizon : float
        ``n_attempts * T``, s.
    convention : {"cells", "instants"}
        How attacks were read off the pattern.
    n_attacks : int
        Number of attacks (off->on transitions).
    attacked_time : float
        Total attacked time ``|Xi(0, horizon)|``, s.
    attacked_fraction : float
        ``attacked_time / horizon``.
    frequency : float
        ``n_attacks / horizon``, attacks per second.
    tau_D, T_D : float
        The parameters the slacks refer to (``inf`` if there is nothing to bound).
    eta_min : float
        Smallest eta with ``n(tau, t) <= eta + (t - tau)/tau_D`` for all windows.
    kappa_min : float
        Smallest kappa (s) with ``|Xi(tau, t)| <= kappa + (t - tau)/T_D`` for all windows.
    level : float
        ``1/T_D + T/tau_D`` for the tau_D and T_D used.
    empirical_level : float
        ``attacked_fraction + T * frequency``, the level the pattern shows on average.
    """

    T: float
    horizon: float
    convention: str
    n_attacks: int
    attacked_time: float
    attacked_fraction: float
    frequency: float
    tau_D: float
    T_D: float
    eta_min: float
    kappa_min: float
    level: float
    empirical_level: float

    def satisfies(self, eta: float, kappa: float, *, rtol: float = 1e-9) -> bool:
        """Whether the pattern meets both bounds with slacks ``eta`` and ``kappa`` (s)."""
        return bool(
            self.eta_min <= eta + rtol * max(1.0, abs(eta))
            and self.kappa_min <= kappa + rtol * max(self.T, abs(kappa))
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (infinite tau_D / T_D are written as None)."""
        d = asdict(self)
        for key in ("tau_D", "T_D"):
            if math.isinf(d[key]):
                d[key] = None
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PersisTesiFigures:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        for key in ("tau_D", "T_D"):
            if d.get(key) is None:
                d[key] = math.inf
        try:
            return cls(**d)
        except TypeError as exc:
            raise DosError(f"malformed Persis–Tesi figures: {exc}", field="dos.figures") from None

    def __repr__(self) -> str:
        return (
            f"PersisTesiFigures(n_attacks={self.n_attacks}, "
            f"attacked={100 * self.attacked_fraction:.1f}%, "
            f"tau_D={self.tau_D:g}, T_D={self.T_D:g}, eta_min={self.eta_min:.4g}, "
            f"kappa_min={self.kappa_min:.4g}, level={self.level:.4g})"
        )


def _positive_or_inf(value: Any, name: str) -> float:
    if isinstance(value, float) and value == math.inf:
        return math.inf
    out = real(value, name, what="a positive number (or inf)")
    if out <= 0:
        raise DosError(f"must be > 0, got {out:g}", field=name)
    return out


def _max_drawup(values: np.ndarray) -> float:
    """max over i <= j of values[j] - values[i] (0 for an empty array)."""
    if values.size == 0:
        return 0.0
    return float(np.max(values - np.minimum.accumulate(values)))


def persis_tesi_figures(
    pattern: DosPattern,
    *,
    tau_D: float | None = None,
    T_D: float | None = None,
    convention: str = "cells",
) -> PersisTesiFigures:
    """The tightest De Persis–Tesi slacks (eta, kappa) of any pattern.

    Parameters
    ----------
    pattern : DosPattern
    tau_D, T_D : float, optional
        The parameters to measure eta and kappa against. Default: the pattern's own
        when it came from :class:`PersisTesi`, else the empirical averages
        ``horizon / n_attacks`` and ``horizon / attacked_time`` (``inf`` if no attack).
    convention : {"cells", "instants"}
        How to read attacks off the pattern. ``"cells"`` (default): a run of failed
        attempts ``k_s .. k_e - 1`` is the attack ``[k_s T, k_e T)``, as shaded in plots.
        ``"instants"``: it is ``[k_s T, (k_e - 1) T]``, the least attacked time that can
        cause the run (a De Persis–Tesi attack may last 0 s and still hit one attempt).

    Returns
    -------
    PersisTesiFigures

    Notes
    -----
    With ``h_j`` the attack starts, ``eta_min = max_{i<=j} (j - i + 1) - (h_j - h_i)/tau_D``.
    ``phi(t) = |Xi(0, t)| - t/T_D`` is piecewise linear with kinks at attack starts and
    ends, so ``kappa_min = max_{tau<=t} phi(t) - phi(tau)`` is a maximum draw-up over
    those kinks. Both are O(number of attacks).
    """
    if not isinstance(pattern, DosPattern):
        raise DosError(f"expected a DosPattern, got {type(pattern).__name__}",
                       field="dos.pattern")
    choice(convention, "convention", ("cells", "instants"))
    T = pattern.T
    starts, lengths = failure_runs(pattern.success)
    s = starts * T
    e = (starts + lengths - (1 if convention == "instants" else 0)) * T
    horizon = pattern.horizon
    n_att = int(starts.size)
    attacked = float(np.sum(e - s))
    own = pattern.model == "persis-tesi" and {"tau_D", "T_D"} <= pattern.params.keys()
    if tau_D is None:
        tau_D = pattern.params["tau_D"] if own else (horizon / n_att if n_att else math.inf)
    if T_D is None:
        T_D = pattern.params["T_D"] if own else (horizon / attacked if attacked else math.inf)
    tau_D = _positive_or_inf(tau_D, "tau_D")
    T_D = _positive_or_inf(T_D, "T_D")

    if n_att:
        g = np.arange(n_att) - s / tau_D
        eta_min = 1.0 + _max_drawup(g)
        kinks = np.empty(2 * n_att)
        kinks[0::2], kinks[1::2] = s, e
        xi = np.empty(2 * n_att)  # attacked time up to each kink
        done = np.concatenate(([0.0], np.cumsum(e - s)[:-1]))
        xi[0::2], xi[1::2] = done, done + (e - s)
        kappa_min = max(0.0, _max_drawup(xi - kinks / T_D))
    else:
        eta_min = kappa_min = 0.0
    return PersisTesiFigures(
        T=T,
        horizon=horizon,
        convention=convention,
        n_attacks=n_att,
        attacked_time=attacked,
        attacked_fraction=attacked / horizon,
        frequency=n_att / horizon,
        tau_D=float(tau_D),
        T_D=float(T_D),
        eta_min=float(eta_min),
        kappa_min=float(kappa_min),
        level=1.0 / T_D + T / tau_D,
        empirical_level=attacked / horizon + T * n_att / horizon,
    )
