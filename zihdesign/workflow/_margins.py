"""Certified against empirical margins: how far past its certificate a design still works."""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, replace

import numpy as np

from zihdesign._core.plot import ResultPlot, subplots
from zihdesign._core.progress import track
from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import SimulationError
from zihdesign.theorems import certify
from zihdesign.workflow._make import synthesized_design
from zihdesign.workflow._problem import as_problem
from zihdesign.workflow._simulate import simulate

__all__ = ["MarginRow", "MarginStudy", "empirical_margins"]


@dataclass(frozen=True)
class MarginRow:
    """One perturbed design and how it fared in simulation."""

    knob: str
    factor: float
    beta0: float
    one_minus_gamma1: float
    certified: bool
    consensus_rate: float
    saturation_rate: float
    worst_final_error: float


@dataclass(frozen=True)
class MarginStudy:
    """The outcome of :func:`empirical_margins` (see docs/margins.md)."""

    name: str | None
    rows: tuple[MarginRow, ...]
    runs: int
    steps: int
    seed: int

    def empirical_limit(self, knob: str) -> float | None:
        """The most aggressive factor of ``knob`` with every run in consensus and unsaturated."""
        ok = [r.factor for r in self.rows if r.knob == knob
              and r.consensus_rate == 1.0 and r.saturation_rate == 0.0]
        if not ok:
            return None
        return min(ok) if knob == "beta0" else max(ok)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"name": self.name, "runs": self.runs, "steps": self.steps, "seed": self.seed,
                "beta0_limit": self.empirical_limit("beta0"),
                "rate_limit": self.empirical_limit("one_minus_gamma1"),
                "rows": [asdict(r) for r in self.rows]}

    def plot(self, ax=None):
        """Consensus and saturation rates against the two factors.

        Parameters
        ----------
        ax : pair of matplotlib Axes, optional
            Draw there; a new pyplot figure otherwise.

        Returns
        -------
        ResultPlot
        """
        fig, grid = subplots(1, 2, ax=ax, figsize=(9.0, 3.2))
        axes = grid[0]
        for ax, knob, lab in ((axes[0], "beta0", "beta0 / certified beta0"),
                              (axes[1], "one_minus_gamma1", "(1 - gamma1) / certified")):
            rs = [r for r in self.rows if r.knob == knob]
            f = [r.factor for r in rs]
            ax.semilogx(f, [r.consensus_rate for r in rs], "o-", label="consensus rate")
            ax.semilogx(f, [r.saturation_rate for r in rs], "s--", label="saturation rate")
            ax.axvline(1.0, color="0.5", lw=0.8)
            ax.set_xlabel(lab)
            ax.set_ylim(-0.05, 1.05)
        axes[0].legend(fontsize=8)
        return ResultPlot.of(fig, grid)


def empirical_margins(spec, *, beta0_factors=(1.0, 0.8, 0.6, 0.4, 0.2, 0.1),
                      rate_factors=(1.0, 1.5, 2.0, 4.0, 8.0, 16.0), runs: int = 20,
                      steps: int | None = None, seed: int = 0,
                      progress: bool = False) -> MarginStudy:
    """Shrink beta0 and speed up the zooming of a certified design, then simulate.

    The synthesized design of ``spec`` is perturbed one knob at a time: beta0 times
    each of ``beta0_factors`` (below 1 leaves the certificate), and 1 - gamma1 times each
    of ``rate_factors`` (above 1 zooms in faster than certified; c is kept). Each variant
    is re-certified and simulated over ``runs`` seeded runs (initial states from the
    initial box when there is one, DoS patterns from the spec). ``spec`` may be a
    ready :class:`~zihdesign.Problem`. ``progress`` shows a bar (one step per variant)
    on a terminal. The variants run the spec's ``steps`` whatever the horizon the design
    needs: the study compares them on one horizon, so the short-horizon warning of
    :func:`~zihdesign.simulate` is not repeated for each.
    """
    problem = as_problem(spec)
    if problem.plant_type != "linear":
        raise SimulationError("empirical_margins supports linear plants", field="plant.type")
    base = synthesized_design(problem)
    steps = int(steps or problem.spec.simulate.steps or 400)
    rows = []
    variants = [(knob, f) for knob, factors in (("beta0", beta0_factors),
                                                ("one_minus_gamma1", rate_factors))
                for f in factors]
    for knob, f in track(variants, "margin study", progress=progress):
        p = base.parameters
        if knob == "beta0":
            p = p.replace(beta0=p.beta0 * f)
        else:
            p = p.replace(one_minus_gamma1=min(p.one_minus_gamma1 * f, 0.999), eps0=None)
        cert = certify(p, problem.spectrum, theorem=problem.theorem,
                       C_h_true=problem.C_h_true, C_h_source=problem.C_h_source)
        d = replace(base, parameters=p, certificate=cert)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"steps = [\d,]+ gives",
                                    category=ZihWarning)
            v = simulate(problem, design=d, runs=runs, steps=steps, seed=seed)
        r = v.result
        rows.append(MarginRow(knob, float(f), p.beta0, p.one_minus_gamma1, cert.certified,
                              float(np.mean(r.consensus_reached)),
                              float(np.mean(r.quantizer_saturations > 0)),
                              float(np.max(r.final_consensus_error))))
    return MarginStudy(problem.spec.name, tuple(rows), runs, steps, seed)
