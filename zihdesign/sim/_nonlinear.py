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

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from zihdesign._core.warnings import warn
from zihdesign.errors import SimulationError
from zihdesign.gains import eso_matrix
from zihdesign.gains._common import companion
from zihdesign.graph import validate_laplacian
from zihdesign.parameters import ProtocolParameters
from zihdesign.sim._nl_engine import nonlinear_engine
from zihdesign.sim._nl_model import NonlinearModel
from zihdesign.sim._nonlinear_result import NonlinearSimulationResult
from zihdesign.sim._options import (
    NONLINEAR_CHUNK,
    NONLINEAR_DIVERGENCE_THRESHOLD,
    NonlinearSimOptions,
)

__all__ = [
    "NonlinearModel",
    "NonlinearSimulationResult",
    "simulate_zih_nonlinear",
    "simulate_zih_nonlinear_batch",
]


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
    divergence_threshold: float = NONLINEAR_DIVERGENCE_THRESHOLD,
    tau0: float | None = None,
    sigma: float | None = None,
    backend: str = "auto",
    cache_dir: Any = None,
    chunk: int = NONLINEAR_CHUNK,
    one_minus_gamma1: float | None = None,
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
    one_minus_gamma1 : float, optional
        ``1 - gamma1`` given separately, to keep the zooming rate exact when it is below
        double resolution near 1 (``gamma1`` must then agree with ``1 - one_minus_gamma1``
        to 4 ulps).

    Returns
    -------
    NonlinearSimulationResult

    Notes
    -----
    The loose keyword arguments are gathered into a :class:`~zihdesign.sim.NonlinearSimOptions`
    and a :class:`~zihdesign.ProtocolParameters` and handed to the engine
    :func:`zihdesign.sim._nl_engine.nonlinear_engine`.

    The scaling function is evaluated in the closed form
    ``beta(k) = max(beta0 exp(n(k) log1p(-(1 - gamma1))), sqrt(eps))``
    (:mod:`zihdesign.protocol`), not as the running product ``beta <- gamma1 beta`` of
    versions <= 0.1: the product rounds once per zoom, so after ``n`` zooms it is off by
    up to ``n 2^-53`` relative (1.1e-12 after 10^4 successful attempts), and with
    ``1 - gamma1`` below double resolution (``gamma1 = 1 - 1e-17`` is 1.0) it does not zoom
    at all. The closed form is within a few ulps of the exact value. Measured on the
    Section V-A example (N = 5, 800 attempts, 80 % successful, beta reaching its floor):
    ``beta`` moved by at most 4 ulps (9.4e-16 relative), ``chi`` by 2.1e-15 relative and
    the outputs ``y`` by 1e-13 absolute; a quantizer code can change only if an argument
    lies that close to a half-integer. The quantizer's CasADi form now also adds the
    largest double below 1/2 instead of 1/2 (:mod:`zihdesign.protocol._quantizer`), which
    changes the code of exactly one input per sign (0.49999999999999994).
    """
    options = NonlinearSimOptions(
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
        one_minus_gamma1=one_minus_gamma1,
        options=options,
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
    divergence_threshold: float = NONLINEAR_DIVERGENCE_THRESHOLD,
    tau0: float | None = None,
    sigma: float | None = None,
    backend: str = "auto",
    cache_dir: Any = None,
    chunk: int = NONLINEAR_CHUNK,
    one_minus_gamma1: float | None = None,
) -> tuple[NonlinearSimulationResult, ...]:
    """Like :func:`simulate_zih_nonlinear` for a batch of R runs simulated together.

    ``x0`` has shape (R, N, r), ``z0`` (R, N, n_z) and ``success`` (R, steps + 1) or
    (steps + 1,) (shared).  Every run has the same design and model parameters.  Returns
    a tuple of R :class:`NonlinearSimulationResult`; a diverged run stops on its own.
    """
    options = NonlinearSimOptions(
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
        one_minus_gamma1=one_minus_gamma1,
        options=options,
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


def _vec(x: Any, n: int, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
    if arr.size != n:
        raise SimulationError(f"must have {n} entries, got {arr.size}", field=name)
    if not np.all(np.isfinite(arr)):
        raise SimulationError("must be finite", field=name)
    return arr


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
    one_minus_gamma1: float | None,
    options: NonlinearSimOptions,
) -> tuple:
    """Check the loose arguments of the entry points and call the engine."""
    if not isinstance(model, NonlinearModel):
        raise SimulationError("model must be a NonlinearModel", field="model")
    N, r, n_x, n_z = model.n_agents, model.r, model.n_x, model.n_z
    n = r + 1
    T, c, gamma1, beta0, eps = (float(v) for v in (T, c, gamma1, beta0, eps))
    for name, val in (("T", T), ("c", c), ("gamma1", gamma1), ("beta0", beta0), ("eps", eps)):
        if not (math.isfinite(val) and val > 0):
            raise SimulationError(f"must be a positive finite number, got {val}", field=name)
    if one_minus_gamma1 is None:
        omg = 1.0 - gamma1  # exact for gamma1 >= 1/2 (Sterbenz)
    else:
        omg = float(one_minus_gamma1)
        if not (math.isfinite(omg) and omg < 1) or abs((1.0 - omg) - gamma1) > 4 * 2.0**-52:
            raise SimulationError(
                f"must be finite, < 1 and agree with gamma1 = {gamma1!r}, got {omg!r}",
                field="one_minus_gamma1",
            )
    if omg <= 0:
        warn(f"gamma1 = {gamma1} >= 1: no zooming in")
    if int(K) != K or K < 1:
        raise SimulationError(f"must be an integer >= 1, got {K}", field="K")
    K = int(K)
    kv = _vec(k, r - 1, "k")
    lv = _vec(l, n, "l")
    Mv = np.atleast_1d(np.asarray(M, dtype=float)).ravel()
    if Mv.size != n or np.any(~(Mv > 0)):
        raise SimulationError(f"must have {n} positive entries", field="M")
    if np.max(np.linalg.eigvals(eso_matrix(lv)).real) >= 0:
        warn("the ESO matrix E of (34) is not Hurwitz")
    if r > 1 and np.max(np.linalg.eigvals(companion(kv)).real) >= 0:
        warn("the polynomial of Lemma 1 (k) is not Hurwitz: output consensus is not "
             "implied by consensus of h")
    lap = validate_laplacian(
        laplacian, field="laplacian", symmetry="warn", error=SimulationError
    )
    if lap.n != N:
        raise SimulationError(
            f"Laplacian must be {N}x{N} (N = rows of model.params), got {lap.n}x{lap.n}",
            field="laplacian",
        )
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
    params = ProtocolParameters(
        T=T,
        K=K,
        c=c,
        one_minus_gamma1=omg,
        beta0=beta0,
        C_h=0.0,  # not used by the engine (|h_i(0)| is only known once rho is evaluated)
        k=tuple(kv.tolist()),
    )
    return nonlinear_engine(
        model, lap, params, success, x0, z0, eps=eps, l=lv, M=Mv, options=options
    )
