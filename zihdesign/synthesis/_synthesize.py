"""Fill in what a spec leaves free (c, gamma1, K, eps0, beta0) and certify the result.

Every design is certified with a relative ``margin`` on each strict condition (default
:data:`DEFAULT_MARGIN`), and its synthesized parameters are rounded to 6 significant
digits in the safe direction before they are certified, so the numbers a user reads
are exactly the numbers that were certified. ``margin = 0`` asks for the supremum: the
design then sits on a bound (backed off by ``rtol`` only) and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from zihdesign.errors import InfeasibleError, SolverError, SpecError
from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters
from zihdesign.synthesis._theorem1 import ClosedForm1, one_minus_rho_h_sup, rho_h_floor
from zihdesign.synthesis._theorem23 import Recipe23
from zihdesign.theorems import Certificate, beta0_infimum, certify

__all__ = [
    "DEFAULT_BETA0_MARGIN",
    "DEFAULT_MARGIN",
    "OBJECTIVES",
    "Synthesis",
    "beta0_minimum",
    "synthesize",
    "transmissions_to_precision",
]

#: beta0 = margin x (the smallest beta0 the theorem allows), so that beta0 > bound strictly
#: and a small underestimate of C_h does not saturate the quantizer at once.
DEFAULT_BETA0_MARGIN = 1.01
#: Relative slack demanded of every strict condition. Rounding a parameter to 6
#: significant digits moves it by at most 5e-6 relative, and at a rate-optimal design no
#: condition amplifies that by more than ~4.2 (docs/synthesis.md), so 1e-3 keeps the
#: printed parameters certified with a factor ~50 to spare while costing 0.1 % of the rate.
DEFAULT_MARGIN = 1e-3
OBJECTIVES = ("rate", "transmissions", "bits")
_K_MAX = 10**9
_DIGITS = 6


@dataclass(frozen=True)
class Synthesis:
    """A synthesized, certified parameter set.

    Attributes
    ----------
    parameters : ProtocolParameters
    certificate : Certificate
        Always certified (a design that fails its own certificate is an error).
    synthesized : tuple of str
        Which parameters were chosen by the toolbox (the rest were given).
    solver : dict
        What the optimizer did (closed form, searches, retries).
    objective : dict
        The objective, the margin, whether the design is the supremum, and the figures
        the objective is measured by (1 - gamma1, transmissions to precision, levels).
    """

    parameters: ProtocolParameters
    certificate: Certificate
    synthesized: tuple[str, ...]
    solver: dict = field(default_factory=dict)
    objective: dict = field(default_factory=dict)


def transmissions_to_precision(beta0: float, one_minus_gamma1: float, precision: float) -> float:
    """Successful transmissions until beta <= precision: ceil(ln(beta0/p) / -ln(gamma1)).

    beta shrinks by gamma1 at each successful transmission and is held otherwise (40),
    (82), so this is the count whatever the attack; 0 when beta0 <= precision.
    """
    if not 0 < one_minus_gamma1 < 1:
        return math.inf
    if beta0 <= precision:
        return 0.0
    return float(math.ceil(math.log(beta0 / precision) / -math.log1p(-one_minus_gamma1)))


def beta0_minimum(
    spectrum: Spectrum,
    *,
    theorem: str,
    T: float,
    K: int,
    c: float,
    one_minus_gamma1: float,
    C_h: float,
) -> float:
    """The infimum of beta0 allowed by (28) and the first-interval conditions (Theorems
    1, 2; docs/proofs.md) or by (134) (Theorem 3); see :func:`zihdesign.theorems.beta0_infimum`.
    """
    p = ProtocolParameters(
        T=T, K=int(K), c=c, one_minus_gamma1=one_minus_gamma1, beta0=1.0, C_h=C_h
    )
    return beta0_infimum(p, spectrum, theorem=theorem)


def _snap(v: float, direction: str) -> float:
    """Round to 6 significant digits: "down" / "up" in magnitude, or "near"."""
    if v == 0 or not math.isfinite(v):
        return v
    e = math.floor(math.log10(abs(v))) - (_DIGITS - 1)
    scale = 10.0**e
    m = v / scale
    r = {"down": math.floor, "up": math.ceil, "near": round}[direction](m)
    out = float(f"{r}e{e}")
    # guard against the decimal conversion landing on the wrong side
    if direction == "down" and out > v:
        out = float(f"{r - 1}e{e}")
    if direction == "up" and out < v:
        out = float(f"{r + 1}e{e}")
    return out


@dataclass(frozen=True)
class _Request:
    """What the caller asked for (None: synthesize it)."""

    spectrum: Spectrum
    theorem: str
    T: float
    C_h: float
    K: int | None
    c: float | None
    delta: float | None
    eps0: float | None
    rtol: float
    objective: str
    precision: float | None
    gamma1_max: float | None
    beta0_margin: float
    margin: float


@dataclass(frozen=True)
class _Choice:
    K: int
    c: float | None
    delta: float | None
    eps0: float | None
    free: tuple[str, ...]
    info: dict


def synthesize(
    spectrum: Spectrum,
    *,
    theorem: str,
    T: float,
    C_h: float,
    k: tuple[float, ...] = (),
    K: int | None = None,
    c: float | None = None,
    one_minus_gamma1: float | None = None,
    eps0: float | None = None,
    beta0: float | None = None,
    beta0_margin: float = DEFAULT_BETA0_MARGIN,
    margin: float = DEFAULT_MARGIN,
    objective: str = "rate",
    precision: float | None = None,
    gamma1_max: float | None = None,
    rtol: float = 1e-7,
    C_h_true: float | None = None,
    C_h_source: str = "",
) -> Synthesis:
    """Choose the free protocol parameters and certify them with a margin.

    Every argument given is kept fixed; the rest are synthesized for the ``objective``:

    * ``"rate"``: the smallest gamma1 (Theorem 1: closed-form frontier; Theorems 2/3:
      the best eps0 of (98)) and the c that achieves it;
    * ``"transmissions"``: the fewest successful transmissions until beta reaches
      ``precision`` (default ``1e-3 C_h``), ``ceil(ln(beta0/p) / -ln gamma1)`` with beta0
      at its own bound, searched over (c, gamma1) or (eps0, c);
    * ``"bits"``: the fewest levels (smallest K) whose best certified gamma1 is at most
      ``gamma1_max``, then the fastest gamma1 for that K.

    Also: gamma1 given and K free gives the smallest K; c given gives the smallest
    gamma1 for that c; gamma1 given gives a c that certifies it; beta0 free is
    ``max(beta0_margin, 1 + margin)`` times the smallest value its conditions allow.

    Parameters
    ----------
    margin : float
        Relative slack demanded of every strict condition (``Condition.rel_margin``);
        0 asks for the supremum (the design then sits on a bound, backed off by ``rtol``).

    Raises
    ------
    InfeasibleError
        When no certified completion exists; the message states the best achievable value.
    SolverError
        When the synthesized design fails its own certificate (status unknown; never
        reported as infeasible).
    """
    theorem = str(theorem)
    _validate(beta0_margin, margin, objective, precision, gamma1_max, K, one_minus_gamma1, C_h)
    if objective == "transmissions" and precision is None:
        precision = 1e-3 * C_h
    req = _Request(
        spectrum=spectrum,
        theorem=theorem,
        T=T,
        C_h=C_h,
        K=K,
        c=c,
        delta=one_minus_gamma1,
        eps0=eps0,
        rtol=rtol,
        objective=objective,
        precision=precision,
        gamma1_max=gamma1_max,
        beta0_margin=beta0_margin,
        margin=margin,
    )
    m_int = margin + (5e-5 if margin > 0 else 0.0)
    attempts = []
    for _ in range(8):
        ch = _choose(req, m_int)
        params, free = _complete(
            ch, spectrum, theorem, T, C_h, k, beta0, beta0_margin, margin, snap=margin > 0
        )
        cert = certify(
            params,
            spectrum,
            theorem=theorem,
            C_h_true=C_h_true,
            C_h_source=C_h_source,
            margin=margin,
        )
        attempts.append(m_int)
        if cert.certified or margin == 0 or not free:
            break
        if any(cd.equation == "Sec. III-B" for cd in cert.failed):
            break
        if _only_unproven_spectrum(cert):
            break  # more margin cannot prove lambda2: returned uncertified, with the reason
        # rounding to 6 digits ate the slack: design with a little more and round again
        m_int = m_int * 1.6 + 1e-4
    if not cert.certified and free and not _only_unproven_spectrum(cert):
        failed = "; ".join(f"{cd.equation} {cd.name}" for cd in cert.failed)
        given_fail = [cd for cd in cert.failed if cd.equation == "Sec. III-B"]
        if given_fail:
            raise InfeasibleError(
                given_fail[0].note + "; remove initial.C_h to use the true bound",
                field="initial.C_h",
            )
        if set(free) <= {"beta0"} or ("c" not in free and "gamma1" not in free):
            raise InfeasibleError(
                f"the given parameters cannot be completed to a design certified with "
                f"margin {margin:g}: {failed}",
                field="design",
            )
        raise SolverError(
            f"the synthesized design failed its own certificate ({failed}); "
            "status unknown — try a smaller design.margin or a larger design.rtol"
        )
    p = params
    obj = {
        "objective": objective,
        "margin": margin,
        "supremum": margin == 0,
        "min_rel_margin": cert.min_rel_margin,
        "one_minus_gamma1": p.one_minus_gamma1,
        "levels": p.levels,
        "bits": p.bits,
    }
    if precision is not None:
        obj["precision"] = precision
        obj["transmissions_to_precision"] = transmissions_to_precision(
            p.beta0, p.one_minus_gamma1, precision
        )
    if gamma1_max is not None:
        obj["gamma1_max"] = gamma1_max
    solver = {**ch.info, "design_margin_used": attempts[-1], "rounding_attempts": len(attempts)}
    return Synthesis(p, cert, free, solver, obj)


def _only_unproven_spectrum(cert) -> bool:
    """Every failed condition is the spectrum's (a ``lobpcg`` lambda2 is not proven)."""
    return bool(cert.failed) and all(cd.equation == "A1" for cd in cert.failed)


