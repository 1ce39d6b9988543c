"""Spectral boxes: the certificate's evaluation points are the worst points of the box.

``certify`` evaluates a spectral box at the vertices of the triangle ``lambda2_min <=
lambda2 <= lambda_N <= lambda_max_max`` and at the diagonal point ``cT lambda = 1``
(docs/families.md). Here every condition is evaluated at each point of a dense grid
over the triangle, with d* over ``(0, max_degree_max]``, and at a seeded random sample,
each point as a single exactly-known spectrum (``Spectrum.exact``); no point may have a
smaller margin or relative margin than the box certificate reports, for every condition
of Theorems 1, 2 and 3, for certified designs and for parameter sets that fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters
from zihdesign.synthesis import synthesize
from zihdesign.theorems import beta0_infimum, certify

BOXES = {
    # N, lambda2_min, lambda_max_max, max_degree_max
    "wide": (8, 0.3, 6.0, 4.0),
    "narrow": (5, 1.0, 5.0, 4.0),  # the paper's star sits in it (lambda2 = 1, lambda_N = 5)
    "thin": (20, 0.05, 4.0, 2.0),  # rings and paths of 20 agents
}


def _designs(theorem: str, box):
    n, l2, ln, ds = box
    spec = Spectrum.box(n, l2, ln, ds)
    out = []
    for K, T in ((1, 0.5), (3, 0.1), (40, 0.05)):
        p = synthesize(spec, theorem=theorem, T=T, C_h=2.0, K=K).parameters
        out.append(p if theorem == "1" else p.replace(eps0=None))
    # sets that fail somewhere, with the diagonal peak cT lambda = 1 inside the box
    mid = 2 / (l2 + ln)
    out.append(ProtocolParameters(T=0.1, K=2, c=mid / 0.1, one_minus_gamma1=1e-3, beta0=0.3, C_h=1.0))
    out.append(ProtocolParameters(T=1.0, K=60, c=1.5 / ln, one_minus_gamma1=1e-4, beta0=4.0, C_h=1.0))
    return out


def _points(box, dense: int, rng) -> list[tuple[float, float, float]]:
    _n, l2, ln, ds = box
    grid = np.linspace(l2, ln, dense)
    pts = [(a, b, ds) for a in grid for b in grid if a <= b]
    for d in np.linspace(ds / dense, ds, 4):
        pts += [(a, b, float(d)) for a in grid[::3] for b in grid[::3] if a <= b]
    u = rng.uniform(l2, ln, size=(400, 2))
    pts += [(float(min(a, b)), float(max(a, b)), float(rng.uniform(0, ds)) or ds) for a, b in u]
    return pts


def _in_domain(cert) -> bool:
    """gamma1 > rho_h (Theorem 1) or eps0 > 0 (Theorems 2, 3) holds: the domain where the
    monotonicity argument of docs/families.md is made. Outside it a condition that the
    box evaluates at a vertex fails (so does the box certificate), and the other
    formulas (c_m with eps0 <= 0) have no meaning."""
    names = ("gamma1 > rho_h (51)", "eps0 = 1 - (1-gamma1)/(c T lambda2) > 0")
    return all(c.holds for c in cert.conditions if c.name in names)


@pytest.mark.parametrize("name", list(BOXES))
@pytest.mark.parametrize("theorem", ["1", "2", "3"])
def test_no_point_of_the_box_is_worse_than_its_certificate(name, theorem):
    box = BOXES[name]
    n, l2, ln, ds = box
    rng = np.random.default_rng([14, int(theorem), len(name)])
    pts = _points(box, 41, rng)
    compared = peaks = 0
    for p in _designs(theorem, box):
        cert = certify(p, Spectrum.box(n, l2, ln, ds), theorem=theorem)
        # the diagonal peak cT lambda = 1 must be on the grid's path: add it exactly
        star = 1 / (p.c * p.T)
        extra = [(star, star, ds)] if l2 < star < ln else []
        for a, b, d in pts + extra:
            at = certify(p, Spectrum.exact(n, a, b, d), theorem=theorem)
            assert len(at.conditions) == len(cert.conditions)
            if not at.certified:
                assert not cert.certified, (a, b, d)
            if not _in_domain(cert):
                # the box's own worst point is past the domain: so is its verdict
                assert not cert.certified
                continue
            # inside a box that is in the domain every point is (the domain conditions
            # are themselves worst at a vertex)
            assert _in_domain(at), (a, b, d)
            compared += 1
            peaks += bool(extra)
            for cb, cp in zip(cert.conditions, at.conditions, strict=True):
                assert cb.equation == cp.equation and cb.name == cp.name
                scale = [abs(v) for v in (cp.margin, cp.value, cp.bound) if math.isfinite(v)]
                tol = 1e-12 * max([*scale, 1.0])
                assert cb.margin <= cp.margin or cb.margin <= cp.margin + tol, (
                    cb.equation, cb.name, (a, b, d), cb.margin, cp.margin)
                if cb.strict and math.isfinite(cp.rel_margin):
                    assert cb.rel_margin <= cp.rel_margin + 1e-12, (
                        cb.equation, cb.name, (a, b, d), cb.rel_margin, cp.rel_margin)
            # the holding verdict is the conjunction over the box
            if cert.certified:
                assert at.certified, (a, b, d, [c.equation for c in at.failed])
            assert beta0_infimum(p, Spectrum.exact(n, a, b, d), theorem=theorem) <= (
                beta0_infimum(p, Spectrum.box(n, l2, ln, ds), theorem=theorem) * (1 + 1e-12)
            )
    # not vacuous: most designs were compared point by point, some with the peak inside
    assert compared >= 3 * len(pts) and peaks > 0, (compared, peaks)


def test_the_diagonal_point_matters():
    # without the diagonal point cT lambda = 1 the box would under-state (134): the
    # triangle's three vertices all give a smaller second term than the interior peak
    n, l2, ln, ds = 5, 0.5, 6.0, 4.0
    p = ProtocolParameters(T=1.0, K=3, c=0.4, one_minus_gamma1=0.01, beta0=1.0, C_h=1.0)
    box = beta0_infimum(p, Spectrum.box(n, l2, ln, ds), theorem="3")
    vertices = max(
        beta0_infimum(p, Spectrum.exact(n, a, b, ds), theorem="3")
        for a, b in ((l2, l2), (l2, ln), (ln, ln))
    )
    peak = beta0_infimum(p, Spectrum.exact(n, 2.5, 2.5, ds), theorem="3")
    assert vertices < peak == pytest.approx(box, rel=1e-12)
    # closed form at cT lambda = 1: 2 C_h gamma1 (1 + 2 gamma1)
    assert peak == pytest.approx(2 * 0.99 * (1 + 2 * 0.99), rel=1e-12)
