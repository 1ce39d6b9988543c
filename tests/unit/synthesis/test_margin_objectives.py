"""Design margin, 6-digit rounding, ESO headroom and the three objectives (issue 8)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import zihdesign as z
from zihdesign.errors import SpecError
from zihdesign.graph import Spectrum, family
from zihdesign.parameters import ProtocolParameters
from zihdesign.synthesis import DEFAULT_MARGIN, synthesize, transmissions_to_precision
from zihdesign.theorems import certify

PAPER = Spectrum.exact(5, 1.0, 5.0, 4.0)
BETA0 = {"(28)", "(37), k=0", "(95), m=1", "(136), m>=2", "(134)"}


def sig6(v: float) -> float:
    """What a 6-significant-digit print shows, read back."""
    return float(f"{v:.6g}")


def printed(p: ProtocolParameters) -> ProtocolParameters:
    # the summary and repr print c, 1 - gamma1, beta0 and eps0 with 6 significant digits
    return p.replace(
        c=sig6(p.c),
        one_minus_gamma1=sig6(p.one_minus_gamma1),
        beta0=sig6(p.beta0),
        eps0=None if p.eps0 is None else sig6(p.eps0),
    )


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.sampled_from(["ring", "path", "star", "complete", "grid"]),
    st.integers(3, 30),
    st.sampled_from([1, 2, 3, 10, 100, 1600]),
    st.sampled_from([0.05, 0.5, 1.0]),
    st.sampled_from(["1", "2", "3"]),
    st.sampled_from(["rate", "transmissions"]),
)
def test_default_margin_keeps_the_printed_parameters_certified(fam, n, K, T, theorem, objective):
    g = family(fam, [2, n] if fam == "grid" else n)
    spec = g.spectrum()
    s = synthesize(spec, theorem=theorem, T=T, C_h=7.3, K=K, objective=objective)
    p = s.parameters
    assert s.certificate.certified and s.certificate.required_margin == DEFAULT_MARGIN
    # every strict condition holds with the margin the design asked for
    for c in s.certificate.conditions:
        if c.strict:
            assert c.rel_margin >= DEFAULT_MARGIN, c
    # the synthesized numbers are 6-significant-digit decimals: printing them loses nothing
    assert sig6(p.c) == p.c and sig6(p.one_minus_gamma1) == p.one_minus_gamma1
    assert sig6(p.beta0) == p.beta0
    pp = printed(p)
    if theorem != "1":
        pp = pp.replace(eps0=None)  # eps0 follows from c and gamma1 by (98)
    assert certify(pp, spec, theorem=theorem).certified


def test_margin_zero_is_the_supremum_and_says_so():
    s0 = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=10, margin=0)
    s1 = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=10)
    assert s0.objective["supremum"] and not s1.objective["supremum"]
    assert s0.certificate.certified and s0.certificate.min_rel_margin < 1e-6
    # the margin costs about its own size in rate: (25) becomes K_1 <= (1 - m)(K + 1/2)
    d0, d1 = s0.parameters.one_minus_gamma1, s1.parameters.one_minus_gamma1
    assert d1 < d0 and (d0 - d1) / d0 < 3 * DEFAULT_MARGIN
    # a frontier design rounded to 6 digits may fail: the supremum is not printable
    assert s1.certificate.min_rel_margin >= DEFAULT_MARGIN


@pytest.mark.parametrize("theorem, K", [("1", 10), ("1", 1), ("2", 1), ("2", 10)])
def test_eso_headroom_is_positive_and_grows_with_the_margin(theorem, K):
    tol = []
    for m in (0.0, 1e-4, 1e-3, 1e-2, 5e-2):
        s = synthesize(PAPER, theorem=theorem, T=0.05, C_h=45, K=K, margin=m)
        h = s.certificate.eso_headroom
        assert h is not None and h.positive
        tol.append(h.tolerance)
    assert all(b > a for a, b in itertools.pairwise(tol))
    # roughly linear in the margin once it dominates the rtol back-off
    assert tol[4] / tol[3] == pytest.approx(5.0, rel=0.15)


def test_headroom_written_out_for_the_papers_k1_parameters():
    """slack and gain of docs/proofs.md step 5, computed here by hand for V-A K = 1."""
    p = ProtocolParameters(T=0.05, K=1, c=0.5, one_minus_gamma1=0.0025, beta0=35, C_h=45)
    h = certify(p, PAPER, theorem="2").eso_headroom
    x, g1, N, lamN, ds = 0.025, 0.9975, 5, 5.0, 4.0
    rho = 1 - x * 1.0
    S = 1.5 - (1 + 2 * x * ds) / (2 * g1)
    P = math.sqrt(N) * (x * lamN) ** 2 / (2 * g1 * (g1 - rho))
    a1 = math.sqrt(N) * 45 / (g1 * 35)
    r = rho / g1
    slack = min(
        1.5 - 45 / 35,
        S - x * min(2 * ds, math.sqrt(N) * lamN) * 45 / (g1 * 35),
        S - max(P, r * x * lamN * a1 + (1 - r) * P),
    )
    gain = 3 + 2 * x * ds + math.sqrt(N) * x * lamN * (1 + x * lamN) / (g1 - rho)
    assert (h.slack, h.gain) == pytest.approx((slack, gain), rel=1e-12)
    assert h.tolerance == pytest.approx(slack / gain, rel=1e-12)


def test_certificate_demands_the_margin_it_is_asked_for():
    s = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=10, margin=0)
    p = s.parameters
    assert certify(p, PAPER, theorem="1").certified
    thin = certify(p, PAPER, theorem="1", margin=1e-3)
    assert not thin.certified
    assert {c.equation for c in thin.failed} == {"(25)"}  # the frontier sits on (25)
    assert "thin" in thin.table()
    with pytest.raises(SpecError, match=r"design\.margin"):
        certify(p, PAPER, theorem="1", margin=1.5)


# ---------------------------------------------------------------- objectives


def brute_transmissions(theorem, K, T, C_h, precision, spectrum, n=120):
    """The fewest transmissions over a (c, gamma1) grid, feasibility by the certificate."""
    best = math.inf
    l2, ln = spectrum.lambda2, spectrum.lambda_max
    for x in np.linspace(1e-4, 2 / (l2 + ln), n)[1:]:
        w = min(x * l2, 2 - x * l2, x * ln, 2 - x * ln)
        for d in np.linspace(0, w, n)[1:-1]:
            p = ProtocolParameters(T=T, K=K, c=x / T, one_minus_gamma1=d, beta0=1.0, C_h=C_h)
            cert = certify(p, spectrum, theorem=theorem, margin=DEFAULT_MARGIN)
            if not all(c.meets(DEFAULT_MARGIN) for c in cert.conditions if c.equation not in BETA0):
                continue
            # beta0 = beta0_margin (1.01) x its infimum, as synthesis does
            b = 1.01 * z.theorems.beta0_infimum(p, spectrum, theorem=theorem)
            best = min(best, transmissions_to_precision(b, d, precision))
    return best


@pytest.mark.parametrize(
    "theorem, K, T, C_h, precision",
    [
        ("1", 10, 0.05, 45.0, 0.045),
        ("1", 1600, 0.05, 45.0, 0.045),
        ("3", 1600, 1.0, 190.97, 0.19097),
    ],
)
def test_transmissions_objective_beats_rate_and_a_grid(theorem, K, T, C_h, precision):
    rate = synthesize(PAPER, theorem=theorem, T=T, C_h=C_h, K=K)
    tx = synthesize(
        PAPER, theorem=theorem, T=T, C_h=C_h, K=K, objective="transmissions", precision=precision
    )
    n_rate = transmissions_to_precision(
        rate.parameters.beta0, rate.parameters.one_minus_gamma1, precision
    )
    n_tx = tx.objective["transmissions_to_precision"]
    # written out: ceil(ln(beta0/p) / -ln(gamma1))
    p = tx.parameters
    assert n_tx == math.ceil(math.log(p.beta0 / precision) / -math.log(p.gamma1))
    assert tx.certificate.certified and n_tx <= n_rate
    assert tx.parameters != rate.parameters
    if theorem == "1":
        # no point of a 120 x 120 grid of certified (c, gamma1) does better
        assert n_tx <= brute_transmissions(theorem, K, T, C_h, precision, PAPER)


def test_transmissions_objective_is_strictly_better_on_the_k1600_example():
    # Theorem 1, K = 1600 on the V-A graph: the rate design needs 4, the transmissions one 3
    rate = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=1600)
    tx = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=1600, objective="transmissions")
    p = rate.parameters
    assert transmissions_to_precision(p.beta0, p.one_minus_gamma1, 0.045) == 4
    assert tx.objective["transmissions_to_precision"] == 3
    assert tx.objective["precision"] == pytest.approx(0.045)  # default 1e-3 C_h


def test_bits_objective_finds_the_fewest_levels():
    s = synthesize(PAPER, theorem="1", T=0.05, C_h=45, objective="bits", gamma1_max=0.99)
    assert s.parameters.K == 2 and s.parameters.gamma1 <= 0.99 and s.certificate.certified
    # K = 1 cannot reach 0.99: its certified supremum (docs/synthesis.md) is 1 - 0.0082529
    k1 = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=1, margin=0)
    assert k1.parameters.gamma1 > 0.99
    s3 = synthesize(PAPER, theorem="3", T=1.0, C_h=190.97, objective="bits", gamma1_max=0.9)
    assert s3.parameters.gamma1 <= 0.9
    below = synthesize(PAPER, theorem="3", T=1.0, C_h=190.97, K=s3.parameters.K - 1)
    assert below.parameters.gamma1 > 0.9
    with pytest.raises(SpecError, match="gamma1_max"):
        synthesize(PAPER, theorem="1", T=0.05, C_h=45, objective="bits")
    with pytest.raises(SpecError, match="chooses K"):
        synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=3, objective="bits", gamma1_max=0.9)


def test_objective_from_spec_and_cli(tmp_path):
    from typer.testing import CliRunner

    from zihdesign.cli import app

    spec = tmp_path / "s.toml"
    spec.write_text(
        "[graph]\nedges = [[1, 2], [1, 3], [1, 4], [1, 5]]\n[network]\nT = 0.05\nK = 1600\n"
        '[initial]\nC_h = 45\n[design]\ntheorem = "1"\n'
    )
    d = z.design(spec, objective="transmissions")
    assert d.extras["objective"]["transmissions_to_precision"] == 3
    r = CliRunner().invoke(app, ["design", str(spec), "--objective", "transmissions"])
    assert r.exit_code == 0, r.output
    assert "objective: transmissions" in r.output
    r = CliRunner().invoke(app, ["design", str(spec), "--objective", "fastest"])
    assert r.exit_code == 2 and "design.objective" in r.output
    bad = spec.read_text() + "margin = 0.5\n"
    spec.write_text(bad)
    with pytest.raises(SpecError, match="margin"):
        z.design(spec)
