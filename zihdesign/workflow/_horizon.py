"""How long a simulation must run: the successful transmissions (and, under a DoS model,
the attempts) for the consensus error to fall below the simulator's tolerance.

The prediction is the paper's guaranteed decay turned into a count, not a fit to any
simulation:

* the scaling function shrinks by gamma1 at every successful transmission and is held
  otherwise ((40), (82), (100)), so after ``s`` successes ``beta = gamma1^s beta0``;
* Proposition 2 bounds the scaled consensus error, ``||delta|| <= alpha_bar beta`` at the
  successful instants, and ``delta`` is held with ``beta`` in between (110). zihdesign
  takes ``alpha_bar = max{2 sqrt(N) C_h / beta0, sqrt(N) C_h / (gamma1 beta0), A_2}``:
  the paper's (81) and the first-interval bound ``a_1`` of docs/proofs.md step 2, with
  ``A_2 = cT sqrt(N) lambda_N / (2 gamma1 (gamma1 - rho_h))``;
* for linear agents the states follow h through (128),
  ``x~_i(k+1) = A~ x~_i(k) + B~ h_i(k)`` on every attempt, so the disagreement of ``x~``
  is a filtered copy of that of ``h``; with ``beta`` at most ``gamma1^-(m+1)`` times larger
  ``m + 1`` attempts earlier the filter's gain is
  ``G = sum_m ||A~^m B~||_inf gamma1^-(m+1)`` (finite when ``rho(A~) < gamma1``), and the
  user coordinates cost ``||P_inv||_inf``; the initial disagreement of ``x~`` decays as
  ``||A~^t||_inf`` per attempt.

Every step is an upper bound (the norm inequalities, the worst case "every earlier
attempt succeeded", ``alpha_bar`` itself), so the prediction is conservative: a
simulation reaches the tolerance in at most that many successful transmissions, usually
in fewer. The count itself is :func:`zihdesign.synthesis.transmissions_to_precision` at
the precision ``tolerance / (2 C)``, C the constant above; the other half of the
tolerance is left to the initial transient of ``x~``. For strict-feedback agents only the
bound on ``h`` is used (the output follows h through the Hurwitz chain of Lemma 1, which
is not bounded here) and ``beta`` stops at ``sqrt(eps)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from zihdesign._core.fmt import number
from zihdesign.errors import SimulationError
from zihdesign.gains._common import companion
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE
from zihdesign.synthesis import transmissions_to_precision

__all__ = [
    "AUTO_SAFETY",
    "Horizon",
    "alpha_bar",
    "auto_steps",
    "disagreement_constant",
    "horizon_of",
    "predict_horizon",
    "short_horizon_message",
    "tolerance_floor",
]

#: ``steps="auto"`` runs this many times the expected attempts: the expected success
#: fraction is a long-run mean, and one run's pattern can fall short of it.
AUTO_SAFETY = 1.25
_SERIES_MAX_TERMS = 1_000_000


@dataclass(frozen=True)
class Horizon:
    """The predicted horizon of a design (docs/verification.md, "How long to simulate").

    Attributes
    ----------
    successes : float
        Successful transmissions after which the bound is below ``tolerance``
        (``inf`` when the bound never gets there).
    tolerance : float
        The consensus tolerance the prediction aims at.
    constant : float
        C of ``consensus error <= C beta`` (the bound's constant).
    transient_attempts : int
        Attempts for the initial disagreement of ``x~`` to decay below half the
        tolerance (0 when there is none to decay).
    success_fraction : float or None
        The DoS model's long-run fraction of successful attempts (None: no model given,
        or the model has no closed form).
    expected_attempts : float or None
        ``max(successes / success_fraction, transient_attempts)``.
    dos : str or None
        The DoS model's name.
    basis : str
        How the numbers were obtained, in one sentence.
    """

    successes: float
    tolerance: float
    constant: float
    transient_attempts: int = 0
    success_fraction: float | None = None
    expected_attempts: float | None = None
    dos: str | None = None
    basis: str = ""

    @property
    def reachable(self) -> bool:
        """Whether the bound falls below the tolerance at all."""
        return math.isfinite(self.successes)

    def auto_steps(self, safety: float = AUTO_SAFETY) -> int | None:
        """Attempts ``steps="auto"`` runs: ``safety`` x the expected attempts (None when
        there is no expected number)."""
        if self.expected_attempts is None or not math.isfinite(self.expected_attempts):
            return None
        return max(1, math.ceil(safety * self.expected_attempts))

    def with_dos(self, model: Any, T: float) -> Horizon:
        """The same prediction with the expected attempts under the DoS model ``model``."""
        frac = None if model is None else model.success_fraction(T)
        name = None if model is None else model.name
        attempts = None
        if frac is not None:
            attempts = (self.successes / frac if frac > 0 else math.inf)
            fail = getattr(model, "fail", None) if name == "instants" else None
            if fail is not None and math.isfinite(self.successes):
                # a list of failed attempts: exact, each listed failure before the
                # attempt reached adds one; and the list's last attempt must exist
                attempts = float(self.successes)
                for k in fail:
                    if k <= attempts:
                        attempts += 1
                attempts = max(attempts, float(fail[-1] + 1) if fail else 0.0)
            attempts = max(attempts, float(self.transient_attempts))
        return Horizon(self.successes, self.tolerance, self.constant, self.transient_attempts,
                       frac, attempts, name, self.basis)

    def line(self) -> str:
        """One summary line."""
        if not self.reachable:
            return (
                f"horizon: no prediction, the design's bound stays above the tolerance "
                f"{number(self.tolerance, 3)} (beta stops at sqrt(eps), or rho(A~) >= gamma1)"
            )
        text = (
            f"horizon: {_count(self.successes)} successful transmissions to reach the "
            f"consensus tolerance {number(self.tolerance, 3)} (bound, conservative)"
        )
        if self.expected_attempts is not None and self.success_fraction is not None:
            text += (
                f"; ~{_count(self.expected_attempts)} attempts under the {self.dos} attack "
                f"(success fraction {number(self.success_fraction, 3)})"
            )
        elif self.dos is not None:
            text += f"; the {self.dos} model has no closed-form success fraction"
        return text

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (``inf`` as the string ``"inf"``)."""
        d = asdict(self)
        for key in ("successes", "expected_attempts", "constant"):
            v = d[key]
            if v is not None and not math.isfinite(v):
                d[key] = "inf"
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Horizon:
        """Inverse of :meth:`to_dict`."""
        def num(v):
            return None if v is None else float(v)

        return cls(
            successes=float(d["successes"]),
            tolerance=float(d["tolerance"]),
            constant=float(d["constant"]),
            transient_attempts=int(d.get("transient_attempts", 0)),
            success_fraction=num(d.get("success_fraction")),
            expected_attempts=num(d.get("expected_attempts")),
            dos=d.get("dos"),
            basis=str(d.get("basis", "")),
        )

    def __repr__(self) -> str:
        return (
            f"Horizon(successes={_count(self.successes)}, tolerance={number(self.tolerance, 3)}, "
            f"expected_attempts={_count(self.expected_attempts)}, dos={self.dos!r})"
        )


