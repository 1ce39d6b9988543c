"""The exported controller of a strict-feedback design against the Python simulator.

The simulator integrates the plant and the ESO (10) in continuous time between the
sampling instants (ETDRK4 in the ESO's error coordinates, which needs the true state);
a deployed controller only sees samples. What is compared, over 20 s of the paper's
Section V-A example (``examples/design_va_nonlinear_k1.toml`` with eps given, so that no
eps search runs) under a seeded DoS pattern:

- the sampled controller: at every instant kT the C agent is given the simulator's ESO
  estimate ``rho_hat(kT)`` (``zih_controller_set_eso``); then its h-bar (36), its
  symbols (37), its encoder/decoder states chi (38) with the floored scaling (40) and
  its input u(kT) (39) must equal the simulator's records: symbols exactly, chi and
  h-bar to 1e-12, u to 1e-9 against the input written out from the records by hand;
- the ESO step the C agent runs between instants (``zih_controller_eso_step``: exact
  for a measured output y and the input held over ZIH_ESO_DT) against an independent
  fine RK4 integration of (10).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest
from conftest import make
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign.dos import BoundedLosses
from zihdesign.workflow._nonlinear import initial_states, nonlinear_model

STEPS = 400  # 20 s at T = 0.05 s


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    pytest.importorskip("casadi")
    text = (EXAMPLES / "design_va_nonlinear_k1.toml").read_text().replace(
        "l = [4.0, 6.0, 4.0, 1.0]", "l = [4.0, 6.0, 4.0, 1.0]\neps = 0.0001")
    d = z.design(text)
    assert d.certified and d.eso is not None
    folder = tmp_path_factory.mktemp("nl")
    ex = d.export_c(folder)
    assert ex.kind == "strict-feedback" and not (folder / "zih_sim.c").exists()
    make(folder, "libzih_agent.so", "check")
    lib = ctypes.CDLL(str(folder / "libzih_agent.so"))
    dbl = ctypes.POINTER(ctypes.c_double)
    for name, res, args in [
        ("zih_agent_size", ctypes.c_size_t, []),
        ("zih_controller_init", ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, dbl]),
        ("zih_controller_set_eso", None, [ctypes.c_void_p, dbl]),
        ("zih_controller_eso_state", None, [ctypes.c_void_p, dbl]),
        ("zih_controller_eso_step", None, [ctypes.c_void_p, ctypes.c_double]),
        ("zih_controller_h_bar", ctypes.c_double, [ctypes.c_void_p]),
        ("zih_controller_input", ctypes.c_double, [ctypes.c_void_p]),
        ("zih_agent_symbol", ctypes.c_long, [ctypes.c_void_p]),
        ("zih_agent_attempt", None, [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_long)]),
        ("zih_agent_chi", ctypes.c_double, [ctypes.c_void_p]),
        ("zih_agent_beta", ctypes.c_double, [ctypes.c_void_p]),
        ("zih_agent_degree", ctypes.c_int, [ctypes.c_int]),
        ("zih_agent_neighbour", ctypes.c_int, [ctypes.c_int, ctypes.c_int]),
    ]:
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    return d, lib, folder


def _vec(values):
    return (ctypes.c_double * len(values))(*[float(v) for v in values])


def _agent(lib):
    return (ctypes.c_double * (lib.zih_agent_size() // 8 + 1))()  # 8-byte aligned


def _simulate(d):
    from zihdesign.sim import simulate_zih_nonlinear  # loads casadi (optional, skipped above)

    pr = d.problem
    x0, z0 = initial_states(pr, 1, np.random.default_rng(4))
    success = BoundedLosses(max_consecutive=4, mode="random", p=0.5).sample_run(
        STEPS + 1, T=d.parameters.T, rng=np.random.default_rng(9))
    p, st = d.parameters, d.eso.settings
    res = simulate_zih_nonlinear(
        nonlinear_model(pr.plant), pr.graph.laplacian, T=p.T, c=p.c, gamma1=p.gamma1,
        one_minus_gamma1=p.one_minus_gamma1, beta0=p.beta0, K=p.K, eps=st.eps, k=list(p.k),
        l=list(st.l), M=list(st.M), success=success, x0=x0[0], z0=z0[0],
        record=("rho_hat", "chi", "h_bar", "q_arg"))
    return res, success


def test_sampled_controller_equals_the_simulator(exported):
    d, lib, _ = exported
    res, success = _simulate(d)
    assert res.stopped_at() is None
    p, st = d.parameters, d.eso.settings
    N, r = d.spectrum.n, len(p.k) + 1
    rho_hat, chi, h_bar, q_arg = res.rho_hat, res.chi, res.h_bar, res.q_arg
    assert rho_hat.shape == (STEPS + 1, N, r + 1)
    L = np.asarray(d.problem.graph.laplacian.toarray())
    M, k = np.asarray(st.M), np.asarray(p.k)
    agents = [_agent(lib) for _ in range(N)]
    for i in range(N):
        assert lib.zih_controller_init(agents[i], i, None) == 0
    nb = [[lib.zih_agent_neighbour(i, j) for j in range(lib.zih_agent_degree(i))]
          for i in range(N)]
    u_c = np.zeros((STEPS + 1, N))
    u_py = np.zeros((STEPS + 1, N))
    chi_c = np.zeros((STEPS + 1, N))
    hbar_c = np.zeros((STEPS + 1, N))
    n_sym = 0
    for kk in range(STEPS + 1):
        for i in range(N):
            lib.zih_controller_set_eso(agents[i], _vec(rho_hat[kk, i]))
            hbar_c[kk, i] = lib.zih_controller_h_bar(agents[i])
        if kk >= 1:
            sym = [lib.zih_agent_symbol(a) for a in agents]
            if success[kk]:
                # (20) of the simulator's recorded argument, written out here
                ref = np.sign(q_arg[kk]) * np.minimum(p.K, np.floor(np.abs(q_arg[kk]) + 0.5))
                np.testing.assert_array_equal(sym, ref)
                n_sym += 1
            for i in range(N):
                recv = (ctypes.c_long * max(1, len(nb[i])))(*[sym[j] for j in nb[i]])
                lib.zih_agent_attempt(agents[i], int(success[kk]), recv)
        for i in range(N):
            chi_c[kk, i] = lib.zih_agent_chi(agents[i])
            u_c[kk, i] = lib.zih_controller_input(agents[i])
        # u(kT) of (39) from the records: saturated estimates, the consensus term held
        # from an attempt that got through, none after a failed one
        rb = np.clip(rho_hat[kk], -M, M)
        v = -p.c * (L @ chi[kk]) if success[kk] else np.zeros(N)
        u_py[kk] = -(rb[:, 1:r] @ k) - rb[:, r] + v
    assert n_sym > 100
    np.testing.assert_allclose(hbar_c, h_bar, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(chi_c, chi, rtol=1e-12, atol=1e-12 * float(np.abs(chi).max()))
    np.testing.assert_allclose(u_c, u_py, rtol=1e-9, atol=1e-9)
    # the scaling after the run is (40) of the successes, as the simulator records it
    assert lib.zih_agent_beta(agents[0]) == pytest.approx(res.beta[-1], rel=1e-15)


def test_eso_step_is_the_observer_with_y_and_u_held(exported):
    """One ZIH_ESO_DT step against RK4 of (10) with 2,000 substeps (independent code)."""
    d, lib, folder = exported
    st = d.eso.settings
    eps, lv = st.eps, np.asarray(st.l)
    r = len(lv) - 1
    header = (folder / "zih_agent.h").read_text()
    dt = float.fromhex(header.split("#define ZIH_ESO_DT ")[1].split()[0])
    assert dt == pytest.approx(d.parameters.T / int(
        header.split("#define ZIH_ESO_STEPS ")[1].split()[0]))
    rng = np.random.default_rng(1)
    a = _agent(lib)
    assert lib.zih_controller_init(a, 0, None) == 0
    rho0 = rng.uniform(-1.0, 1.0, r + 1) * np.asarray(st.M) * 0.5  # inside the saturation
    lib.zih_controller_set_eso(a, _vec(rho0))
    u = lib.zih_controller_input(a)
    y = 0.7
    lib.zih_controller_eso_step(a, y)
    got = (ctypes.c_double * (r + 1))()
    lib.zih_controller_eso_state(a, got)

    def f(rh):  # (10): rho_hat_j' = rho_hat_(j+1) + l_j/eps^j (y - rho_hat_1), + u in row r
        e = y - rh[0]
        out = np.empty(r + 1)
        for j in range(r):
            out[j] = rh[j + 1] + lv[j] / eps ** (j + 1) * e
        out[r - 1] += u
        out[r] = lv[r] / eps ** (r + 1) * e
        return out

    x = rho0.copy()
    h = dt / 2000
    for _ in range(2000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(np.array(got), x, rtol=1e-9, atol=1e-9 * np.abs(x).max())


def test_scaling_is_floored_at_sqrt_eps(exported):
    """(40): beta(n) = max(beta0 exp(n log gamma1), sqrt(eps)); reached near n = 970 here."""
    d, lib, _ = exported
    lib.zih_beta.restype = ctypes.c_double
    lib.zih_beta.argtypes = [ctypes.c_long]
    p = d.parameters
    lg = math.log1p(-p.one_minus_gamma1)
    floor = math.sqrt(d.eso.settings.eps)
    got = [lib.zih_beta(n) for n in range(3000)]
    ref = [max(p.beta0 * math.exp(n * lg), floor) for n in range(3000)]  # libm's exp too
    assert got == ref
    assert got[-1] == floor and got[0] == p.beta0


def test_cli_exports_the_design_json_of_a_strict_feedback_design(exported, tmp_path):
    from typer.testing import CliRunner

    from zihdesign.cli import app

    d, _, folder = exported
    d.to_json(tmp_path / "design.json")
    res = CliRunner().invoke(app, ["export", str(tmp_path / "design.json"), "-o",
                                   str(tmp_path / "agent")])
    assert res.exit_code == 0, res.output
    assert res.output.startswith("strict-feedback agent library: N = 5, r = 3, K = 1")
    assert not (tmp_path / "agent" / "zih_sim.c").exists()
    # the same library as Design.export_c of the design in memory
    for name in ("zih_agent.h", "zih_agent.c", "Makefile"):
        assert (tmp_path / "agent" / name).read_text() == (folder / name).read_text()
