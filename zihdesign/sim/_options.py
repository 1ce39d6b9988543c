"""Frozen options of the simulation engines (everything that is not the model, the graph,
the protocol parameters, the success pattern or the initial state), with their defaults.

:class:`SimOptions` configures the linear engines (zooming-in-and-holding and the
Feng-Ishii baseline), :class:`NonlinearSimOptions` the compiled nonlinear one.  Both check
their fields in ``__post_init__`` and raise :class:`~zihdesign.errors.SimulationError`
naming the field (``simulate.record`` ..., or the bare keyword for the nonlinear engine,
as its entry points always did).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign.errors import SimulationError
from zihdesign.sim._nonlinear_result import RECORDABLE

__all__ = [
    "CONSENSUS_TOLERANCE_SCALE",
    "DIVERGENCE_THRESHOLD",
    "FUSED_MIN_N",
    "LINEAR_BACKENDS",
    "NONLINEAR_CHUNK",
    "NONLINEAR_DIVERGENCE_THRESHOLD",
    "NONLINEAR_SIGMA",
    "NonlinearSimOptions",
    "SimOptions",
]

#: A linear run whose state exceeds this magnitude is stopped and marked diverged.
DIVERGENCE_THRESHOLD = 1e150
#: The default consensus tolerance of the linear engines is this times max(1, max |x0|).
CONSENSUS_TOLERANCE_SCALE = 1e-6
#: Largest divergence threshold accepted by the linear engines (room for one more step).
_MAX_THRESHOLD = 1e300
#: A nonlinear run diverges when a plant state or chi exceeds this in absolute value.
NONLINEAR_DIVERGENCE_THRESHOLD = 1e6
#: Sampling intervals per compiled call of the nonlinear engine (part of the compile key).
NONLINEAR_CHUNK = 250
#: Default tolerance of the nonlinear ``consensus_reached`` (final max |y_i - y_j|).
NONLINEAR_SIGMA = 0.1

_METHODS = ("etd", "direct")
#: Engines of the linear loops: the numpy reference, the compiled kernel, or the kernel
#: whenever it applies (final-only record, numba importable).
LINEAR_BACKENDS = ("numpy", "numba", "auto")
#: From this many agents on, ``backend="auto"`` runs the compiled kernel whatever the
#: record (its fused one-pass form, :mod:`zihdesign.sim._kernel`): there the numpy
#: loop's ~25 passes over the agents per attempt cost more than the kernel's one -- 5x
#: on a 256-agent ring or star recording every 10th of 4,000 attempts, 4x on 2,000
#: agents, 6-10x without a record (``benchmarks/bench_linear_sim.py`` for 10^4 and 10^6).
FUSED_MIN_N = 256
_BACKENDS = ("auto", "c", "vm")


def _positive(value: Any, name: str, *, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SimulationError(f"expected a real number, got {value!r}", field=name)
    v = float(value)
    if not (math.isfinite(v) and 0 < v < high):
        raise SimulationError(
            f"must be a finite number in (0, {high:g}), got {value!r}", field=name
        )
    return v


@dataclass(frozen=True)
class SimOptions:
    """Options of :func:`~zihdesign.sim.simulate_zih_canonical`,
    :func:`~zihdesign.sim.simulate_zih_linear` and :func:`~zihdesign.sim.simulate_feng_ishii`.

    Attributes
    ----------
    record : {"full", "summary"} or int
        ``"full"`` records every attempt, an int ``d`` every d-th (and the last),
        ``"summary"`` none (memory ``O(runs N r)``).
    ideal : bool
        Unquantized reference (zooming-in-and-holding only): ``chi = h`` at successful
        attempts, held otherwise.
    consensus_tolerance : float or None
        Absolute tolerance of ``consensus_reached`` / ``prediction_agrees``; None:
        ``1e-6 * max(1, max |x0|)``.
    divergence_threshold : float
        A run whose state magnitude exceeds this is stopped and marked diverged.
    backend : {"numpy", "numba", "auto"}
        ``"numpy"`` (default) steps all runs at once with numpy, the reference;
        ``"numba"`` runs the compiled per-run kernel (:mod:`zihdesign.sim._kernel`),
        bit-identical to it, for every record; ``"auto"`` uses the kernel when numba
        imports and the record is ``"summary"`` or the graph has at least
        :data:`FUSED_MIN_N` agents, numpy otherwise.
    track_consensus : bool
        Zooming-in-and-holding only: also find, per run, the attempt from which the
        consensus error stays within tolerance to the end (``consensus_attempt``); costs
        an ``O(N r^2)`` error evaluation per attempt.
    """

    record: str | int = "full"
    ideal: bool = False
    consensus_tolerance: float | None = None
    divergence_threshold: float = DIVERGENCE_THRESHOLD
    backend: str = "numpy"
    track_consensus: bool = False

    def __post_init__(self) -> None:
        rec = self.record
        ok_int = isinstance(rec, numbers.Integral) and not isinstance(rec, bool) and rec >= 1
        if not (rec in ("full", "summary") if isinstance(rec, str) else ok_int):
            raise SimulationError(
                f"must be 'full', 'summary' or a positive int decimation, got {rec!r}",
                field="simulate.record",
            )
        if ok_int:
            object.__setattr__(self, "record", int(rec))
        if not isinstance(self.ideal, (bool, np.bool_)):
            raise SimulationError(
                f"must be True or False, got {self.ideal!r}", field="simulate.ideal"
            )
        object.__setattr__(self, "ideal", bool(self.ideal))
        if self.consensus_tolerance is not None:
            tol = _positive(self.consensus_tolerance, "simulate.consensus_tolerance")
            object.__setattr__(self, "consensus_tolerance", tol)
        thr = _positive(
            self.divergence_threshold, "simulate.divergence_threshold", high=_MAX_THRESHOLD
        )
        object.__setattr__(self, "divergence_threshold", thr)
        if not isinstance(self.track_consensus, bool):
            raise SimulationError(f"must be true or false, got {self.track_consensus!r}",
                                  field="simulate.track_consensus")
        if not isinstance(self.backend, str) or self.backend not in LINEAR_BACKENDS:
            raise SimulationError(
                f"must be one of {', '.join(repr(b) for b in LINEAR_BACKENDS)}, "
                f"got {self.backend!r}",
                field="simulate.backend",
            )

    def use_kernel(self, n_agents: int | None = None) -> bool:
        """Whether the engines run the compiled kernel for these options.

        Parameters
        ----------
        n_agents : int, optional
            The graph's size: from :data:`FUSED_MIN_N` agents on, ``"auto"`` runs the
            kernel for every record (None: the size is not known, only ``"summary"``
            selects it).

        Returns
        -------
        bool
            ``"auto"`` falls back to numpy when numba cannot be imported (or the record
            is not final-only on a small graph); ``"numba"`` raises
            :class:`~zihdesign.errors.SimulationError` then.
        """
        big = n_agents is not None and n_agents >= FUSED_MIN_N
        if self.backend == "numpy" or (
            self.backend == "auto" and self.record != "summary" and not big
        ):
            return False
        try:
            import numba  # noqa: F401  deferred: heavy, and only the kernel needs it
        except ImportError as exc:
            if self.backend == "numba":
                raise SimulationError(
                    f"numba cannot be imported ({exc}); use backend='numpy'",
                    field="simulate.backend",
                ) from None
            return False
        return True


@dataclass(frozen=True)
class NonlinearSimOptions:
    """Options of :func:`~zihdesign.sim.simulate_zih_nonlinear` and its batch form.

    Attributes
    ----------
    substeps : None, int or (fine, coarse)
        Substeps per sampling interval before adaptive refinement (None: chosen from T,
        eps and the ESO gains).
    method : {"etd", "direct"}
        Integration scheme.
    record : "all" or tuple of str
        Arrays recorded at the sampling instants.
    decimate : int
        Keep every ``decimate``-th sampling instant (and the last).
    divergence_threshold : float
        Bound on the plant states and chi.
    tau0 : float or None
        End of the ESO transient for the ``*_after_transient`` statistics.
    sigma : float or None
        Tolerance of ``consensus_reached`` (None: 0.1).
    backend : {"auto", "c", "vm"}
        Compiled C (with VM fallback), C only, or the CasADi virtual machine.
    cache_dir : pathlib.Path or None
        Directory of compiled libraries.
    chunk : int
        Sampling intervals per compiled call.
    """

    substeps: int | tuple[int, int] | None = None
    method: str = "etd"
    record: str | tuple[str, ...] = "all"
    decimate: int = 1
    divergence_threshold: float = NONLINEAR_DIVERGENCE_THRESHOLD
    tau0: float | None = None
    sigma: float | None = None
    backend: str = "auto"
    cache_dir: Path | None = field(default=None)
    chunk: int = NONLINEAR_CHUNK

    def __post_init__(self) -> None:
        if self.method not in _METHODS:
            raise SimulationError(f"must be one of {_METHODS}, got {self.method!r}", field="method")
        if self.backend not in _BACKENDS:
            raise SimulationError("must be 'auto', 'c' or 'vm'", field="backend")
        sub = self.substeps
        if sub is not None:
            if isinstance(sub, Iterable) and not isinstance(sub, str):
                vals = tuple(int(s) for s in sub)
                if len(vals) != 2:
                    raise SimulationError(
                        "must be an int or a (fine, coarse) pair", field="substeps"
                    )
            else:
                vals = (int(sub), int(sub))
            if min(vals) < 1:
                raise SimulationError("substep counts must be >= 1", field="substeps")
            object.__setattr__(self, "substeps", vals)
        if self.record != "all":
            names = {self.record} if isinstance(self.record, str) else set(self.record)
            unknown = names - set(RECORDABLE)
            if unknown:
                raise SimulationError(
                    f"unknown names {sorted(unknown)}; valid: {sorted(RECORDABLE)}", field="record"
                )
            object.__setattr__(self, "record", tuple(sorted(names)))
        decimate = int(self.decimate)
        if decimate < 1:
            raise SimulationError("must be >= 1", field="decimate")
        object.__setattr__(self, "decimate", decimate)
        thr = float(self.divergence_threshold)
        if not thr > 0:
            raise SimulationError("must be positive", field="divergence_threshold")
        object.__setattr__(self, "divergence_threshold", thr)
        for name in ("tau0", "sigma"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, float(v))
        if self.cache_dir is not None:
            object.__setattr__(self, "cache_dir", Path(self.cache_dir))
        object.__setattr__(self, "chunk", max(1, int(self.chunk)))