def _count(v: float | None) -> str:
    if v is None:
        return "—"
    if not math.isfinite(v):
        return "∞"
    return f"{math.ceil(v):,}"


def alpha_bar(params, spectrum) -> float:
    """``max{2 sqrt(N) C_h/beta0, sqrt(N) C_h/(gamma1 beta0), A_2}`` (see the module)."""
    n = spectrum.n
    g = params.gamma1
    x = params.c * params.T
    lam2, lamn = float(spectrum.lambda2), float(spectrum.lambda_max)
    one_minus_rho = min(x * lam2, 2 - x * lam2, x * lamn, 2 - x * lamn)
    gap = one_minus_rho - params.one_minus_gamma1  # gamma1 - rho_h without cancellation
    a2 = math.inf if gap <= 0 else x * math.sqrt(n) * lamn / (2 * g * gap)
    first = math.sqrt(n) * params.C_h / params.beta0
    return max(2 * first, first / g, a2)


def _filter_gain(kg: np.ndarray, gamma1: float) -> float:
    """``sum_m ||A~^m B~||_inf gamma1^-(m+1)``; inf when the series does not converge."""
    r1 = kg.shape[0]
    At = companion(kg)
    if np.max(np.abs(np.linalg.eigvals(At))) >= gamma1:
        return math.inf
    v = np.zeros(r1)
    v[-1] = 1.0
    total, scale = 0.0, 1.0 / gamma1
    for _ in range(_SERIES_MAX_TERMS):
        term = float(np.max(np.abs(v))) * scale
        total += term
        if term <= 1e-17 * total:
            break
        v = At @ v
        scale /= gamma1
    return total


