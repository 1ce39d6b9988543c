"""The one interface of every simulation result: linear, baseline, nonlinear and verified.

:class:`SimulationResult` is what the report, the CLI and ``plot()`` rely on; they never
ask which engine produced a result. Implemented by
:class:`~zihdesign.sim.LinearSimulation` (this paper's protocol and the Feng-Ishii
baseline), :class:`~zihdesign.sim.NonlinearSimulationResult` (one nonlinear run),
``NonlinearRuns`` (a batch of them) and :class:`~zihdesign.Verification`.

Conventions
-----------
* Per-run figures (``final_consensus_error``, ``consensus_reached``) are arrays of shape
  ``(runs,)``, also for a single run.
* Recorded signals have the recorded instants on their first axis, as ``time`` (seconds,
  ``t = k dt``) and ``recorded_attempts`` (the attempt index ``k``) have; one run is
  selected by ``run``. :func:`SimulationResult.signal` names and shapes:

  ===================== =============================== =====================================
  name                  shape                           meaning
  ===================== =============================== =====================================
  ``beta``              ``(n_rec,)``                    the scaling function beta(kT)
  ``quantizer_argument`` ``(n_rec, N)`` (baseline:       argument of the quantizer (20) at
                        ``(n_rec, N, r)``)              delivered attempts, NaN elsewhere
  ``state``             ``(n_rec, N, r)``               agent states (user coordinates)
  ``disagreement``      ``(n_rec, N, r)``               ``x_i - (1/N) sum_j x_j``
  ``output``            ``(n_rec, N)``                  ``y_i = x_i1``
  ``eso_error``         ``(n_rec, N, r + 1)``           signed ESO error ``[rho; F] - rho_hat``
  ===================== =============================== =====================================

  ``signal`` returns ``None`` for a signal the result did not record (or has not: a linear
  run has no ESO).
* ``failure_spans(run)`` are ``(start, width)`` pairs in seconds, from
  :func:`zihdesign.dos.failure_spans` (the one owner of runs of failed attempts): a failed
  attempt k covers ``[kT, (k+1)T)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from zihdesign._core.fmt import Summary, number
from zihdesign.errors import SimulationError

__all__ = ["SIGNALS", "SimulationResult", "check_run", "check_signal", "summary_lines"]

#: The names :meth:`SimulationResult.signal` knows (see the module docstring).
SIGNALS = ("beta", "quantizer_argument", "state", "disagreement", "output", "eso_error")


@runtime_checkable
class SimulationResult(Protocol):
    """What every simulation result offers (see the module docstring for shapes)."""

    @property
    def scheme(self) -> str:
        """``"zih"`` (this paper), ``"zih-ideal"`` (unquantized) or ``"feng-ishii"``."""
        ...

    @property
    def dt(self) -> float:
        """The sampling period T in seconds (the name python-control uses)."""
        ...

    @property
    def time(self) -> np.ndarray:
        """``(n_rec,)`` seconds of the recorded instants (``recorded_attempts * dt``)."""
        ...

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n_rec,)`` attempt index k of each recorded instant."""
        ...

    @property
    def runs(self) -> int:
        """Number of Monte-Carlo runs."""
        ...

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        ...

    @property
    def steps(self) -> int:
        """Attempts after the initial instant (the horizon is ``steps * dt``)."""
        ...

    @property
    def final_consensus_error(self) -> np.ndarray:
        """``(runs,)`` disagreement at the end of each run."""
        ...

    @property
    def consensus_reached(self) -> np.ndarray:
        """``(runs,)`` bool: final error within tolerance and the run not diverged."""
        ...

    def failure_spans(self, run: int = 0) -> list[tuple[float, float]]:
        """``(start, width)`` in seconds of each run of failed attempts of run ``run``."""
        ...

    def stopped_at(self, run: int = 0) -> int | None:
        """Attempt at which run ``run`` stopped early (diverged), None if it did not."""
        ...

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """The recorded signal ``name`` of run ``run`` (time first), or None."""
        ...

    def summary(self) -> Summary:
        """The figures (simulation.json content) as a printable read-only mapping."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content."""
        ...

    def plot(self, *args: Any, **kwargs: Any) -> Any:
        """The consensus figure: a :class:`~zihdesign.ResultPlot` on a pyplot figure."""
        ...


def check_run(run: int, runs: int) -> None:
    """Raise a :class:`SimulationError` unless ``run`` indexes one of ``runs`` runs."""
    if isinstance(run, bool) or not isinstance(run, (int, np.integer)) or not 0 <= run < runs:
        raise SimulationError(f"run must be in 0..{runs - 1}, got {run!r}", field="signal.run")


def check_signal(name: str, run: int, runs: int) -> None:
    """Raise a :class:`SimulationError` for an unknown signal or run index."""
    if name not in SIGNALS:
        raise SimulationError(
            f"unknown signal {name!r}; valid: {', '.join(SIGNALS)}", field="signal.name"
        )
    check_run(run, runs)


def summary_lines(s: Mapping[str, Any], *, T: float, steps: int | None) -> list[str]:
    """The readable lines of a run's (or a batch's) figures: what ``zihdesign simulate``
    prints. ``s`` holds the simulation.json keys; ``T`` is the sampling period and
    ``steps`` the attempts simulated (for the divergence line)."""
    lines: list[str] = []
    agg = s.get("aggregate")
    if agg:
        lines.append(
            f"runs: {s['runs']}, consensus rate {agg['consensus_rate']:.3f}, worst final "
            f"consensus error {agg['worst_final_consensus_error']:.3g}, runs with "
            f"quantizer saturation {agg['runs_with_saturation']}"
            + (f", DIVERGED runs {agg['diverged_runs']}" if agg.get("diverged_runs") else "")
        )
    else:
        k = s.get("diverged_at_attempt")
        if k is not None or s.get("status") == "diverged":
            k = k if k is not None else round(float(s.get("diverged_at") or 0.0) / float(T))
            lines.append(
                f"DIVERGED at attempt {k} (t = {k * float(T):g} s) of {steps}: the "
                "states left the representable range; the figures below are at divergence"
            )
        lines.append(
            f"attempts {s['attempts']}, successful {s['successful_transmissions']}, DoS "
            f"fraction {s['dos_fraction']:.3f}, longest loss run {s['max_consecutive_losses']}"
        )
        lines.append(
            f"final consensus error {s['final_consensus_error']:.6g} "
            f"(consensus reached: {s['consensus_reached']}, tolerance "
            f"{s['consensus_tolerance']:g}); quantizer saturations {s['quantizer_saturations']}"
        )
        if s.get("predicted_consensus_state") is not None:
            lines.append(
                f"final mean state {number(s['final_mean_state'])}, predicted (127) "
                f"{number(s['predicted_consensus_state'])}"
            )
    b = s.get("baseline")
    if b is not None:
        err = b.get("final_consensus_error")
        if isinstance(err, list):
            err = max(err)
        lines.append(
            f"baseline feng-ishii: final consensus error "
            f"{number(None) if err is None else format(err, '.6g')}, "
            f"bits per link per attempt {b.get('bits_per_link_per_attempt')}"
        )
    return lines
