"""Until helper H3's ``Graph.plot`` / ``ParetoTable.plot`` (graph/_plot.py,
synthesis/_plot.py) are merged, the report tests draw with minimal stand-ins of the
documented signatures ``plot_graph(graph, ax=None, *, max_nodes=...)`` and
``plot_pareto(table, ax=None, *, mark_K=None, paper=None, chosen=None)``. Once they are merged this
file installs nothing (and can be deleted)."""

from __future__ import annotations

import importlib.util

import pytest

_MERGED = (importlib.util.find_spec("zihdesign.graph._plot") is not None
           and importlib.util.find_spec("zihdesign.synthesis._plot") is not None)


def _graph_plot(self, ax=None, *, max_nodes=200):
    ax.plot(range(self.n), self.degrees, "o")
    return ax.figure


def _pareto_plot(self, ax=None, *, mark_K=None, paper=None, chosen=None):
    bits = [r.bits for r in self.rows]
    ax[0].plot([r.one_minus_gamma1 for r in self.rows], bits, "o")
    ax[1].plot([r.transmissions for r in self.rows], bits, "o")
    return ax[0].figure


@pytest.fixture(scope="session", autouse=True)
def _plot_methods():
    """Session-wide (the module-scoped report fixtures draw before any function fixture);
    installed once even when tests/robustness/conftest.py loads this file again."""
    from zihdesign.graph import Graph
    from zihdesign.synthesis import ParetoTable

    if _MERGED or "_standin" in vars(ParetoTable):
        yield
        return
    saved = ParetoTable.plot
    Graph.plot = _graph_plot
    ParetoTable.plot = _pareto_plot
    ParetoTable._standin = True
    yield
    del Graph.plot, ParetoTable._standin
    ParetoTable.plot = saved
