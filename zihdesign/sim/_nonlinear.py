"""Compiled closed-loop simulator of the zooming-in-and-holding protocol for nonlinear agents.

Simulates Section III of Ran, Feng, Li, Xie: the uncertain strict-feedback agents (1) in
the user's coordinates, the extended state observers (10) with the saturations rho-bar
(Khalil's saturation technique) and h-bar (36), the encoders (37) / decoders (38) with the
quantizer (20) and the scaling function (40), (82), and the protocol (39).

Integration scheme (``method="etd"``, the default)
--------------------------------------------------
The simulator knows the true state, so it integrates the ESO in *error coordinates*
``e = [rho(x); F(x, z, w)] - rho_hat``.  With ``rho`` the normal-form map (32) and ``F``
the extended state, the error obeys, exactly (u cancels),

    e' = (A - L(eps) C) e + B dF/dt,

and in the scaled coordinates ``eta_j = e_j / eps^(r+1-j)``

    eta' = (E / eps) eta + B dF/dt,                                  (E from (34))

a *constant* linear stiff part plus a forcing whose Lipschitz constant is O(1).  The
unsaturated part of u that is linear in eta (``g^T eta``, g = (0, k_1 eps^(r-1), ...,
k_(r-1) eps, 1)) acts on the plant through the constant input vector ``B_u = df/du``;
it is put into the linear part too.  One substep of length h is the exponential
Runge-Kutta method ETDRK4 (Cox and Matthews) for ``X' = A X + N(X, t)`` with
``X = [x; z; eta]`` and ``A = [[0, B_u g^T], [0, E/eps]]``: ``exp(hA)`` and the
phi-functions are computed once per step size with ``scipy.linalg.expm`` and enter the
compiled code as run-time constants; the nonlinear rest N is evaluated at four stages.
The stiff eigenvalues (about -1/eps) never meet an explicit stage, so the scheme is
stable for any h/eps and the observer's fast transients are integrated exactly.

Step sizes: a few substeps per sampling interval (``h <= 0.01``) normally; ``h <=
eps/(8 rho(E))`` during the initial peaking transient (until the homogeneous ESO error
from the actual e(0) has decayed below 1e-9).  Two events make an interval be redone in
adaptive pieces (recursively split by 4, within a budget of compiled calls):

* a switch of a saturation of rho-bar (``rho_hat_j`` crossing ``+-M_j``, where u has a
  kink, or a near-jump during the peaking) - the switch is located to ``1e-6 eps``;
* stiffness of the explicitly integrated rows (plant and e_(r+1)): Hairer's estimate
  ``h |N(b) - N(a)| / |b - a|`` from the two stages at ``t + h/2`` above 1 (e.g. the
  zero dynamics of (18), ``z' = -(x_3^2 + w^2) z``, when x_3 is large).

``method="direct"`` integrates the ESO (10) itself (scaled ``xi_j = eps^(j-1) rho_hat_j``)
with classical RK4 and substeps ``<= eps/(4 rho(E))`` (plus the same adaptive pieces); it
does not need ``rho`` and ``F`` to be the exact normal form (F is then only recorded) and
serves as a cross-check.

Compilation
-----------
A chunk of sampling intervals (substeps folded with ``mapaccum``, agents and runs with
``map``, consensus term, encoder / decoder / scaling updates and the divergence check
inside) is one CasADi Function; so are the adaptive piece and the encoder update.  They
are turned into C with ``CodeGenerator``, compiled with the system C compiler and
cached under the user's cache directory, keyed by the SHA-256 of the generated source
(which encodes the model's expressions, the shapes, the substep count and the chunk
length; eps, the gains, T, the graph and the parameters are run-time inputs).  Without a
compiler the CasADi virtual machine runs the same Functions, with a
:class:`~zihdesign._core.warnings.ZihWarning` and ``metadata["backend"] == "casadi-vm"``.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import SimulationError
from zihdesign.sim._nonlinear_result import RECORDABLE, NonlinearSimulationResult

__all__ = [
    "NonlinearModel",
    "NonlinearSimulationResult",
    "quantize",
    "simulate_zih_nonlinear",
    "simulate_zih_nonlinear_batch",
]

_METHODS = ("etd", "direct")
_FINE_DIVISOR_ETD = 8  # fine substep <= eps / 8 during the peaking transient
_DIRECT_DIVISOR = 4  # RK4 substep <= eps / 4 for method="direct"
_COARSE_HMAX = 0.01  # coarse ETD substep <= 0.01 (time units) after the transient
_FINE_TOL = 1e-9  # the fine window lasts until the homogeneous ESO error is below this
_MAX_FINE_EPS = 400.0  # ... but never longer than 400 eps
_STIFF_MAX = 1.0  # an interval is redone when h * (stiffness estimate) exceeds this
_STIFF_TARGET = 0.25  # ... with substeps such that h * estimate is about this
_MAX_SUBSTEPS = 2**14  # per sampling interval (stiffness refinement stops here)
_PIECE = 16  # substeps per call of the refinement function
_SPLIT = 4  # a refined piece is split into this many pieces
_SWITCH_RES = 1e-6  # saturation switches are located to within this times eps
_CALL_BUDGET = 100  # x N R (r+1) compiled calls per refined interval, then no more splits


# --------------------------------------------------------------------------------------
# quantizer (20)
# --------------------------------------------------------------------------------------


def quantize(nu: Any, K: int) -> np.ndarray:
    """The (2K+1)-level uniform quantizer q of (20), elementwise.

    ``q(nu) = sign(nu) * min(K, floor(|nu| + 1/2))``; it saturates when ``|nu| > K + 1/2``.
    """
    nu = np.asarray(nu, dtype=float)
    return np.sign(nu) * np.minimum(float(K), np.floor(np.abs(nu) + 0.5))


# --------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------


def _as_function(fn: Any, name: str) -> ca.Function:
    if not isinstance(fn, ca.Function):
        raise SimulationError(f"must be a casadi.Function, got {type(fn).__name__}", field=name)
    return fn


def _in_size(fn: ca.Function, i: int) -> int:
    sp_ = fn.sparsity_in(i)
    return int(sp_.numel())


def _out_size(fn: ca.Function, i: int) -> int:
    return int(fn.sparsity_out(i).numel())


@dataclass(frozen=True, eq=False)
class NonlinearModel:
    """An uncertain strict-feedback agent model (1) as CasADi Functions.

    Parameters
    ----------
    f : casadi.Function
        ``f(x[n_x], z[n_z], w[n_w], u, p[n_p]) -> (xdot[n_x], zdot[n_z])``, the plant in the
        user's coordinates; ``x = (x_1, ..., x_r)`` is the strict-feedback state, ``y = x_1``.
    rho : casadi.Function
        ``rho(x[n_x], p[n_p]) -> rho[r]``, the normal-form coordinates (32); ``rho_1 = x_1``
        and ``rho_(j+1) = d rho_j / dt``.
    F : casadi.Function
        ``F(x, z, w, p) -> F``, the extended state ``rho_(r+1)``: ``d rho_r/dt = F + u``.
    w : casadi.Function
        ``w(t, i, p) -> w[n_w]``, the disturbance of agent ``i`` (1-based).
    params : array_like, shape (N, n_p)
        Per-agent parameters (row ``i - 1`` for agent ``i``).
    name : str
        A label stored in results.
    """

    f: ca.Function
    rho: ca.Function
    F: ca.Function
    w: ca.Function
    params: np.ndarray
    name: str = "nonlinear"
    _fingerprint: str = field(default="", init=False, repr=False)

    def __post_init__(self) -> None:
        f = _as_function(self.f, "model.f")
        rho = _as_function(self.rho, "model.rho")
        F = _as_function(self.F, "model.F")
        w = _as_function(self.w, "model.w")
        if f.n_in() != 5 or f.n_out() != 2:
            raise SimulationError(
                f"f must map (x, z, w, u, p) -> (xdot, zdot), got {f.n_in()} inputs and "
                f"{f.n_out()} outputs",
                field="model.f",
            )
        n_x, n_z, n_w = _in_size(f, 0), _in_size(f, 1), _in_size(f, 2)
        n_p = _in_size(f, 4)
        if n_x < 1:
            raise SimulationError("the state x must have at least one entry", field="model.f")
        if _in_size(f, 3) != 1:
            raise SimulationError("u must be a scalar (single-input agents)", field="model.f")
        if _out_size(f, 0) != n_x or _out_size(f, 1) != n_z:
            raise SimulationError(
                f"f outputs must have sizes ({n_x}, {n_z}), got "
                f"({_out_size(f, 0)}, {_out_size(f, 1)})",
                field="model.f",
            )
        if rho.n_in() != 2 or rho.n_out() != 1:
            raise SimulationError("rho must map (x, p) -> rho", field="model.rho")
        if _in_size(rho, 0) != n_x or _in_size(rho, 1) != n_p or _out_size(rho, 0) != n_x:
            raise SimulationError(
                f"rho must map x[{n_x}], p[{n_p}] -> rho[{n_x}] (r = dim x)", field="model.rho"
            )
        if F.n_in() != 4 or F.n_out() != 1:
            raise SimulationError("F must map (x, z, w, p) -> F", field="model.F")
        sizes = [_in_size(F, i) for i in range(4)]
        if sizes != [n_x, n_z, n_w, n_p] or _out_size(F, 0) != 1:
            raise SimulationError(
                f"F must map x[{n_x}], z[{n_z}], w[{n_w}], p[{n_p}] -> scalar, got inputs "
                f"{sizes} and output size {_out_size(F, 0)}",
                field="model.F",
            )
        if w.n_in() != 3 or w.n_out() != 1:
            raise SimulationError("w must map (t, i, p) -> w", field="model.w")
        if [_in_size(w, i) for i in range(3)] != [1, 1, n_p] or _out_size(w, 0) != n_w:
            raise SimulationError(
                f"w must map t (scalar), i (scalar), p[{n_p}] -> w[{n_w}]", field="model.w"
            )
        params = np.array(self.params, dtype=float)
        if params.ndim == 1 and n_p == 0:
            params = params.reshape(-1, 0)
        if params.ndim != 2 or params.shape[1] != n_p or params.shape[0] < 2:
            raise SimulationError(
                f"params must have shape (N, {n_p}) with N >= 2, got {params.shape}",
                field="model.params",
            )
        if not np.all(np.isfinite(params)):
            raise SimulationError("params contain non-finite values", field="model.params")
        params.setflags(write=False)
        object.__setattr__(self, "params", params)
        h = hashlib.sha256()
        for fn in (f, rho, F, w):
            try:
                h.update(fn.serialize().encode())
            except Exception:  # pragma: no cover - exotic Function types
                h.update(repr(fn).encode())
                h.update(str(id(fn)).encode())
        object.__setattr__(self, "_fingerprint", h.hexdigest())

    # shapes ------------------------------------------------------------------------------
    @property
    def n_x(self) -> int:
        return _in_size(self.f, 0)

    @property
    def r(self) -> int:
        """The relative degree r = dim x."""
        return self.n_x

    @property
    def n_z(self) -> int:
        return _in_size(self.f, 1)

    @property
    def n_w(self) -> int:
        return _in_size(self.f, 2)

    @property
    def n_p(self) -> int:
        return _in_size(self.f, 4)

    @property
    def n_agents(self) -> int:
        return int(self.params.shape[0])

    def fingerprint(self) -> str:
        """SHA-256 of the serialized Functions (the expressions, not the parameters)."""
        return self._fingerprint

    # checks and helpers ------------------------------------------------------------------
    def normal_form_residual(self, *, n_points: int = 16, seed: int = 0, scale: float = 2.0):
        """Largest residual of the normal-form identities at random points.

        Checks ``rho_1 = x_1``, ``d rho_j/dt = rho_(j+1)`` (j < r) and
        ``d rho_r/dt = F + u`` along ``f`` with the agents' parameters, random ``x, z, w``
        in ``[-scale, scale]`` and two values of ``u``.  Returns the maximum of
        ``|residual| / (1 + |terms|)``.
        """
        r, n_z, n_w, n_p = self.r, self.n_z, self.n_w, self.n_p
        x = ca.SX.sym("x", r)
        z = ca.SX.sym("z", n_z)
        wv = ca.SX.sym("w", n_w)
        u = ca.SX.sym("u")
        p = ca.SX.sym("p", n_p)
        xdot, _ = _call(self.f, [x, z, wv, u, p])
        rho = _call(self.rho, [x, p])[0]
        Fv = _call(self.F, [x, z, wv, p])[0]
        drho = ca.jtimes(rho, x, xdot)
        target = ca.vertcat(rho[1:], Fv + u)
        res = ca.vertcat(rho[0] - x[0], drho - target)
        den = 1 + ca.fabs(ca.vertcat(x[0], target))
        fun = ca.Function("nf_res", [x, z, wv, u, p], [ca.fabs(res) / den])
        rng = np.random.default_rng(seed)
        worst = 0.0
        for m in range(n_points):
            pi = self.params[m % self.n_agents]
            for uu in (-1.3, 2.1):
                val = fun(
                    rng.uniform(-scale, scale, r),
                    rng.uniform(-scale, scale, n_z),
                    rng.uniform(-scale, scale, n_w),
                    uu,
                    pi,
                )
                val = np.asarray(val, dtype=float)
                if np.all(np.isfinite(val)):  # skip points outside the model's domain
                    worst = max(worst, float(np.max(val)))
        return worst

    def x_from_rho(self, rho0: Any, *, tol: float = 1e-13, max_iter: int = 60) -> np.ndarray:
        """Invert the normal-form map: ``x`` with ``rho(x, p_i) = rho0[i]`` for every agent.

        ``rho0`` has shape (N, r) (or (R, N, r)); Newton's method from ``x = rho0``.
        """
        rho0 = np.asarray(rho0, dtype=float)
        if rho0.shape[-2:] != (self.n_agents, self.r):
            raise SimulationError(
                f"rho0 must have shape (N, r) = ({self.n_agents}, {self.r}) or (R, N, r), got "
                f"{rho0.shape}",
                field="rho0",
            )
        flat = rho0.reshape(-1, self.r)
        n = flat.shape[0]
        P = np.tile(self.params, (n // self.n_agents, 1))
        x = ca.SX.sym("x", self.r)
        p = ca.SX.sym("p", self.n_p)
        rv = _call(self.rho, [x, p])[0]
        step = ca.Function("nf_newton", [x, p], [rv, ca.jacobian(rv, x)])
        X = flat.copy()
        for _ in range(max_iter):
            worst = 0.0
            for m in range(n):
                val, jac = step(X[m], P[m])
                resid = np.asarray(val).ravel() - flat[m]
                dx = np.linalg.solve(np.asarray(jac), resid)
                X[m] -= dx
                worst = max(worst, float(np.max(np.abs(dx))))
            if worst <= tol * (1 + float(np.max(np.abs(X)))):
                break
        else:
            raise SimulationError("Newton's method did not invert rho", field="rho0")
        return X.reshape(rho0.shape)


def _call(fn: ca.Function, args: list) -> list:
    """Call a Function on SX arguments, expanding MX functions when needed."""
    try:
        out = fn.call(args)
    except Exception:
        out = fn.expand().call(args)
    return list(out)


# --------------------------------------------------------------------------------------
# numerical constants (run-time inputs of the compiled code)
# --------------------------------------------------------------------------------------


def _companion_E(gains: np.ndarray) -> np.ndarray:
    """E of (34) for the ESO gains l_1..l_(r+1)."""
    n = gains.size
    E = np.zeros((n, n))
    E[:, 0] = -gains
    E[: n - 1, 1:] = np.eye(n - 1)
    return E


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

    def _update(self, S, Xn, sat_int, chi, beta, dead, t1, sk1, v, P, IDX, cst, glob):
        """Encoder (37), scaling (40)/(82), divergence check and records at t1 = (k+1)T."""
        N, R, n_s = self.N, self.R, self.n_s
        n_x, n_z = self.model.n_x, self.model.n_z
        _c, gamma1, sqeps, K, thr = (glob[i] for i in range(5))
        outs = self._records_map()(Xn, t1, v, IDX, P, cst)
        rho, rho_hat, e, h_true, h_bar, sat_end = outs[2:8]
        sat_any = ca.fmax(sat_int, sat_end != 0)
        beta_a = self._per_agent(beta)
        arg = (h_bar - chi) / beta_a
        qv = ca.sign(arg) * ca.fmin(K, ca.floor(ca.fabs(arg) + 0.5))
        s1a = self._per_agent(sk1)
        chi_n = ca.if_else(s1a, chi + beta_a * qv, chi)
        beta_n = ca.fmax(ca.if_else(sk1, gamma1, 1) * beta, sqeps)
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
        beta_out = ca.if_else(dead_n, beta, beta_n)
        rec = ca.vertcat(rho, rho_hat, e, h_true, h_bar, arg, sat_any)
        return S_out, chi_out, beta_out, dead_n, rec, sat_end

    def _sym_common(self):
        N, R, NR, n_s = self.N, self.R, self.NR, self.n_s
        return {
            "S": ca.MX.sym("S", n_s, NR),
            "chi": ca.MX.sym("chi", 1, NR),
            "beta": ca.MX.sym("beta", 1, R),
            "dead": ca.MX.sym("dead", 1, R),
            "P": ca.MX.sym("P", self.model.n_p, NR),
            "IDX": ca.MX.sym("IDX", 1, NR),
            "Lap": ca.MX.sym("Lap", N, N),
            "cst": ca.MX.sym("cst", self.layout.size),
            "glob": ca.MX.sym("glob", 6),  # c, gamma1, sqrt(eps), K, threshold, T
        }

    def _run_max(self, row):  # (1 x NR) -> (1 x R): max over each run's agents
        N = self.N
        return ca.horzcat(*[ca.mmax(row[:, r * N : (r + 1) * N]) for r in range(self.R)])

    def interval_all(self, n_sub: int) -> ca.Function:
        """One sampling interval for all agents and runs, with encoder and scaling updates."""
        N, R, NR = self.N, self.R, self.NR
        d = self._sym_common()
        S, chi, beta, dead = d["S"], d["chi"], d["beta"], d["dead"]
        P, IDX, Lap, cst, glob = d["P"], d["IDX"], d["Lap"], d["cst"], d["glob"]
        tk = ca.MX.sym("tk")
        sk = ca.MX.sym("sk", 1, R)
        sk1 = ca.MX.sym("sk1", 1, R)
        c, T = glob[0], glob[5]
        lchi = ca.reshape(ca.mtimes(Lap, ca.reshape(chi, N, R)), 1, NR)
        v = ca.if_else(self._per_agent(sk), -c * lchi, 0)
        agent = self._agent_integrate(n_sub).map(f"zih_agents{n_sub}", "serial", NR, [1, 5], [])
        Xn, sat_int, stiff, last, sws = agent(S, tk, v, IDX, P, cst)
        S_out, chi_out, beta_out, dead_n, rec, sat_end = self._update(
            S, Xn, sat_int, chi, beta, dead, tk + T, sk1, v, P, IDX, cst, glob
        )
        switches = self._run_max(sws + ca.sum1(sat_end != last))
        return ca.Function(
            f"zih_interval{n_sub}",
            [S, chi, beta, dead, tk, sk, sk1, P, IDX, Lap, cst, glob],
            [S_out, chi_out, beta_out, dead_n, rec, self._run_max(stiff), switches],
        )

    def chunk(self, n_sub: int, n_steps: int, name: str) -> ca.Function:
        """``n_steps`` sampling intervals folded with mapaccum."""
        one = self.interval_all(n_sub)
        acc = one.mapaccum(f"{name}_acc", n_steps, 4, {"base": 32})
        ins = [one.mx_in(i) for i in range(one.n_in())]
        S, chi, beta, dead = ins[:4]
        TK = ca.MX.sym("TK", 1, n_steps)
        SK = ca.MX.sym("SK", 1, self.R * n_steps)
        SK1 = ca.MX.sym("SK1", 1, self.R * n_steps)
        P, IDX, Lap, cst, glob = ins[7:]
        rep = lambda a: ca.repmat(a, 1, n_steps)  # noqa: E731
        outs = acc(S, chi, beta, dead, TK, SK, SK1, rep(P), rep(IDX), rep(Lap), rep(cst), rep(glob))
        return ca.Function(
            name,
            [S, chi, beta, dead, TK, SK, SK1, P, IDX, Lap, cst, glob],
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
        S, chi, beta, dead = d["S"], d["chi"], d["beta"], d["dead"]
        P, IDX, cst, glob = d["P"], d["IDX"], d["cst"], d["glob"]
        Xn = ca.MX.sym("Xn", self.n_s, self.NR)
        sat_int = ca.MX.sym("sat_int", self.r + 1, self.NR)
        t1 = ca.MX.sym("t1")
        sk1 = ca.MX.sym("sk1", 1, self.R)
        v = ca.MX.sym("v", 1, self.NR)
        outs = self._update(S, Xn, sat_int, chi, beta, dead, t1, sk1, v, P, IDX, cst, glob)
        return ca.Function(
            "zih_update",
            [S, Xn, sat_int, chi, beta, dead, t1, sk1, v, P, IDX, cst, glob],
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


# --------------------------------------------------------------------------------------
# compilation and caching
# --------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """``$ZIHDESIGN_CACHE_DIR`` or ``$XDG_CACHE_HOME/zihdesign/casadi`` (``~/.cache``)."""
    env = os.environ.get("ZIHDESIGN_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "zihdesign" / "casadi"


def _find_compiler() -> str | None:
    for cand in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


_CFLAGS = ["-O2", "-shared", "-fPIC", "-fno-math-errno"]
_PROCESS_CACHE: dict[tuple, dict[str, Any]] = {}


def _compile_functions(
    funcs: list[ca.Function], backend: str, cache_dir: Path | None
) -> dict[str, Any]:
    """Return {"funcs": {name: Function}, "backend", "cache_path", "cache_hit", ...}."""
    info: dict[str, Any] = {"casadi_version": ca.__version__}
    names = [f.name() for f in funcs]
    if backend == "vm":
        info.update(backend="casadi-vm", reason="backend='vm' requested")
        info["funcs"] = dict(zip(names, funcs, strict=True))
        return info
    t0 = time.perf_counter()
    cg = ca.CodeGenerator("zih_nl.c", {"with_header": False})
    for fn in funcs:
        cg.add(fn)
    src = cg.dump()
    compiler = _find_compiler()
    key = hashlib.sha256(
        (src + "\n" + " ".join(_CFLAGS) + "\n" + ca.__version__).encode()
    ).hexdigest()
    info["source_sha256"] = key
    info["codegen_seconds"] = time.perf_counter() - t0

    def fallback(reason: str) -> dict[str, Any]:
        if backend == "c":
            raise SimulationError(f"C backend unavailable: {reason}", field="backend")
        warnings.warn(
            f"zihdesign nonlinear simulator: {reason}; falling back to the CasADi virtual "
            "machine (much slower)",
            ZihWarning,
            stacklevel=4,
        )
        info.update(backend="casadi-vm", reason=reason)
        info["funcs"] = dict(zip(names, funcs, strict=True))
        return info

    if compiler is None:
        return fallback("no C compiler found (gcc, cc, clang or $CC)")
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    so_path = cdir / f"zih_nl_{key[:24]}.so"
    info["cache_path"] = str(so_path)
    info["compiler"] = compiler
    t1 = time.perf_counter()
    if so_path.exists():
        info["cache_hit"] = True
    else:
        info["cache_hit"] = False
        try:
            cdir.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=cdir) as tmp:
                c_file = Path(tmp) / "zih_nl.c"
                c_file.write_text(src)
                tmp_so = Path(tmp) / "out.so"
                proc = subprocess.run(
                    [compiler, *_CFLAGS, "-o", str(tmp_so), str(c_file), "-lm"],
                    capture_output=True,
                    text=True,
                    timeout=600,
                )
                if proc.returncode != 0:
                    return fallback(f"compilation failed: {proc.stderr.strip()[:500]}")
                os.replace(tmp_so, so_path)  # atomic: concurrent builders are safe
        except (OSError, subprocess.SubprocessError) as exc:
            return fallback(f"compilation failed: {exc}")
    info["compile_seconds"] = time.perf_counter() - t1
    try:
        info["funcs"] = {nm: ca.external(nm, str(so_path)) for nm in names}
    except Exception as exc:  # pragma: no cover - broken cache entry
        return fallback(f"could not load {so_path}: {exc}")
    info["backend"] = "c"
    return info


# --------------------------------------------------------------------------------------
# the simulator
# --------------------------------------------------------------------------------------


def _laplacian_dense(laplacian: Any, N: int) -> np.ndarray:
    L = getattr(laplacian, "laplacian", laplacian)
    L = L.toarray() if sp.issparse(L) else np.asarray(L, dtype=float)
    L = np.asarray(L, dtype=float)
    if L.shape != (N, N):
        raise SimulationError(
            f"Laplacian must be {N}x{N} (N = rows of model.params), got {L.shape}",
            field="laplacian",
        )
    if not np.all(np.isfinite(L)):
        raise SimulationError("Laplacian has non-finite entries", field="laplacian")
    scale = max(1.0, float(np.max(np.abs(L))))
    if np.max(np.abs(L.sum(axis=1))) > 1e-9 * scale:
        raise SimulationError("Laplacian rows must sum to zero (L = D - A)", field="laplacian")
    if np.max(np.abs(L - L.T)) > 1e-12 * scale:
        warnings.warn(
            "Laplacian is not symmetric: the graph is directed, outside Assumption A1",
            ZihWarning,
            stacklevel=3,
        )
    return L


def _vec(x: Any, n: int, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
    if arr.size != n:
        raise SimulationError(f"must have {n} entries, got {arr.size}", field=name)
    if not np.all(np.isfinite(arr)):
        raise SimulationError("must be finite", field=name)
    return arr


def _choose_substeps(
    substeps: Any, method: str, T: float, eps: float, rho_E: float = 1.0
) -> tuple[int, int]:
    """(fine, coarse) substep counts per sampling interval."""
    if substeps is None:
        if method == "direct":
            n = max(1, math.ceil(T * rho_E / (eps / _DIRECT_DIVISOR) - 1e-9))
            return n, n
        coarse = max(2, math.ceil(T / _COARSE_HMAX - 1e-9))
        fine = max(coarse, math.ceil(T * rho_E / (eps / _FINE_DIVISOR_ETD) - 1e-9))
        return fine, coarse
    if isinstance(substeps, Iterable) and not isinstance(substeps, str):
        vals = [int(s) for s in substeps]
        if len(vals) != 2:
            raise SimulationError("must be an int or a (fine, coarse) pair", field="substeps")
        fine, coarse = vals
    else:
        fine = coarse = int(substeps)
    if fine < 1 or coarse < 1:
        raise SimulationError("substep counts must be >= 1", field="substeps")
    return fine, coarse


def _homogeneous_decay(
    E: np.ndarray, eps: float, T: float, eta0: np.ndarray, sc: np.ndarray, tol: float, cap: int
) -> int:
    """Smallest m <= cap with max |sc * exp(m T E / eps) eta0| <= tol (else cap)."""
    Phi = sla.expm(E * (T / eps))
    q = eta0.copy()
    for m in range(cap + 1):
        if np.max(np.abs(sc[:, None] * q)) <= tol:
            return m
        q = Phi @ q
    return cap


def simulate_zih_nonlinear(
    model: NonlinearModel,
    laplacian: Any,
    *,
    T: float,
    c: float,
    gamma1: float,
    beta0: float,
    K: int,
    eps: float,
    k: Sequence[float],
    l: Sequence[float],  # noqa: E741
    M: Sequence[float],
    success: Any,
    x0: Any,
    z0: Any = None,
    substeps: Any = None,
    method: str = "etd",
    record: Any = "all",
    decimate: int = 1,
    divergence_threshold: float = 1e6,
    tau0: float | None = None,
    sigma: float | None = None,
    backend: str = "auto",
    cache_dir: Any = None,
    chunk: int = 250,
) -> NonlinearSimulationResult:
    """Simulate the zooming-in-and-holding closed loop for nonlinear agents (one run).

    Parameters
    ----------
    model : NonlinearModel
        The agents (1) with their normal form (32), extended state and disturbance.
    laplacian : array_like, scipy sparse matrix or :class:`zihdesign.graph.Graph`
        The N x N Laplacian L = D - A of the communication graph.
    T : float
        Sampling interval; attempt k happens at ``t = kT``.
    c, gamma1, beta0 : float
        Protocol gain (39), zooming factor (82) and initial scaling beta(0).
    K : int
        Quantizer (20) has 2K + 1 levels.
    eps : float
        ESO parameter (10); the floor of the scaling function is sqrt(eps) (40).
    k : sequence of r - 1 floats
        Coefficients of h (2) (``k_r = 1`` implied).
    l : sequence of r + 1 floats
        ESO gains (34).
    M : sequence of r + 1 floats
        Saturation bounds of rho-bar.
    success : bool array, shape (steps + 1,)
        ``success[k]`` is True when attempt k is in H_v; ``success[0]`` must be True.
        The horizon is ``steps * T``.
    x0 : array, shape (N, r)
        Initial strict-feedback states in the user's coordinates (see
        :meth:`NonlinearModel.x_from_rho` to start from normal-form coordinates).
    z0 : array, shape (N, n_z)
        Initial zero-dynamics states.
    substeps : None, int or (fine, coarse)
        Substeps per sampling interval (before adaptive refinement).  None:
        ``method="etd"`` uses ``ceil(T rho(E) / (eps/8))`` during the peaking transient
        and ``max(2, ceil(T / 0.01))`` afterwards; ``method="direct"`` uses
        ``ceil(T rho(E) / (eps/4))`` throughout.  An int sets both.
    method : {"etd", "direct"}
        The integration scheme (see the module docstring).
    record : "all" or collection of names
        Arrays to record at the sampling instants, among
        ``x, z, rho, rho_hat, eso_error, h, h_bar, chi, q_arg, eso_saturated``
        (``t, y, beta, dos`` are always recorded).
    decimate : int
        Keep every ``decimate``-th sampling instant (the last one is always kept).  The
        summary statistics use every instant regardless.
    divergence_threshold : float
        A run diverges when a plant state (x, z) or an encoder state chi exceeds this in
        absolute value, or when any state becomes non-finite.  (ESO estimates are exempt:
        they peak as O(eps^-r) by design.)
    tau0 : float, optional
        End of the ESO transient for the ``*_after_transient`` statistics.  Default: the
        first sampling instant at which the homogeneous ESO error response from the
        actual initial error is below ``eps`` in every component.
    sigma : float, optional
        Tolerance of ``consensus_reached`` (final ``max |y_i - y_j| <= sigma``); default
        0.1.
    backend : {"auto", "c", "vm"}
        "auto": compile with the C compiler, falling back (with a warning) to the CasADi
        VM; "c": compile or raise; "vm": CasADi virtual machine.
    cache_dir : path, optional
        Directory of compiled libraries (default :func:`default_cache_dir`).
    chunk : int
        Sampling intervals per compiled call (default 250; part of the compile key).

    Returns
    -------
    NonlinearSimulationResult
    """
    kwargs = dict(
        T=T,
        c=c,
        gamma1=gamma1,
        beta0=beta0,
        K=K,
        eps=eps,
        k=k,
        l=l,
        M=M,
        substeps=substeps,
        method=method,
        record=record,
        decimate=decimate,
        divergence_threshold=divergence_threshold,
        tau0=tau0,
        sigma=sigma,
        backend=backend,
        cache_dir=cache_dir,
        chunk=chunk,
    )
    x0 = np.asarray(x0, dtype=float)
    z0 = np.zeros((model.n_agents, model.n_z)) if z0 is None else np.asarray(z0, float)
    success = np.asarray(success)
    if x0.ndim != 2:
        raise SimulationError(
            f"x0 must have shape (N, r); use simulate_zih_nonlinear_batch for (R, N, r), "
            f"got {x0.shape}",
            field="x0",
        )
    if success.ndim != 1:
        raise SimulationError("success must be one-dimensional (steps + 1,)", field="success")
    res = _simulate(
        model, laplacian, x0=x0[None], z0=z0.reshape(1, *z0.shape), success=success[None], **kwargs
    )
    return res[0]


def simulate_zih_nonlinear_batch(
    model: NonlinearModel,
    laplacian: Any,
    *,
    T: float,
    c: float,
    gamma1: float,
    beta0: float,
    K: int,
    eps: float,
    k: Sequence[float],
    l: Sequence[float],  # noqa: E741
    M: Sequence[float],
    success: Any,
    x0: Any,
    z0: Any = None,
    substeps: Any = None,
    method: str = "etd",
    record: Any = "all",
    decimate: int = 1,
    divergence_threshold: float = 1e6,
    tau0: float | None = None,
    sigma: float | None = None,
    backend: str = "auto",
    cache_dir: Any = None,
    chunk: int = 250,
) -> tuple[NonlinearSimulationResult, ...]:
    """Like :func:`simulate_zih_nonlinear` for a batch of R runs simulated together.

    ``x0`` has shape (R, N, r), ``z0`` (R, N, n_z) and ``success`` (R, steps + 1) or
    (steps + 1,) (shared).  Every run has the same design and model parameters.  Returns
    a tuple of R :class:`NonlinearSimulationResult`; a diverged run stops on its own.
    """
    kwargs = dict(
        T=T,
        c=c,
        gamma1=gamma1,
        beta0=beta0,
        K=K,
        eps=eps,
        k=k,
        l=l,
        M=M,
        substeps=substeps,
        method=method,
        record=record,
        decimate=decimate,
        divergence_threshold=divergence_threshold,
        tau0=tau0,
        sigma=sigma,
        backend=backend,
        cache_dir=cache_dir,
        chunk=chunk,
    )
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim != 3:
        raise SimulationError(f"x0 must have shape (R, N, r), got {x0.shape}", field="x0")
    R = x0.shape[0]
    z0 = np.zeros((R, model.n_agents, model.n_z)) if z0 is None else np.asarray(z0, float)
    success = np.asarray(success)
    if success.ndim == 1:
        success = np.broadcast_to(success, (R, success.size))
    return _simulate(model, laplacian, x0=x0, z0=z0, success=success, **kwargs)


def _simulate(
    model: NonlinearModel,
    laplacian: Any,
    *,
    T: float,
    c: float,
    gamma1: float,
    beta0: float,
    K: int,
    eps: float,
    k: Sequence[float],
    l: Sequence[float],  # noqa: E741
    M: Sequence[float],
    success: np.ndarray,
    x0: np.ndarray,
    z0: np.ndarray,
    substeps: Any = None,
    method: str = "etd",
    record: Any = "all",
    decimate: int = 1,
    divergence_threshold: float = 1e6,
    tau0: float | None = None,
    sigma: float | None = None,
    backend: str = "auto",
    cache_dir: Any = None,
    chunk: int = 250,
) -> tuple:
    t_start = time.perf_counter()
    if not isinstance(model, NonlinearModel):
        raise SimulationError("model must be a NonlinearModel", field="model")
    N, r, n_x, n_z = model.n_agents, model.r, model.n_x, model.n_z
    n = r + 1
    if method not in _METHODS:
        raise SimulationError(f"must be one of {_METHODS}, got {method!r}", field="method")
    if backend not in ("auto", "c", "vm"):
        raise SimulationError("must be 'auto', 'c' or 'vm'", field="backend")
    T, c, gamma1, beta0, eps = (float(v) for v in (T, c, gamma1, beta0, eps))
    for name, val in (("T", T), ("c", c), ("gamma1", gamma1), ("beta0", beta0), ("eps", eps)):
        if not (math.isfinite(val) and val > 0):
            raise SimulationError(f"must be a positive finite number, got {val}", field=name)
    if gamma1 >= 1:
        warnings.warn(f"gamma1 = {gamma1} >= 1: no zooming in", ZihWarning, stacklevel=3)
    if int(K) != K or K < 1:
        raise SimulationError(f"must be an integer >= 1, got {K}", field="K")
    K = int(K)
    kv = _vec(k, r - 1, "k")
    lv = _vec(l, n, "l")
    Mv = np.atleast_1d(np.asarray(M, dtype=float)).ravel()
    if Mv.size != n or np.any(~(Mv > 0)):
        raise SimulationError(f"must have {n} positive entries", field="M")
    E = _companion_E(lv)
    if np.max(np.linalg.eigvals(E).real) >= 0:
        warnings.warn("the ESO matrix E of (34) is not Hurwitz", ZihWarning, stacklevel=3)
    if r > 1:
        comp = np.zeros((r - 1, r - 1))
        comp[:-1, 1:] = np.eye(r - 2)
        comp[-1, :] = -kv
        if np.max(np.linalg.eigvals(comp).real) >= 0:
            warnings.warn(
                "the polynomial of Lemma 1 (k) is not Hurwitz: output consensus is not "
                "implied by consensus of h",
                ZihWarning,
                stacklevel=3,
            )
    L = _laplacian_dense(laplacian, N)
    R = x0.shape[0]
    if x0.shape != (R, N, n_x):
        raise SimulationError(f"must have shape ({N}, {n_x}) per run, got {x0.shape}", field="x0")
    if z0.shape != (R, N, n_z):
        raise SimulationError(f"must have shape ({N}, {n_z}) per run, got {z0.shape}", field="z0")
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(z0))):
        raise SimulationError("initial states must be finite", field="x0")
    success = np.asarray(success)
    if success.dtype != bool:
        if not np.all(np.isin(success, (0, 1))):
            raise SimulationError("must be boolean", field="success")
        success = success.astype(bool)
    if success.shape[0] != R or success.ndim != 2 or success.shape[1] < 2:
        raise SimulationError(
            "must have shape (steps + 1,) or (R, steps + 1) with steps >= 1", field="success"
        )
    if not np.all(success[:, 0]):
        raise SimulationError("success[0] must be True (v_0 = 0)", field="success")
    steps = success.shape[1] - 1
    decimate = int(decimate)
    if decimate < 1:
        raise SimulationError("must be >= 1", field="decimate")
    thr = float(divergence_threshold)
    if not thr > 0:
        raise SimulationError("must be positive", field="divergence_threshold")
    if record == "all":
        rec_names = set(RECORDABLE)
    else:
        rec_names = {record} if isinstance(record, str) else set(record)
        unknown = rec_names - set(RECORDABLE)
        if unknown:
            raise SimulationError(
                f"unknown names {sorted(unknown)}; valid: {sorted(RECORDABLE)}", field="record"
            )
    if method == "etd":
        resid = model.normal_form_residual()
        if resid > 1e-7:
            raise SimulationError(
                f"rho and F are not the normal form of f (residual {resid:.3g}); "
                "method='etd' integrates the ESO error and needs them exact. Fix the model "
                "or use method='direct'",
                field="model",
            )
    rho_E = float(np.max(np.abs(np.linalg.eigvals(E)))) * (1 - 1e-3)  # multiple roots are perturbed
    n_fine, n_coarse = _choose_substeps(substeps, method, T, eps, rho_E)
    chunk = max(1, int(chunk))

    # ---- build (or fetch) the compiled functions ------------------------------------
    key = (model.fingerprint(), N, R, method, n_coarse, chunk, backend, str(cache_dir))
    t_build = time.perf_counter()
    comp = _PROCESS_CACHE.get(key)
    process_hit = comp is not None
    if comp is None:
        b = _Builder(model, method, R)
        funcs = [
            b.initial_records(),
            b.chunk(n_coarse, chunk, "zih_chunk"),
            b.piece(_PIECE),
            b.update(),
        ]
        comp = _compile_functions(funcs, backend, cache_dir)
        comp["layout"] = b.layout
        comp["n_s"] = b.n_s
        if comp["backend"] == "c" or backend == "vm":
            _PROCESS_CACHE[key] = comp
    build_seconds = time.perf_counter() - t_build
    fns = comp["funcs"]
    layout: _Layout = comp["layout"]
    n_s = comp["n_s"]

    # ---- run-time constants --------------------------------------------------------
    cst_cache: dict[int, np.ndarray] = {}

    def constants(n_sub: int, coupled: bool = False) -> np.ndarray:
        """Constant vector for substeps h = T / n_sub (``coupled``: the unsaturated
        linear action g^T eta of the ESO error on u is in the exact linear part)."""
        keyc = (n_sub, coupled)
        if keyc in cst_cache:
            return cst_cache[keyc]
        h = T / n_sub
        vals: dict[str, Any] = {"k": kv, "M": Mv, "h": h}
        if method == "etd":
            sc = eps ** (r - np.arange(n))  # e_j = eps^(r+1-j) eta_j
            g = g_eta if coupled else np.zeros(n)
            vals.update(sc=sc, Bu=Bu, g=g)
            vals.update(_etd_constants(E, eps, h, g))
        else:
            vals["sc"] = eps ** (-np.arange(n, dtype=float))  # rho_hat_j = xi_j / eps^(j-1)
            vals.update(l=lv, inv_eps=1.0 / eps, eps_rm1=eps ** (r - 1))
        cst_cache[keyc] = layout.pack(vals)
        return cst_cache[keyc]

    # the linear action of the ESO error on the plant (through u, when unsaturated)
    n_pl = n_x + n_z
    Bu = _input_gain(model) if method == "etd" else None
    if Bu is None:
        Bu = np.zeros(n_pl)  # u enters nonlinearly: keep the whole plant explicit
    sc_eta = eps ** (r - np.arange(n))
    g_eta = np.zeros(n)
    g_eta[1:r] = kv * sc_eta[1:r]
    g_eta[r] = sc_eta[r]
    cst_c = constants(n_coarse, coupled=True)
    glob = np.array([c, gamma1, math.sqrt(eps), K, thr, T])
    NR = N * R
    P = np.tile(model.params.T, (1, R))  # (n_p, NR), run-major
    IDX = np.tile(np.arange(1, N + 1, dtype=float), R)[None, :]

    # initial state: plant + ESO state (rho_hat(0) = 0)
    xz = np.concatenate([x0, z0], axis=2).reshape(NR, n_x + n_z).T  # (n_x+n_z, NR)
    S = np.zeros((n_s, NR))
    S[: n_x + n_z] = xz
    rec0 = np.asarray(fns["zih_records0"](S, 0.0, IDX, P, cst_c))
    n_rec = rec0.shape[0]
    o = _RecOffsets(r)
    e0 = rec0[o.rho_hat] + rec0[o.e]  # = [rho; F] at t = 0, so e(0) = this (rho_hat(0) = 0)
    sc_etd = eps ** (r - np.arange(n))
    eta0 = e0 / sc_etd[:, None]
    if method == "etd":
        S[n_x + n_z :] = eta0
        rec0 = np.asarray(fns["zih_records0"](S, 0.0, IDX, P, cst_c))
    cap = max(1, math.ceil(_MAX_FINE_EPS * eps / T))
    if n_fine > n_coarse:
        n_fine_int = min(steps, _homogeneous_decay(E, eps, T, eta0, sc_etd, _FINE_TOL, cap))
    else:
        n_fine_int = 0
    if tau0 is None:
        m0 = _homogeneous_decay(E, eps, T, eta0, sc_etd, eps, max(cap, steps))
        tau0_v = m0 * T
    else:
        tau0_v = float(tau0)
    sigma_v = None if sigma is None else float(sigma)

    # ---- main loop -------------------------------------------------------------------
    chi = np.zeros((1, NR))
    beta = np.full((1, R), beta0)
    dead = np.zeros((1, R))
    acc = [_RunAccumulator(N, r, n_x, n_z, K, tau0_v, decimate, rec_names, steps) for _ in range(R)]
    for ridx in range(R):
        sl = slice(ridx * N, (ridx + 1) * N)
        acc[ridx].add_initial(rec0[:, sl], S[:, sl], o, beta0)
    succ_f = success.astype(float)
    counters = {
        "compiled_calls": 0,
        "refined_intervals": 0,
        "max_substeps": n_coarse,
        "split_pieces": 0,
        "stiffness_unresolved_pieces": 0,
        "refinement_budget_exhausted": 0,
    }

    def absorb(k_start, n_valid, n_chunk, S_all, chi_all, beta_all, dead_all, rec_all):
        """Hand n_valid accepted intervals to the accumulators; return the final state."""
        S_all = S_all.reshape(n_s, n_chunk, R, N)
        chi_all = chi_all.reshape(n_chunk, R, N)
        beta_all = beta_all.reshape(n_chunk, R)
        dead_all = dead_all.reshape(n_chunk, R)
        rec_all = rec_all.reshape(n_rec, n_chunk, R, N)
        for ridx in range(R):
            if dead[0, ridx] > 0:
                continue
            acc[ridx].add_chunk(
                k_start,
                n_valid,
                T,
                S_all[:, :n_valid, ridx],
                chi_all[:n_valid, ridx],
                beta_all[:n_valid, ridx],
                dead_all[:n_valid, ridx],
                rec_all[:, :n_valid, ridx],
                success[ridx],
                o,
            )
        last = n_valid - 1
        return (
            S_all[:, last].reshape(n_s, NR),
            chi_all[last].reshape(1, NR),
            beta_all[last].reshape(1, R),
            dead_all[last].reshape(1, R),
        )

    h_min_switch = max(_SWITCH_RES * eps, T * 2.0**-40)
    h_min_stiff = T / _MAX_SUBSTEPS

    def advance(X, t0, n_tot, v, alive, sat, budget):
        """One piece of _PIECE substeps of h = T / n_tot from t0; split into _SPLIT
        pieces (recursively) while it is too stiff or a saturation switched inside, as
        long as the interval's budget of compiled calls lasts."""
        h = T / n_tot
        Xn, sat_q, st_q, sw_q = fns["zih_piece"](X, t0, v, P, IDX, constants(n_tot))
        counters["compiled_calls"] += 1
        budget[0] -= 1
        st_q = np.asarray(st_q).ravel()[alive]
        sw_q = np.asarray(sw_q).ravel()[alive]
        stiff_bad = bool(np.any(~(st_q <= _STIFF_MAX)))
        switch_bad = bool(np.any(sw_q > 0))
        want = (stiff_bad and h > h_min_stiff) or (switch_bad and h > h_min_switch)
        if want and budget[0] >= _SPLIT:
            counters["split_pieces"] += 1
            H = _PIECE * h
            for j in range(_SPLIT):
                X, sat = advance(X, t0 + j * (H / _SPLIT), n_tot * _SPLIT, v, alive, sat, budget)
            return X, sat
        if want:
            counters["refinement_budget_exhausted"] += 1
        if stiff_bad:
            counters["stiffness_unresolved_pieces"] += 1
        counters["max_substeps"] = max(counters["max_substeps"], n_tot)
        return np.asarray(Xn), np.maximum(sat, np.asarray(sat_q))

    def refined_interval(kk: int, n_total: int):
        """Interval kk in pieces of at least n_total substeps per T, refined adaptively."""
        chiM = chi.reshape(R, N)
        lchi = (chiM @ L.T).reshape(1, NR)
        sk = np.repeat(success[:, kk], N)[None, :]
        v = np.where(sk, -c * lchi, 0.0)
        alive = dead[0] == 0
        m_p = max(1, math.ceil(int(n_total) / _PIECE))
        n_tot = m_p * _PIECE
        X = S
        sat = np.zeros((n, NR))
        budget = [_CALL_BUDGET * NR * n + 2 * m_p]
        for q in range(m_p):
            X, sat = advance(X, kk * T + q * (T / m_p), n_tot, v, alive, sat, budget)
        out = fns["zih_update"](
            S,
            X,
            sat,
            chi,
            beta,
            dead,
            (kk + 1) * T,
            succ_f[:, kk + 1][None, :],
            v,
            P,
            IDX,
            constants(n_tot),
            glob,
        )
        counters["compiled_calls"] += 1
        return [np.asarray(a) for a in out]

    kk = 0
    t_loop = time.perf_counter()
    while kk < steps and not np.all(dead > 0):
        if kk < n_fine_int:
            outs = refined_interval(kk, n_fine)
            counters["refined_intervals"] += 1
            S, chi, beta, dead = absorb(kk, 1, 1, *outs)
            kk += 1
            continue
        n_valid = min(chunk, steps - kk)
        TK = ((kk + np.arange(chunk)) * T)[None, :]
        SK = np.zeros((R, chunk))
        SK1 = np.zeros((R, chunk))
        SK[:, :n_valid] = succ_f[:, kk : kk + n_valid]
        SK1[:, :n_valid] = succ_f[:, kk + 1 : kk + 1 + n_valid]
        out = fns["zih_chunk"](
            S,
            chi,
            beta,
            dead,
            TK,
            SK.T.reshape(1, -1),
            SK1.T.reshape(1, -1),
            P,
            IDX,
            L,
            cst_c,
            glob,
        )
        counters["compiled_calls"] += 1
        S_all, chi_all, beta_all, dead_all, rec_all, stiff_all, sw_all = (
            np.asarray(a) for a in out
        )
        # the first interval (of a run alive before it) whose explicit stages were too
        # stiff (a non-finite estimate means they blew up) or in which a saturation of
        # rho_bar switched: it is redone with adaptive pieces
        stiff_all = stiff_all.reshape(chunk, R)[:n_valid]
        sw_all = sw_all.reshape(chunk, R)[:n_valid]
        dead_before = np.vstack([dead, dead_all.reshape(chunk, R)[: n_valid - 1]]) > 0
        flagged = (~(stiff_all <= _STIFF_MAX) | (sw_all > 0)) & ~dead_before
        rows = np.flatnonzero(flagged.any(axis=1))
        j = int(rows[0]) if rows.size else n_valid
        if j > 0:
            S, chi, beta, dead = absorb(kk, j, chunk, S_all, chi_all, beta_all, dead_all, rec_all)
            kk += j
        if j < n_valid:
            worst = float(stiff_all[j][flagged[j]].max())
            worst = worst if math.isfinite(worst) else 16 * _STIFF_TARGET
            outs = refined_interval(kk, max(n_coarse, math.ceil(n_coarse * worst / _STIFF_TARGET)))
            counters["refined_intervals"] += 1
            S, chi, beta, dead = absorb(kk, 1, 1, *outs)
            kk += 1
    loop_seconds = time.perf_counter() - t_loop

    metadata = {
        "backend": comp["backend"],
        "backend_reason": comp.get("reason"),
        "compiler": comp.get("compiler"),
        "cache_path": comp.get("cache_path"),
        "cache_hit": comp.get("cache_hit"),
        "process_cache_hit": process_hit,
        "compile_seconds": comp.get("compile_seconds"),
        "build_seconds": build_seconds,
        "loop_seconds": loop_seconds,
        "total_seconds": time.perf_counter() - t_start,
        **counters,
        "stiffness_threshold": _STIFF_MAX,
        "method": method,
        "scheme": (
            "ETDRK4 (Cox-Matthews) on [x; z; eta], eta = scaled ESO error; plant rows RK4"
            if method == "etd"
            else "classical RK4 on [x; z; xi], xi_j = eps^(j-1) rho_hat_j"
        ),
        "substeps_fine": n_fine,
        "substeps_coarse": n_coarse,
        "fine_intervals": n_fine_int,
        "piece_substeps": _PIECE,
        "chunk": chunk,
        "runs": R,
        "casadi_version": ca.__version__,
        "model_fingerprint": model.fingerprint(),
        "model_name": model.name,
    }
    params = {
        "T": T,
        "c": c,
        "gamma1": gamma1,
        "beta0": beta0,
        "K": K,
        "eps": eps,
        "k": kv.tolist(),
        "l": lv.tolist(),
        "M": Mv.tolist(),
        "N": N,
        "r": r,
        "n_z": n_z,
        "steps": steps,
        "divergence_threshold": thr,
        "tau0": tau0_v,
        "sigma": sigma_v,
        "decimate": decimate,
        "laplacian": L.tolist(),
    }
    return tuple(
        acc[ridx].finish(success[ridx], params, dict(metadata, run=ridx), T) for ridx in range(R)
    )


