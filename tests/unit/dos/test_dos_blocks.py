"""DoS patterns are assembled a block of rows at a time: same numbers, bool, any block size.

The models used to build whole ``(runs, attempts)`` float64/int64 intermediates; they now
work on blocks of rows (``_BLOCK_BYTES``). These tests pin that the result does not
depend on the block size (down to one row per block) and equals a direct computation
from the same generator stream.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import zihdesign.dos._models as models
from zihdesign.dos import Bernoulli, BoundedLosses, GilbertElliott, SustainedAttack

MODELS = [
    SustainedAttack(attack=(0.0, 9.0), free=(0.0, 1.0)),
    SustainedAttack(attack=(0.0, 0.3), free=(0.0, 0.2), start="attack"),
    BoundedLosses(max_consecutive=4, p=0.7),
    Bernoulli(p=0.3),
    GilbertElliott(p_gb=0.1, p_bg=0.3),
    GilbertElliott(p_gb=0.1, p_bg=0.3, loss_good=0.05, loss_bad=0.8),
]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: f"{m.name}")
def test_pattern_does_not_depend_on_the_block_size(model, monkeypatch):
    whole = model.sample_batch(37, 500, T=0.05, rng=11)
    assert whole.dtype == np.bool_ and whole.shape == (37, 500)
    for block in (8 * 501, 3 * 8 * 501 + 5):  # one row per block, three rows per block
        monkeypatch.setattr(models, "_BLOCK_BYTES", block)
        np.testing.assert_array_equal(model.sample_batch(37, 500, T=0.05, rng=11), whole)
    assert whole[:, 0].all() and not whole.all()


def test_bernoulli_is_the_generators_stream(monkeypatch):
    """Blocked draws are exactly ``rng.random((runs, n)) >= p`` of one big draw."""
    monkeypatch.setattr(models, "_BLOCK_BYTES", 8 * 300 * 2)
    got = Bernoulli(p=0.4).sample_batch(9, 300, T=1.0, rng=5)
    ref = np.random.default_rng(5).random((9, 300)) >= 0.4
    ref[:, 0] = True
    np.testing.assert_array_equal(got, ref)


def test_row_blocks_cover_every_row_once():
    blocks = models._row_blocks(10, 7, itemsize=8)
    assert blocks[0][0] == 0 and blocks[-1][1] == 10
    assert all(a[1] == b[0] for a, b in itertools.pairwise(blocks))


@pytest.mark.parametrize(
    "model",
    [SustainedAttack(attack=(0.0, 9.0), free=(0.0, 1.0)), BoundedLosses(max_consecutive=180, p=0.9),
     Bernoulli(p=0.5), GilbertElliott(p_gb=0.01, p_bg=0.05, loss_good=0.1, loss_bad=0.9)],
    ids=lambda m: m.name,
)  # fmt: skip
def test_peak_memory_is_the_pattern_plus_a_block(model, monkeypatch):
    """Peak traced memory stays within a few bool patterns: no (runs x attempts) float64/int64.

    400 x 20,000 attempts: the pattern is 8 MB; one float64 draw of it would be 64 MB,
    one int64 count array 64 MB (what the models used to allocate, several at once).
    """
    import tracemalloc

    monkeypatch.setattr(models, "_BLOCK_BYTES", 1 << 20)
    tracemalloc.start()
    try:
        out = model.sample_batch(400, 20_000, T=0.05, rng=3)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert out.nbytes == 400 * 20_000
    assert peak < 4 * out.nbytes, f"peak {peak / 2**20:.1f} MiB"
