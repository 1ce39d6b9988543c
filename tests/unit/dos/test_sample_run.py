"""``DosModel.sample_run`` is the row of a one-run ``sample_batch`` for the same generator
state: the campaign draws each run's pattern from its own stream with it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zihdesign.dos import longest_failure_run, make_dos_model
from zihdesign.errors import DosError

durations = st.tuples(st.floats(0, 20), st.floats(0, 20)).map(sorted)


@settings(max_examples=150, deadline=None, derandomize=True)
# free periods of at least 0.5 s on average: a free range near zero with an attack range
# near zero makes any sampler take ~n T / (tiny) passes (the model allows it; the test
# needs runs that end)
@given(attack=durations, free=durations.filter(lambda f: f[1] >= 1.0),
       start=st.sampled_from(["free", "attack"]), covers=st.booleans(),
       T=st.sampled_from([1.0, 0.05, 0.3, 2.5]), n=st.integers(1, 3000),
       seed=st.integers(0, 2**32 - 1))
def test_sustained_one_run_sampler_draws_the_batch_row(attack, free, start, covers, T, n,
                                                        seed):
    m = make_dos_model({"model": "sustained", "attack": list(attack), "free": list(free),
                        "start": start, "free_covers_attempt": covers})
    row = m.sample_batch(1, n, T=T, rng=np.random.default_rng(seed))[0]
    for backend in ("numpy", "numba"):  # the scalar reference and the compiled loop
        one = m.sample_run(n, T=T, rng=np.random.default_rng(seed), backend=backend)
        assert one.dtype == bool and one.shape == (n,)
        np.testing.assert_array_equal(one, row, err_msg=backend)


@pytest.mark.parametrize("table", [
    {"model": "bernoulli", "p": 0.3},
    {"model": "bounded", "max_consecutive": 5, "mode": "random", "p": 0.8},
    {"model": "none"},
])
def test_models_without_their_own_sampler_fall_back_to_the_batch(table):
    m = make_dos_model(table)
    row = m.sample_batch(1, 500, T=1.0, rng=np.random.default_rng(4))[0]
    np.testing.assert_array_equal(m.sample_run(500, T=1.0, rng=np.random.default_rng(4)), row)


def test_the_paper_attack_at_40000_attempts():
    m = make_dos_model({"model": "sustained", "attack": [0, 95], "free": [0, 5]})
    for seed in range(3):
        row = m.sample_batch(1, 40_001, T=1.0, rng=np.random.default_rng(seed))[0]
        for backend in ("numpy", "numba", "auto"):
            np.testing.assert_array_equal(
                m.sample_run(40_001, T=1.0, rng=np.random.default_rng(seed), backend=backend),
                row)


def test_the_compiled_sampler_needs_more_than_one_block():
    """Blocks of 256 doubles (far fewer than the run needs): the pattern does not change."""
    from zihdesign.dos._compiled import sustained_fill

    m = make_dos_model({"model": "sustained", "attack": [0, 9], "free": [0, 1]})
    row = m.sample_batch(1, 5000, T=0.05, rng=np.random.default_rng(9))[0]
    out = sustained_fill(5000, 0.0, 9 / 0.05, 0.0, 1 / 0.05, False, True,
                         np.random.default_rng(9), 256)
    out[0] = True
    np.testing.assert_array_equal(out, row)


def test_backend_is_validated():
    m = make_dos_model({"model": "sustained", "attack": [0, 9], "free": [0, 1]})
    with pytest.raises(DosError, match="backend"):
        m.sample_run(10, T=1.0, rng=1, backend="fortran")


@pytest.mark.parametrize("method", ["sample_run", "sample_batch"])
def test_periods_far_shorter_than_T_are_refused_before_sampling(method):
    """Without free_covers_attempt, ~n T / (mean attack + mean free) periods: bounded."""
    m = make_dos_model({"model": "sustained", "attack": [0, 1e-4], "free": [0, 1e-3],
                        "free_covers_attempt": False})
    args = (100,) if method == "sample_run" else (2, 100)
    with pytest.raises(DosError, match="free_covers_attempt") as exc:
        getattr(m, method)(*args, T=1.0, rng=1)
    assert exc.value.field == "dos.free"
    # the same ranges with covering free periods need at most n + 1 periods: allowed
    ok = make_dos_model({"model": "sustained", "attack": [0, 1e-4], "free": [0, 1e-3]})
    assert ok.sample_run(100, T=1.0, rng=1).shape == (100,)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(flags=st.lists(st.lists(st.booleans(), min_size=0, max_size=60), min_size=1,
                      max_size=6).filter(lambda rows: len({len(r) for r in rows}) == 1))
def test_compiled_longest_failure_run_equals_a_literal_count(flags):
    arr = np.array(flags, dtype=bool).reshape(len(flags), -1)
    want = []
    for row in arr:  # a literal loop over the attempts
        best = cur = 0
        for ok in row:
            cur = 0 if ok else cur + 1
            best = max(best, cur)
        want.append(best)
    assert longest_failure_run(arr).tolist() == want
    assert longest_failure_run(arr, compiled=True).tolist() == want