def _validate(beta0_margin, margin, objective, precision, gamma1_max, K, delta, C_h) -> None:
    if not beta0_margin > 1:
        raise SpecError(
            f"must be > 1 (beta0 > bound is strict), got {beta0_margin!r}",
            field="design.beta0_margin",
        )
    if not 0 <= margin <= 0.25:
        raise SpecError(
            f"must lie in [0, 0.25] (relative slack on every strict condition; 0 asks for "
            f"the supremum), got {margin!r}",
            field="design.margin",
        )
    if objective not in OBJECTIVES:
        raise SpecError(
            f"unknown objective {objective!r}; valid: {', '.join(OBJECTIVES)}",
            field="design.objective",
        )
    if precision is not None and not (0 < precision < math.inf):
        raise SpecError(f"must be > 0 and finite, got {precision!r}", field="design.precision")
    if objective == "bits":
        if gamma1_max is None or not 0 < gamma1_max < 1:
            raise SpecError(
                f'objective = "bits" needs design.gamma1_max in (0, 1), got {gamma1_max!r}',
                field="design.gamma1_max",
            )
        if K is not None:
            raise SpecError(
                'objective = "bits" chooses K: remove network.K / levels / bits',
                field="network.K",
            )
        if delta is not None:
            raise SpecError(
                'objective = "bits" chooses gamma1 below design.gamma1_max: remove design.gamma1',
                field="design.gamma1",
            )
    elif gamma1_max is not None:
        raise SpecError('design.gamma1_max goes with objective = "bits"', field="design.gamma1_max")


