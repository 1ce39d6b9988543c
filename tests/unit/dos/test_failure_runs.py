"""The one owner of runs of failed attempts (zihdesign.dos): runs, spans and the longest
run, against a literal loop over the attempts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zihdesign.dos import batch_summary, failure_runs, failure_spans, longest_failure_run
from zihdesign.errors import DosError


def _literal_runs(success) -> list[tuple[int, int]]:
    """(start, length) of every maximal run of False, one attempt at a time."""
    out, start = [], None
    for k, ok in enumerate(success):
        if not ok and start is None:
            start = k
        if ok and start is not None:
            out.append((start, k - start))
            start = None
    if start is not None:
        out.append((start, len(success) - start))
    return out


patterns = st.lists(st.booleans(), min_size=0, max_size=60)


@given(patterns)
def test_runs_are_the_maximal_runs_of_failures(success):
    starts, lengths = failure_runs(np.array(success, dtype=bool))
    assert list(zip(starts.tolist(), lengths.tolist(), strict=True)) == _literal_runs(success)


@given(patterns, st.sampled_from([1.0, 0.5, 0.1]))
def test_spans_cover_attempt_k_over_kT_to_k_plus_1_T(success, T):
    spans = failure_spans(success, T)
    want = [(s * T, n * T) for s, n in _literal_runs(success)]
    assert spans == want


@given(patterns, st.integers(0, 60))
def test_spans_stop_at_the_last_attempt_simulated(success, last):
    spans = failure_spans(success, 1.0, last=last)
    want = []
    for s, n in _literal_runs(success):
        end = min(s + n, last)
        if end > s:
            want.append((float(s), float(end - s)))
    assert spans == want


@given(st.lists(patterns.filter(bool), min_size=1, max_size=5), st.integers(1, 3))
def test_longest_run_per_row_of_a_batch(rows, chunk):
    width = max(len(r) for r in rows)
    batch = np.ones((len(rows), width), dtype=bool)
    for i, r in enumerate(rows):
        batch[i, : len(r)] = r
    want = [max((n for _, n in _literal_runs(row)), default=0) for row in batch.tolist()]
    assert longest_failure_run(batch, chunk=chunk).tolist() == want


def test_longest_run_edge_cases():
    assert longest_failure_run(np.zeros((2, 0), dtype=bool)).tolist() == [0, 0]
    assert longest_failure_run([True, False, False, True, False]).tolist() == [2]
    assert longest_failure_run([[False, False, False]]).tolist() == [3]  # from attempt 0


@given(patterns)
def test_spans_default_to_attempt_units(success):
    assert failure_spans(success) == [(float(s), float(n)) for s, n in _literal_runs(success)]


@given(st.lists(st.booleans(), min_size=1, max_size=40))
def test_run_position_counts_attempts_into_the_current_run(tail):
    from zihdesign.dos._pattern import _run_position  # private: no public name exists

    success = np.array([True, *tail])
    want, k = [], 0
    for ok in success:
        k = 0 if ok else k + 1
        want.append(k)
    assert _run_position(success).tolist() == want  # one run, 1-D (the last axis)
    assert _run_position(np.stack([success, success])).tolist() == [want, want]


def test_batch_summary_of_no_runs_and_of_no_attempts():
    empty = batch_summary(np.ones((0, 5), dtype=bool))
    assert all(v.shape == (0,) for v in empty.values())
    with pytest.raises(DosError, match="2-D boolean array"):
        batch_summary(np.ones((2, 0), dtype=bool))
