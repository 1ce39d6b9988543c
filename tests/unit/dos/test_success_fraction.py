"""Each DoS model's expected success fraction against the mean of long sampled patterns."""

from __future__ import annotations

import numpy as np
import pytest

from zihdesign.dos import (
    Bernoulli,
    BoundedLosses,
    FailedInstants,
    GilbertElliott,
    NoDos,
    Periodic,
    PersisTesi,
    SustainedAttack,
)

T = 0.5
N_ATTEMPTS = 200_000


def _empirical(model, runs: int = 4) -> float:
    pattern = model.sample_batch(runs, N_ATTEMPTS, T=T, rng=np.random.default_rng(3))
    return float(pattern[:, 1:].mean())


@pytest.mark.parametrize(
    "model, tol",
    [
        (NoDos(), 0.0),
        (Bernoulli(p=0.3), 0.004),
        (BoundedLosses(max_consecutive=4, mode="worst"), 1e-4),
        (BoundedLosses(max_consecutive=20, mode="random", p=0.9), 0.004),
        (BoundedLosses(max_consecutive=3, mode="random", p=0.6), 0.004),
        (SustainedAttack(attack=(0, 9), free=(0, 1), free_covers_attempt=False), 0.01),
        (SustainedAttack(attack=(1, 3), free=(2, 4)), 0.01),
        (SustainedAttack(attack=(0, 95), free=(0, 5)), 0.01),
        (GilbertElliott(p_gb=0.05, p_bg=0.2, loss_good=0.1, loss_bad=0.9), 0.01),
        (Periodic(period=5.0, duration=2.0), 1e-4),
        (Periodic(period=3.3, duration=1.1, offset=0.7), 0.002),
    ],
)
def test_success_fraction_is_the_long_run_mean(model, tol):
    assert abs(model.success_fraction(T) - _empirical(model)) <= tol


def test_sustained_with_stretched_free_periods_is_a_lower_bound():
    # free periods of mean T are often stretched to hold an attempt: more successes
    model = SustainedAttack(attack=(0, 9), free=(0, 1))
    assert _empirical(model) > model.success_fraction(T) + 0.01


def test_bounded_random_closed_form_matches_a_literal_markov_chain():
    # the chain on the length of the current loss run, stepped literally
    om, p = 5, 0.7
    P = np.zeros((om + 1, om + 1))
    for j in range(om):
        P[j, j + 1], P[j, 0] = p, 1 - p
    P[om, 0] = 1.0
    w, v = np.linalg.eig(P.T)
    pi = np.real(v[:, np.argmin(abs(w - 1))])
    pi /= pi.sum()
    assert BoundedLosses(max_consecutive=om, p=p).success_fraction(T) == pytest.approx(pi[0])


def test_closed_forms():
    assert Bernoulli(p=0.25).success_fraction(T) == 0.75
    assert BoundedLosses(max_consecutive=9, mode="worst").success_fraction(T) == 0.1
    assert SustainedAttack(attack=(0, 95), free=(0, 5)).success_fraction(T) == pytest.approx(0.05)
    assert FailedInstants(fail=(3, 4)).success_fraction(T) == 1.0
    assert Periodic(period=2.0, duration=0.5).success_fraction(1.0) == 0.5  # 2 attempts, 1 hit


def test_persis_tesi_has_no_closed_form():
    assert PersisTesi(eta=2, tau_D=5.0, kappa=2.0, T_D=2.0).success_fraction(T) is None
