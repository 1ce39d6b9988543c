"""``DosModel.sample_run`` is the row of a one-run ``sample_batch`` for the same generator
state: the campaign draws each run's pattern from its own stream with it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zihdesign.dos import make_dos_model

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
    one = m.sample_run(n, T=T, rng=np.random.default_rng(seed))
    assert one.dtype == bool and one.shape == (n,)
    np.testing.assert_array_equal(one, row)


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
        np.testing.assert_array_equal(
            m.sample_run(40_001, T=1.0, rng=np.random.default_rng(seed)),
            m.sample_batch(1, 40_001, T=1.0, rng=np.random.default_rng(seed))[0])
