"""Certificates: every condition of Theorems 1-3 as data, decided soundly.

Each condition is evaluated at every corner of the eigenvalue enclosures of the
spectrum (``lambda2_bounds`` x ``lambda_max_bounds``) and the worst corner is kept,
so numerical error in lambda2 or lambda_N cannot certify a design that fails for the
true eigenvalues. A condition whose float margin lies within ``rtol_recheck`` of its
bound is decided again in mpmath at 60 digits (floats convert exactly), so borderline
designs are never wrongly certified by rounding.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from ..errors import SpecError
from ..graph import Spectrum
from ..parameters import ProtocolParameters
from . import _quantities as q

__all__ = ["THEOREMS", "Certificate", "Condition", "certify"]

THEOREMS = ("1", "2", "3")
_RECHECK = 1e-9
_MP = q.mp_backend(60)


@dataclass(frozen=True)
class Condition:
    """One inequality of a theorem, evaluated.

    Attributes
    ----------
    name : str
        What the condition says, e.g. ``"c < 2/(T lambda_N)"``.
    equation : str
        The paper's printed equation number, e.g. ``"(23)"``.
    value, bound : float
        Left and right side at the worst corner of the eigenvalue enclosure.
    relation : {"<", ">", "<=", ">=", "="}
        ``value relation bound`` must hold.
    margin : float
        Distance to failing, positive when the condition holds (for (25):
        ``K + 1/2 - K_1``).
    holds : bool
        The decision (strict inequalities stay strict).
    decided_by : str
        ``"float64"`` or the high-precision backend that re-decided it.
    note : str
        Extra explanation (e.g. the value of K_1, or why a C_h is not a bound).
    """

    name: str
    equation: str
    value: float
    bound: float
    relation: str
    margin: float
    holds: bool
    decided_by: str = "float64"
    note: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Condition:
        """Inverse of :meth:`to_dict`."""
        return cls(**d)


@dataclass(frozen=True)
class Certificate:
    """The outcome of checking a parameter set against one theorem.

    ``certified`` is True only if every condition holds.
    """

    theorem: str
    certified: bool
    conditions: tuple[Condition, ...]
    parameters: ProtocolParameters
    spectrum: Spectrum
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def failed(self) -> tuple[Condition, ...]:
        """The conditions that do not hold."""
        return tuple(c for c in self.conditions if not c.holds)

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``certificate`` block of design.json)."""
        return {
            "theorem": self.theorem,
            "certified": self.certified,
            "conditions": [c.to_dict() for c in self.conditions],
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(
        cls, d: dict, *, parameters: ProtocolParameters, spectrum: Spectrum
    ) -> Certificate:
        """Inverse of :meth:`to_dict`, given the parameters and spectrum it was made for."""
        return cls(
            d["theorem"],
            bool(d["certified"]),
            tuple(Condition.from_dict(c) for c in d["conditions"]),
            parameters,
            spectrum,
            tuple(d.get("notes", ())),
        )

    def table(self) -> str:
        """A plain-text table of every condition."""
        rows = [f"Theorem {self.theorem}: {'CERTIFIED' if self.certified else 'NOT CERTIFIED'}"]
        for c in self.conditions:
            mark = "ok  " if c.holds else "FAIL"
            rows.append(
                f"  {mark} {c.equation:>6}  {c.name:<44} {c.value:>14.8g} {c.relation:>2} "
                f"{c.bound:<14.8g} margin {c.margin:.3g}" + (f"  [{c.note}]" if c.note else "")
            )
        rows += [f"  note: {n}" for n in self.notes]
        return "\n".join(rows)

    def __repr__(self) -> str:
        bad = ", ".join(c.equation for c in self.failed)
        return (
            f"Certificate(theorem={self.theorem!r}, certified={self.certified}"
            + (f", failed={bad}" if bad else "")
            + f", conditions={len(self.conditions)})"
        )


# A condition is described by a function of (backend, lam2, lamN) returning
# (value, bound); the relation tells how to compare them.
_Eval = Callable[[q.Backend, float, float], tuple]


def _holds(rel: str, value, bound) -> bool:
    if rel == "<":
        return value < bound
    if rel == ">":
        return value > bound
    if rel == "<=":
        return value <= bound
    if rel == ">=":
        return value >= bound
    raise ValueError(rel)  # pragma: no cover


def _margin(rel: str, value, bound):
    return bound - value if rel in ("<", "<=") else value - bound


def _decide(
    name, eq, rel, fn: _Eval, spectrum: Spectrum, note: str = "", margin_fn: Callable | None = None
) -> Condition:
    corners = [
        (a, b)
        for a in sorted(set(spectrum.lambda2_bounds))
        for b in sorted(set(spectrum.lambda_max_bounds))
    ]

    def worst(m: q.Backend):
        best = None
        for l2, ln in corners:
            v, bnd = fn(m, l2, ln)
            mg = margin_fn(m, l2, ln) if margin_fn else _margin(rel, v, bnd)
            if best is None or mg < best[2]:
                best = (v, bnd, mg)
        return best

    v, bnd, mg = worst(q.FLOAT)
    decided = "float64"
    scale = max(abs(float(v)), abs(float(bnd)), 1e-300)
    if math.isfinite(float(mg)) and abs(float(mg)) <= _RECHECK * scale:
        v, bnd, mg = worst(_MP)
        decided = _MP.name
    holds = bool(mg > 0) if rel in ("<", ">") else bool(mg >= 0)
    return Condition(name, eq, float(v), float(bnd), rel, float(mg), holds, decided, note)


def _implied_eps0(m, p: ProtocolParameters, l2):
    return 1 - m.num(p.one_minus_gamma1) / (m.num(p.c) * m.num(p.T) * m.num(l2))


def certify(
    params: ProtocolParameters,
    spectrum: Spectrum,
    *,
    theorem: str,
    C_h_true: float | None = None,
    C_h_source: str = "",
) -> Certificate:
    """Check a parameter set against Theorem 1, 2 or 3, condition by condition.

    Parameters
    ----------
    params : ProtocolParameters
        The parameter set (c, gamma1 via ``one_minus_gamma1``, K, beta0, C_h, eps0).
    spectrum : Spectrum
        lambda2, lambda_N, d* of the graph, with enclosures.
    theorem : {"1", "2", "3"}
        Theorem 1: (23), (24), (25) with K_1 of (27), (28). Theorem 2: (97), (98), (28).
        Theorem 3: (97), (98), (134).
    C_h_true : float, optional
        The true sup_i |h_i(0)| of the initial states or initial set; when given, the
        certificate also requires ``C_h >= C_h_true`` and says so when it fails.
    C_h_source : str
        Where ``C_h_true`` comes from (for the note).

    Returns
    -------
    Certificate
    """
    theorem = str(theorem)
    if theorem not in THEOREMS:
        raise SpecError(f"unknown theorem {theorem!r}; valid: 1, 2, 3", field="design.theorem")
    p = params
    x = p.c * p.T
    n, ds = spectrum.n, spectrum.max_degree
    conds: list[Condition] = []
    notes: list[str] = []

    def add(*a, **kw):
        conds.append(_decide(*a, spectrum=spectrum, **kw))

    beta0_28 = (
        "beta0 > max{2cT lamN C_h/(gamma1(K+1/2)), 4 C_h gamma1(gamma1-rho_h)/(cT lamN)}",
        "(28)",
        ">",
        lambda m, l2, ln: (
            m.num(p.beta0),
            q.beta0_bound_thm1(m, x, p.one_minus_gamma1, p.K, p.C_h, l2, ln),
        ),
    )
    first_sample = (
        "beta0 > C_h/(K+1/2) (first quantized sample, zihdesign)",
        "(37), k=0",
        ">",
        lambda m, l2, ln: (m.num(p.beta0), q.beta0_first_sample(m, p.K, p.C_h)),
    )
    first_note = (
        "not among the paper's conditions: at the first successful attempt the encoder "
        "quantizes h-bar_i(T)/beta0 and h-bar_i(T) ~ h_i(0) once the ESO has converged, "
        "so (28) alone can saturate the quantizer (docs/paper-notes.md)"
    )

    add(
        "gamma1 < 1",
        "(24)" if theorem == "1" else "(98)",
        "<",
        lambda m, l2, ln: (1 - m.num(p.one_minus_gamma1), m.num(1)),
        margin_fn=lambda m, l2, ln: m.num(p.one_minus_gamma1),
    )
    if theorem == "1":
        add("c > 0", "(23)", ">", lambda m, l2, ln: (m.num(p.c), m.num(0)))
        add(
            "c < 2/(T lambda_N)",
            "(23)",
            "<",
            lambda m, l2, ln: (m.num(p.c), 2 / (m.num(p.T) * m.num(ln))),
        )
        add(
            "gamma1 > rho_h (51)",
            "(24)",
            ">",
            lambda m, l2, ln: (1 - m.num(p.one_minus_gamma1), q.rho_h(m, x, l2, ln)),
            margin_fn=lambda m, l2, ln: q.gamma_minus_rho(m, x, p.one_minus_gamma1, l2, ln),
        )
        k1 = q.K1(
            q.FLOAT,
            x,
            p.one_minus_gamma1,
            n,
            spectrum.lambda2_bounds[0],
            spectrum.lambda_max_bounds[1],
            ds,
        )
        kmin = math.floor(k1 - 0.5) + 1 if math.isfinite(k1) else math.inf
        add(
            "K >= floor(K1 - 1/2) + 1, K1 of (27)",
            "(25)",
            ">=",
            lambda m, l2, ln: (m.num(p.K), _kmin(m, x, p, n, l2, ln, ds)),
            margin_fn=lambda m, l2, ln: (
                m.num(p.K) + m.num(0.5) - q.K1(m, x, p.one_minus_gamma1, n, l2, ln, ds)
            ),
            note=f"K1 = {k1:.10g}, smallest K = {kmin}",
        )
        # (25) is K1 < K + 1/2; the margin function already encodes the strictness.
        conds[-1] = _strict(conds[-1])
        add(*beta0_28)
        add(*first_sample, note=first_note)
    else:
        add("c > 0", "(97)", ">", lambda m, l2, ln: (m.num(p.c), m.num(0)))
        add(
            "c < 2/(T(lambda2 + lambda_N))",
            "(97)",
            "<",
            lambda m, l2, ln: (m.num(p.c), q.c_bar_thm2(m, p.T, l2, ln)),
        )
        if p.c > 0:
            add(
                "eps0 = 1 - (1-gamma1)/(c T lambda2) > 0",
                "(98)",
                ">",
                lambda m, l2, ln: (_implied_eps0(m, p, l2), m.num(0)),
            )
            add(
                "eps0 = 1 - (1-gamma1)/(c T lambda2) < 1",
                "(98)",
                "<",
                lambda m, l2, ln: (_implied_eps0(m, p, l2), m.num(1)),
            )
            add(
                "c < c_m(eps0)",
                "(97)",
                "<",
                lambda m, l2, ln: (
                    m.num(p.c),
                    q.c_m(m, p.K, _implied_eps0(m, p, l2), p.T, n, l2, ln, ds),
                ),
            )
            if p.eps0 is not None:
                implied = 1 - p.one_minus_gamma1 / (p.c * p.T * spectrum.lambda2)
                delta98 = (1 - p.eps0) * p.c * p.T * spectrum.lambda2
                tol = 1e-9 * max(abs(p.one_minus_gamma1), 1e-300)
                gap = abs(delta98 - p.one_minus_gamma1)
                conds.append(
                    Condition(
                        "gamma1 = 1 - (1 - eps0) c T lambda2 (given eps0)",
                        "(98)",
                        p.one_minus_gamma1,
                        delta98,
                        "=",
                        tol - gap,
                        gap <= tol,
                        "float64",
                        f"value and bound are 1 - gamma1 (relative tolerance 1e-9); the given c and "
                        f"gamma1 imply eps0 = {implied:.10g}",
                    )
                )
        if theorem == "2":
            add(*beta0_28)
            add(*first_sample, note=first_note)
        else:
            add(
                "beta0 > max{C_h/(K+1/2), 2 C_h(gamma1-rho_h)(cT lamN+2 gamma1)/(cT lamN)}",
                "(134)",
                ">",
                lambda m, l2, ln: (
                    m.num(p.beta0),
                    q.beta0_bound_thm3(m, x, p.one_minus_gamma1, p.K, p.C_h, l2, ln),
                ),
            )
    if C_h_true is not None:
        ok = p.C_h >= C_h_true
        note = (
            ""
            if ok
            else (
                f"the given C_h = {p.C_h:g} is not a bound: max_i |h_i(0)| = {C_h_true:.6g}"
                + (f" over {C_h_source}" if C_h_source else "")
                + _beta0_with_true_C_h(p, spectrum, theorem, x, float(C_h_true))
            )
        )
        conds.append(
            Condition(
                "C_h >= max_i |h_i(0)|",
                "Sec. III-B",
                p.C_h,
                float(C_h_true),
                ">=",
                p.C_h - float(C_h_true),
                bool(ok),
                "float64",
                note,
            )
        )
        if not ok:
            notes.append(note)
    certified = all(c.holds for c in conds)
    return Certificate(theorem, certified, tuple(conds), params, spectrum, tuple(notes))


def _beta0_with_true_C_h(p, spectrum, theorem, x, c_h_true) -> str:
    fn = q.beta0_bound_thm3 if theorem == "3" else q.beta0_bound_thm1
    if not (x > 0 and 0 < p.one_minus_gamma1 < 1):
        return ""
    bound = max(
        fn(q.FLOAT, x, p.one_minus_gamma1, p.K, c_h_true, l2, ln)
        for l2 in spectrum.lambda2_bounds
        for ln in spectrum.lambda_max_bounds
    )
    eq = "(134)" if theorem == "3" else "(28)"
    verdict = "holds" if p.beta0 > bound else "fails"
    return f"; with it, {eq} needs beta0 > {bound:.6g} ({verdict} for beta0 = {p.beta0:g})"


def _kmin(m, x, p, n, l2, ln, ds):
    k1 = q.K1(m, x, p.one_minus_gamma1, n, l2, ln, ds)
    if not k1 < m.num(math.inf):
        return m.num(math.inf)
    return m.num(int(m.floor(k1 - m.num(0.5))) + 1)


def _strict(c: Condition) -> Condition:
    # K >= floor(K1 - 1/2) + 1  <=>  K1 < K + 1/2, so the margin must be > 0 strictly.
    holds = c.margin > 0
    return Condition(
        c.name, c.equation, c.value, c.bound, c.relation, c.margin, holds, c.decided_by, c.note
    )