def disagreement_constant(params, spectrum, canonical=None) -> float:
    """C with ``max_{i,j} ||x_i - x_j||_inf <= C beta`` (h only when ``canonical`` is None).

    ``|h_i - h_j| <= sqrt(2) ||delta|| <= sqrt(2) alpha_bar beta / gamma1`` (the 1/gamma1
    covers the attempts after a success, where beta has already shrunk); the states add
    the filter gain of (128) and ``||P_inv||_inf`` (see the module docstring).
    """
    ch = math.sqrt(2.0) * alpha_bar(params, spectrum) / params.gamma1
    if canonical is None:
        return ch
    kg = np.asarray(params.k, dtype=float).reshape(-1)  # r >= 2 (the plant layer checks)
    G = _filter_gain(kg, params.gamma1)
    cx = max(G, 1.0 + float(np.sum(np.abs(kg))) * G) * ch
    return cx * float(np.max(np.sum(np.abs(canonical.P_inv), axis=1)))


def _transient(params, canonical, spread: np.ndarray | None, half_tol: float) -> int:
    """Attempts until ``||P_inv|| (1 + |k|_1) ||A~^t|| |x~(0) spread| <= half_tol``."""
    kg = np.asarray(params.k, dtype=float).reshape(-1)
    if canonical is None or spread is None or kg.size == 0:
        return 0
    d0 = float(np.max((np.abs(canonical.P) @ spread)[: kg.size]))  # |P (x_i - x_j)| <= |P| spread
    if d0 == 0:
        return 0
    c = float(np.max(np.sum(np.abs(canonical.P_inv), axis=1))) * (1 + float(np.sum(np.abs(kg))))
    At = companion(kg)
    M = np.eye(kg.size)
    for t in range(_SERIES_MAX_TERMS):
        if c * float(np.max(np.sum(np.abs(M), axis=1))) * d0 <= half_tol:
            return t
        M = At @ M
    return _SERIES_MAX_TERMS


def tolerance_floor(initial) -> float:
    """The smallest default tolerance a simulation can use: ``1e-6 max(1, m)`` with
    ``m`` the largest ``|x(0)|`` every draw is sure to reach (exact for explicit states;
    for a box the largest distance of a state's interval from 0)."""
    if initial is None or initial.empty:
        return CONSENSUS_TOLERANCE_SCALE
    if initial.states is not None:
        m = float(np.max(np.abs(initial.states)))
    else:
        lo, hi = initial.box[:, 0], initial.box[:, 1]
        m = float(np.max(np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(abs(lo), abs(hi)))))
    return CONSENSUS_TOLERANCE_SCALE * max(1.0, m)


def _spread(initial) -> np.ndarray | None:
    """Per-state upper bound of ``|x_il(0) - x_jl(0)|`` (None without initial states)."""
    if initial is None or initial.empty:
        return None
    if initial.states is not None:
        s = initial.states
        return s.max(axis=0) - s.min(axis=0)
    return initial.box[:, 1] - initial.box[:, 0]


def predict_horizon(
    params,
    spectrum,
    *,
    tolerance: float,
    canonical=None,
    initial=None,
    floor: float | None = None,
    dos=None,
) -> Horizon:
    """The predicted horizon of a design (docs/verification.md, "How long to simulate").

    Parameters
    ----------
    params : ProtocolParameters
    spectrum : Spectrum
    tolerance : float
        The consensus tolerance (> 0).
    canonical : CanonicalForm, optional
        The linear plant's canonical form (99); without it only h is bounded.
    initial : InitialSet, optional
        The initial set (for the transient of ``x~``).
    floor : float, optional
        The floor of beta (``sqrt(eps)`` of a strict-feedback design).
    dos : DosModel, optional
        Also give the expected attempts under this model.
    """
    C = disagreement_constant(params, spectrum, canonical)
    half = tolerance / 2
    if canonical is None:
        what = "the bound on the disagreement of h (Proposition 2); the output follows h " \
               "through the Hurwitz chain of Lemma 1, not bounded here"
    else:
        what = "the bound consensus error <= C beta (Proposition 2, (128), ||P_inv||)"
    basis = (
        f"successes until {what} falls below half the tolerance, beta = gamma1^s beta0; "
        "a conservative upper bound, simulations usually need fewer"
    )
    if not math.isfinite(C) or (floor is not None and C * floor > half):
        s = math.inf
    else:
        s = transmissions_to_precision(params.beta0, params.one_minus_gamma1, half / C)
    t0 = _transient(params, canonical, _spread(initial), half) if canonical is not None else 0
    h = Horizon(float(s), float(tolerance), float(C), int(t0), basis=basis)
    return h.with_dos(dos, params.T) if dos is not None else h