class _RecOffsets:
    """Row offsets of the record matrix ``vertcat(rho, rho_hat, e, h, h_bar, arg, sat)``."""

    def __init__(self, r: int):
        n = r + 1
        self.rho = slice(0, r)
        self.rho_hat = slice(r, r + n)
        self.e = slice(r + n, r + 2 * n)
        self.h = r + 2 * n
        self.h_bar = r + 2 * n + 1
        self.arg = r + 2 * n + 2
        self.sat = slice(r + 2 * n + 3, r + 3 * n + 3)


class _RunAccumulator:
    """Collects decimated records and full-resolution statistics of one run."""

    def __init__(self, N, r, n_x, n_z, K, tau0, decimate, rec_names, steps):
        self.N, self.r, self.n_x, self.n_z, self.K = N, r, n_x, n_z, K
        self.tau0, self.decimate, self.rec_names = tau0, decimate, rec_names
        self.names = ["k", "t", "y", "beta", "dos", *sorted(rec_names)]
        self.capacity = steps // decimate + 2  # kept instants + the last one
        self.cols: dict[str, np.ndarray] = {}
        self.n_kept = 0
        self.last: dict[str, Any] | None = None
        self.last_k = 0
        self.kept_last = True
        self.death_k: int | None = None
        n = r + 1
        self.q_max = 0.0
        self.q_sat = 0
        self.q_sat_all = 0
        self.q_max_all = 0.0
        self.eso_sat_count = 0
        self.eso_sat_count_by_j = np.zeros(n, dtype=int)
        self.eso_err_max = np.zeros(n)
        self.eso_err_max_all = np.zeros(n)

    def _rows(self, ks, T, S, chi, beta, rec, success, o):
        """Dict of arrays, first axis = instants, from chunk slices (agents last)."""
        n_x, n_z = self.n_x, self.n_z
        d = {"k": ks, "t": ks * T, "y": S[0], "beta": beta, "dos": ~success[ks]}
        # S: (n_s, n, N); rec: (n_rec, n, N)
        d["x"] = np.moveaxis(S[:n_x], 0, -1)
        d["z"] = np.moveaxis(S[n_x : n_x + n_z], 0, -1)
        d["rho"] = np.moveaxis(rec[o.rho], 0, -1)
        d["rho_hat"] = np.moveaxis(rec[o.rho_hat], 0, -1)
        d["eso_error"] = np.moveaxis(rec[o.e], 0, -1)
        d["h"] = rec[o.h]
        d["h_bar"] = rec[o.h_bar]
        d["chi"] = chi
        d["q_arg"] = rec[o.arg]
        d["eso_saturated"] = np.moveaxis(rec[o.sat], 0, -1) > 0.5
        return d

    def _keep(self, d, mask):
        """Copy the masked instants into the preallocated record arrays."""
        m = int(np.count_nonzero(mask))
        a, b = self.n_kept, self.n_kept + m
        for nm in self.names:
            src = np.asarray(d[nm])[mask]
            if nm not in self.cols:
                self.cols[nm] = np.empty((self.capacity, *src.shape[1:]), dtype=src.dtype)
            self.cols[nm][a:b] = src
        self.n_kept = b

    def add_initial(self, rec0, S0, o, beta0):
        S = S0[:, None, :]
        rec = rec0[:, None, :]
        d = self._rows(
            np.array([0]),
            0.0,
            S,
            np.zeros((1, self.N)),
            np.array([beta0]),
            rec,
            np.array([True]),
            o,
        )
        d["t"] = np.array([0.0])
        self._keep(d, np.array([True]))
        self.last = {kk: v[-1:] for kk, v in d.items()}
        self.last_k = 0
        self.kept_last = True

    def add_chunk(self, k0, n_valid, T, S, chi, beta, dead, rec, success, o):
        ks = k0 + 1 + np.arange(n_valid)
        died = np.flatnonzero(dead > 0)
        if died.size:
            j = int(died[0])
            self.death_k = int(ks[j])
            n_ok = j  # instants before the death step are valid
        else:
            n_ok = n_valid
        if n_ok == 0:
            return
        ks = ks[:n_ok]
        S, chi, beta, rec = S[:, :n_ok], chi[:n_ok], beta[:n_ok], rec[:, :n_ok]
        # statistics at full resolution
        arg = rec[o.arg]  # (n, N)
        succ = success[ks]
        a_abs = np.abs(arg)
        if succ.any():
            self.q_max = max(self.q_max, float(a_abs[succ].max()))
            self.q_sat += int(np.count_nonzero(a_abs[succ] > self.K + 0.5))
        self.q_max_all = max(self.q_max_all, float(a_abs.max()))
        self.q_sat_all += int(np.count_nonzero(a_abs > self.K + 0.5))
        after = ks * T >= self.tau0 - 1e-12
        e_abs = np.abs(rec[o.e])  # (n_j, n, N)
        self.eso_err_max_all = np.maximum(self.eso_err_max_all, e_abs.max(axis=(1, 2)))
        if after.any():
            sat = rec[o.sat][:, after] > 0.5
            self.eso_sat_count_by_j += sat.sum(axis=(1, 2))
            self.eso_sat_count = int(self.eso_sat_count_by_j.sum())
            self.eso_err_max = np.maximum(self.eso_err_max, e_abs[:, after].max(axis=(1, 2)))
        d = self._rows(ks, T, S, chi, beta, rec, success, o)
        mask = ks % self.decimate == 0
        if mask.any():
            self._keep(d, mask)
        self.last = {kk: v[-1:] for kk, v in d.items()}
        self.last_k = int(ks[-1])
        self.kept_last = bool(mask[-1])

    def finish(self, success, params, metadata, T):
        if not self.kept_last and self.last is not None:
            self._keep(self.last, np.ones(1, bool))
        arrays = {nm: v[: self.n_kept] for nm, v in self.cols.items()}
        status = "ok" if self.death_k is None else "diverged"
        diverged_at = None if self.death_k is None else float(self.death_k * T)
        stats = {
            "quantizer_saturations": self.q_sat,
            "quantizer_saturations_all_attempts": self.q_sat_all,
            "max_quantizer_argument": self.q_max,
            "max_quantizer_argument_all_attempts": self.q_max_all,
            "eso_saturation_count_after_transient": self.eso_sat_count,
            "eso_saturation_count_after_transient_by_state": self.eso_sat_count_by_j.tolist(),
            "eso_error_after_transient_by_state": self.eso_err_max.tolist(),
            "eso_error_max_by_state": self.eso_err_max_all.tolist(),
            "last_valid_step": self.last_k,
            "final": {
                kk: np.asarray(v[0]).tolist()
                for kk, v in self.last.items()
                if kk in ("y", "x", "z", "rho", "rho_hat", "chi", "h", "h_bar")
            },
        }
        return NonlinearSimulationResult.from_arrays(
            arrays=arrays,
            success=np.asarray(success, dtype=bool),
            stats=stats,
            params=params,
            status=status,
            diverged_at=diverged_at,
            metadata=metadata,
        )
