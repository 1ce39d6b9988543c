"""Per-link DoS and switching topologies from a spec: checked settings, drawn patterns, simulate and campaign rows (not covered by Theorems 1-3).

The spec keys (docs/beyond.md):

* ``[dos] per_link = true``: the ``[dos]`` model is drawn once per undirected link of
  the graph (of the union graph under switching), each link from its own stream;
* ``[graph] switching = {graphs = [[[i, j], ...], ...], mode = "cycle" | "random",
  seed = ..}``: the attempts choose among the given connected graphs of the same N
  (edges as in ``[graph] edges``, agents 1..N): in turn (``"cycle"``: attempt k uses
  graph ``k mod G``) or uniformly at random per attempt (``"random"``, seeded).

The certificate of such a spec is still the one of ``[graph]`` under a network-wide
attack; it does not cover the extension, which every output says.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from zihdesign.errors import GraphError, SimulationError, SpecError
from zihdesign.graph import Graph
from zihdesign.sim._beyond import (
    NOT_COVERED,
    BeyondSimulation,
    simulate_zih_beyond,
    union_links,
)
from zihdesign.workflow._campaign_summary import linear_row

__all__ = ["BeyondSetup", "beyond_point", "beyond_rows", "beyond_setup", "check_patterns",
           "draw_beyond", "run_beyond", "variant_of"]

_MODES = ("cycle", "random")
_SWITCHING_KEYS = ("graphs", "mode", "seed")


@dataclass(frozen=True)
class BeyondSetup:
    """The extensions a spec asks for, checked.

    Attributes
    ----------
    per_link : bool
        ``[dos] per_link``.
    graphs : tuple of Graph
        The graphs the attempts choose from (``[graph]`` alone without switching).
    mode : str
        ``"fixed"``, ``"cycle"`` or ``"random"``.
    seed : int or None
        ``[graph] switching.seed`` (random mode; default: the run's seed).
    links : int
        Undirected links of the union graph (the per-link patterns' last axis).
    """

    per_link: bool
    graphs: tuple[Graph, ...]
    mode: str
    seed: int | None
    links: int

    @property
    def switching(self) -> bool:
        """Whether the attempts switch graphs."""
        return self.mode != "fixed"

    def kind(self) -> str:
        """``"per-link DoS"``, ``"switching topology"`` or both, for messages."""
        parts = (["per-link DoS"] if self.per_link else []) + (
            ["switching topology"] if self.switching else [])
        return " and ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (simulation.json's ``dos.beyond``, campaign points)."""
        return {"per_link": self.per_link, "switching": self.mode if self.switching else None,
                "graphs": len(self.graphs), "links": self.links,
                "switching_seed": self.seed}


def beyond_setup(spec: Any, graph: Any) -> BeyondSetup | None:
    """The checked extensions of a spec, None when it asks for none.

    Raises
    ------
    SpecError
        ``dos.per_link`` not a boolean, or ``graph.switching`` malformed (unknown key,
        mode, a graph that is not connected or has another N); the field is named.
    """
    dos = spec.dos or {}
    per_link = dos.get("per_link", False)
    if not isinstance(per_link, bool):
        raise SpecError(f"must be true or false, got {per_link!r}", field="dos.per_link")
    sw = spec.graph.switching
    if not per_link and sw is None:
        return None
    if spec.graph.spectral_box is not None:
        raise SpecError("a spectral box has no concrete graph to simulate per link or "
                        "switch from; give [graph] edges", field="graph.switching"
                        if sw is not None else "dos.per_link")
    graphs: list[Graph] = [graph]
    mode, seed = "fixed", None
    if sw is not None:
        graphs, mode, seed = _switching(sw, graph.n)
    if per_link and (spec.dos is None or dos.get("model") in (None, "none")):
        raise SpecError("per-link DoS needs a [dos] model to draw per link", field="dos.model")
    links = int(union_links([g.laplacian for g in graphs])[0].size)
    return BeyondSetup(bool(per_link), tuple(graphs), mode, seed, links)


def _switching(sw: Any, n: int) -> tuple[list[Graph], str, int | None]:
    where = "graph.switching"
    if not isinstance(sw, Mapping):
        raise SpecError("must be a table {graphs = [[edges], ...], mode = 'cycle' | "
                        f"'random', seed = ..}}, got {sw!r}", field=where)
    for key in sw:
        if key not in _SWITCHING_KEYS:
            raise SpecError(f"unknown key {key!r}; valid keys: {', '.join(_SWITCHING_KEYS)}",
                            field=f"{where}.{key}")
    mode = sw.get("mode", "cycle")
    if mode not in _MODES:
        raise SpecError(f"must be one of {', '.join(_MODES)}, got {mode!r}",
                        field=f"{where}.mode")
    seed = sw.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise SpecError(f"must be an integer >= 0, got {seed!r}", field=f"{where}.seed")
    raw = sw.get("graphs")
    if not isinstance(raw, list) or len(raw) < 1:
        raise SpecError("must be a non-empty list of edge lists [[i, j], ...] (or [i, j, w])",
                        field=f"{where}.graphs")
    graphs = []
    for g, edges in enumerate(raw):
        here = f"{where}.graphs[{g}]"
        if not isinstance(edges, list) or not edges:
            raise SpecError(f"must be a non-empty edge list, got {edges!r}", field=here)
        try:
            G = Graph.from_edges(edges, n, where=here)
        except GraphError as exc:
            field = exc.field if exc.field and exc.field.startswith(here) else here
            raise SpecError(str(exc).removeprefix(f"{exc.field}: "), field=field) from None
        graphs.append(G)
    return graphs, mode, seed


def check_patterns(problem: Any, *, runs: int, steps: int) -> int:
    """Refuse, before anything is drawn, per-link patterns and graph indices over the
    problem's memory budget: ``E`` bytes per run and attempt per link (held three times:
    drawn, stacked, transposed) and 8 for the graph index. Returns the bytes."""
    setup = problem.beyond
    per = 3.0 * (setup.links if setup.per_link else 0) + 8.0
    need = per * float(runs) * (float(steps) + 1)
    problem.budget.memory(
        "simulate.steps",
        f"per-link patterns of {setup.links} links x {runs:,} runs x {steps + 1:,} attempts",
        need, "use fewer steps or runs (or --max-memory)", error=SimulationError)
    return int(need)


# ============================================================================ drawing
def draw_beyond(setup: BeyondSetup, model: Any, *, runs: int, steps: int, T: float,
                rng_of: Any) -> tuple[np.ndarray, np.ndarray]:
    """The success patterns and graph indices of ``runs`` runs.

    ``rng_of(key)`` gives the generator of a stream: ``key = 0`` the network-wide
    pattern, ``(0, e + 1)`` link e's, ``2`` the random switching. Returns
    ``(success, graph_index)``: ``(runs, steps+1)`` or ``(runs, steps+1, E)`` per link,
    and ``(runs, steps+1)``.
    """
    n_att = steps + 1
    if setup.per_link:
        success = np.stack([np.asarray(model.sample_batch(runs, n_att, T=T,
                                                           rng=rng_of((0, e + 1))), bool)
                            for e in range(setup.links)], axis=2)
    else:
        success = np.asarray(model.sample_batch(runs, n_att, T=T, rng=rng_of(0)), bool)
    G = len(setup.graphs)
    if setup.mode == "random":
        gidx = rng_of(2).integers(0, G, size=(runs, n_att))
    else:
        gidx = np.broadcast_to(np.arange(n_att) % G, (runs, n_att))
    return success, np.ascontiguousarray(gidx, dtype=np.int64)


def run_beyond(problem: Any, params: Any, x0: np.ndarray, success: np.ndarray,
               gidx: np.ndarray, *, record: str | int = "summary", tol: float | None = None,
               track: bool = False) -> BeyondSimulation:
    """The extension's engine for the problem's linear agents with the given parameters."""
    setup = problem.beyond
    p = params
    return simulate_zih_beyond(
        problem.canonical, p.k, [g.laplacian for g in setup.graphs], x0_user=x0,
        T=p.T, c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
        beta0=p.beta0, K=p.K, success=success, per_link=setup.per_link, graph_index=gidx,
        record=record, consensus_tolerance=tol, track_consensus=track,
    )


def check_linear(problem: Any, baseline: Any) -> None:
    """The extensions simulate known linear agents, without the baseline."""
    if problem.plant_type != "linear" or problem.canonical is None:
        raise SpecError("per-link DoS and switching topologies are simulated for linear "
                        "agents only ([plant] type = 'linear')",
                        field="dos.per_link" if problem.beyond.per_link else "graph.switching")
    if baseline:
        raise SpecError("the Feng-Ishii baseline runs under a network-wide attack on one "
                        "graph; it is not run beside per-link DoS or switching",
                        field="baseline")


def beyond_rows(problem: Any, params: Any, *, seed: int, idx: list[int], steps: int,
                tolerance: float | None, streams: Any, initial_state: Any) -> list[dict]:
    """Campaign rows of runs ``idx`` of an extension, each from its own streams.

    ``streams(seed, run, key)`` is the generator of a run's stream (the campaign's
    ``SeedSequence(seed, spawn_key=(run, *key))``); ``initial_state(problem, rng)`` one
    run's initial states.
    """
    setup = problem.beyond
    pats, gids, states = [], [], []
    for i in idx:
        def rng_of(key, i=i):
            return streams(seed if not (key == 2 and setup.seed is not None) else setup.seed,
                           i, key)
        s, g = draw_beyond(setup, problem.dos, runs=1, steps=steps, T=problem.T,
                           rng_of=rng_of)
        pats.append(s[0])
        gids.append(g[0])
        states.append(initial_state(problem, rng_of(1))[0])
    t0 = time.perf_counter()
    res = run_beyond(problem, params, np.stack(states), np.stack(pats), np.stack(gids),
                     tol=tolerance, track=True)
    wall = (time.perf_counter() - t0) / len(idx)
    rows = []
    for j, run in enumerate(idx):
        row = linear_row(res, j, run=run, seed=seed, steps=steps, T=params.T, wall=wall)
        row["covered_by_theorems"] = False
        row["variant"] = res.variant
        if res.link_success_fraction is not None:
            row["link_success_fraction"] = float(res.link_success_fraction[j])
            row["longest_link_loss_run"] = int(res.longest_link_loss_run[j])
        rows.append(row)
    return rows


def beyond_point(problem: Any) -> dict[str, Any]:
    """What a campaign point of an extension records beside its design."""
    setup = problem.beyond
    return {"covered_by_theorems": False, "variant": variant_of(setup),
            "not_covered_reason": _reason(setup), "beyond": setup.to_dict()}


def variant_of(setup: BeyondSetup) -> str:
    """The engine's name of the extension (:attr:`BeyondSimulation.variant`)."""
    if setup.per_link:
        return "per-link+switching" if len(setup.graphs) > 1 else "per-link"
    return "switching"


def _reason(setup: BeyondSetup) -> str:
    return "; ".join(NOT_COVERED[v] for v in variant_of(setup).split("+"))
