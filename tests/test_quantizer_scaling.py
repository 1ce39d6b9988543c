"""The scaling update (zoom on success, hold on failure) and small pieces of the theorem
quantities, checked against hand-computed values (issue 8, mutation testing)."""

from __future__ import annotations

import numpy as np

from zihdesign.simulators._linear import _schedule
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
    # a later block (first > 0) counts attempt `first` normally, carrying 3 earlier updates
    ex, nb, na, sup = _schedule(rows[1:3], 6, np.array([3]), np.array([10]))
    assert ex[:, 0].tolist() == [True, False]
    assert na[:, 0].tolist() == [4, 4] and nb[:, 0].tolist() == [3, 4]
