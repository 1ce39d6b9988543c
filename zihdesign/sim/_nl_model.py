"""The agent model of the nonlinear simulator: (1) with its normal form (32) as CasADi Functions."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from zihdesign.errors import SimulationError

__all__ = ["NonlinearModel"]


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
        # the points drawn in the order of a point-by-point loop, valued in one mapped call
        cols: list[list[np.ndarray]] = [[], [], [], [], []]
        for m in range(n_points):
            pi = self.params[m % self.n_agents]
            for uu in (-1.3, 2.1):
                cols[0].append(rng.uniform(-scale, scale, r))
                cols[1].append(rng.uniform(-scale, scale, n_z))
                cols[2].append(rng.uniform(-scale, scale, n_w))
                cols[3].append(np.array([uu]))
                cols[4].append(np.asarray(pi, dtype=float).reshape(n_p))
        n = len(cols[0])
        args = [np.stack(c, axis=1).reshape(-1, n) for c in cols]
        vals = np.asarray(fun.map(n)(*args), dtype=float).reshape(-1, n)
        ok = np.all(np.isfinite(vals), axis=0)  # skip points outside the model's domain
        return float(np.max(vals[:, ok])) if ok.any() and vals.shape[0] else 0.0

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
        mapped = step.map(n)  # every row in one call per Newton iteration
        Pt = P.T.reshape(-1, n)
        X = flat.copy()
        r = self.r
        for _ in range(max_iter):
            val, jac = mapped(X.T, Pt)
            resid = np.asarray(val).reshape(r, n).T - flat
            # the mapped Jacobians are side by side: (r, r n), row m's block in columns m r..
            J = np.asarray(jac).reshape(r, n, r).transpose(1, 0, 2)
            dx = np.linalg.solve(J, resid[:, :, None])[:, :, 0]
            X -= dx
            worst = float(np.max(np.abs(dx)))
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
