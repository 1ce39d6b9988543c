"""The result of a nonlinear zooming-in-and-holding simulation."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zihdesign._core.fmt import Summary
from zihdesign._core.io import to_jsonable
from zihdesign._core.plot import ResultPlot, attempts_axis, envelope, shade_dos, subplots
from zihdesign.dos import failure_spans, longest_failure_run
from zihdesign.errors import SimulationError
from zihdesign.protocol import bits_per_sample
from zihdesign.sim._interface import (
    TimeResponseExports,
    check_run,
    check_signal,
    summary_lines,
)

__all__ = [
    "RECORDABLE",
    "RESIDUAL_WINDOW",
    "NonlinearSimulationResult",
    "residual_consensus_error",
]

#: Fraction of the horizon at its end over which the residual consensus error is taken.
RESIDUAL_WINDOW = 0.1

#: Optional record names (``t, k, y, beta, dos`` are always recorded).
RECORDABLE = (
    "x",
    "z",
    "rho",
    "rho_hat",
    "eso_error",
    "h",
    "h_bar",
    "chi",
    "q_arg",
    "eso_saturated",
)
_ALWAYS = ("t", "k", "y", "beta", "dos")
_BOOL = ("dos", "eso_saturated")
_INT = ("k",)

#: Default tolerance of ``consensus_reached`` when ``sigma`` is not given.
DEFAULT_SIGMA = 0.1


@dataclass(frozen=True, eq=False)
class NonlinearSimulationResult(TimeResponseExports):
    """Sampled trajectories and statistics of one closed-loop run.

    Arrays are indexed ``[instant, agent, component]``; instants are the recorded sampling
    instants ``t = kT`` (every ``decimate``-th, plus the last one).  Agents are 0-based in
    arrays and 1-based in messages and plots.

    Attributes
    ----------
    t, k : (n,) sampling times and indices.
    y : (n, N) outputs ``y_i = x_i1``.
    beta : (n,) scaling function beta(kT).
    dos : (n,) True when attempt k failed (k not in H_v).
    x, z : (n, N, r), (n, N, n_z) plant states in the user's coordinates.
    rho : (n, N, r) normal-form coordinates rho(x).
    rho_hat : (n, N, r + 1) ESO estimates (unsaturated), the last one estimates F.
    eso_error : (n, N, r + 1) signed ESO error ``[rho; F] - rho_hat``.
    h, h_bar : (n, N) the variable (2) and its ESO version (36).
    chi : (n, N) encoder states chi_i(kT) (= every decoder's estimate).
    q_arg : (n, N) quantizer argument ``(h_bar(kT) - chi((k-1)T)) / beta((k-1)T)`` of
        attempt k (computed at every attempt, used only on success; 0 at k = 0).
    eso_saturated : (n, N, r + 1) True if ``|rho_hat_j| > M_j`` at any substep point of
        ``[(k-1)T, kT]``.
    success : (steps + 1,) the full DoS pattern (True = attempt succeeded).
    stats : full-resolution statistics (independent of decimation).
    params, metadata : the design used and how the run was computed.
    status : "ok" or "diverged"; ``diverged_at`` the sampling instant at which a plant
        or encoder state first exceeded the threshold or became non-finite (the records
        stop at the instant before).
    """

    t: np.ndarray
    k: np.ndarray
    y: np.ndarray
    beta: np.ndarray
    dos: np.ndarray
    success: np.ndarray
    stats: dict
    params: dict
    status: str = "ok"
    diverged_at: float | None = None
    metadata: dict = field(default_factory=dict)
    x: np.ndarray | None = None
    z: np.ndarray | None = None
    rho: np.ndarray | None = None
    rho_hat: np.ndarray | None = None
    eso_error: np.ndarray | None = None
    h: np.ndarray | None = None
    h_bar: np.ndarray | None = None
    chi: np.ndarray | None = None
    q_arg: np.ndarray | None = None
    eso_saturated: np.ndarray | None = None

    # construction ------------------------------------------------------------------------
    @classmethod
    def from_arrays(cls, *, arrays, success, stats, params, status, diverged_at, metadata):
        kw = {}
        for name in (*_ALWAYS, *RECORDABLE):
            if name in arrays:
                arr = np.asarray(arrays[name])
                if name in _BOOL:
                    arr = arr.astype(bool, copy=False)
                elif name in _INT:
                    arr = arr.astype(np.int64, copy=False)
                else:
                    arr = arr.astype(float, copy=False)
                arr.setflags(write=False)
                kw[name] = arr
        success = np.asarray(success, dtype=bool).copy()
        success.setflags(write=False)
        return cls(
            success=success,
            stats=stats,
            params=params,
            status=status,
            diverged_at=diverged_at,
            metadata=metadata,
            **kw,
        )

    # derived -----------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return int(self.y.shape[1])

    @property
    def eso_error_abs(self) -> np.ndarray | None:
        """``|rho - rho_hat|`` including the extended state."""
        return None if self.eso_error is None else np.abs(self.eso_error)

    @property
    def sigma(self) -> float:
        s = self.params.get("sigma")
        return DEFAULT_SIGMA if s is None else float(s)

    # the interface (zihdesign.sim._interface) ---------------------------------------------
    @property
    def scheme(self) -> str:
        """``"zih"``: the zooming-in-and-holding protocol (nonlinear agents)."""
        return "zih"

    @property
    def dt(self) -> float:
        """Sampling period T in seconds."""
        return float(self.params["T"])

    @property
    def time(self) -> np.ndarray:
        """``(n,)`` seconds of the recorded sampling instants (``t``)."""
        return self.t

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n,)`` attempt index of each recorded instant (``k``)."""
        return self.k

    @property
    def runs(self) -> int:
        """One run."""
        return 1

    @property
    def steps(self) -> int:
        """Attempts after the initial instant (``success`` has ``steps + 1``)."""
        return int(self.success.size) - 1

    def _final_error(self) -> float:
        y_end = np.asarray(self.stats["final"]["y"], dtype=float)
        return float(y_end.max() - y_end.min())

    @property
    def final_consensus_error(self) -> np.ndarray:
        """``(1,)``: ``max_{i,j} |y_i - y_j|`` at the last valid instant."""
        return np.array([self._final_error()])

    @property
    def consensus_reached(self) -> np.ndarray:
        """``(1,)`` bool: not diverged and the final error within ``sigma``."""
        return np.array([self.status == "ok" and self._final_error() <= self.sigma])

    def failure_spans(self, run: int = 0) -> list[tuple[float, float]]:
        """``(start, width)`` in seconds of each run of failed attempts, cut where the
        run stopped."""
        check_run(run, 1)
        last = int(self.stats["last_valid_step"])
        return failure_spans(self.success[: last + 1], self.dt, last=last)

    def stopped_at(self, run: int = 0) -> int | None:
        """Attempt at which the run diverged, None if it did not."""
        check_run(run, 1)
        return None if self.diverged_at is None else round(self.diverged_at / self.dt)

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """Recorded signal ``name`` (see :mod:`zihdesign.sim._interface`), or None."""
        check_signal(name, run, 1)
        if name == "beta":
            return self.beta
        if name == "output":
            return self.y
        if name == "eso_error":
            return self.eso_error
        if name == "quantizer_argument":
            if self.q_arg is None:
                return None
            delivered = np.asarray(self.success)[self.k] & (self.k > 0)
            return np.where(delivered[:, None], self.q_arg, np.nan)
        if self.x is None:
            return None
        if name == "state":
            return self.x
        return self.x - self.x.mean(axis=1, keepdims=True)  # "disagreement"

    # time last (python-control's convention; see zihdesign.sim._interface) -----------------
    @property
    def states(self) -> np.ndarray | None:
        """``(N, r, n)`` plant states ``x`` (user coordinates), time last (None if ``x`` was
        not recorded); time first: :attr:`x`."""
        return None if self.x is None else np.moveaxis(self.x, 0, -1)

    @property
    def outputs(self) -> np.ndarray:
        """``(N, n)`` outputs ``y_i = x_i1``, time last; time first: :attr:`y`."""
        return self.y.T

    def run(self, i: int = 0) -> NonlinearSimulationResult:
        """This result (it is one run; ``i`` must be 0)."""
        check_run(i, 1)
        return self

    def _export_attrs(self) -> dict[str, Any]:
        p = self.params
        keys = ("T", "K", "c", "gamma1", "beta0", "eps", "k", "l", "M", "spec_sha256")
        out = {key: p[key] for key in keys if p.get(key) is not None}
        out["status"] = self.status
        return out

    def summary(self) -> Summary:
        """Scalar summary, keys compatible with the linear simulator's simulation.json."""
        data = self._summary_data()
        return Summary(data, summary_lines(data, T=self.dt, steps=self.steps),
                       title=f"nonlinear zih simulation, N = {self.n_agents}")

    def _summary_data(self) -> dict[str, Any]:
        st = self.stats
        last = int(st["last_valid_step"])
        attempts_flags = self.success[1 : last + 1]
        attempts = int(attempts_flags.size)
        succ = int(attempts_flags.sum())
        final = st["final"]
        rho_end = np.asarray(final["rho"], dtype=float)
        x_end = np.asarray(final["x"], dtype=float)
        cons = self._final_error()
        cons_rho = float(np.max(rho_end.max(axis=0) - rho_end.min(axis=0)))
        K = int(self.params["K"])
        eso_err = st["eso_error_after_transient_by_state"]
        n_sat = int(st["eso_saturation_count_after_transient"])
        sigma = self.sigma
        return {
            "status": self.status,
            "diverged_at": self.diverged_at,
            # the attempt index too: "0 attempts" alone hid that the run blew up at once
            "diverged_at_attempt": None
            if self.diverged_at is None
            else round(self.diverged_at / float(self.params["T"])),
            "horizon": float(self.params["steps"] * self.params["T"]),
            "final_time": float(last * self.params["T"]),
            "attempts": attempts,
            "successful_transmissions": succ,
            "dos_fraction": (attempts - succ) / attempts if attempts else 0.0,
            "max_consecutive_losses": int(longest_failure_run(attempts_flags)[0]),
            "quantizer_saturations": int(st["quantizer_saturations"]),
            "max_quantizer_argument": float(st["max_quantizer_argument"]),
            "final_consensus_error": cons,
            "final_consensus_error_rho": cons_rho,
            "final_mean_state": x_end.mean(axis=0).tolist(),
            "final_mean_rho": rho_end.mean(axis=0).tolist(),
            "predicted_consensus_state": None,
            "bits_per_link_per_attempt": bits_per_sample(K),
            "consensus_reached": bool(self.status == "ok" and cons <= sigma),
            "consensus_tolerance": sigma,
            "eso_transient_tau0": float(self.params["tau0"]),
            "eso_saturation_after_transient": n_sat > 0,
            "eso_saturation_count_after_transient": n_sat,
            "eso_error_after_transient": float(max(eso_err)) if eso_err else 0.0,
            "eso_error_after_transient_by_state": [float(v) for v in eso_err],
        }

    # serialization -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible dictionary (arrays become nested lists)."""
        arrays = {}
        for name in (*_ALWAYS, *RECORDABLE):
            arr = getattr(self, name)
            if arr is not None:
                arrays[name] = {"shape": list(arr.shape), "data": arr.ravel().tolist()}
        return {
            "kind": "zihdesign.simulators.nonlinear",
            "version": 1,
            "status": self.status,
            "diverged_at": self.diverged_at,
            "arrays": arrays,
            "success": self.success.astype(int).tolist(),
            "stats": to_jsonable(self.stats, nan="keep"),
            "params": to_jsonable(self.params, nan="keep"),
            "metadata": to_jsonable(self.metadata, nan="keep"),
            "summary": to_jsonable(self._summary_data(), nan="keep"),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NonlinearSimulationResult:
        if d.get("kind") != "zihdesign.simulators.nonlinear":
            raise ValueError("not a nonlinear simulation result dictionary")
        arrays = {
            name: np.asarray(v["data"], dtype=float).reshape(v["shape"])
            for name, v in d["arrays"].items()
        }
        return cls.from_arrays(
            arrays=arrays,
            success=np.asarray(d["success"], dtype=bool),
            stats=d["stats"],
            params=d["params"],
            status=d["status"],
            diverged_at=d["diverged_at"],
            metadata=d.get("metadata", {}),
        )

    # plots -------------------------------------------------------------------------------
    def failed_intervals(self) -> list[tuple[float, float]]:
        """Merged time intervals ``[kT, (k+1)T)`` during which attempt k had failed."""
        return [(a, a + w) for a, w in self.failure_spans()]

    def plot(self, kind: str = "outputs", *, agent: int = 1, ax: Any = None):
        """y_i(t) with the failed attempts shaded (Figs. 2 and 4), or ``kind="eso"``:
        rho_j and rho_hat_j of one agent (Fig. 3).

        Time in seconds, the attempt index k on the top axis; the failed attempts are
        shaded with one legend entry; long runs are drawn through their min/max envelope
        (every peak kept).

        Parameters
        ----------
        kind : {"outputs", "eso"}
        agent : int
            1-based agent of the ESO plot.
        ax : matplotlib Axes or array of them, optional
            Draw there (one axes for ``"outputs"``, one per estimated state for
            ``"eso"``); a new pyplot figure is made otherwise.

        Returns
        -------
        ResultPlot
        """
        T = self.dt
        end = self.steps * T  # the whole horizon, also for a run that diverged early
        if kind == "outputs":
            fig, axes = subplots(1, 1, ax=ax, figsize=(7, 3.5))
            a = axes[0, 0]
            shade_dos(a, self.failure_spans())
            for i in range(self.n_agents):
                a.plot(*envelope(self.t, self.y[:, i]), lw=1.2, label=f"$y_{{{i + 1}}}$")
            a.set_xlabel("t (s)")
            a.set_ylabel("y")
            a.set_xlim(0.0, end)
            attempts_axis(a, T)
            a.legend(ncol=min(6, self.n_agents + 1), fontsize="small")
            if self.status != "ok":
                a.set_title(f"diverged at t = {self.diverged_at:g}")
            return ResultPlot.of(fig, axes)
        if kind == "eso":
            if self.rho_hat is None or self.eso_error is None:
                raise SimulationError("the ESO plot needs rho_hat and eso_error recorded",
                                      field="simulate.record")
            i = int(agent) - 1
            if not 0 <= i < self.n_agents:
                raise SimulationError(f"agent must be in 1..{self.n_agents}, got {agent}",
                                      field="plot.agent")
            n = self.rho_hat.shape[2]
            fig, axes = subplots(n, 1, ax=ax, figsize=(7, 1.8 * n), sharex=True)
            true = self.rho_hat + self.eso_error
            Mv = self.params.get("M")
            for j in range(n):
                a = axes[j, 0]
                shade_dos(a, self.failure_spans(), label=None if j else "DoS (failed attempts)")
                a.plot(*envelope(self.t, true[:, i, j]), lw=1.4,
                       label=rf"$\rho_{{{agent}{j + 1}}}$")
                est = self.rho_hat[:, i, j]
                if Mv is not None:
                    est = np.clip(est, -Mv[j] * 1.5, Mv[j] * 1.5)  # the peaking is off-scale
                a.plot(*envelope(self.t, est), "--", lw=1.2,
                       label=rf"$\hat\rho_{{{agent}{j + 1}}}$")
                a.set_xlim(0.0, end)
                a.legend(loc="upper right", fontsize="small", ncol=3)
            attempts_axis(axes[0, 0], T)
            axes[-1, 0].set_xlabel("t (s)")
            return ResultPlot.of(fig, axes)
        raise SimulationError(f"kind must be 'outputs' or 'eso', got {kind!r}", field="plot.kind")


def residual_consensus_error(
    result: NonlinearSimulationResult, window: float = RESIDUAL_WINDOW
) -> float:
    """``max |y_i - y_j|`` over the recorded instants of the last ``window`` of the horizon.

    A diverged run gives ``inf``.
    """
    if result.status != "ok":
        return math.inf
    t, y = np.asarray(result.t), np.asarray(result.y)
    horizon = float(result.params["steps"]) * float(result.params["T"])
    sel = t >= horizon * (1.0 - window) - 1e-12
    if not sel.any():
        sel = t >= t[-1]
    spread = y[sel].max(axis=1) - y[sel].min(axis=1)
    return float(spread.max())
