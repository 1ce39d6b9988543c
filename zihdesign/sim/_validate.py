"""Input validation shared by the linear engines (zooming-in-and-holding and baseline).

Every check raises :class:`~zihdesign.errors.SimulationError` whose ``field`` names the
argument (``simulate.x0`` ...). The Laplacian is checked by
:func:`zihdesign.graph.validate_laplacian`, the quantization parameter by the quantizer.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from zihdesign.errors import SimulationError
from zihdesign.graph import LaplacianMatrix, validate_laplacian
from zihdesign.protocol import log_zoom_rate

#: Refuse to allocate recorded trajectories larger than this; use "summary" or decimate.
MAX_RECORD_BYTES = 4 * 2**30


def _f(name: str) -> str:
    return f"simulate.{name}"


def _scalar(
    value: Any, name: str, *, low: float = 0.0, high: float = np.inf, closed_high: bool = False
) -> float:
    """A finite real in ``(low, high)`` (or ``(low, high]``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SimulationError(f"expected a real number, got {value!r}", field=_f(name))
    v = float(value)
    ok_high = v <= high if closed_high else v < high
    if not np.isfinite(v) or not v > low or not ok_high:
        bracket = "]" if closed_high else ")"
        raise SimulationError(
            f"must be a finite number in ({low:g}, {high:g}{bracket}, got {value!r}",
            field=_f(name),
        )
    return v


def _real_array(value: Any, name: str) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise SimulationError(f"expected an array of real numbers, got {value!r}", field=_f(name))
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        msg = f"expected an array of real numbers ({exc})"
        raise SimulationError(msg, field=_f(name)) from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise SimulationError(
            f"expected an array of real numbers, got dtype {arr.dtype}", field=_f(name)
        )
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise SimulationError("contains nan or inf", field=_f(name))
    return arr


def _vector(value: Any, name: str, length: int | None = None) -> np.ndarray:
    arr = _real_array(value, name)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)  # accept row/column vectors such as K_c = [[...]]
    if arr.ndim != 1 or (length is not None and arr.shape[0] != length):
        want = f"({length},)" if length is not None else "(r,)"
        raise SimulationError(f"must have shape {want}, got {arr.shape}", field=_f(name))
    return arr


def _square(value: Any, name: str, n: int) -> np.ndarray:
    arr = _real_array(value, name)
    if arr.shape != (n, n):
        raise SimulationError(f"must have shape ({n}, {n}), got {arr.shape}", field=_f(name))
    return arr


def _laplacian(value: Any) -> LaplacianMatrix:
    """Validate a graph Laplacian L = D - A (dense, scipy.sparse, or an object with
    a ``laplacian`` attribute such as :class:`zihdesign.graph.Graph`)."""
    return validate_laplacian(value, field=_f("laplacian"), error=SimulationError)


def _success(value: Any) -> tuple[np.ndarray, bool]:
    """DoS pattern -> ``(runs, steps+1)`` bool and whether it was given as a batch."""
    name = "success"
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise SimulationError(f"expected a bool array ({exc})", field=_f(name)) from None
    if arr.dtype != np.bool_:
        if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
            raise SimulationError(
                f"expected a bool array (True = attempt succeeded), got dtype {arr.dtype}",
                field=_f(name),
            )
        arr = arr.astype(bool)
    if arr.ndim not in (1, 2):
        raise SimulationError(
            f"must have shape (steps+1,) or (runs, steps+1), got {arr.shape}", field=_f(name)
        )
    batched = arr.ndim == 2
    arr = np.atleast_2d(arr)
    if arr.shape[1] < 2 or arr.shape[0] < 1:
        raise SimulationError(
            f"needs attempts k = 0..steps with steps >= 1, got shape {arr.shape}", field=_f(name)
        )
    if not np.all(arr[:, 0]):
        raise SimulationError(
            "attempt 0 is the initial instant v_0 = 0 (chi(0) = hhat(0) = 0) and must be True",
            field=_f(name),
        )
    return arr, batched


def _states(value: Any, name: str, n: int, r: int) -> tuple[np.ndarray, bool]:
    arr = _real_array(value, name)
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (n, r):
        raise SimulationError(
            f"must have shape (runs, N, r) = (runs, {n}, {r}) or (N, r) = ({n}, {r}), "
            f"got {arr.shape}",
            field=_f(name),
        )
    batched = arr.ndim == 3
    arr = arr.reshape((-1, n, r))
    if arr.shape[0] < 1:
        raise SimulationError("needs at least one run", field=_f(name))
    return arr, batched


def _broadcast_runs(
    success: np.ndarray, x0: np.ndarray, x0_name: str
) -> tuple[np.ndarray, np.ndarray]:
    rs, rx = success.shape[0], x0.shape[0]
    if rs != rx and 1 not in (rs, rx):
        raise SimulationError(
            f"has {rs} runs but {x0_name} has {rx}; give one of them a single run to broadcast",
            field=_f("success"),
        )
    runs = max(rs, rx)
    s = np.ascontiguousarray(np.broadcast_to(success, (runs, success.shape[1])))
    x = np.ascontiguousarray(np.broadcast_to(x0, (runs, *x0.shape[1:])))
    return s, x


def _record_steps(record: str | int, steps: int) -> np.ndarray | None:
    """The recorded attempts for a :class:`~zihdesign.sim.SimOptions` ``record`` (validated)."""
    if record == "summary":
        return None
    every = 1 if record == "full" else int(record)
    # The last attempt is always recorded so that plots end where the run ends.
    return np.unique(np.r_[np.arange(0, steps + 1, every), steps]).astype(np.int64)


def _check_record_size(n_rec: int, runs: int, n: int, per_agent_bytes: int) -> None:
    need = n_rec * runs * n * per_agent_bytes
    if need > MAX_RECORD_BYTES:
        raise SimulationError(
            f"recording {n_rec} instants of {runs} run(s) x {n} agents needs "
            f"{need / 2**30:.1f} GiB; use record='summary' or a decimation (an int)",
            field=_f("record"),
        )


def _log_gamma1(gamma1: Any, one_minus_gamma1: Any) -> tuple[float, float, float | None]:
    """``(gamma1, log gamma1, 1 - gamma1)`` with ``log`` accurate near ``gamma1 = 1``.

    For ``gamma1 = 1 - 1e-20`` the double ``gamma1`` is exactly 1.0; the scaling
    function is then computed as ``beta0 * exp(n * log1p(-(1 - gamma1)))`` from the
    count ``n`` of successful attempts, which keeps the rate to full relative accuracy
    and avoids the ``n eps`` drift of a repeated product.
    """
    g1 = _scalar(gamma1, "gamma1", low=0.0, high=1.0, closed_high=True)
    if one_minus_gamma1 is None:
        return g1, log_zoom_rate(gamma1=g1), None
    omg = _scalar(one_minus_gamma1, "one_minus_gamma1", low=0.0, high=1.0)
    if abs((1.0 - omg) - g1) > 4 * np.finfo(float).eps:
        raise SimulationError(
            f"1 - one_minus_gamma1 = {1.0 - omg!r} disagrees with gamma1 = {g1!r}",
            field=_f("one_minus_gamma1"),
        )
    return g1, log_zoom_rate(omg), omg