def horizon_of(problem, design, *, tolerance: float | None = None, dos=None) -> Horizon:
    """The horizon of ``design`` for the spec of ``problem`` (a :class:`~zihdesign.Problem`).

    The tolerance is ``tolerance``, else ``[simulate] tolerance``, else the simulator's
    default: for linear agents the smallest it can be for the spec's initial set
    (:func:`tolerance_floor`), for strict-feedback agents ``[tuning] sigma``. ``dos``
    defaults to the spec's attack.
    """
    spec = problem.spec
    tol = tolerance if tolerance is not None else spec.simulate.tolerance
    linear = problem.plant_type != "strict-feedback"
    if tol is None:
        tol = tolerance_floor(problem.initial) if linear else float(spec.tuning.sigma)
    floor = None
    if not linear and design.eso is not None:
        eps = design.eso.to_dict().get("eps")
        floor = math.sqrt(float(eps)) if eps else None
    # a link-failure design's horizon holds for every member: the bound grows as lambda2
    # falls and lambda_N rises, so it is taken at the worst member's lambda2 (the envelope)
    spectrum = problem.design_spectrum if problem.family is not None else design.spectrum
    return predict_horizon(
        design.parameters,
        spectrum,
        tolerance=float(tol),
        canonical=problem.canonical if linear else None,
        initial=problem.initial if linear else None,
        floor=floor,
        dos=problem.dos if dos is None else dos,
    )


def auto_steps(problem, design, *, tolerance: float | None = None) -> int:
    """The attempts of ``steps="auto"``: :data:`AUTO_SAFETY` x the expected attempts.

    Raises
    ------
    SimulationError
        The bound never reaches the tolerance, or the spec's DoS model has no
        closed-form success fraction (field ``simulate.steps``: give a number).
    """
    h = horizon_of(problem, design, tolerance=tolerance)
    if not h.reachable:
        raise SimulationError(
            f"steps 'auto': the design's bound does not reach the tolerance "
            f"{number(h.tolerance, 3)} (beta's floor or rho(A~) >= gamma1); give a number",
            field="simulate.steps",
        )
    steps = h.auto_steps()
    if steps is None:
        raise SimulationError(
            f"steps 'auto': the {h.dos} DoS model has no closed-form success fraction, so "
            f"the attempts for the {_count(h.successes)} successful transmissions the design "
            "needs cannot be predicted; give a number",
            field="simulate.steps",
        )
    return steps


def short_horizon_message(problem, design, steps: int, *, tolerance: float | None = None) -> str | None:
    """The one-line warning when ``steps`` attempts are expected to fall short of the
    tolerance (None when they are not, or when nothing can be predicted)."""
    try:
        h = horizon_of(problem, design, tolerance=tolerance)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError):  # a hint is never fatal
        return None
    if not h.reachable:
        return None
    frac = h.success_fraction
    expected = steps * frac if frac is not None else float(steps)
    if expected >= h.successes:
        return None
    about = "~" if frac is not None else "at most "
    auto = h.auto_steps()
    hint = f"; try --steps auto (~{auto:,}; steps='auto' in Python)" if auto is not None else ""
    return (
        f"steps = {steps:,} gives {about}{math.floor(expected):,} expected successes; the "
        f"design needs ~{_count(h.successes)} to be sure to reach the tolerance "
        f"{number(h.tolerance, 3)} (a conservative bound){hint}"
    )