def _complete(ch: _Choice, spectrum, theorem, T, C_h, k, beta0, beta0_margin, margin, *, snap):
    c, delta, eps0 = ch.c, ch.delta, ch.eps0
    free = list(ch.free)
    # a given eps0 ties c and gamma1 through (98) exactly: rounding either would break it
    if snap and (theorem == "1" or "eps0" in free):
        if "c" in free:
            c = _snap(c, "down")
        if "gamma1" in free:
            delta = _snap(delta, "down")
        if theorem != "1" and "eps0" in free and c:
            eps0 = 1 - delta / (c * T * spectrum.lambda2)
    if theorem != "1" and eps0 is None and c:
        eps0 = 1 - delta / (c * T * spectrum.lambda2)
    params = ProtocolParameters(
        T=T,
        K=int(ch.K),
        c=float(c),
        one_minus_gamma1=float(delta),
        beta0=1.0 if beta0 is None else float(beta0),
        C_h=float(C_h),
        k=tuple(k),
        eps0=None if eps0 is None else float(eps0),
    )
    if beta0 is None:
        b = max(beta0_margin, 1 + margin) * beta0_infimum(params, spectrum, theorem=theorem)
        params = replace(params, beta0=_snap(b, "up") if snap else b)
        free.append("beta0")
    return params, tuple(free)


