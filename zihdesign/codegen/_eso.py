"""The extended state observer (10) of a strict-feedback agent, discretized for the C agent.

The ESO runs in the simulator's scaled coordinates ``xi_j = eps^(j-1) rho_hat_j``
(``zihdesign/sim/_nl_build.py``, ``method="direct"``)::

    xi' = (E xi + l y) / eps + eps^(r-1) e_r u,     E = companion matrix of -l  (34)

which is well conditioned whatever eps (the unscaled gains ``l_j / eps^j`` are not). A
sampled controller holds ``y`` and ``u`` over one ESO step ``dt``; for that input the
step is exact::

    xi(t + dt) = Phi xi(t) + Gamma_y y + Gamma_u u,   [Phi Gamma] = expm([[A, B], [0, 0]] dt)

(one block-matrix exponential, scipy's ``expm``). ``dt = T / steps`` with ``steps`` the
ESO steps per sampling interval: at least ``T / eps`` (the observer's time scale).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg as sla

from zihdesign.errors import SpecError
from zihdesign.gains import eso_matrix
from zihdesign.sim._options import NONLINEAR_DIVERGENCE_THRESHOLD

__all__ = ["ESO_STEPS_PER_EPS", "eso_inputs"]

#: ESO steps per eps of time: dt <= eps / this (the ESO's fastest time constant is ~eps).
ESO_STEPS_PER_EPS = 1.0


def eso_inputs(
    *,
    eps: float,
    l: Sequence[float],  # noqa: E741
    M: Sequence[float],
    T: float,
    steps: int | None = None,
) -> dict[str, Any]:
    """The ESO numbers of the C controller: saturation M, scalings, the exact ZOH step.

    Parameters
    ----------
    eps : float
        The ESO's eps (> 0).
    l : sequence of float
        ``l_1..l_{r+1}`` (10).
    M : sequence of float
        Saturation bounds of ``rho_hat_1..rho_hat_r`` and of the estimate of F.
    T : float
        Sampling period.
    steps : int, optional
        ESO steps per sampling interval (default ``ceil(T / eps)``).

    Returns
    -------
    dict
        ``r, eps, l, M, steps, dt, Phi, Gamma_y, Gamma_u, sc, sqrt_eps`` and
        ``threshold`` (the simulator's divergence guard on ``|chi|``).
    """
    eps = float(eps)
    if not (math.isfinite(eps) and eps > 0):
        raise SpecError(f"must be a finite number > 0, got {eps!r}", field="export.eso.eps")
    lv = np.asarray(l, dtype=float)
    Mv = np.asarray(M, dtype=float)
    n = lv.shape[0]
    if n < 2 or Mv.shape != (n,) or not np.all(np.isfinite(Mv)) or np.any(Mv <= 0):
        raise SpecError(f"needs r + 1 = {n} finite bounds > 0, got {list(Mv)}",
                        field="export.eso.M")
    r = n - 1
    if steps is None:
        steps = max(1, math.ceil(T * ESO_STEPS_PER_EPS / eps))
    if steps < 1 or steps > 10**7:
        raise SpecError(f"must be in 1..10^7 ESO steps per sampling interval, got {steps}",
                        field="export.eso.steps")
    dt = T / steps
    E = np.asarray(eso_matrix(lv), dtype=float)  # (34): companion of -l
    A = E / eps
    B = np.zeros((n, 2))
    B[:, 0] = lv / eps
    B[r - 1, 1] = eps ** (r - 1)
    Z = np.zeros((n + 2, n + 2))
    Z[:n, :n] = A * dt
    Z[:n, n:] = B * dt
    X = sla.expm(Z)
    return {
        "r": r,
        "eps": eps,
        "l": tuple(float(v) for v in lv),
        "M": tuple(float(v) for v in Mv),
        "steps": int(steps),
        "dt": dt,
        "Phi": tuple(float(v) for v in X[:n, :n].ravel()),
        "Gamma_y": tuple(float(v) for v in X[:n, n]),
        "Gamma_u": tuple(float(v) for v in X[:n, n + 1]),
        # rho_hat_j = sc_j xi_j, sc = eps^-(j-1) as the simulator writes it
        "sc": tuple(float(v) for v in eps ** (-np.arange(n, dtype=float))),
        "sqrt_eps": math.sqrt(eps),  # as the simulator computes the floor of (40)
        "threshold": float(NONLINEAR_DIVERGENCE_THRESHOLD),
    }
