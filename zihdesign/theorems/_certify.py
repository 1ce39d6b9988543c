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
from dataclasses import asdict, dataclass, field, replace

from zihdesign._core.fmt import number
from zihdesign.errors import SpecError
from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters
from zihdesign.theorems import _quantities as q

__all__ = [
    "THEOREMS",
    "Certificate",
    "Condition",
    "EsoHeadroom",
    "beta0_infimum",
    "certify",
    "evaluation_points",
]

THEOREMS = ("1", "2", "3")
_RECHECK = 1e-9
# Within this relative distance at 60 digits a strict condition is treated as sitting on
# its bound and fails: the mpmath value of a bound with non-binary intermediates carries
# rounding of ~1e-60, so a tie could otherwise be decided either way.
_TIE = 1e-45
_MP = q.mp_backend(60)
#: A condition that holds with a relative margin at most this sits on its bound
#: (:attr:`Condition.at_bound`): a ``margin = 0`` design is the supremum backed off by
#: ``design.rtol`` (1e-7 by default, at most 1e-2 only when asked), and a non-strict
#: condition met with equality has margin 0.
AT_BOUND_RTOL = 1e-6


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
    origin : str
        ``"paper"`` for the paper's conditions; for zihdesign's own, the section of
        ``docs/proofs.md`` that derives it.
    rel_margin : float
        ``margin`` divided by the condition's natural scale (``|bound|``; for the two
        sides of ``gamma1 in (rho_h, 1)`` the interval length ``1 - rho_h``; 1 for eps0).
        A design with ``[design] margin = m`` has ``rel_margin >= m`` on every strict
        condition.
    strict : bool
        Whether the condition is a strict inequality (only those take a margin).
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
    origin: str = "paper"
    rel_margin: float = math.nan
    strict: bool = False

    def meets(self, required: float) -> bool:
        """Holds, and (strict conditions) with relative margin at least ``required``."""
        if not self.holds:
            return False
        return not (self.strict and required > 0) or self.rel_margin >= required

    @property
    def at_bound(self) -> bool:
        """Holds, but on its bound: relative margin at most 1e-6 (``AT_BOUND_RTOL``).

        The relative margin is ``rel_margin``, or for a condition without one (non-strict)
        ``margin`` over ``max(|value|, |bound|)``. Equalities (``=``) are never flagged.
        """
        if not self.holds or self.relation in ("=", "=="):
            return False
        rel = self.rel_margin
        if not math.isfinite(rel):
            scale = max(abs(self.value), abs(self.bound))
            rel = self.margin / scale if scale > 0 else self.margin
        return rel <= AT_BOUND_RTOL

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Condition:
        """Inverse of :meth:`to_dict` (files written before 0.2 lack the last fields)."""
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in known})


@dataclass(frozen=True)
class EsoHeadroom:
    """What a Theorem 1/2 design leaves for the ESO error (docs/proofs.md, step 5).

    Attributes
    ----------
    slack : float
        The smallest gap between K + 1/2 and the ideal-ESO bound on the quantizer
        argument (first sample, second sample, all later ones). Positive exactly when
        (23)-(25) and the three first-interval conditions hold strictly (it does not
        depend on (28)); it grows linearly with the design margin.
    gain : float
        How much one unit of normalized ESO error can add to the quantizer argument.
    tolerance : float
        ``slack / gain``: the induction of Proposition 2 goes through while the sampled
        ``|h_i - h-bar_i|`` and the accumulated ESO integral error of every inter-success
        period stay below ``tolerance * sqrt(eps)``.
    """

    slack: float
    gain: float
    tolerance: float

    @property
    def positive(self) -> bool:
        """Whether some eps-dagger > 0 exists for this design."""
        return self.tolerance > 0

    def describe(self) -> str:
        """One line for tables and summaries."""
        return (
            f"ESO headroom: quantizer slack {self.slack:.4g} of K + 1/2, gain {self.gain:.4g}, "
            f"tolerance {self.tolerance:.4g} sqrt(eps) on the ESO error"
        )

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> EsoHeadroom:
        """Inverse of :meth:`to_dict`."""
        return cls(float(d["slack"]), float(d["gain"]), float(d["tolerance"]))


