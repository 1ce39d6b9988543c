"""The scaling update (zoom on success, hold on failure) and small pieces of the theorem
quantities, checked against hand-computed values (issue 8, mutation testing)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zihdesign.errors import SimulationError
from zihdesign.protocol import bits_per_sample, quantize, quantize_into
from zihdesign.sim._linear_loop import _schedule
from zihdesign.theorems import quantities as q


def test_mp_backend_default_is_60_digits():
    # the certificate's borderline re-decision is documented as 60 decimal digits
    assert q.mp_backend().name == "mpmath(60 digits)"
    assert q.mp_backend(30).name == "mpmath(30 digits)"


def test_schedule_zooms_on_success_holds_on_failure_and_stops_at_the_floor():
    # attempts 0..5 with flags 1 1 0 1 1 1; attempt 0 is the initialisation (never
    # quantized); nmax = 2 allows nmax + 1 = 3 updates: attempts 1, 3, 4. Attempt 5
    # succeeds but is suppressed by the floor. n(j) = min(#successes in 1..j, 3).
    rows = np.array([[1], [1], [0], [1], [1], [1]], dtype=bool)
    ex, nb, na, sup = _schedule(rows, 0, np.zeros(1, dtype=np.int64), np.array([2]))
    assert ex[:, 0].tolist() == [False, True, False, True, True, False]
    assert sup[:, 0].tolist() == [False, False, False, False, False, True]
    assert na[:, 0].tolist() == [0, 1, 1, 2, 3, 3]
    assert nb[:, 0].tolist() == [0, 0, 1, 1, 2, 3]
    # nmax = 0: one update (attempt 1); later successes are suppressed, failures are not
    rows2 = np.array([[1], [1], [1], [0], [1]], dtype=bool)
    ex, nb, na, sup = _schedule(rows2, 0, np.zeros(1, dtype=np.int64), np.array([0]))
    assert ex[:, 0].tolist() == [False, True, False, False, False]
    assert sup[:, 0].tolist() == [False, False, True, False, True]
    assert na[:, 0].tolist() == [0, 1, 1, 1, 1]
    # a later block (first > 0) counts attempt `first` normally, carrying 3 earlier updates
    ex, nb, na, sup = _schedule(rows[1:3], 6, np.array([3]), np.array([10]))
    assert ex[:, 0].tolist() == [True, False]
    assert na[:, 0].tolist() == [4, 4] and nb[:, 0].tolist() == [3, 4]


# ------------------------------------------------------------- the quantizer's inputs
@pytest.mark.parametrize("K", [True, "3", None, 0, -1, 0.0, 2.5, math.inf, math.nan, 2**52 + 1])
def test_quantizer_rejects_a_bad_K(K):
    with pytest.raises(SimulationError):
        quantize([0.0], K)


def test_quantizer_accepts_integral_K_up_to_2_52():
    assert quantize([7.0, -0.6], 3.0).tolist() == [3.0, -1.0]  # a float holding an integer
    assert quantize([7.0], np.int64(2)).tolist() == [2.0]
    assert quantize([2.0**52 + 9], 2**52).tolist() == [2.0**52]  # the largest K allowed
    # ceil(log2(2K + 1)): 3 levels -> 2 bits, 5 -> 3, 2**53 + 1 -> 54
    assert [bits_per_sample(k) for k in (1, 2, 3, 4, 2**52)] == [2, 3, 3, 4, 54]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_quantizer_rejects_non_finite_arguments(bad):
    with pytest.raises(SimulationError):
        quantize([1.0, bad], 3)


def test_quantize_into_statistics_per_run():
    # agents x runs, reduced over agents (axis 0): run 0 stays below K + 1/2 = 3.5, run 1
    # saturates twice; both runs must be clipped to the alphabet {-3..3}
    nu = np.array([[0.2, 9.0], [0.3, -4.0], [-0.25, 3.5]])
    out = np.empty_like(nu)
    max_abs, sat = quantize_into(nu, 3, out, axis=0)
    assert max_abs.tolist() == [0.3, 9.0]
    assert out.tolist() == [[0.0, 3.0], [0.0, -3.0], [-0.0, 3.0]]
    assert sat.tolist() == [0, 2]


# ---------------------------------------------------------------- log gamma1
def test_log_gamma1_keeps_the_rate_when_gamma1_rounds_to_one():
    from zihdesign.sim._validate import _log_gamma1

    g, lg, omg = _log_gamma1(0.5, None)
    assert (g, omg) == (0.5, None) and lg == math.log(0.5)
    # 1 - 1e-20 is 1.0 in double; log1p(-1e-20) = -1e-20 keeps the zooming rate
    g, lg, omg = _log_gamma1(1.0, 1e-20)
    assert (g, lg, omg) == (1.0, -1e-20, 1e-20)
    g, lg, omg = _log_gamma1(0.75, 0.25)
    assert lg == math.log1p(-0.25) and omg == 0.25
    with pytest.raises(SimulationError):
        _log_gamma1(0.9, 0.2)  # 1 - 0.2 = 0.8 disagrees with 0.9
    with pytest.raises(SimulationError):
        _log_gamma1(0.0, None)  # gamma1 in (0, 1]
    with pytest.raises(SimulationError):
        _log_gamma1(1.0 + 2**-52, None)
    assert _log_gamma1(1.0, None)[1] == 0.0  # gamma1 = 1 is allowed (pure holding)


def test_log_gamma1_consistency_tolerance_is_4_eps():
    from zihdesign.sim._validate import _log_gamma1

    # omg = 0.5 - m 2^-54: 1 - omg = 0.5 + m 2^-54 exactly (m even), so the mismatch with
    # gamma1 = 0.5 is m 2^-54; 4 eps = 2^-50 = 16 * 2^-54
    assert _log_gamma1(0.5, 0.5 - 16 * 2.0**-54)[2] == 0.5 - 16 * 2.0**-54  # exactly 4 eps
    with pytest.raises(SimulationError):
        _log_gamma1(0.5, 0.5 - 18 * 2.0**-54)  # 4.5 eps