def _choose(req: _Request, m: float) -> _Choice:
    """The free parameters for one request at internal margin m (before rounding)."""
    spectrum, theorem, T, C_h = req.spectrum, req.theorem, req.T, req.C_h
    K, c, delta, eps0 = req.K, req.c, req.delta, req.eps0
    rtol, objective, precision, gamma1_max = req.rtol, req.objective, req.precision, req.gamma1_max
    beta0_margin, margin = req.beta0_margin, req.margin
    l2lo, l2hi = spectrum.lambda2_bounds
    lnhi = spectrum.lambda_max_bounds[1]
    n, ds = spectrum.n, spectrum.max_degree
    back = 1 - (rtol if m == 0 else 0.0)  # margin 0: stay strictly inside the bound
    free: list[str] = []
    info: dict = {"method": "closed form"}
    if K is None and delta is None and objective != "bits":
        raise SpecError(
            "give network.K (or levels / bits) or design.gamma1; "
            "with both free there is no single best design (see `zihdesign pareto`)",
            field="network.K",
        )

    def beta_of(x, d, KK, e=None):
        p = ProtocolParameters(T=T, K=KK, c=x / T, one_minus_gamma1=d, beta0=1.0, C_h=C_h)
        return max(beta0_margin, 1 + margin) * beta0_infimum(p, spectrum, theorem=theorem)

    if theorem == "1":
        if eps0 is not None:
            raise SpecError(
                "eps0 belongs to Theorems 2 and 3; remove it or set design.theorem",
                field="design.eps0",
            )
        cf = ClosedForm1(n, l2lo, lnhi, ds, T)
        if objective == "bits":
            target = 1 - gamma1_max
            _bits_reachable(target, cf.lambda2, cf.lambda_max, gamma1_max)
            if c is None:
                K = _smallest_k(
                    lambda KK: cf.frontier(KK, m)[1] >= target / back,
                    "design.gamma1_max",
                    gamma1_max,
                )
            else:
                K = _smallest_k(
                    lambda KK: cf.delta_for_x(c * T, KK, m) >= target / back,
                    "design.gamma1_max",
                    gamma1_max,
                )
            free.append("K")
        if K is None:
            _thm1_check_delta(cf, delta)
            try:
                K, x = cf.min_K(delta, m, x=None if c is None else c * T)
            except ValueError:
                raise InfeasibleError(
                    f"gamma1 = {1 - delta:.12g} is not above rho_h for c = {c:g}",
                    field="design.gamma1",
                ) from None
            free += ["K"] if c is not None else ["K", "c"]
            c = x / T
        elif c is None and delta is None:
            if objective == "transmissions":
                x, delta = _search_thm1(cf, K, m, precision, lambda x, d: beta_of(x, d, K))
                info["method"] = "closed-form frontier, then a search over (c, gamma1)"
            else:
                x, delta = cf.frontier(K, m)
                delta *= back
            c = x / T
            free += ["c", "gamma1"]
        elif c is None:
            x = cf.best_x(delta, m)
            if not cf.admissible(x, delta, K, m):
                xb, db = cf.frontier(K, m)
                raise InfeasibleError(
                    f"no c certifies gamma1 = {1 - delta:.12g} with K = {K} (Theorem 1, "
                    f"margin {margin:g}); the smallest certified gamma1 for K = {K} is "
                    f"1 - {db:.6g} = {1 - db:.12g} (c = {xb / T:.6g})",
                    best={"gamma1": 1 - db, "one_minus_gamma1": db, "c": xb / T},
                    field="design.gamma1",
                )
            c = x / T
            free.append("c")
        elif delta is None:
            x = c * T
            if not 0 < x < 2 / lnhi:
                raise InfeasibleError(
                    f"c = {c:g} violates (23): c must lie in (0, {2 / (T * lnhi):.6g})",
                    best={"c_max": 2 / (T * lnhi)},
                    field="design.c",
                )
            delta = cf.delta_for_x(x, K, m) * back
            if not delta > 0:
                k1 = cf.k1(x, 0.0)
                kmin = math.floor(k1 - 0.5) + 1
                raise InfeasibleError(
                    f"c = {c:g} cannot be certified with K = {K}: K_1 >= {k1:.6g} "
                    f"for every gamma1 < 1, so (25) needs K >= {kmin}",
                    best={"K": kmin},
                    field="design.c",
                )
            free.append("gamma1")
        return _Choice(int(K), c, delta, None, tuple(free), info)

    rec = Recipe23(n, l2lo, l2hi, lnhi, ds, T)
    info["method"] = "closed form (97)-(98)"
    if objective == "bits":
        target = 1 - gamma1_max
        _bits_reachable(target, l2lo, lnhi, gamma1_max)
        K = _smallest_k(lambda KK: rec.sup_delta(KK, m) >= target, "design.gamma1_max", gamma1_max)
        free.append("K")
    if K is None:
        K = _thm23_min_k(rec, delta, l2lo, lnhi, m, theorem)
        free.append("K")
    n_given = sum(v is not None for v in (c, delta, eps0))
    if n_given == 0:
        if objective == "transmissions":
            eps0, c = _search_thm23(
                rec, K, m, rtol, precision, T, l2lo, lambda x, d: beta_of(x, d, K)
            )
            delta = (1 - eps0) * c * T * l2lo
            info["method"] = "closed form (97)-(98), then a search over (eps0, c)"
        else:
            pt = rec.best(K, rtol=max(rtol, 1e-9), margin=m)
            c, delta, eps0 = pt.c, pt.one_minus_gamma1, pt.eps0
        free += ["c", "gamma1", "eps0"]
    elif n_given == 1 and eps0 is not None:
        pt = rec.best_c_for_eps0(K, eps0, rtol=max(rtol, 1e-9), margin=m)
        c, delta = pt.c, pt.one_minus_gamma1
        free += ["c", "gamma1"]
    elif n_given == 1 and c is not None:
        e = rec.min_eps0_for_c(K, c, margin=m)
        if e is None:
            cmax = min(rec.cbar, rec.c_m(K, 1 - 1e-15))
            raise InfeasibleError(
                f"c = {c:g} is not below min(2/(T(lambda2+lambda_N)), c_m(eps0)) for any "
                f"eps0 in (0, 1) with K = {K} (margin {margin:g}); (97) needs c < {cmax:.6g}",
                best={"c": cmax},
                field="design.c",
            )
        eps0 = e
        delta = (1 - eps0) * c * T * l2lo
        free += ["gamma1", "eps0"]
    elif n_given == 1:
        pt = rec.eps0_for_delta(K, delta, margin=m)
        if pt is None:
            sup = rec.sup_delta(K, m)
            raise InfeasibleError(
                f"gamma1 = {1 - delta:.12g} cannot be certified by Theorem "
                f"{theorem} with K = {K} (margin {margin:g}): (97)-(98) need gamma1 > "
                f"{1 - sup:.12g} (1 - gamma1 < {sup:.6g})",
                best={"gamma1": 1 - sup, "one_minus_gamma1": sup},
                field="design.gamma1",
            )
        c, eps0 = pt.c, pt.eps0
        free += ["c", "eps0"]
    elif eps0 is None:
        pass  # c and gamma1 given: eps0 follows from (98) inside the certificate
    elif c is None:
        c = delta / ((1 - eps0) * T * spectrum.lambda2)
        free.append("c")
    elif delta is None:
        delta = (1 - eps0) * c * T * spectrum.lambda2
        free.append("gamma1")
    return _Choice(int(K), c, delta, eps0, tuple(free), info)


