"""The eso layer on its own: explicit plant, initial set, k, T and horizon (no spec)."""

from __future__ import annotations

import math
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import SpecError
from zihdesign.eso import DEFAULT_M_MARGIN, eso_bounds, eso_matrix, operating_set, run_envelope
from zihdesign.gains import choose_eso_gains
from zihdesign.plant import InitialSet, StrictFeedbackPlant

# A double integrator with one disturbance w = sin(i t)/(2 i) and one zero state, so that
# every part of the operating set has a figure that can be written down by hand.
TABLE = {
    "states": ["x1", "x2"],
    "zero_states": ["z"],
    "disturbances": ["w"],
    "equations": {"x1": "x2", "x2": "u + w + z", "z": "-z"},
    "signals": {"w": "sin(i*t)/(2*i)"},
}
N = 3


@pytest.fixture(scope="module")
def plant():
    return StrictFeedbackPlant.from_table(TABLE, n_agents=N)


def _box(rows):
    return InitialSet(box=np.array(rows, dtype=float), coordinates="normal-form")


def test_operating_set_from_explicit_pieces(plant):
    init = _box([[1.0, 2.0], [-0.5, 0.5], [0.0, 3.0]])
    ops = operating_set(plant, init, (0.5,), T=0.1, horizon=20.0)
    np.testing.assert_array_equal(ops.rho_initial, [[1.0, 2.0], [-0.5, 0.5]])
    # h = 0.5 rho1 + rho2 ranges over [0, 1.5]; the consensus set rho1 = h*/k1 spans [0, 3]
    np.testing.assert_allclose(ops.h_range, [0.0, 1.5])
    np.testing.assert_allclose(ops.rho, [[0.0, 3.0], [-0.5, 0.5]])
    # no zero box given: the initial z box
    np.testing.assert_array_equal(ops.z, [[0.0, 3.0]])
    # over 20 s every agent's sin(i t)/(2 i) reaches its amplitude 1/(2 i)
    amp = np.array([1 / (2 * i) for i in range(1, N + 1)])
    np.testing.assert_allclose(ops.w[:, 0, 1], amp, rtol=1e-4)
    np.testing.assert_allclose(ops.w[:, 0, 0], -amp, rtol=1e-4)
    assert ops.horizon == 20.0


def test_horizon_and_zero_box_are_arguments(plant):
    init = _box([[1.0, 2.0], [-0.5, 0.5], [0.0, 3.0]])
    # over [0, 0.1] s, sin(i t) rises monotonically from 0: the range is [0, w(0.1)]
    short = operating_set(plant, init, (0.5,), T=0.1, horizon=0.1, zero_box=[[-7.0, 7.0]])
    for i in range(1, N + 1):
        np.testing.assert_allclose(short.w[i - 1, 0], [0.0, math.sin(0.1 * i) / (2 * i)])
    np.testing.assert_array_equal(short.z, [[-7.0, 7.0]])
    assert "zero_box" in short.notes["z"]
    with pytest.raises(SpecError, match="zero_box needs 1 rows"):
        operating_set(plant, init, (0.5,), T=0.1, horizon=1.0, zero_box=[[0, 1], [0, 1]])
    with pytest.raises(ValueError, match="horizon"):
        operating_set(plant, init, (0.5,), T=0.1, horizon=math.inf)
    with pytest.raises(SpecError, match="k needs r - 1 = 1"):
        operating_set(plant, init, (0.5, 0.2, 0.1), T=0.1, horizon=1.0)
    with pytest.raises(SpecError, match=r"need \[initial\] states or box"):
        operating_set(plant, InitialSet(), (0.5,), T=0.1, horizon=1.0)


def test_eso_bounds_margin_given_and_warning(plant):
    init = _box([[1.0, 2.0], [-0.5, 0.5], [0.0, 3.0]])
    kw = {"T": 0.1, "horizon": 20.0, "interval": False}
    b = eso_bounds(plant, init, (0.5,), **kw)
    assert b.margin == DEFAULT_M_MARGIN and b.given is None
    # rho: exact endpoint moduli; F = w + z is largest at z = 3, w = 1/2 (agent 1)
    assert b.operating_sup[:2] == (3.0, 0.5)
    assert b.operating_sup[2] == pytest.approx(3.5, rel=1e-6)
    assert b.M == pytest.approx(tuple(DEFAULT_M_MARGIN * v for v in b.operating_sup))
    assert eso_bounds(plant, init, (0.5,), margin=2.0, **kw).M[0] == 6.0
    # () means "no given M"; a given M is kept and checked
    assert eso_bounds(plant, init, (0.5,), given=(), **kw).given is None
    with pytest.warns(ZihWarning, match="M_3 = 1 lies below"):
        low = eso_bounds(plant, init, (0.5,), given=(10, 10, 1), **kw)
    assert low.M == (10.0, 10.0, 1.0) and low.below == (False, False, True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        eso_bounds(plant, init, (0.5,), given=(10, 10, 1), warn=False, **kw)
    with pytest.raises(SpecError, match="M needs r \\+ 1 = 3"):
        eso_bounds(plant, init, (0.5,), given=(1, 2), **kw)


def _run(status, t, rho, rho_hat, eso_error):
    return SimpleNamespace(status=status, t=t, rho=rho, rho_hat=rho_hat, eso_error=eso_error)


def test_run_envelope_after_the_transient():
    t = np.array([0.0, 1.0, 2.0])
    rho = np.zeros((3, 2, 2))
    rho[0, 0, 0] = 100.0  # before the transient: ignored
    rho[2, 1, 0], rho[1, 0, 1] = -4.0, 2.5
    rho_hat = np.zeros((3, 2, 3))
    err = np.zeros((3, 2, 3))
    rho_hat[1, 1, 2], err[1, 1, 2] = 1.0, -3.0  # F = rho_hat + error = -2
    runs = [
        _run("ok", t, rho, rho_hat, err),
        _run("diverged", t, 1e9 * np.ones_like(rho), rho_hat, err),  # ignored
        _run("ok", t, None, None, None),  # nothing recorded: ignored
    ]
    assert run_envelope(runs, transient=1.0) == (4.0, 2.5, 2.0)
    assert run_envelope(runs[1:], transient=1.0) is None
    assert run_envelope(runs, transient=5.0) is None


def test_E_of_34_is_the_gains_one():
    l = choose_eso_gains(3)  # noqa: E741
    E = eso_matrix(l)
    assert np.allclose(np.poly(E)[1:], l)  # s^4 + l1 s^3 + ... + l4
    np.testing.assert_array_equal(E[:, 0], -l)
    np.testing.assert_array_equal(np.diag(E, 1), np.ones(3))


def test_raise_M_only_beyond_the_tolerance():
    from zihdesign.eso import M_RAISE_TOL, raise_M

    M = (10.0, 10.0, 10.0)
    # margin x envelope: 12 (raised), 10.4 (within 5 %: kept), 6 (below: kept)
    assert raise_M(M, (10.0, 10.4 / 1.2, 5.0), 1.2) == (12.0, 10.0, 10.0)
    assert raise_M(M, (10.0, 10.4 / 1.2, 5.0), 1.2, tol=0.01) == pytest.approx((12.0, 10.4, 10.0))
    edge = 10.0 * (1 + M_RAISE_TOL) / 1.2
    assert raise_M(M, (edge, edge, edge), 1.2) == M
