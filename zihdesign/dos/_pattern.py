"""A realized DoS pattern: which transmission attempts t = kT succeeded.

Attempt ``k`` happens at ``t = kT`` and, for shading and for the De Persis–Tesi
figures, *covers* the cell ``[kT, (k+1)T)``. ``success[k]`` is True when ``k`` is in
H_v (the paper's set of successful transmissions); ``success[0]`` is always True
because the paper starts the encoders from a successful exchange (v0 = 0).
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zihdesign.dos._validate import check_T, integer
from zihdesign.errors import DosError

__all__ = [
    "DosPattern",
    "batch_summary",
    "failure_runs",
    "failure_spans",
    "longest_failure_run",
    "shade_attacks",
]


def _as_success(success: Any, field_name: str) -> np.ndarray:
    arr = np.asarray(success)
    if arr.ndim != 1:
        raise DosError(
            f"success must be a 1-D array of booleans, got shape {arr.shape}", field=field_name
        )
    if arr.size == 0:
        raise DosError("success needs at least one attempt (attempt 0)", field=field_name)
    if arr.dtype != np.bool_:
        if not (np.issubdtype(arr.dtype, np.integer) and np.isin(arr, (0, 1)).all()):
            raise DosError(
                f"success must hold booleans (or 0/1), got dtype {arr.dtype}", field=field_name
            )
        arr = arr.astype(bool)
    if not arr[0]:
        raise DosError(
            "attempt 0 must succeed: the paper starts from a successful exchange (v0 = 0), "
            "so DoS can only hit attempts k >= 1",
            field=field_name,
        )
    out = arr.copy()
    out.flags.writeable = False
    return out


def failure_runs(success: Any) -> tuple[np.ndarray, np.ndarray]:
    """Start attempts and lengths of the maximal runs of failed attempts of one run.

    This is the one place that finds runs of failures: the DoS statistics, the
    simulators' ``max_consecutive_losses``, every figure's DoS shading and the report use
    it (or :func:`longest_failure_run` for a batch), so they cannot disagree.

    Parameters
    ----------
    success : array_like of bool, shape (n_attempts,)
        ``success[k]`` is True when attempt k got through.

    Returns
    -------
    starts, lengths : ndarray of int
        Run j covers attempts ``starts[j] .. starts[j] + lengths[j] - 1``.
    """
    s = np.asarray(success, dtype=bool).reshape(-1)
    failed = np.concatenate(([False], ~s, [False])).astype(np.int8)
    edges = np.diff(failed)
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return starts, ends - starts



def failure_spans(
    success: Any, T: float = 1.0, *, last: int | None = None
) -> list[tuple[float, float]]:
    """``(start, width)`` of each run of failed attempts, in units of ``T``.

    A failed attempt k covers ``[kT, (k+1)T)``: the step over which its missing consensus
    term holds ``h`` (so a run ``k_s..k_e-1`` spans ``[k_s T, k_e T)``). With ``last``,
    spans are cut at attempt ``last`` (a simulation that stopped there).
    """
    starts, lengths = failure_runs(success)
    ends = starts + lengths
    if last is not None:
        ends = np.minimum(ends, last)
    keep = ends > starts
    return [
        (float(a) * T, float(b - a) * T) for a, b in zip(starts[keep], ends[keep], strict=True)
    ]


def longest_failure_run(success: Any, *, chunk: int = 256, compiled: bool = False) -> np.ndarray:
    """Longest run of failed attempts per row of a ``(runs, n_attempts)`` bool array.

    ``compiled=True`` counts in one compiled pass (numba must import; the engines pass
    it when they run their compiled kernels); the result is the same.
    """
    arr = np.atleast_2d(np.asarray(success, dtype=bool))
    runs, length = arr.shape
    out = np.zeros(runs, dtype=np.int64)
    if length == 0:
        return out
    if compiled:
        from zihdesign.dos._compiled import longest_failure_runs  # deferred: loads numba

        return longest_failure_runs(arr)
    idx = np.arange(length, dtype=np.int64)
    # Chunks over runs keep the int64 temporaries small for big Monte-Carlo batches.
    for lo in range(0, runs, chunk):
        s = arr[lo : lo + chunk]
        last_ok = np.maximum.accumulate(np.where(s, idx, -1), axis=1)
        out[lo : lo + chunk] = (idx - last_ok).max(axis=1)
    return out


def _run_position(success: np.ndarray) -> np.ndarray:
    """For each attempt, how many attempts it is into the current run of failures (0 if ok).

    Works along the last axis, so a whole batch is handled at once; relies on column 0
    being a success.
    """
    n = success.shape[-1]
    dtype = np.int32 if n < 2**31 - 1 else np.int64
    idx = np.arange(n, dtype=dtype)
    last_ok = np.maximum.accumulate(np.where(success, idx, dtype(0)), axis=-1)
    return idx - last_ok


def batch_summary(success: np.ndarray) -> dict[str, np.ndarray]:
    """Per-run figures of a batch from ``sample_batch``, computed without Python loops.

    Parameters
    ----------
    success : ndarray of bool, shape (runs, n_attempts)
        Column 0 must be all True.

    Returns
    -------
    dict
        ``failed_fraction`` (float, shape (runs,)), ``max_consecutive_losses`` and
        ``successful_transmissions`` (int, shape (runs,)).
    """
    arr = np.asarray(success)
    if arr.ndim != 2 or arr.dtype != np.bool_ or arr.shape[1] == 0:
        raise DosError(
            f"a batch is a 2-D boolean array (runs, n_attempts), got {arr.dtype} {arr.shape}",
            field="dos.batch",
        )
    if not arr[:, 0].all():
        raise DosError("attempt 0 must succeed in every run (v0 = 0)", field="dos.batch")
    ok = arr.sum(axis=1)
    longest = longest_failure_run(arr)
    return {
        "failed_fraction": 1.0 - ok / arr.shape[1],
        "max_consecutive_losses": longest,
        "successful_transmissions": ok.astype(np.int64),
    }


@dataclass(frozen=True, eq=False, repr=False)
class DosPattern:
    """Which transmission attempts ``t = kT`` got through a DoS attack.

    Parameters
    ----------
    success : ndarray of bool, shape (n_attempts,)
        ``success[k]`` is True when attempt ``k`` succeeded (``k`` in H_v). Stored as a
        read-only copy. ``success[0]`` must be True (v0 = 0).
    T : float
        Sampling period in seconds.
    model : str
        Name of the model that produced the pattern (``"instants"``, ``"sustained"``, ...).
    params : dict
        The model's parameters, JSON-ready (a copy is stored).

    Notes
    -----
    A run of failures still open at the end of the horizon counts towards
    :attr:`max_consecutive_losses`: it is a lower bound on that run's true length, and
    counting it keeps the figure conservative for Assumption A4.
    """

    success: np.ndarray
    T: float
    model: str = "custom"
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "success", _as_success(self.success, "dos.pattern.success"))
        object.__setattr__(self, "T", check_T(self.T))
        if not isinstance(self.model, str) or not self.model:
            raise DosError(f"model must be a non-empty string, got {self.model!r}",
                           field="dos.pattern.model")
        if not isinstance(self.params, dict):
            raise DosError(f"params must be a dict, got {type(self.params).__name__}",
                           field="dos.pattern.params")
        object.__setattr__(self, "params", copy.deepcopy(self.params))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_failed(
        cls,
        failed: Any,
        n_attempts: int,
        *,
        T: float,
        model: str = "custom",
        params: dict | None = None,
    ) -> DosPattern:
        """A pattern of ``n_attempts`` attempts where exactly the indices ``failed`` fail."""
        n = integer(n_attempts, "n_attempts", lo=1)
        raw = np.asarray(failed).ravel()
        if raw.size and not (
            np.issubdtype(raw.dtype, np.integer)
            or (np.issubdtype(raw.dtype, np.floating) and np.all(raw == np.round(raw)))
        ):
            raise DosError(f"failed attempts must be integers, got dtype {raw.dtype}",
                           field="dos.pattern.failed")
        idx = raw.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise DosError(
                f"failed attempts must lie in 0..{n - 1}, got {int(idx.min())}..{int(idx.max())}",
                field="dos.pattern.failed",
            )
        success = np.ones(n, dtype=bool)
        success[idx] = False
        return cls(success, T, model, dict(params or {}))

    # ----------------------------------------------------------------- figures
    @property
    def n_attempts(self) -> int:
        """Number of transmission attempts, k = 0 .. n_attempts - 1."""
        return int(self.success.size)

    def __len__(self) -> int:
        return self.n_attempts

    @property
    def horizon(self) -> float:
        """Time covered by the pattern, ``n_attempts * T`` seconds."""
        return self.n_attempts * self.T

    @property
    def successful_transmissions(self) -> int:
        """Number of successful attempts, ``|H_v|`` within the horizon."""
        return int(np.count_nonzero(self.success))

    @property
    def failed_fraction(self) -> float:
        """Failed attempts divided by all attempts (attempt 0 included in the count)."""
        return 1.0 - self.successful_transmissions / self.n_attempts

    @property
    def max_consecutive_losses(self) -> int:
        """Longest run of failed attempts (the bound of Assumption A4, in attempts)."""
        _, lengths = failure_runs(self.success)
        return int(lengths.max()) if lengths.size else 0

    @property
    def max_interval(self) -> float:
        """Longest ``v_{l+1} T - v_l T`` in seconds: ``(max_consecutive_losses + 1) T``."""
        return (self.max_consecutive_losses + 1) * self.T

    @property
    def n_attacks(self) -> int:
        """Number of maximal runs of failed attempts."""
        return int(failure_runs(self.success)[0].size)

    def failed_attempts(self) -> np.ndarray:
        """Indices k of the failed attempts, ascending."""
        return np.flatnonzero(~self.success)

    def successful_attempts(self) -> np.ndarray:
        """Indices v_0 = 0 < v_1 < ... of the successful attempts (the set H_v)."""
        return np.flatnonzero(self.success)

    def attempt_times(self) -> np.ndarray:
        """Attempt times ``kT`` in seconds."""
        return np.arange(self.n_attempts) * self.T

    def failure_runs(self) -> list[tuple[int, int]]:
        """Maximal runs of failed attempts as ``(first k, number of attempts)``."""
        starts, lengths = failure_runs(self.success)
        return [(int(s), int(n)) for s, n in zip(starts, lengths, strict=True)]

    def attack_intervals(self) -> list[tuple[float, float]]:
        """Runs of failed attempts as time intervals ``(t_start, t_end)`` in seconds.

        A run of attempts ``k_s .. k_e - 1`` gives ``[k_s T, k_e T)``, since each attempt
        covers ``[kT, (k+1)T)``.
        """
        starts, lengths = failure_runs(self.success)
        return [
            (float(s * self.T), float((s + n) * self.T))
            for s, n in zip(starts, lengths, strict=True)
        ]

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures: fraction failed, A4's bound, successes, attempts, attacks."""
        return {
            "model": self.model,
            "T": self.T,
            "n_attempts": self.n_attempts,
            "failed_fraction": self.failed_fraction,
            "successful_transmissions": self.successful_transmissions,
            "max_consecutive_losses": self.max_consecutive_losses,
            "max_interval": self.max_interval,
            "n_attacks": self.n_attacks,
        }

    # ----------------------------------------------------------------- JSON
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``success`` is stored as run lengths of the failures.

        ``failed_runs`` lists ``[first k, number of attempts]`` per run, so a sustained
        attack of thousands of attempts costs two integers.
        """
        return {
            "model": self.model,
            "params": copy.deepcopy(self.params),
            "T": self.T,
            "n_attempts": self.n_attempts,
            "failed_runs": [list(r) for r in self.failure_runs()],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DosPattern:
        """Inverse of :meth:`to_dict`."""
        where = "dos.pattern"
        if not isinstance(d, dict):
            raise DosError(f"a pattern is a dict, got {type(d).__name__}", field=where)
        need = {"T", "n_attempts", "failed_runs"}
        valid = need | {"model", "params"}
        missing = sorted(need - d.keys())
        if missing:
            raise DosError(f"missing key(s) {', '.join(missing)}", field=where)
        unknown = sorted(set(d) - valid)
        if unknown:
            raise DosError(
                f"unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(valid))}",
                field=f"{where}.{unknown[0]}",
            )
        n = integer(d["n_attempts"], f"{where}.n_attempts", lo=1)
        success = np.ones(n, dtype=bool)
        runs = d["failed_runs"]
        if not isinstance(runs, (list, tuple)):
            raise DosError("failed_runs must be a list of [start, length]",
                           field=f"{where}.failed_runs")
        for i, run in enumerate(runs):
            here = f"{where}.failed_runs[{i}]"
            if not isinstance(run, (list, tuple)) or len(run) != 2:
                raise DosError(f"a run is [start, length], got {run!r}", field=here)
            s = integer(run[0], here, lo=1)
            m = integer(run[1], here, lo=1)
            if s + m > n:
                raise DosError(f"run [{s}, {m}] goes past n_attempts = {n}", field=here)
            success[s : s + m] = False
        return cls(success, d["T"], d.get("model", "custom"), dict(d.get("params") or {}))

    # ----------------------------------------------------------------- dunder
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, DosPattern):
            return NotImplemented
        return (
            self.T == other.T
            and self.model == other.model
            and self.params == other.params
            and np.array_equal(self.success, other.success)
        )

    def __hash__(self) -> int:
        return hash((self.T, self.model, self.success.tobytes(),
                     json.dumps(self.params, sort_keys=True, default=str)))

    def __repr__(self) -> str:
        return (
            f"DosPattern({self.model!r}, n_attempts={self.n_attempts}, T={self.T:g}, "
            f"failed={100 * self.failed_fraction:.1f}%, "
            f"max_consecutive_losses={self.max_consecutive_losses})"
        )


def shade_attacks(
    ax: Any, pattern: DosPattern, *, time: str = "seconds", **kw: Any
) -> Any:
    """Shade the failed attempts of ``pattern`` on a matplotlib Axes, as in the paper.

    One gray band per run of failures spans the full height of the axes; all bands are a
    single artist, so patterns with thousands of attacks stay cheap to draw.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    pattern : DosPattern
    time : {"seconds", "attempts"}
        Units of the x axis: time ``t`` (a run ``k_s..k_e-1`` spans ``[k_s T, k_e T)``)
        or attempt index ``k`` (spans ``[k_s, k_e)``).
    **kw
        Passed to :class:`matplotlib.collections.PolyCollection`; defaults
        ``facecolor="0.6"``, ``alpha=0.35``, ``edgecolor="none"``, ``zorder=0``,
        ``label="DoS"``.

    Returns
    -------
    matplotlib.collections.PolyCollection
    """
    from matplotlib.collections import PolyCollection

    if not isinstance(pattern, DosPattern):
        raise DosError(f"expected a DosPattern, got {type(pattern).__name__}",
                       field="dos.pattern")
    if time not in ("seconds", "attempts"):
        raise DosError(f"time must be 'seconds' or 'attempts', got {time!r}", field="time")
    scale = pattern.T if time == "seconds" else 1.0
    starts, lengths = failure_runs(pattern.success)
    x0 = starts * scale
    x1 = (starts + lengths) * scale
    verts = np.stack(
        [np.stack([x0, np.zeros_like(x0)], -1), np.stack([x0, np.ones_like(x0)], -1),
         np.stack([x1, np.ones_like(x1)], -1), np.stack([x1, np.zeros_like(x1)], -1)],
        axis=1,
    ) if starts.size else np.zeros((0, 4, 2))
    style = {"facecolor": "0.6", "alpha": 0.35, "edgecolor": "none", "zorder": 0,
             "label": "DoS"}
    style.update(kw)
    had_data = ax.has_data()
    # x in data units, y in axes units: the bands span the whole height whatever the ylim.
    coll = PolyCollection(list(verts), transform=ax.get_xaxis_transform(), **style)
    ax.add_collection(coll, autolim=False)
    if not had_data:
        ax.set_xlim(0.0, pattern.n_attempts * scale)
    return coll
