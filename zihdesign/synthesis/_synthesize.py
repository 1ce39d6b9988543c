"""Fill in what a spec leaves free (c, gamma1, K, eps0, beta0) and certify the result."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..errors import InfeasibleError, SolverError, SpecError
from ..graph import Spectrum
from ..parameters import ProtocolParameters
from ..theorems import Certificate, certify
from ..theorems import quantities as qt
from ._theorem1 import SolverLog, Theorem1Frontier, one_minus_rho_h_sup, rho_h_floor
from ._theorem23 import Recipe23

__all__ = ["DEFAULT_BETA0_MARGIN", "Synthesis", "beta0_minimum", "synthesize"]

#: beta0 = margin x (the smallest beta0 the theorem allows), so that beta0 > bound strictly
#: and a small underestimate of C_h does not saturate the quantizer at once.
DEFAULT_BETA0_MARGIN = 1.01
_K_MAX = 10**9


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
        Solver calls, statuses, retries and fallbacks.
    """

    parameters: ProtocolParameters
    certificate: Certificate
    synthesized: tuple[str, ...]
    solver: dict = field(default_factory=dict)


def _corner_max(fn, spectrum: Spectrum) -> float:
    return max(
        fn(l2, ln) for l2 in set(spectrum.lambda2_bounds) for ln in set(spectrum.lambda_max_bounds)
    )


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
    """The infimum of beta0 allowed by (28) (Theorems 1, 2) or (134) (Theorem 3).

    For Theorems 1 and 2 it also covers the first quantized sample, beta0 > C_h/(K + 1/2)
    (see :func:`zihdesign.theorems.quantities.beta0_first_sample`).
    """
    x = c * T
    if theorem == "3":
        return _corner_max(
            lambda l2, ln: qt.beta0_bound_thm3(qt.FLOAT, x, one_minus_gamma1, K, C_h, l2, ln),
            spectrum,
        )
    b28 = _corner_max(
        lambda l2, ln: qt.beta0_bound_thm1(qt.FLOAT, x, one_minus_gamma1, K, C_h, l2, ln),
        spectrum,
    )
    return max(b28, qt.beta0_first_sample(qt.FLOAT, K, C_h))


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
    rtol: float = 1e-7,
    C_h_true: float | None = None,
    C_h_source: str = "",
) -> Synthesis:
    """Choose the free protocol parameters with the fastest certified zooming.

    Every argument given is kept fixed; the rest are synthesized:

    * K given, c and gamma1 free: the smallest gamma1 (Theorem 1: bisection over cvxpy
      subproblems; Theorems 2/3: the best eps0 of (98)) and the c that achieves it;
    * gamma1 given, K free: the smallest K;
    * c given: the smallest gamma1 for that c; gamma1 given: a c that certifies it;
    * beta0 free: ``beta0_margin`` times the smallest value (28) / (134) allows.

    Raises
    ------
    InfeasibleError
        When no certified completion exists; the message states the best achievable value.
    SolverError
        When the solvers fail (status unknown; never reported as infeasible).
    """
    if beta0_margin <= 1:
        raise SpecError(
            f"must be > 1 (beta0 > bound is strict), got {beta0_margin!r}",
            field="design.beta0_margin",
        )
    free: list[str] = []
    log = SolverLog()
    l2lo, l2hi = spectrum.lambda2_bounds
    lnhi = spectrum.lambda_max_bounds[1]
    n, ds = spectrum.n, spectrum.max_degree

    if K is None and one_minus_gamma1 is None:
        raise SpecError(
            "give network.K (or levels / bits) or design.gamma1; "
            "with both free there is no single best design (see `zihdesign pareto`)",
            field="network.K",
        )
    if theorem == "1":
        if eps0 is not None:
            raise SpecError(
                "eps0 belongs to Theorems 2 and 3; remove it or set design.theorem",
                field="design.eps0",
            )
        fr = Theorem1Frontier(n, l2lo, lnhi, ds, T, log=log)
        if K is None:
            c_free = c is None
            K, c = _thm1_min_k(fr, spectrum, one_minus_gamma1, c, T)
            free += ["K", "c"] if c_free else ["K"]
        if c is None and one_minus_gamma1 is None:
            x, d = fr.min_gamma1(K, rtol=rtol)
            c, one_minus_gamma1 = x / T, d
            free += ["c", "gamma1"]
        elif c is None:
            x = fr.best_x(one_minus_gamma1)
            if x is None or not fr.admissible(x, one_minus_gamma1, K):
                xb, db = fr.min_gamma1(K, rtol=rtol)
                raise InfeasibleError(
                    f"no c certifies gamma1 = {1 - one_minus_gamma1:.12g} with K = {K} "
                    f"(Theorem 1); the smallest certified gamma1 for K = {K} is "
                    f"1 - {db:.6g} = {1 - db:.12g} (c = {xb / T:.6g})",
                    best={"gamma1": 1 - db, "one_minus_gamma1": db, "c": xb / T},
                    field="design.gamma1",
                )
            c = x / T
            free.append("c")
        elif one_minus_gamma1 is None:
            one_minus_gamma1 = _thm1_delta_for_c(fr, c * T, K, rtol)
            free.append("gamma1")
    else:
        rec = Recipe23(n, l2lo, l2hi, lnhi, ds, T)
        if K is None:
            K = _thm23_min_k(rec, one_minus_gamma1, l2lo, lnhi)
            free.append("K")
        given = {"c": c, "gamma1": one_minus_gamma1, "eps0": eps0}
        n_given = sum(v is not None for v in given.values())
        if n_given == 0:
            pt = rec.best(K, rtol=max(rtol, 1e-9))
            c, one_minus_gamma1, eps0 = pt.c, pt.one_minus_gamma1, pt.eps0
            free += ["c", "gamma1", "eps0"]
        elif n_given == 1 and eps0 is not None:
            pt = rec.best_c_for_eps0(K, eps0, rtol=max(rtol, 1e-9))
            c, one_minus_gamma1 = pt.c, pt.one_minus_gamma1
            free += ["c", "gamma1"]
        elif n_given == 1 and c is not None:
            e = rec.min_eps0_for_c(K, c)
            if e is None:
                raise InfeasibleError(
                    f"c = {c:g} is not below min(2/(T(lambda2+lambda_N)), c_m(eps0)) for any "
                    f"eps0 in (0, 1) with K = {K}; (97) needs c < {min(rec.cbar, rec.c_m(K, 1 - 1e-15)):.6g}",
                    best={"c": min(rec.cbar, rec.c_m(K, 1 - 1e-15))},
                    field="design.c",
                )
            eps0 = e
            one_minus_gamma1 = (1 - eps0) * c * T * l2lo
            free += ["gamma1", "eps0"]
        elif n_given == 1:
            pt = rec.eps0_for_delta(K, one_minus_gamma1)
            if pt is None:
                sup = rec.sup_delta(K)
                raise InfeasibleError(
                    f"gamma1 = {1 - one_minus_gamma1:.12g} cannot be certified by Theorem "
                    f"{theorem} with K = {K}: (97)-(98) need gamma1 > {1 - sup:.12g} "
                    f"(1 - gamma1 < {sup:.6g})",
                    best={"gamma1": 1 - sup, "one_minus_gamma1": sup},
                    field="design.gamma1",
                )
            c, eps0 = pt.c, pt.eps0
            free += ["c", "eps0"]
        elif eps0 is None:
            pass  # c and gamma1 given: eps0 follows from (98) inside the certificate
        elif c is None:
            c = one_minus_gamma1 / ((1 - eps0) * T * spectrum.lambda2)
            free.append("c")
        elif one_minus_gamma1 is None:
            one_minus_gamma1 = (1 - eps0) * c * T * spectrum.lambda2
            free.append("gamma1")
        if eps0 is None and c:
            eps0 = 1 - one_minus_gamma1 / (c * T * spectrum.lambda2)
    if beta0 is None:
        bmin = beta0_minimum(
            spectrum, theorem=theorem, T=T, K=K, c=c, one_minus_gamma1=one_minus_gamma1, C_h=C_h
        )
        beta0 = beta0_margin * bmin
        free.append("beta0")
    params = ProtocolParameters(
        T=T,
        K=int(K),
        c=float(c),
        one_minus_gamma1=float(one_minus_gamma1),
        beta0=float(beta0),
        C_h=float(C_h),
        k=tuple(k),
        eps0=None if eps0 is None else float(eps0),
    )
    cert = certify(params, spectrum, theorem=theorem, C_h_true=C_h_true, C_h_source=C_h_source)
    if not cert.certified and free:
        failed = "; ".join(f"{c.equation} {c.name}" for c in cert.failed)
        given_fail = [c for c in cert.failed if c.equation == "Sec. III-B"]
        if given_fail:
            raise InfeasibleError(
                given_fail[0].note + "; remove initial.C_h to use the true bound",
                field="initial.C_h",
            )
        if set(free) <= {"beta0"} or ("c" not in free and "gamma1" not in free):
            raise InfeasibleError(
                f"the given parameters cannot be completed to a certified design: {failed}",
                field="design",
            )
        raise SolverError(
            f"the synthesized design failed its own certificate ({failed}); "
            "status unknown — try a larger design rtol"
        )
    return Synthesis(params, cert, tuple(free), log.to_dict())


