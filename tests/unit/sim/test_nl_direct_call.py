"""The compiled nonlinear-simulator functions are called on numpy buffers (no DM conversion):
the same numbers as the CasADi virtual machine evaluating the same Function. And the figure
of a long run is drawn from decimated data (the CLI's other hot spot)."""

from __future__ import annotations

import shutil
import threading

import casadi as ca
import numpy as np
import pytest

from zihdesign.errors import SimulationError
from zihdesign.sim import _nl_compile as nl  # the compiled-code cache (no public name)

pytestmark = pytest.mark.skipif(nl._find_compiler() is None, reason="no C compiler")


def _functions():
    X = ca.SX.sym("X", 3, 4)  # a matrix input: column-major buffers matter
    t = ca.SX.sym("t")
    r = ca.SX.sym("r", 1, 4)  # a row
    inner = ca.Function("inner", [X[:, 0]], [ca.sin(X[:, 0]) * X[0, 0]])
    mapped = inner.map(4)  # a nested call: scratch beyond the function's own arguments
    A = ca.sin(X) * t + ca.repmat(r, 3, 1) ** 2
    f1 = ca.Function("zih_f1", [X, t, r], [A, ca.sum1(A), mapped(X)])
    f2 = ca.Function("zih_f2", [X], [ca.mtimes(X.T, X)])
    # an output with structural zeros: not dense, so it stays a casadi.external
    f3 = ca.Function("zih_f3", [X], [ca.diag(ca.vertcat(X[0, 0], X[1, 1]))])
    return [f1, f2, f3]


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    cache = tmp_path_factory.mktemp("zih_direct")
    funcs = _functions()
    info = nl._compile_functions(funcs, "auto", cache)
    assert info["backend"] == "c"
    yield funcs, info["funcs"]
    shutil.rmtree(cache, ignore_errors=True)


def _vm(fn, *args):
    out = fn(*args)
    return [np.asarray(o) for o in (out if isinstance(out, (tuple, list)) else [out])]


def test_direct_calls_equal_the_virtual_machine(compiled):
    funcs, fns = compiled
    f1, _f2, _ = funcs
    assert isinstance(fns["zih_f1"], nl._DirectFunction)
    rng = np.random.default_rng(4)
    for _ in range(5):
        X, t, r = rng.normal(size=(3, 4)), rng.normal(), rng.normal(size=(1, 4))
        got = fns["zih_f1"](X, t, r)
        want = _vm(f1, X, t, r)
        assert isinstance(got, tuple) and len(got) == 3
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape
            np.testing.assert_allclose(g, w, rtol=1e-14, atol=1e-14)
        # one output: one array, like the CasADi function
        one = fns["zih_f2"](X)
        assert isinstance(one, np.ndarray)
        np.testing.assert_allclose(one, X.T @ X, rtol=1e-13, atol=1e-13)
        # a row given as a flat vector (CasADi accepts either orientation of a vector)
        np.testing.assert_array_equal(fns["zih_f1"](X, t, r.ravel())[0], got[0])


def test_non_dense_functions_keep_casadi_external(compiled):
    _funcs, fns = compiled
    assert not isinstance(fns["zih_f3"], nl._DirectFunction)
    X = np.arange(12.0).reshape(3, 4)
    np.testing.assert_array_equal(np.asarray(fns["zih_f3"](X)), np.diag([0.0, 5.0]))


def test_wrong_shapes_are_refused(compiled):
    _, fns = compiled
    with pytest.raises(SimulationError, match="shape"):
        fns["zih_f1"](np.zeros((4, 3)), 0.0, np.zeros(4))
    with pytest.raises(SimulationError, match="arguments"):
        fns["zih_f1"](np.zeros((3, 4)), 0.0)


def test_threads_share_one_function(compiled):
    _funcs, fns = compiled
    rng = np.random.default_rng(9)
    inputs = [rng.normal(size=(3, 4)) for _ in range(8)]
    bad: list = []

    def work(j):
        # every call checked (a race in any of the 50 is seen), and a thread's exception
        # recorded (it would otherwise be lost)
        try:
            for _ in range(50):
                if not np.allclose(fns["zih_f2"](inputs[j]), inputs[j].T @ inputs[j],
                                   rtol=1e-13, atol=1e-13):
                    bad.append(j)
        except Exception as exc:
            bad.append(exc)

    threads = [threading.Thread(target=work, args=(j,)) for j in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=60)
    assert not any(th.is_alive() for th in threads)
    assert bad == []


def test_a_long_nonlinear_run_is_drawn_from_decimated_data(tmp_path):
    """The figure of a 4,000-attempt run draws each curve through its min/max envelope
    (at most 2 ENVELOPE_BINS + 2 points), its extremes kept exactly; the data stays whole."""
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    import matplotlib.pyplot as plt

    from zihdesign._core.plot import ENVELOPE_BINS
    from zihdesign.sim import NonlinearModel, simulate_zih_nonlinear

    x = ca.SX.sym("x", 2)
    z = ca.SX.sym("z", 1)
    w = ca.SX.sym("w", 1)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 1)
    t = ca.SX.sym("t")
    i = ca.SX.sym("i")
    f = ca.Function("f", [x, z, w, u, p], [ca.vertcat(x[1], -p[0] * x[1] + z + w + u), -z])
    rho = ca.Function("rho", [x, p], [x])
    F = ca.Function("F", [x, z, w, p], [-p[0] * x[1] + z[0] + w[0]])
    wf = ca.Function("w", [t, i, p], [0.2 * ca.sin(3 * t + i)])
    model = NonlinearModel(f, rho, F, wf, np.array([[0.5], [0.7], [0.9]]), "decimation")
    L = np.array([[1.0, -1, 0], [-1, 2, -1], [0, -1, 1]])
    steps = 4000
    success = np.ones(steps + 1, bool)
    success[1000:3000:7] = False
    res = simulate_zih_nonlinear(
        model, L, T=0.05, c=1.0, gamma1=0.95, beta0=5.0, K=3, eps=0.05, k=(2.0,),
        l=[3.0, 3.0, 1.0], M=(20.0, 20.0, 50.0), success=success,
        x0=np.array([[1.0, 0.0], [-1.0, 0.5], [0.3, -0.2]]), z0=np.zeros((3, 1)),
        cache_dir=tmp_path,
    )
    assert res.y.shape[0] == steps + 1  # the data is not decimated
    fig = res.plot()
    lines = fig.lines[0, 0]
    assert len(lines) == 3
    for j, line in enumerate(lines):
        yd = np.asarray(line.get_ydata())
        assert yd.size <= 2 * ENVELOPE_BINS + 2
        assert yd.max() == res.y[:, j].max() and yd.min() == res.y[:, j].min()
    plt.close("all")
