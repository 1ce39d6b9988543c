"""The consensus limit (127): its inputs, its batch form and the Schur test of A~ (132).

Each value below is worked out by hand: A~ is the companion matrix of
``lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1`` and every component of the limit is
``h* / (1 + k_1 + ... + k_{r-1})`` with ``h* = mean_i (k . x_i + x_ir)``.
"""

from __future__ import annotations

import numpy as np
import pytest

from zihdesign.errors import SimulationError
from zihdesign.protocol import consensus_limit, limit_direction

X0 = np.array([[1.0, 2.0, 3.0], [-1.0, 0.0, 5.0]])  # N = 2, r = 3
K = [0.06, 0.5]  # A~ poles: roots of l^2 + 0.5 l + 0.06 = (l + 0.2)(l + 0.3)


def test_the_limit_by_hand():
    # h_1 = 0.06*1 + 0.5*2 + 3 = 4.06, h_2 = -0.06 + 0 + 5 = 4.94, h* = 4.5; 1 + sum k = 1.56
    np.testing.assert_allclose(consensus_limit(K, X0), [4.5 / 1.56] * 3, rtol=1e-15)


def test_a_batch_of_runs_is_each_run_on_its_own():
    rng = np.random.default_rng(7)
    batch = rng.normal(size=(4, 5, 3))
    got = consensus_limit(K, batch)
    assert got.shape == (4, 3)
    for i in range(4):
        np.testing.assert_array_equal(got[i], consensus_limit(K, batch[i]))


@pytest.mark.parametrize("k", [np.array([[0.06, 0.5]]), np.array([[0.06], [0.5]])])
def test_a_row_or_column_vector_of_gains_is_a_vector(k):
    np.testing.assert_array_equal(consensus_limit(k, X0), consensus_limit(K, X0))


@pytest.mark.parametrize(
    "k, match",
    [
        ("0.06 0.5", "vector of real numbers, got '0.06 0.5'"),  # text is named as given
        (b"\x00", r"vector of real numbers, got b'\\x00'"),
        ([0.06 + 1j, 0.5], "dtype complex"),
        (np.array([0.06, None], dtype=object), "dtype object"),
        (np.zeros((2, 2)), r"shape \(r-1,\)"),
        ([0.06, np.nan], "nan or inf"),
        ([np.inf, 0.5], "nan or inf"),
    ],
)
def test_bad_gains_name_the_field(k, match):
    with pytest.raises(SimulationError, match=match) as info:
        consensus_limit(k, X0)
    assert info.value.field == "simulate.k"


@pytest.mark.parametrize(
    "x0, match",
    [
        ("1 2 3", "must have shape"),
        (3.0, "must have shape"),
        (7, "must have shape"),
        (np.zeros((2, 2)), "must have shape"),
        (np.zeros((1, 2, 2, 3)), "must have shape"),
        (np.zeros((2, 3, 4)), "must have shape"),
        ([[1.0, 2.0, np.nan], [0.0, 0.0, 0.0]], "nan or inf"),
        ([[1.0, 2.0, np.inf], [np.nan, 0.0, 0.0]], "nan or inf"),
    ],
)
def test_bad_initial_states_name_the_field(x0, match):
    with pytest.raises(SimulationError, match=match) as info:
        consensus_limit(K, x0)
    assert info.value.field == "simulate.x0"


def test_one_bad_entry_among_finite_ones_is_refused():
    x0 = X0.copy()
    x0[1, 2] = np.nan  # all() of isfinite, not any()
    with pytest.raises(SimulationError, match="nan or inf"):
        consensus_limit(K, x0)


@pytest.mark.parametrize(
    "k, stable",
    [
        ([1.0], False),  # A~ = -1: modulus exactly 1, h never settles (Schur needs < 1)
        ([-1.0], False),  # A~ = 1
        ([0.999], True),
        ([1.0, -2.5], False),  # poles 0.5 and 2: the largest modulus decides, not the smallest
        ([0.25, 1.0], True),  # l^2 + l + 0.25 = (l + 0.5)^2
        ([], True),  # r = 1: no A~ at all
    ],
)
def test_schur_stability_of_A_tilde(k, stable):
    v = limit_direction(k)
    assert (v is not None) == stable
    if stable:
        np.testing.assert_allclose(v, 1.0 / (1.0 + sum(k)), rtol=1e-15)