@dataclass(frozen=True)
class Certificate:
    """The outcome of checking a parameter set against one theorem.

    ``certified`` is True only if every condition holds and every strict condition
    holds with at least ``required_margin`` relative slack.

    Attributes
    ----------
    theorem : {"1", "2", "3"}
    certified : bool
    conditions : tuple of Condition
    parameters : ProtocolParameters
    spectrum : Spectrum
    notes : tuple of str
    required_margin : float
        The relative margin demanded of every strict condition (0: the conditions
        themselves).
    eso_headroom : EsoHeadroom or None
        Theorems 1 and 2: the room left for ESO error (docs/proofs.md, step 5).
    """

    theorem: str
    certified: bool
    conditions: tuple[Condition, ...]
    parameters: ProtocolParameters
    spectrum: Spectrum
    notes: tuple[str, ...] = field(default_factory=tuple)
    required_margin: float = 0.0
    eso_headroom: EsoHeadroom | None = None

    @property
    def failed(self) -> tuple[Condition, ...]:
        """The conditions that do not hold, or not with the required margin."""
        return tuple(c for c in self.conditions if not c.meets(self.required_margin))

    @property
    def min_rel_margin(self) -> float:
        """The smallest relative margin over the strict conditions."""
        rel = [c.rel_margin for c in self.conditions if c.strict]
        return min(rel) if rel else math.inf

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``certificate`` block of design.json)."""
        return {
            "theorem": self.theorem,
            "certified": self.certified,
            "required_margin": self.required_margin,
            "min_rel_margin": self.min_rel_margin,
            "conditions": [c.to_dict() for c in self.conditions],
            "notes": list(self.notes),
            "eso_headroom": None if self.eso_headroom is None else self.eso_headroom.to_dict(),
        }

    @classmethod
    def from_dict(
        cls, d: dict, *, parameters: ProtocolParameters, spectrum: Spectrum
    ) -> Certificate:
        """Inverse of :meth:`to_dict`, given the parameters and spectrum it was made for."""
        head = d.get("eso_headroom")
        return cls(
            d["theorem"],
            bool(d["certified"]),
            tuple(Condition.from_dict(c) for c in d["conditions"]),
            parameters,
            spectrum,
            tuple(d.get("notes", ())),
            float(d.get("required_margin", 0.0)),
            None if head is None else EsoHeadroom.from_dict(head),
        )

    def table(self) -> str:
        """A plain-text table of every condition, its columns as wide as their longest
        cell (so it stays aligned whatever the names and values); notes go last."""
        head = f"Theorem {self.theorem}: {'CERTIFIED' if self.certified else 'NOT CERTIFIED'}"
        if self.required_margin > 0:
            head += f" (required relative margin {number(self.required_margin, 3)})"
        cells = []
        for c in self.conditions:
            mark = "ok" if c.meets(self.required_margin) else ("thin" if c.holds else "FAIL")
            cells.append((
                mark,
                c.equation,
                c.name,
                number(c.value, 8),
                c.relation,
                number(c.bound, 8),
                f"margin {number(c.margin, 3)}",
                f"rel {number(c.rel_margin, 3)}" if c.strict else "",
                "" if c.origin == "paper" else "*",
            ))
        # left-aligned text, right-aligned numbers and equation numbers
        right = (False, True, False, True, True, False, False, False, False)
        widths = [max((len(row[i]) for row in cells), default=0) for i in range(len(right))]
        rows = [head]
        for c, row in zip(self.conditions, cells, strict=True):
            line = "  ".join(
                cell.rjust(w) if r else cell.ljust(w)
                for cell, w, r in zip(row, widths, right, strict=True)
            )
            rows.append(("  " + line + (f"  [{c.note}]" if c.note else "")).rstrip())
        if any(c.origin != "paper" for c in self.conditions):
            rows.append("  * zihdesign's own condition (docs/proofs.md), not among the paper's")
        if self.eso_headroom is not None:
            rows.append(f"  {self.eso_headroom.describe()}")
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
_PROOFS = "zihdesign: docs/proofs.md"
_PROOFS_SPECTRA = "zihdesign: docs/spectra.md"


def _margin(rel: str, value, bound):
    return bound - value if rel in ("<", "<=") else value - bound


def _default_scale(m, value, bound):
    # |bound|; a bound of 0 (c > 0) is measured on the value, an infinite one on 1.
    b = abs(bound)
    if b == 0:
        return max(abs(value), m.num(1e-300))
    return b if b < m.num(math.inf) else m.num(1)


def _decide(
    name,
    eq,
    rel,
    fn: _Eval,
    spectrum: Spectrum,
    note: str = "",
    margin_fn: Callable | None = None,
    scale_fn: Callable | None = None,
    origin: str = "paper",
    strict: bool | None = None,
    x: float = 0.0,
) -> Condition:
    strict = rel in ("<", ">") if strict is None else strict

    def worst(m: q.Backend):
        best, min_rel = None, None
        for l2, ln in evaluation_points(spectrum, m, x):
            v, bnd = fn(m, l2, ln)
            mg = margin_fn(m, l2, ln) if margin_fn else _margin(rel, v, bnd)
            sc = scale_fn(m, l2, ln) if scale_fn else _default_scale(m, v, bnd)
            relm = mg / sc if sc > 0 else m.num(-math.inf)
            if best is None or mg < best[2]:
                best = (v, bnd, mg)
            min_rel = relm if min_rel is None or relm < min_rel else min_rel
        return (*best, min_rel)

    v, bnd, mg, relm = worst(q.FLOAT)
    decided = "float64"
    scale = max(abs(float(v)), abs(float(bnd)), 1e-300)
    if math.isfinite(float(mg)) and abs(float(mg)) <= _RECHECK * scale:
        v, bnd, mg, relm = worst(_MP)
        decided = _MP.name
        if strict and abs(mg) <= _TIE * max(abs(v), abs(bnd), 1e-300):
            mg = _MP.num(0)
            decided = f"{_MP.name}, on the bound"
    holds = bool(mg > 0) if strict else bool(mg >= 0)
    return Condition(
        name,
        eq,
        float(v),
        float(bnd),
        rel,
        float(mg),
        holds,
        decided,
        note,
        origin,
        float(relm),
        strict,
    )


def evaluation_points(spectrum: Spectrum, m: q.Backend = q.FLOAT, x: float = 0.0) -> list:
    """The (lambda2, lambda_N) points every condition is evaluated at; the worst is kept.

    An enclosed spectrum: the corners of ``lambda2_bounds x lambda_max_bounds``. A spectral
    box (``method = "box"``): the vertices of the triangle ``lambda2_min <= lambda2 <=
    lambda_N <= lambda_max_max`` and the diagonal point ``lambda2 = lambda_N = 1/(cT)``
    when it lies inside, computed in the backend's precision (``x = cT``). Every
    condition of Theorems 1-3 takes its worst value over the triangle at one of these
    points (docs/families.md, "Which point each condition takes"): each is monotone in
    lambda2 and in lambda_N there (``1 - rho_h = min(cT lambda2, 2 - cT lambda_N)``), and
    the two that grow with lambda2 and shrink with lambda_N (the second terms of (28) and
    (134), and the scale of ``gamma1 < 1``) peak on the diagonal at ``cT lambda = 1``.

    Parameters
    ----------
    spectrum : Spectrum
        An enclosed spectrum or a spectral box (:meth:`Spectrum.box`).
    m : Backend
        The arithmetic (``quantities.FLOAT`` or an mpmath backend).
    x : float
        ``c T`` of the parameter set (0: no diagonal point).

    Returns
    -------
    list of (lambda2, lambda_N)
    """
    lo2, hi2 = spectrum.lambda2_bounds
    loN, hiN = spectrum.lambda_max_bounds
    if spectrum.method != "box":
        return [(a, b) for a in sorted({lo2, hi2}) for b in sorted({loN, hiN})]
    pts = [(lo2, lo2), (lo2, hiN), (hiN, hiN)]
    if x > 0:
        star = 1 / m.num(x)
        if m.num(lo2) < star < m.num(hiN):
            pts.append((star, star))
    return pts


def _implied_eps0(m, p: ProtocolParameters, l2):
    return 1 - m.num(p.one_minus_gamma1) / (m.num(p.c) * m.num(p.T) * m.num(l2))


def certify(
    params: ProtocolParameters,
    spectrum: Spectrum,
    *,
    theorem: str,
    C_h_true: float | None = None,
    C_h_source: str = "",
    margin: float = 0.0,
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
        Theorem 3: (97), (98), (134). Theorems 1 and 2 also get zihdesign's first-interval
        conditions ``(37), k=0``, ``(95), m=1`` and ``(136), m>=2`` (docs/proofs.md).
    C_h_true : float, optional
        The true sup_i ``|h_i(0)|`` of the initial states or initial set; when given, the
        certificate also requires ``C_h >= C_h_true`` and says so when it fails.
    C_h_source : str
        Where ``C_h_true`` comes from (for the note).
    margin : float
        Relative slack demanded of every strict condition (see ``Condition.rel_margin``);
        0 asks only that the conditions hold.

    Returns
    -------
    Certificate
    """
    theorem = str(theorem)
    if theorem not in THEOREMS:
        raise SpecError(f"unknown theorem {theorem!r}; valid: 1, 2, 3", field="design.theorem")
    margin = float(margin)
    if not 0 <= margin < 1:
        raise SpecError(f"must lie in [0, 1), got {margin!r}", field="design.margin")
    p = params
    x = p.c * p.T
    n, ds = spectrum.n, spectrum.max_degree
    conds: list[Condition] = []
    notes: list[str] = []
    if spectrum.method == "box":
        notes.append(
            f"spectral box: certified for every graph of N = {n} agents with lambda2 >= "
            f"{spectrum.lambda2_bounds[0]:.10g}, lambda_N <= {spectrum.lambda_max_bounds[1]:.10g} "
            f"and d* <= {ds:.10g} (docs/families.md)"
        )

    def add(*a, **kw):
        conds.append(_decide(*a, spectrum=spectrum, x=x, **kw))

    def interval_scale(m, l2, ln):
        # the two sides of gamma1 in (rho_h, 1) are measured against the interval's length
        w = q.one_minus_rho_h(m, x, l2, ln)
        return w if w > 0 else m.num(1)

    unit = {"scale_fn": lambda m, l2, ln: m.num(1)}
    beta0_28 = (
        "beta0 > max{2cT lamN C_h/(gamma1(K+1/2)), 4 C_h gamma1(gamma1-rho_h)/(cT lamN)}",
        "(28)",
        ">",
        lambda m, l2, ln: (
            m.num(p.beta0),
            q.beta0_bound_thm1(m, x, p.one_minus_gamma1, p.K, p.C_h, l2, ln),
        ),
    )

    def first_interval() -> None:
        add(
            "beta0 > C_h/(K+1/2) (first quantized sample, v_1)",
            "(37), k=0",
            ">",
            lambda m, l2, ln: (m.num(p.beta0), q.beta0_first_sample(m, p.K, p.C_h)),
            origin=f"{_PROOFS} step 2",
            note="the first interval carries no consensus action, so h-bar(v_1 T) ~ h(0)",
        )
        add(
            "beta0 > cT min(2d*, sqrt(N) lamN) C_h/(gamma1 S) (second sample, v_2)",
            "(95), m=1",
            ">",
            lambda m, l2, ln: (
                m.num(p.beta0),
                q.beta0_second_sample(m, x, p.one_minus_gamma1, p.K, p.C_h, n, l2, ln, ds),
            ),
            origin=f"{_PROOFS} step 3",
            note="S = K + 1/2 - (1 + 2cTd*)/(2 gamma1); alpha(v_1) = delta(0)/(gamma1 beta0)",
        )
        add(
            "beta0 > r sqrt(N) cT lamN C_h/(gamma1 (S - (1-r) P)) (samples v_3, v_4, ...)",
            "(136), m>=2",
            ">",
            lambda m, l2, ln: (
                m.num(p.beta0),
                q.beta0_later_samples(m, x, p.one_minus_gamma1, p.K, p.C_h, n, l2, ln, ds),
            ),
            origin=f"{_PROOFS} step 4",
            note="r = rho_h/gamma1, P = sqrt(N) (cT lamN)^2/(2 gamma1 (gamma1 - rho_h))",
        )

    add(
        "gamma1 < 1",
        "(24)" if theorem == "1" else "(98)",
        "<",
        lambda m, l2, ln: (1 - m.num(p.one_minus_gamma1), m.num(1)),
        margin_fn=lambda m, l2, ln: m.num(p.one_minus_gamma1),
        scale_fn=interval_scale,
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
            scale_fn=interval_scale,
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
        # (25) is K >= floor(K1 - 1/2) + 1, i.e. K1 < K + 1/2: strict, measured on K + 1/2.
        add(
            "K >= floor(K1 - 1/2) + 1, K1 of (27)",
            "(25)",
            ">=",
            lambda m, l2, ln: (m.num(p.K), _kmin(m, x, p, n, l2, ln, ds)),
            margin_fn=lambda m, l2, ln: (
                m.num(p.K) + m.num(0.5) - q.K1(m, x, p.one_minus_gamma1, n, l2, ln, ds)
            ),
            scale_fn=lambda m, l2, ln: m.num(p.K) + m.num(0.5),
            note=f"K1 = {k1:.10g}, smallest K = {kmin}",
            strict=True,
        )
        add(*beta0_28)
        first_interval()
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
                **unit,
            )
            add(
                "eps0 = 1 - (1-gamma1)/(c T lambda2) < 1",
                "(98)",
                "<",
                lambda m, l2, ln: (_implied_eps0(m, p, l2), m.num(1)),
                **unit,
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
            if p.eps0 is not None and spectrum.method == "box":
                notes.append(
                    "eps0 of (98) is each graph's own over a spectral box (1 - (1-gamma1)/"
                    "(c T lambda2)); the given eps0 is not checked"
                )
            elif p.eps0 is not None:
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
            first_interval()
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
    if not spectrum.proven:
        # the conditions above were evaluated at the enclosure's corners, but the lower
        # end of lambda2's enclosure is an estimate, not a proof: never certified on it
        note = (
            f"lambda2 >= {spectrum.lambda2_bounds[0]:.10g} is not proven (method "
            f"{spectrum.method!r}: the Kato-Temple bound assumes LOBPCG found the lowest "
            "eigenvalues); a graph whose Laplacian fits the inertia budget is proven "
            "(zihdesign.graph.laplacian_spectrum, inertia_max_nnz; docs/spectra.md)"
        )
        conds.append(
            Condition(
                "lambda2 enclosure proven (inertia count)",
                "A1",
                spectrum.lambda2_bounds[0],
                spectrum.lambda2_bounds[0],
                ">=",
                0.0,
                False,
                "float64",
                note,
                _PROOFS_SPECTRA,
            )
        )
        notes.append(note)
    head = _headroom(p, spectrum, x) if theorem in ("1", "2") else None
    certified = all(c.meets(margin) for c in conds)
    return Certificate(
        theorem, certified, tuple(conds), params, spectrum, tuple(notes), margin, head
    )


def _headroom(p: ProtocolParameters, spectrum: Spectrum, x: float) -> EsoHeadroom:
    worst = None
    for l2, ln in evaluation_points(spectrum, q.FLOAT, x):
        slack, gain = q.eso_headroom(
            q.FLOAT,
            x,
            p.one_minus_gamma1,
            p.K,
            p.C_h,
            p.beta0,
            spectrum.n,
            l2,
            ln,
            spectrum.max_degree,
        )
        tol = slack / gain if math.isfinite(gain) else -math.inf
        if worst is None or tol < worst.tolerance:
            worst = EsoHeadroom(float(slack), float(gain), float(tol))
    return worst


def _beta0_with_true_C_h(p, spectrum, theorem, x, c_h_true) -> str:
    if not (x > 0 and 0 < p.one_minus_gamma1 < 1):
        return ""
    bound = beta0_infimum(replace(p, C_h=c_h_true), spectrum, theorem=theorem)
    eq = "(134)" if theorem == "3" else "(28) and the first-interval conditions"
    verdict = "holds" if p.beta0 > bound else "fails"
    return f"; with it, {eq} need beta0 > {bound:.6g} ({verdict} for beta0 = {p.beta0:g})"


def beta0_infimum(params: ProtocolParameters, spectrum: Spectrum, *, theorem: str) -> float:
    """The infimum of beta0 the theorem's beta0 conditions allow (worst spectrum corner).

    Theorem 3: (134). Theorems 1 and 2: (28) and zihdesign's first-interval conditions
    ``(37), k=0``, ``(95), m=1``, ``(136), m>=2`` (docs/proofs.md). beta0 must exceed it
    strictly.
    """
    p = params
    x = p.c * p.T
    n, ds = spectrum.n, spectrum.max_degree
    F = q.FLOAT

    def at(l2, ln):
        d = p.one_minus_gamma1
        if str(theorem) == "3":
            return q.beta0_bound_thm3(F, x, d, p.K, p.C_h, l2, ln)
        return max(
            q.beta0_bound_thm1(F, x, d, p.K, p.C_h, l2, ln),
            q.beta0_first_sample(F, p.K, p.C_h),
            q.beta0_second_sample(F, x, d, p.K, p.C_h, n, l2, ln, ds),
            q.beta0_later_samples(F, x, d, p.K, p.C_h, n, l2, ln, ds),
        )

    return max(at(l2, ln) for l2, ln in evaluation_points(spectrum, F, x))


def _kmin(m, x, p, n, l2, ln, ds):
    k1 = q.K1(m, x, p.one_minus_gamma1, n, l2, ln, ds)
    if not k1 < m.num(math.inf):
        return m.num(math.inf)
    return m.num(int(m.floor(k1 - m.num(0.5))) + 1)