def _thm1_delta_for_c(fr: Theorem1Frontier, x: float, K: int, rtol: float) -> float:
    g_sup = qt.one_minus_rho_h(qt.FLOAT, x, fr.l2, fr.ln)
    if not (0 < x < 2 / fr.ln) or g_sup <= 0:
        raise InfeasibleError(
            f"c = {x / fr.T:g} violates (23): c must lie in (0, {2 / (fr.T * fr.ln):.6g})",
            best={"c_max": 2 / (fr.T * fr.ln)},
            field="design.c",
        )
    lo, hi = 0.0, g_sup
    if not fr.admissible(x, hi * 1e-12, K):
        kmin = math.floor(fr.k1(x, 0.0) - 0.5) + 1
        raise InfeasibleError(
            f"c = {x / fr.T:g} cannot be certified with K = {K}: K_1 >= {fr.k1(x, 0.0):.6g} "
            f"for every gamma1 < 1, so (25) needs K >= {kmin}",
            best={"K": kmin},
            field="design.c",
        )
    lo = hi * 1e-12
    while hi - lo > rtol * lo:
        mid = 0.5 * (lo + hi)
        if fr.admissible(x, mid, K):
            lo = mid
        else:
            hi = mid
    return lo


def _thm1_min_k(
    fr: Theorem1Frontier, spectrum: Spectrum, delta: float, c: float | None, T: float
) -> tuple[int, float | None]:
    if not 0 < delta < one_minus_rho_h_sup(fr.l2, fr.ln):
        floor = rho_h_floor(fr.l2, fr.ln)
        raise InfeasibleError(
            f"gamma1 = {1 - delta:.12g} is not above rho_h for any c: every certified gamma1 "
            f"exceeds (lambda_N - lambda2)/(lambda_N + lambda2) = {floor:.12g}",
            best={"gamma1": floor},
            field="design.gamma1",
        )
    if c is None:
        res = fr.min_k1(delta)
        if res is None:
            raise SolverError("no c found for the given gamma1 (status unknown)")
        x, k1 = res
    else:
        x = c * T
        k1 = fr.k1(x, delta)
        if not math.isfinite(k1):
            raise InfeasibleError(
                f"gamma1 = {1 - delta:.12g} is not above rho_h for c = {c:g}", field="design.gamma1"
            )
    K = math.floor(k1 - 0.5) + 1
    while not fr.admissible(x, delta, K) and K < _K_MAX:
        K += 1
    return max(1, K), (x / T if c is None else c)


def _thm23_min_k(rec: Recipe23, delta: float, l2: float, ln: float) -> int:
    cap = 2 * l2 / (l2 + ln)
    if not 0 < delta < cap:
        raise InfeasibleError(
            f"gamma1 = {1 - delta:.12g} cannot be certified by (97)-(98) for any K: "
            f"gamma1 must exceed 1 - 2 lambda2/(lambda2 + lambda_N) = {1 - cap:.12g}",
            best={"gamma1": 1 - cap},
            field="design.gamma1",
        )
    if rec.eps0_for_delta(1, delta) is not None:
        return 1
    lo, hi = 1, 2
    while rec.eps0_for_delta(hi, delta) is None:
        lo, hi = hi, hi * 2
        if hi > _K_MAX:
            raise InfeasibleError(
                f"gamma1 = {1 - delta:.12g} needs K > {_K_MAX}", field="design.gamma1"
            )
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if rec.eps0_for_delta(mid, delta) is None:
            lo = mid
        else:
            hi = mid
    return hi