def _bits_reachable(target: float, l2: float, ln: float, gamma1_max: float) -> None:
    # every certified gamma1 exceeds rho_h >= (lambda_N - lambda2)/(lambda_N + lambda2)
    if not target < one_minus_rho_h_sup(l2, ln):
        floor = rho_h_floor(l2, ln)
        raise InfeasibleError(
            f"gamma1_max = {gamma1_max:.12g} is below every certified gamma1 for any K: "
            f"gamma1 > rho_h >= (lambda_N - lambda2)/(lambda_N + lambda2) = {floor:.12g}",
            best={"gamma1": floor},
            field="design.gamma1_max",
        )


def _smallest_k(ok, field_name: str, value) -> int:
    """The smallest K >= 1 with ok(K) (monotone), by doubling then bisection."""
    if ok(1):
        return 1
    lo, hi = 1, 2
    while not ok(hi):
        lo, hi = hi, hi * 2
        if hi > _K_MAX:
            raise InfeasibleError(f"{value!r} needs K > {_K_MAX}", field=field_name)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _thm1_check_delta(cf: ClosedForm1, delta: float) -> None:
    if not 0 < delta < one_minus_rho_h_sup(cf.lambda2, cf.lambda_max):
        floor = rho_h_floor(cf.lambda2, cf.lambda_max)
        raise InfeasibleError(
            f"gamma1 = {1 - delta:.12g} is not above rho_h for any c: every certified gamma1 "
            f"exceeds (lambda_N - lambda2)/(lambda_N + lambda2) = {floor:.12g}",
            best={"gamma1": floor},
            field="design.gamma1",
        )


