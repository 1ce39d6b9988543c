"""Symbolic construction of the nonlinear simulator's compiled Functions.

The run-time constants (ETDRK4 operators, the packed constant vector) and
:class:`_Builder`, which writes one sampling interval of the closed loop -- plant (1), ESO
(10) with the saturations of (36), the consensus term (39), encoder (37) with the quantizer
(20) and the scaling function (40)/(82) -- as CasADi Functions (see
:mod:`zihdesign.sim._nonlinear` for the integration scheme).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

from zihdesign.protocol import consensus_term_casadi, quantize_casadi, scaling_casadi, zoom_count
from zihdesign.sim._nl_model import NonlinearModel, _call

# --------------------------------------------------------------------------------------
# numerical constants (run-time inputs of the compiled code)
# --------------------------------------------------------------------------------------


def _phi_functions(M: np.ndarray) -> tuple[np.ndarray, ...]:
    """exp(M), phi1(M), phi2(M), phi3(M) from one block-matrix exponential."""
    n = M.shape[0]
    Z = np.zeros((4 * n, 4 * n))
    Z[:n, :n] = M
    eye = np.eye(n)
    Z[:n, n : 2 * n] = eye
    Z[n : 2 * n, 2 * n : 3 * n] = eye
    Z[2 * n : 3 * n, 3 * n :] = eye
    X = sla.expm(Z)
    return X[:n, :n], X[:n, n : 2 * n], X[:n, 2 * n : 3 * n], X[:n, 3 * n :]


def _etd_constants(E: np.ndarray, eps: float, h: float, g: np.ndarray) -> dict[str, Any]:
    """ETDRK4 (Cox-Matthews) operators for X' = A X + N(X), X = [xz; eta], with

        A = [[0, B_u g^T], [0, E/eps]]

    (the ESO error and its linear action on the plant through u = ... + g^T eta).
    Every operator ``Phi`` acts as ``Phi [yp; ye] = [m0 yp + B_u (c^T ye); P ye]``; it is
    computed from the (r+2)-dimensional proxy system with one plant row.  For operators
    applied to N = [N_p; B Fdot] only ``c[-1]`` and ``P[:, -1]`` are needed.
    """
    n = E.shape[0]
    A = np.zeros((n + 1, n + 1))
    A[0, 1:] = g
    A[1:, 1:] = E / eps
    E2, P1_2, _, _ = _phi_functions(A * (h / 2))
    Eh, P1, P2, P3 = _phi_functions(A * h)
    ops = {
        "E2": E2,
        "Eh": Eh,
        "Q1": (h / 2) * P1_2,
        "G1": h * (P1 - 3 * P2 + 4 * P3),
        "G2": 2 * h * (P2 - 2 * P3),
        "G3": h * (-P2 + 4 * P3),
    }
    out: dict[str, Any] = {}
    for name, Phi in ops.items():
        out[name + "_m0"] = Phi[0, 0]
        if name in ("E2", "Eh"):
            out[name + "_c"] = Phi[0, 1:]
            out[name + "_P"] = Phi[1:, 1:]
        else:
            out[name + "_c"] = Phi[0, -1]
            out[name + "_P"] = Phi[1:, -1]
    return out


class _Layout:
    """Offsets of named blocks in one flat constant vector."""

    def __init__(self, blocks: Sequence[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        off = 0
        for name, size in blocks:
            self.slices[name] = slice(off, off + size)
            off += size
        self.size = off

    def split(self, vec: Any) -> dict[str, Any]:
        return {k: vec[s] for k, s in self.slices.items()}

    def pack(self, values: dict[str, Any]) -> np.ndarray:
        out = np.zeros(self.size)
        for k, s in self.slices.items():
            out[s] = np.asarray(values[k], dtype=float).ravel(order="F")
        return out


def _layout(method: str, r: int, n_pl: int) -> _Layout:
    n = r + 1
    common = [("k", r - 1), ("M", n), ("sc", n), ("h", 1)]
    if method == "etd":
        blocks = [*common, ("Bu", n_pl), ("g", n)]
        for name in ("E2", "Eh"):
            blocks += [(name + "_m0", 1), (name + "_c", n), (name + "_P", n * n)]
        for name in ("Q1", "G1", "G2", "G3"):
            blocks += [(name + "_m0", 1), (name + "_c", 1), (name + "_P", n)]
        return _Layout(blocks)
    return _Layout([*common, ("l", n), ("inv_eps", 1), ("eps_rm1", 1)])


def _input_gain(model: NonlinearModel) -> np.ndarray | None:
    """d[xdot; zdot]/du if it is a constant vector (as in (1): e_r), else None."""
    x = ca.SX.sym("x", model.n_x)
    z = ca.SX.sym("z", model.n_z)
    w = ca.SX.sym("w", model.n_w)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", model.n_p)
    xdot, zdot = _call(model.f, [x, z, w, u, p])
    J = ca.jacobian(ca.vertcat(xdot, zdot), u)
    if ca.depends_on(J, ca.vertcat(x, z, w, u, p)):
        return None
    return np.asarray(ca.evalf(J), dtype=float).ravel()


# --------------------------------------------------------------------------------------
# symbolic construction
# --------------------------------------------------------------------------------------


class _Builder:
    """Builds the CasADi Functions of one configuration."""

    def __init__(self, model: NonlinearModel, method: str, n_runs: int):
        self.model = model
        self.method = method
        self.r = model.r
        self.N = model.n_agents
        self.R = n_runs
        self.NR = self.N * n_runs
        self.n_s = model.n_x + model.n_z + self.r + 1
        self.layout = _layout(method, self.r, model.n_x + model.n_z)
        self._agent_eval = self._build_agent_eval()

    # per-agent pieces --------------------------------------------------------------------
    def _build_agent_eval(self) -> ca.Function:
        """(X, t, v, i, p, cst) -> (plant derivative, ESO forcing/derivative, rec quantities)."""
        m, r = self.model, self.r
        n_x, n_z = m.n_x, m.n_z
        X = ca.SX.sym("X", self.n_s)
        t = ca.SX.sym("t")
        v = ca.SX.sym("v")
        idx = ca.SX.sym("i")
        p = ca.SX.sym("p", m.n_p)
        cst = ca.SX.sym("cst", self.layout.size)
        C = self.layout.split(cst)
        x = X[:n_x]
        z = X[n_x : n_x + n_z]
        q = X[n_x + n_z :]
        wv = _call(m.w, [t, idx, p])[0]
        rho = _call(m.rho, [x, p])[0]
        Fv = _call(m.F, [x, z, wv, p])[0]
        rho_ext = ca.vertcat(rho, Fv)
        if self.method == "etd":
            e = C["sc"] * q
            rho_hat = rho_ext - e
        else:
            rho_hat = C["sc"] * q  # sc = eps^-(j-1)
            e = rho_ext - rho_hat
        M = C["M"]
        rho_bar = ca.fmin(ca.fmax(rho_hat, -M), M)
        kk = C["k"]
        if r > 1:
            u = -ca.dot(kk, rho_bar[1:r]) - rho_bar[r] + v
            h_true = ca.dot(kk, rho[: r - 1]) + rho[r - 1]
            h_bar = ca.dot(kk, rho_bar[: r - 1]) + rho_bar[r - 1]
        else:
            u = -rho_bar[1] + v
            h_true = rho[0]
            h_bar = rho_bar[0]
        xdot, zdot = _call(m.f, [x, z, wv, u, p])
        # saturation status -1, 0, +1 (rho_hat_j below -M_j, inside, above M_j)
        sat = ca.if_else(rho_hat > M, 1, 0) - ca.if_else(rho_hat < -M, 1, 0)
        if self.method == "etd":
            Fdot = ca.jtimes(Fv, x, xdot) + ca.jtimes(Fv, t, ca.DM.ones(1, 1))
            if n_z:
                Fdot = Fdot + ca.jtimes(Fv, z, zdot)
            qdot = Fdot  # scalar forcing of eta_(r+1)
            # the part of u linear in eta (unsaturated) belongs to the exact linear part
            plant_rhs = ca.vertcat(xdot, zdot) - C["Bu"] * ca.dot(C["g"], q)
        else:
            plant_rhs = ca.vertcat(xdot, zdot)
        if self.method == "direct":
            eps_inv = C["inv_eps"]
            lv = C["l"]
            y = x[0]
            innov = y - q[0]
            qd = [(q[j + 1] + lv[j] * innov) * eps_inv for j in range(r)]
            qd[r - 1] = qd[r - 1] + C["eps_rm1"] * u
            qd.append(lv[r] * innov * eps_inv)
            qdot = ca.vertcat(*qd)
        return ca.Function(
            "zih_agent_eval",
            [X, t, v, idx, p, cst],
            [plant_rhs, qdot, rho, rho_hat, e, h_true, h_bar, sat],
        )

    def _substep(self) -> ca.Function:
        """(X, t, satacc, stiffacc, v, i, p, cst) -> (X+, t+h, satacc+, stiffacc+).

        ``stiff`` is ``h`` times Hairer's stiffness estimate ``|N(b) - N(a)| / |b - a|``
        from the two stages at ``t + h/2`` (max-norm over the explicitly integrated rows,
        i.e. the plant, and for ETD also e_(r+1)); RK4-type stages are unstable beyond
        about 2.8.
        """
        n_pl = self.model.n_x + self.model.n_z
        n = self.r + 1
        X = ca.SX.sym("X", self.n_s)
        t = ca.SX.sym("t")
        sacc = ca.SX.sym("sacc", n)
        stacc = ca.SX.sym("stacc")
        prev = ca.SX.sym("prev", n)
        sw = ca.SX.sym("sw")
        v = ca.SX.sym("v")
        idx = ca.SX.sym("i")
        p = ca.SX.sym("p", self.model.n_p)
        cst = ca.SX.sym("cst", self.layout.size)
        C = self.layout.split(cst)
        h = C["h"]
        ev = self._agent_eval

        def N(Xs, ts):
            out = ev(Xs, ts, v, idx, p, cst)
            return out[0], out[1], out[7]

        xz0 = X[:n_pl]
        q0 = X[n_pl:]
        if self.method == "etd":
            Bu = C["Bu"]

            def op_state(name, yp, ye):  # Phi [yp; ye] for the state operators
                P_ = ca.reshape(C[name + "_P"], n, n)
                return (C[name + "_m0"] * yp + Bu * ca.dot(C[name + "_c"], ye), ca.mtimes(P_, ye))

            def op_rhs(name, npl, fd):  # Phi [N_p; B fd]
                return (C[name + "_m0"] * npl + Bu * (C[name + "_c"] * fd), C[name + "_P"] * fd)

            def add(a, b):
                return a[0] + b[0], a[1] + b[1]

            n0, f0, s0 = N(X, t)
            e2x0 = op_state("E2", xz0, q0)
            xa, qa = add(e2x0, op_rhs("Q1", n0, f0))
            na, fa, _ = N(ca.vertcat(xa, qa), t + h / 2)
            xb, qb = add(e2x0, op_rhs("Q1", na, fa))
            nb, fb, _ = N(ca.vertcat(xb, qb), t + h / 2)
            xc, qc = add(op_state("E2", xa, qa), op_rhs("Q1", 2 * nb - n0, 2 * fb - f0))
            nc, fc, _ = N(ca.vertcat(xc, qc), t + h)
            acc_ = add(op_state("Eh", xz0, q0), op_rhs("G1", n0, f0))
            acc_ = add(acc_, op_rhs("G2", na + nb, fa + fb))
            x1, q1n = add(acc_, op_rhs("G3", nc, fc))
            # explicitly integrated rows: the plant and e_(r+1) = eta_(r+1)
            d_state = ca.vertcat(xb - xa, qb[n - 1] - qa[n - 1])
            d_rhs = ca.vertcat(nb - na, fb - fa)
        else:
            n0, f0, s0 = N(X, t)
            Xa = X + h / 2 * ca.vertcat(n0, f0)
            na, fa, _ = N(Xa, t + h / 2)
            Xb = X + h / 2 * ca.vertcat(na, fa)
            nb, fb, _ = N(Xb, t + h / 2)
            Xc = X + h * ca.vertcat(nb, fb)
            nc, fc, _ = N(Xc, t + h)
            x1 = xz0 + h / 6 * (n0 + 2 * na + 2 * nb + nc)
            q1n = q0 + h / 6 * (f0 + 2 * fa + 2 * fb + fc)
            # the ESO rows are stiff by design (h <= eps / (4 rho(E)) handles them) and
            # would dominate the estimate: measure the plant rows with the ESO part frozen
            nbf, _, _ = N(ca.vertcat(Xb[:n_pl], Xa[n_pl:]), t + h / 2)
            d_state = Xb[:n_pl] - Xa[:n_pl]
            d_rhs = nbf - na
        num = ca.mmax(ca.fabs(d_rhs))
        den = ca.mmax(ca.fabs(d_state))
        stiff = h * ca.if_else(den > 0, num / den, 0)
        sacc1 = ca.if_else(s0 != 0, 1, sacc)
        # saturation switches between consecutive substep starts (prev < -1: first substep)
        changed = ca.logic_and(prev >= -1, s0 != prev)
        sw1 = sw + ca.sum1(changed)
        return ca.Function(
            "zih_substep",
            [X, t, sacc, stacc, prev, sw, v, idx, p, cst],
            [ca.vertcat(x1, q1n), t + h, sacc1, ca.fmax(stacc, stiff), s0, sw1],
        )

    def _agent_integrate(self, n_sub: int) -> ca.Function:
        """(X, t0, v, i, p, cst) -> (X(t0 + n_sub h), sat flags, stiffness, last sat
        status, saturation switches) for one agent."""
        n = self.r + 1
        sub = self._substep()
        acc = sub.mapaccum(f"zih_sub{n_sub}", n_sub, 6, {"base": 16})
        X = ca.MX.sym("X", self.n_s)
        t0 = ca.MX.sym("t0")
        v = ca.MX.sym("v")
        idx = ca.MX.sym("i")
        p = ca.MX.sym("p", self.model.n_p)
        cst = ca.MX.sym("cst", self.layout.size)
        rep = lambda a: ca.repmat(a, 1, n_sub)  # noqa: E731
        Xs, _, sats, stiffs, prevs, sws = acc(
            X,
            t0,
            ca.MX.zeros(n),
            ca.MX(0),
            -2 * ca.MX.ones(n),
            ca.MX(0),
            rep(v),
            rep(idx),
            rep(p),
            rep(cst),
        )
        return ca.Function(
            f"zih_agent_integrate{n_sub}",
            [X, t0, v, idx, p, cst],
            [Xs[:, -1], sats[:, -1], stiffs[-1], prevs[:, -1], sws[-1]],
        )

    def _records_map(self) -> ca.Function:
        ev = self._agent_eval
        return ev.map("zih_eval_map", "serial", self.NR, [1, 5], [])

    def _per_agent(self, row):  # (1 x R) -> (1 x NR), run-major
        return ca.reshape(ca.repmat(row, self.N, 1), 1, self.NR)

    def _update(self, S, Xn, sat_int, chi, n_zoom, dead, t1, sk1, v, P, IDX, cst, glob):
        """Encoder (37), scaling (40)/(82), divergence check and records at t1 = (k+1)T.

        The scaling state is the count ``n_zoom`` of successful attempts so far (per run):
        ``beta(k) = max(beta0 exp(n log gamma1), sqrt(eps))`` for ``k >= 1`` and ``beta0``
        at ``k = 0`` (:mod:`zihdesign.protocol._scaling`), so that ``1 - gamma1`` far
        below double resolution still zooms.
        """
        N, R, n_s = self.N, self.R, self.n_s
        n_x, n_z = self.model.n_x, self.model.n_z
        _c, log_rate, sqeps, K, thr, T, beta0 = (glob[i] for i in range(7))
        outs = self._records_map()(Xn, t1, v, IDX, P, cst)
        rho, rho_hat, e, h_true, h_bar, sat_end = outs[2:8]
        sat_any = ca.fmax(sat_int, sat_end != 0)
        # beta(k) at k = t1/T - 1: unfloored beta0 at k = 0 (no zoom yet), (40) after
        floor_k = ca.if_else(t1 > 1.5 * T, sqeps, 0)
        beta = scaling_casadi(beta0, log_rate, n_zoom, floor_k)
        beta_a = self._per_agent(beta)
        arg = (h_bar - chi) / beta_a
        qv = quantize_casadi(arg, K)
        s1a = self._per_agent(sk1)
        chi_n = ca.if_else(s1a, chi + beta_a * qv, chi)
        n_next = zoom_count(n_zoom, sk1)
        # divergence: plant states or chi beyond the threshold, or anything non-finite
        plant = Xn[: n_x + n_z, :]
        big = ca.sum1(ca.vertcat(ca.fabs(plant) > thr, ca.fabs(chi_n) > thr))
        finite_ok = ca.sum1(ca.fabs(ca.vertcat(Xn, chi_n, h_bar)) < ca.inf)
        bad = ca.logic_or(big > 0, finite_ok < n_s + 2)
        bad_run = ca.sum1(ca.reshape(bad, N, R)) > 0
        dead_n = ca.logic_or(dead, bad_run)
        da = self._per_agent(dead_n)
        S_out = ca.if_else(ca.repmat(da, n_s, 1), S, Xn)
        chi_out = ca.if_else(da, chi, chi_n)
        n_out = ca.if_else(dead_n, n_zoom, n_next)
        rec = ca.vertcat(rho, rho_hat, e, h_true, h_bar, arg, sat_any)
        return S_out, chi_out, n_out, dead_n, rec, sat_end

    def _sym_common(self):
        N, R, NR, n_s = self.N, self.R, self.NR, self.n_s
        return {
            "S": ca.MX.sym("S", n_s, NR),
            "chi": ca.MX.sym("chi", 1, NR),
            "n_zoom": ca.MX.sym("n_zoom", 1, R),
            "dead": ca.MX.sym("dead", 1, R),
            "P": ca.MX.sym("P", self.model.n_p, NR),
            "IDX": ca.MX.sym("IDX", 1, NR),
            "Lap": ca.MX.sym("Lap", N, N),
            "cst": ca.MX.sym("cst", self.layout.size),
            # c, log gamma1, sqrt(eps), K, threshold, T, beta0
            "glob": ca.MX.sym("glob", 7),
        }

    def _run_max(self, row):  # (1 x NR) -> (1 x R): max over each run's agents
        N = self.N
        return ca.horzcat(*[ca.mmax(row[:, r * N : (r + 1) * N]) for r in range(self.R)])

    def interval_all(self, n_sub: int) -> ca.Function:
        """One sampling interval for all agents and runs, with encoder and scaling updates."""
        N, R, NR = self.N, self.R, self.NR
        d = self._sym_common()
        S, chi, n_zoom, dead = d["S"], d["chi"], d["n_zoom"], d["dead"]
        P, IDX, Lap, cst, glob = d["P"], d["IDX"], d["Lap"], d["cst"], d["glob"]
        tk = ca.MX.sym("tk")
        sk = ca.MX.sym("sk", 1, R)
        sk1 = ca.MX.sym("sk1", 1, R)
        c, T = glob[0], glob[5]
        # the consensus term -c L chi of (39), applied only where attempt k got through
        u_cons = ca.reshape(consensus_term_casadi(Lap, ca.reshape(chi, N, R), c), 1, NR)
        v = ca.if_else(self._per_agent(sk), u_cons, 0)
        agent = self._agent_integrate(n_sub).map(f"zih_agents{n_sub}", "serial", NR, [1, 5], [])
        Xn, sat_int, stiff, last, sws = agent(S, tk, v, IDX, P, cst)
        S_out, chi_out, n_out, dead_n, rec, sat_end = self._update(
            S, Xn, sat_int, chi, n_zoom, dead, tk + T, sk1, v, P, IDX, cst, glob
        )
        switches = self._run_max(sws + ca.sum1(sat_end != last))
        return ca.Function(
            f"zih_interval{n_sub}",
            [S, chi, n_zoom, dead, tk, sk, sk1, P, IDX, Lap, cst, glob],
            [S_out, chi_out, n_out, dead_n, rec, self._run_max(stiff), switches],
        )

    def chunk(self, n_sub: int, n_steps: int, name: str) -> ca.Function:
        """``n_steps`` sampling intervals folded with mapaccum."""
        one = self.interval_all(n_sub)
        acc = one.mapaccum(f"{name}_acc", n_steps, 4, {"base": 32})
        ins = [one.mx_in(i) for i in range(one.n_in())]
        S, chi, n_zoom, dead = ins[:4]
        TK = ca.MX.sym("TK", 1, n_steps)
        SK = ca.MX.sym("SK", 1, self.R * n_steps)
        SK1 = ca.MX.sym("SK1", 1, self.R * n_steps)
        P, IDX, Lap, cst, glob = ins[7:]
        rep = lambda a: ca.repmat(a, 1, n_steps)  # noqa: E731
        outs = acc(
            S, chi, n_zoom, dead, TK, SK, SK1, rep(P), rep(IDX), rep(Lap), rep(cst), rep(glob)
        )
        return ca.Function(
            name,
            [S, chi, n_zoom, dead, TK, SK, SK1, P, IDX, Lap, cst, glob],
            list(outs),
        )

    def piece(self, n_sub: int) -> ca.Function:
        """``n_sub`` substeps of run-time length h for all agents, with v given.

        Outputs the state, saturation flags, the stiffness estimate per run and the
        number of saturation switches per run (including the last substep)."""
        d = self._sym_common()
        S, P, IDX, cst = d["S"], d["P"], d["IDX"], d["cst"]
        t0 = ca.MX.sym("t0")
        v = ca.MX.sym("v", 1, self.NR)
        agent = self._agent_integrate(n_sub).map(
            f"zih_agents{n_sub}", "serial", self.NR, [1, 5], []
        )
        Xn, sat_int, stiff, last, sws = agent(S, t0, v, IDX, P, cst)
        t_end = t0 + n_sub * self.layout.split(cst)["h"]
        sat_end = self._records_map()(Xn, t_end, v, IDX, P, cst)[7]
        sws = sws + ca.sum1(sat_end != last)
        return ca.Function(
            "zih_piece",
            [S, t0, v, P, IDX, cst],
            [Xn, ca.fmax(sat_int, sat_end != 0), self._run_max(stiff), self._run_max(sws)],
        )

    def update(self) -> ca.Function:
        """Second half of an interval: encoder, scaling, divergence check, records."""
        d = self._sym_common()
        S, chi, n_zoom, dead = d["S"], d["chi"], d["n_zoom"], d["dead"]
        P, IDX, cst, glob = d["P"], d["IDX"], d["cst"], d["glob"]
        Xn = ca.MX.sym("Xn", self.n_s, self.NR)
        sat_int = ca.MX.sym("sat_int", self.r + 1, self.NR)
        t1 = ca.MX.sym("t1")
        sk1 = ca.MX.sym("sk1", 1, self.R)
        v = ca.MX.sym("v", 1, self.NR)
        outs = self._update(S, Xn, sat_int, chi, n_zoom, dead, t1, sk1, v, P, IDX, cst, glob)
        return ca.Function(
            "zih_update",
            [S, Xn, sat_int, chi, n_zoom, dead, t1, sk1, v, P, IDX, cst, glob],
            list(outs[:5]),
        )

    def initial_records(self) -> ca.Function:
        """Record quantities at a given state (used at t = 0)."""
        S = ca.MX.sym("S", self.n_s, self.NR)
        t = ca.MX.sym("t")
        IDX = ca.MX.sym("IDX", 1, self.NR)
        P = ca.MX.sym("P", self.model.n_p, self.NR)
        cst = ca.MX.sym("cst", self.layout.size)
        outs = self._records_map()(S, t, ca.MX.zeros(1, self.NR), IDX, P, cst)
        rho, rho_hat, e, h_true, h_bar, sat = outs[2:8]
        return ca.Function(
            "zih_records0",
            [S, t, IDX, P, cst],
            [ca.vertcat(rho, rho_hat, e, h_true, h_bar, ca.MX.zeros(1, self.NR), sat != 0)],
        )
