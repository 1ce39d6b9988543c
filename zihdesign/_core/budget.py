"""Resource budgets: every size that scales memory or time is checked before work starts.

Each check takes the sizes a request implies (steps, runs, agents, grid lengths, ...),
estimates the memory or the work it needs, and raises a one-line typed error that
prints the estimate and the budget when the estimate is over it. Nothing here
allocates or runs anything, so a refusal costs microseconds.

The budgets are constants (documented in ``docs/spec.md``); only the memory budget can
be changed per call (``max_memory=`` in the Python API, ``--max-memory`` on the CLI),
because it is the one that depends on the machine. The default, 4 GiB, leaves room on a
24 GB machine shared by several jobs.

This module imports nothing from zihdesign but :mod:`zihdesign.errors`, so every layer
(spec schema, graph families, plant, simulators, API) can use it without cycles.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from zihdesign.errors import SimulationError, SpecError

__all__ = [
    "DEFAULT_MAX_MEMORY",
    "EPS_FLOOR",
    "MAX_AGENTS",
    "MAX_BISECTION_STEPS",
    "MAX_CHAIN_LENGTH",
    "MAX_DERIVATIVE_NODES",
    "MAX_DESIGN_JSON_BYTES",
    "MAX_EDGES",
    "MAX_PARETO_K",
    "MAX_TUNING_WORK",
    "RTOL_FLOOR",
    "Budget",
    "format_bytes",
    "parse_memory",
]

#: Default memory budget of one request (4 GiB): fits a 24 GB machine with room.
DEFAULT_MAX_MEMORY = 4 * 2**30
#: design.json files larger than this are refused before they are parsed.
MAX_DESIGN_JSON_BYTES = 16 * 2**20
#: Longest chain (r states / r - 1 h-gains): each Lie derivative of the normal form and
#: each ESO row costs more than the last; a 300-state chain ran for minutes.
MAX_CHAIN_LENGTH = 32
#: Most agents of any graph: the sparse spectrum of a 10^6-agent ring takes ~50 s.
MAX_AGENTS = 1_000_000
#: Most undirected edges of any graph: a 10^6-agent random geometric graph of average
#: degree 30 has 1.5e7 (its Laplacian is ~0.4 GB, its spectrum ~3 GB at peak).
MAX_EDGES = 20_000_000
#: Bytes per agent and per undirected edge of a graph with its Laplacian and spectrum
#: (measured: a 10^6-agent ring needs ~1.1 GB in all).
_BYTES_PER_AGENT = 1_100
_BYTES_PER_EDGE = 120
#: Dense eigendecompositions (N <= 2000) hold a few N x N float64 matrices.
_DENSE_MAX_N = 2000
#: Largest K of a Pareto table: one synthesis per K (each a few ms).
MAX_PARETO_K = 4096
#: Smallest eps of an ESO (eps grid, design.eps): below it the scaled observer
#: coordinates eps^-(r-1) overflow or the peaking transient needs ~1/eps substeps.
EPS_FLOOR = 1e-12
#: Smallest relative tolerance of a bisection: 4 machine epsilons, so ``hi - lo > rtol lo``
#: becomes false before the bracket stops shrinking (adjacent doubles differ by <= 1 eps).
RTOL_FLOOR = 4 * 2.0**-52
#: Bisections stop after this many halvings whatever the tolerance (2^-2000 << any rtol).
MAX_BISECTION_STEPS = 2000
#: Most agent-attempts of one eps line search, grid x runs x attempts x agents. The
#: compiled nonlinear simulator does ~2e5 agent-attempts/s, so this is a few minutes:
#: the shipped Section V-A design (6 eps x 8 runs x 60,000 attempts x 5 agents =
#: 1.44e7) must pass; 10^7 runs or a 10^12 s horizon must not.
MAX_TUNING_WORK = 50_000_000
#: Estimated size (tree nodes) of a derivative above which the normal form is refused
#: before sympy differentiates: the estimate is an upper bound of the product rule's
#: output, so this is generous next to the 50,000-node limit on the simplified result.
MAX_DERIVATIVE_NODES = 2_000_000

_UNITS = {
    "": 1,
    "b": 1,
    "k": 10**3,
    "kb": 10**3,
    "m": 10**6,
    "mb": 10**6,
    "g": 10**9,
    "gb": 10**9,
    "t": 10**12,
    "tb": 10**12,
    "kib": 2**10,
    "mib": 2**20,
    "gib": 2**30,
    "tib": 2**40,
}
_MEMORY_RE = re.compile(r"^\s*([0-9]+(?:\.[0-9]*)?)\s*([a-zA-Z]*)\s*$")


def format_bytes(n: float) -> str:
    """``n`` bytes in the largest binary unit that keeps it >= 1 (``"7.45 GiB"``)."""
    if not math.isfinite(n):
        return "unbounded memory"
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB", "ZiB", "YiB")
    v = float(n)
    i = 0
    while v >= 1024 and i < len(units) - 1:
        v /= 1024
        i += 1
    return f"{v:.0f} {units[i]}" if i == 0 else f"{v:.3g} {units[i]}"


def parse_memory(value: str | int | float, *, field: str = "max_memory") -> int:
    """Bytes of a memory size such as ``4GiB``, ``512MB``, ``8G`` or a plain integer.

    Raises
    ------
    SpecError
        When the text is not a positive size with a known unit.
    """
    if isinstance(value, bool):
        raise SpecError(f"must be a memory size such as 4GiB, got {value!r}", field=field)
    if isinstance(value, (int, float)):
        if not (math.isfinite(value) and value > 0):
            raise SpecError(f"must be a positive memory size, got {value!r}", field=field)
        return int(value)
    m = _MEMORY_RE.match(str(value))
    unit = m.group(2).lower() if m else None
    if m is None or unit not in _UNITS:
        raise SpecError(
            f"must be a memory size such as 4GiB, 512MB or 8G, got {str(value)[:40]!r}",
            field=field,
        )
    n = int(float(m.group(1)) * _UNITS[unit])
    if n <= 0:
        raise SpecError(f"must be a positive memory size, got {value!r}", field=field)
    return n


def _count(n: float) -> str:
    return f"{n:.3g}" if not float(n).is_integer() or abs(n) >= 1e18 else f"{int(n)}"


@dataclass(frozen=True)
class Budget:
    """The memory budget of one request and the checks that use it.

    Attributes
    ----------
    max_memory : int
        Bytes one request may allocate for its arrays (default
        :data:`DEFAULT_MAX_MEMORY`).
    """

    max_memory: int = DEFAULT_MAX_MEMORY

    @classmethod
    def of(cls, max_memory: Budget | str | int | float | None) -> Budget:
        """A budget from ``max_memory`` (a Budget, a size text, bytes, or None: default)."""
        if isinstance(max_memory, Budget):
            return max_memory
        if max_memory is None:
            return cls()
        return cls(parse_memory(max_memory))

    # ---------------------------------------------------------------- generic
    def memory(self, field: str, what: str, need: float, hint: str, *, error=SpecError) -> None:
        """Refuse when ``need`` bytes exceed the budget.

        The message reads ``"<what> needs ~<need> > budget <max>; <hint>"``.
        """
        if not need <= self.max_memory:  # also catches inf and nan
            raise error(
                f"{what} needs ~{format_bytes(need)} > budget "
                f"{format_bytes(self.max_memory)}; {hint}",
                field=field,
            )

    @staticmethod
    def count(field: str, what: str, n: float, limit: float, hint: str, *, error=SpecError):
        """Refuse when a count ``n`` exceeds ``limit`` (a time budget)."""
        if not n <= limit:
            raise error(f"{what} = {_count(n)} > budget {_count(limit)}; {hint}", field=field)

    # ---------------------------------------------------------------- simulation
    def simulation(
        self,
        *,
        steps: int,
        runs: int,
        agents: int,
        states: int,
        recorded_instants: int,
        recorded_runs: int,
        field: str = "simulate.steps",
    ) -> int:
        """Check a simulation request; returns the estimated bytes.

        The estimate is the DoS pattern (one byte per run and attempt, drawn up front,
        held three times: as drawn, broadcast and transposed for the loop), the recorded
        trajectories (8 bytes per state plus ~28 bytes of per-agent bookkeeping per
        recorded instant) and the per-run state.
        """
        pattern = 3.0 * float(runs) * (float(steps) + 1)
        per_agent = 8 * states + 28
        record = float(recorded_instants) * recorded_runs * agents * per_agent
        state = float(runs) * agents * per_agent * 4
        need = pattern + record + state
        what = (
            f"{_count(steps)} steps x {_count(runs)} runs x {agents} agents x {states} "
            f"states ({_count(recorded_instants)} instants recorded)"
        )
        self.memory(
            field,
            what,
            need,
            "use --record N / --record final, --max-memory, or fewer steps or runs",
            error=SimulationError,
        )
        return int(need)

    # ---------------------------------------------------------------- graphs
    def graph(self, *, agents: int, edges: float, field: str = "graph.n") -> int:
        """Check a graph of ``agents`` agents and ``edges`` undirected edges."""
        self.count(field, "agents N", agents, MAX_AGENTS, "use fewer agents")
        self.count(
            field, "undirected edges", edges, MAX_EDGES, "use a sparser family or fewer agents"
        )
        need = _BYTES_PER_AGENT * float(agents) + _BYTES_PER_EDGE * float(edges)
        if agents <= _DENSE_MAX_N:
            need += 4 * 8 * float(agents) ** 2
        self.memory(
            field,
            f"a graph of {agents} agents and {_count(edges)} edges",
            need,
            "use fewer agents or a sparser family, or raise --max-memory",
        )
        return int(need)

    # ---------------------------------------------------------------- tuning
    def tuning(self, *, runs: int, steps: float, agents: int, states: int, grid: int) -> int:
        """Check the eps line search: ``grid`` x ``runs`` runs of ``steps`` attempts."""
        # name the factor that dominates (runs against attempts per run)
        field = "tuning.runs" if runs > steps else "tuning.horizon"
        if not math.isfinite(steps):
            raise SpecError("the horizon must be finite", field="tuning.horizon")
        work = float(grid) * runs * steps * agents
        self.count(
            field,
            f"tuning work (grid x runs x attempts x agents = {grid} x {_count(runs)} x "
            f"{_count(steps)} x {agents})",
            work,
            MAX_TUNING_WORK,
            "lower tuning.runs, tuning.horizon or the grid, or give design.eps",
        )
        per_agent = 8 * (3 * states + 2) + 28
        need = float(runs) * (steps + 1) + float(runs) * (steps + 1) * agents * per_agent
        self.memory(
            field,
            f"tuning {_count(runs)} runs x {_count(steps)} attempts x {agents} agents x "
            f"{states} states recorded",
            need,
            "lower tuning.runs or tuning.horizon, or raise --max-memory",
        )
        return int(need)


def check_eps(value: float, field: str) -> float:
    """An ESO eps must be finite and in [EPS_FLOOR, 1)."""
    v = float(value)
    if not (math.isfinite(v) and EPS_FLOOR <= v < 1):
        raise SpecError(f"eps must lie in [{EPS_FLOOR:g}, 1), got {value!r}", field=field)
    return v


def check_rtol(value: float, field: str = "design.rtol") -> float:
    """A bisection tolerance must be at least :data:`RTOL_FLOOR` (and < 0.01)."""
    v = float(value)
    if not (math.isfinite(v) and RTOL_FLOOR <= v < 1e-2):
        raise SpecError(
            f"rtol must lie in [{RTOL_FLOOR:.3g} (4 machine epsilons), 0.01), got {value!r}",
            field=field,
        )
    return v


def check_chain(r: int, field: str) -> int:
    """A chain of ``r`` states must not exceed :data:`MAX_CHAIN_LENGTH`."""
    Budget.count(field, "chain length r", r, MAX_CHAIN_LENGTH, "use a shorter chain")
    return int(r)


def check_derivative(estimate: float, what: str, field: str, *, error=SpecError) -> None:
    """Refuse to differentiate when the estimated result exceeds the node budget."""
    if not estimate <= MAX_DERIVATIVE_NODES:
        raise error(
            f"the normal form is too large: {what} would have up to ~{_count(estimate)} "
            f"nodes before simplification (budget {MAX_DERIVATIVE_NODES}); simplify "
            "the equations or shorten the chain",
            field=field,
        )


def check_pareto(K_max: int, field: str = "design.K_max") -> int:
    """A Pareto table synthesizes once per K: bound K_max."""
    if isinstance(K_max, bool) or not isinstance(K_max, int) or K_max < 1:
        raise SpecError(f"must be an integer >= 1, got {K_max!r}", field=field)
    Budget.count(
        field,
        f"K_max ({_count(K_max)} syntheses at a few ms each)",
        K_max,
        MAX_PARETO_K,
        "ask for a smaller K range",
    )
    return K_max