def _thm23_min_k(rec: Recipe23, delta: float, l2: float, ln: float, m: float, theorem) -> int:
    cap = 2 * l2 / (l2 + ln)
    if not 0 < delta < cap:
        raise InfeasibleError(
            f"gamma1 = {1 - delta:.12g} cannot be certified by (97)-(98) for any K: "
            f"gamma1 must exceed 1 - 2 lambda2/(lambda2 + lambda_N) = {1 - cap:.12g}",
            best={"gamma1": 1 - cap},
            field="design.gamma1",
        )
    return _smallest_k(
        lambda KK: rec.eps0_for_delta(KK, delta, margin=m) is not None,
        "design.gamma1",
        1 - delta,
    )


def _transmissions(beta: float, delta: float, precision: float) -> float:
    # continuous version of transmissions_to_precision; ties (beta0 <= p) go to the faster
    return max(math.log(beta / precision), 0.0) / -math.log1p(-delta) - 1e-12 * delta


def _minimize_1d(f, lo: float, hi: float, n: int = 33) -> tuple[float, float]:
    """Minimize f on [lo, hi]: a grid, then a bounded Brent search around the best point."""
    from scipy.optimize import minimize_scalar

    if not hi > lo:
        return lo, f(lo)
    xs = [lo + (hi - lo) * i / (n - 1) for i in range(n)]
    vals = [f(x) for x in xs]
    i = min(range(n), key=vals.__getitem__)
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, n - 1)]
    res = minimize_scalar(
        f, bounds=(a, b), method="bounded", options={"xatol": 1e-12 * max(abs(b), 1e-300)}
    )
    if res.success and res.fun < vals[i]:
        return float(res.x), float(res.fun)
    return xs[i], vals[i]


def _search_thm1(
    cf: ClosedForm1, K: int, m: float, precision: float, beta_of
) -> tuple[float, float]:
    """Fewest transmissions to precision over the certified (c T, 1 - gamma1) set."""
    _, d_sup = cf.frontier(K, m)

    def best_at(s: float) -> tuple[float, float]:
        d = d_sup * s
        iv = cf.x_interval(d, K, m)
        if iv is None:
            return math.nan, math.inf
        return _minimize_1d(lambda x: _transmissions(beta_of(x, d), d, precision), *iv)

    # s = delta / delta_sup in (0, 1): log-spaced, denser near the frontier
    grid = sorted(
        {*(10 ** (-3 + 3 * i / 24) for i in range(25)), *(1 - 10 ** (-j / 2) for j in range(2, 13))}
    )
    grid = [s for s in grid if 0 < s < 1]
    vals = [best_at(s)[1] for s in grid]
    i = min(range(len(grid)), key=vals.__getitem__)
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    s_best, _ = _minimize_1d(lambda s: best_at(s)[1], a, b, n=9)
    if best_at(s_best)[1] > vals[i]:
        s_best = grid[i]
    x, _ = best_at(s_best)
    return x, d_sup * s_best


def _search_thm23(rec: Recipe23, K, m, rtol, precision, T, l2, beta_of) -> tuple[float, float]:
    """Fewest transmissions to precision over eps0 in [m, 1 - m] and c below its bounds."""
    back = 1 - max(rtol, m, 1e-9)
    lo_e, hi_e = max(m, 1e-6), 1 - max(m, 1e-6)

    def best_at(e: float) -> tuple[float, float]:
        cmax = min(rec.cbar, rec.c_m(K, e)) * back

        def f(c):
            return _transmissions(
                beta_of(c * T, (1 - e) * c * T * l2), (1 - e) * c * T * l2, precision
            )

        return _minimize_1d(f, cmax * 1e-3, cmax)

    e_best, _ = _minimize_1d(lambda e: best_at(e)[1], lo_e, hi_e, n=25)
    c_best, _ = best_at(e_best)
    return e_best, c_best
