"""Beyond Theorems 1-3: per-link DoS and switching topologies in the linear zooming-in-and-holding simulation.

Two extensions of the protocol (101) that the paper's theorems do not cover
(docs/beyond.md), simulated for all runs at once in the layout of
:mod:`zihdesign.sim._linear_loop` (per-agent arrays ``(N, runs)``, per-link arrays
``(E, runs)``, a ring buffer of the canonical state):

* **switching topology** (:func:`_switching_loop`): the paper's protocol -- one encoder
  and one scaling per agent, its symbol heard by every neighbour of the union graph at
  every successful attempt -- with the consensus term of attempt k built from
  ``L(g(k))``, the Laplacian of the graph chosen for that attempt. With one graph it
  performs the very floating-point operations of :func:`~zihdesign.sim._linear_loop._zih_loop`
  and equals :func:`~zihdesign.sim.simulate_zih_linear` bit for bit.
* **per-link DoS** (:func:`_per_link_loop`): each undirected link {a, b} of the union
  graph succeeds or fails on its own at every attempt (both directions together). The
  variant keeps, per link, two estimates -- ``ya`` (agent a's copy of b's encoder state
  for that link) and ``yb`` (b's copy of a's) -- and one update count ``n_e`` with its
  scaling ``beta0 gamma1^n_e``: an agent runs one encoder per incident link and sends
  one symbol per link and attempt (``deg_i`` symbols instead of one broadcast). The
  consensus term of a delivered link is ``-cT w_e (yb - ya)`` on a and its opposite on
  b, so the sum of ``h`` is kept and (127) still predicts the limit. When every link
  shares one pattern the estimates equal the paper's ``chi`` bit for bit and the
  states agree with the paper's protocol to rounding (the coupling sums per link, not
  in the Laplacian's row order: ``1e-12`` relative in the tests).

Neither result is covered by the certificate: :class:`BeyondSimulation` carries
``covered_by_theorems = False`` with the reason, and shows it in every summary.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign._core.fmt import Summary
from zihdesign._core.io import to_jsonable
from zihdesign.dos import longest_failure_run
from zihdesign.errors import SimulationError
from zihdesign.protocol import bits_per_sample, coupling_operator, limit_direction, quantize_into
from zihdesign.protocol import scaling as scaling_fn
from zihdesign.protocol._quantizer import _check_levels
from zihdesign.sim._interface import LINEAR_SHARED, batch_form, summary_lines
from zihdesign.sim._linear import _canonical_transform
from zihdesign.sim._linear_loop import RESOLUTION_ULPS, _resolution_nmax, _user_spread
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE, DIVERGENCE_THRESHOLD
from zihdesign.sim._result import LinearSimulation, consensus_error
from zihdesign.sim._validate import (
    _broadcast_runs,
    _f,
    _laplacian,
    _log_gamma1,
    _record_steps,
    _scalar,
    _states,
    _success,
    _vector,
)

__all__ = ["NOT_COVERED", "BeyondSimulation", "simulate_zih_beyond", "union_links"]

#: Why each extension is outside Theorems 1-3 (shown in every output).
NOT_COVERED = {
    "per-link": "per-link DoS: each link's attempts fail on their own, while Theorems 1-3 "
                "assume one network-wide set of successful attempts H_v",
    "switching": "switching topology: the Laplacian changes between attempts, while "
                 "Theorems 1-3 assume one fixed graph",
}
_SHARED = (*LINEAR_SHARED, "covered_by_theorems", "not_covered_reason", "variant",
           "bits_per_agent_per_attempt")


def _reason(variant: str) -> str:
    return "; ".join(NOT_COVERED[v] for v in variant.split("+"))


@dataclass(frozen=True, eq=False, repr=False)
class BeyondSimulation(LinearSimulation):
    """A :class:`~zihdesign.sim.LinearSimulation` of an extension Theorems 1-3 do not cover.

    Every field of the parent keeps its meaning, with, for per-link DoS, ``success``
    True at an attempt where at least one link delivered (``successful_transmissions``
    and ``max_consecutive_losses`` count those), and ``final_chi`` None (the estimates
    are per link). The summary has the parent's keys plus the ones below.

    Attributes
    ----------
    variant : str
        ``"per-link"``, ``"switching"`` or ``"per-link+switching"``.
    covered_by_theorems : bool
        Always False: the certificate of the design does not hold for this run.
    not_covered_reason : str
        Why (:data:`NOT_COVERED`).
    bits_per_agent_per_attempt : int or None
        The most bits one agent sends per attempt: ``max_i deg_i`` symbols per-link, one
        symbol when it broadcasts (None for the unquantized reference).
    link_success_fraction : numpy.ndarray or None
        ``(runs,)`` fraction of link attempts ``k = 1..steps`` delivered (per-link).
    longest_link_loss_run : numpy.ndarray or None
        ``(runs,)`` longest run of failed attempts of any one link (per-link).
    """

    variant: str = "per-link"
    covered_by_theorems: bool = False
    not_covered_reason: str = ""
    bits_per_agent_per_attempt: int | None = None
    link_success_fraction: np.ndarray | None = None
    longest_link_loss_run: np.ndarray | None = None

    def _run_summary(self, i: int) -> dict[str, Any]:
        out = super()._run_summary(i)
        out["variant"] = self.variant
        out["covered_by_theorems"] = bool(self.covered_by_theorems)
        out["not_covered_reason"] = self.not_covered_reason
        out["bits_per_agent_per_attempt"] = self.bits_per_agent_per_attempt
        if self.link_success_fraction is not None:
            out["link_success_fraction"] = float(self.link_success_fraction[i])
            out["longest_link_loss_run"] = int(self.longest_link_loss_run[i])
        return out

    def _summary_data(self, batched: bool) -> dict[str, Any]:
        if not batched:
            return self._run_summary(0)
        return batch_form([self._run_summary(i) for i in range(self.runs)], _SHARED)

    def summary(self, *, batched: bool | None = None) -> Summary:
        """The parent's summary (:meth:`LinearSimulation.summary`) with the variant's keys
        and a first line saying that Theorems 1-3 do not cover the run."""
        data = self._summary_data(self.batched if batched is None else bool(batched))
        lines = [not_covered_line(data), *summary_lines(data, T=self.dt, steps=self.steps)]
        return Summary(data, lines, title=f"{self.scheme} simulation ({self.variant}), "
                                          f"N = {self.n_agents}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BeyondSimulation:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        extra = {k: d.pop(k) for k in ("link_success_fraction", "longest_link_loss_run")
                 if k in d}
        base = LinearSimulation.from_dict.__func__(cls, d)
        dtypes = {"link_success_fraction": np.float64, "longest_link_loss_run": np.int64}
        arrays = {k: None if v is None else np.asarray(v, dtype=dtypes[k])
                  for k, v in extra.items()}
        return replace(base, **arrays)

    def __repr__(self) -> str:
        return (super().__repr__().replace("LinearSimulation(", "BeyondSimulation(", 1)
                .removesuffix(")") + f", variant={self.variant!r}, NOT covered by "
                "Theorems 1-3)")


def not_covered_line(s: dict[str, Any]) -> str:
    """The line every output of an extension starts with."""
    line = (f"NOT covered by Theorems 1-3 ({s.get('variant')}): "
            f"{s.get('not_covered_reason')}; the design's certificate does not apply")
    frac, longest = s.get("link_success_fraction"), s.get("longest_link_loss_run")
    if frac is not None and longest is not None:
        # "successful" below counts attempts where some link delivered: say the links'
        if isinstance(frac, list):
            frac, longest = float(np.mean(frac)), max(longest)
        line += (f"; links delivered {frac:.3f} of their attempts, longest loss run of a "
                 f"link {longest}")
    return line


# ============================================================================ links
def union_links(laplacians: list[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The undirected links of the union of graphs, and each graph's weight on them.

    Parameters
    ----------
    laplacians : list of LaplacianMatrix or CSR matrices
        Laplacians of the same N.

    Returns
    -------
    a, b : numpy.ndarray of int, shape (E,)
        The links ``{a[e], b[e]}``, ``a < b`` (0-based), sorted by ``(a, b)``: the order of
        the last axis of a per-link success pattern.
    weights : numpy.ndarray, shape (graphs, E)
        ``w_e = -L[a, b]`` in each graph (0 where the link is absent).
    """
    ops = [sp.csr_array(L.operator(0) if hasattr(L, "operator") else L) for L in laplacians]
    pairs: set[tuple[int, int]] = set()
    coo = [sp.triu(op, k=1).tocoo() for op in ops]
    for c in coo:
        pairs.update((int(i), int(j)) for i, j, v in zip(c.row, c.col, c.data, strict=True)
                     if v != 0.0)
    order = sorted(pairs)
    a = np.array([p[0] for p in order], dtype=np.int64)
    b = np.array([p[1] for p in order], dtype=np.int64)
    pos = {p: e for e, p in enumerate(order)}
    W = np.zeros((len(ops), len(order)))
    for g, c in enumerate(coo):
        for i, j, v in zip(c.row, c.col, c.data, strict=True):
            if v != 0.0:
                W[g, pos[(int(i), int(j))]] = -float(v)
    return a, b, W


# ============================================================================ loops
class _State:
    """What both loops share: the ring buffer, h, the plant step, guards and records."""

    def __init__(self, kg, X0, rec, nmax, threshold, track, tol, beta0):
        runs, N, r = X0.shape
        self.r, self.N, self.runs = r, N, runs
        self.kg = kg
        self.xb = np.array(X0.transpose(2, 1, 0), dtype=np.float64, order="C")
        self.p = 0
        # h exactly as _zih_loop builds it: x_r, then + k_m x_m in m order
        h = self.xb[r - 1].copy()
        self.tmp = np.empty((N, runs))
        for m in range(r - 1):
            if kg[m] != 0.0:
                np.multiply(self.xb[m], kg[m], out=self.tmp)
                h += self.tmp
        self.h = h
        self.h0 = h.copy()
        self.nz = [(m, float(kg[m])) for m in range(r - 1) if kg[m] != 0.0]
        self.nmax = nmax
        self.threshold = threshold
        self.alive = np.ones(runs, dtype=bool)
        self.diverged_at = np.full(runs, -1, dtype=np.int64)
        self.halted_at = np.full(runs, -1, dtype=np.int64)
        self.run_max = np.full(runs, -np.inf)
        self.sat_count = np.zeros(runs, dtype=np.int64)
        self.first_sat = np.full(runs, -1, dtype=np.int64)
        self.final_beta = np.full(runs, beta0)
        self.snap_x = np.zeros((runs, N, r))
        self.snap_h = np.zeros((runs, N))
        self.track = track
        self.tol = tol
        self.last_above = None
        if track is not None:
            self.last_above = np.full(runs, -1, dtype=np.int64)
            self.last_above[_user_spread(self.xb, 0, track) > tol] = 0
        self.rec = rec
        self.jr = 0
        self.X = None if rec is None else np.empty((rec.shape[0], runs, N, r))
        self.H = None if rec is None else np.empty((rec.shape[0], runs, N))

    def x_now(self) -> np.ndarray:
        r, p = self.r, self.p
        return self.xb[[(p + m) % r for m in range(r)]].transpose(2, 1, 0)

    def record(self, j: int) -> None:
        if self.rec is not None and self.jr < self.rec.shape[0] and self.rec[self.jr] == j:
            self.X[self.jr] = self.x_now()
            self.H[self.jr] = self.h.T
            self.jr += 1

    def halt(self, j: int, suppressed_runs: np.ndarray) -> None:
        hit = suppressed_runs & (self.halted_at < 0) & self.alive
        self.halted_at[hit] = j

    def quantized(self, j: int, m: np.ndarray, sat: np.ndarray | None, runs_sel) -> None:
        self.run_max[runs_sel] = np.maximum(self.run_max[runs_sel], m)
        if sat is not None:
            self.sat_count[runs_sel] += sat
            hit = np.zeros(self.runs, dtype=bool)
            hit[runs_sel] = sat > 0
            self.first_sat[hit & (self.first_sat < 0)] = j

    def plant_step(self, j: int) -> np.ndarray:
        """(128), as in _zih_loop; returns the runs that diverged at ``j + 1``."""
        xb, r, p, h = self.xb, self.r, self.p, self.h
        dst = xb[p]
        if self.nz:
            l0, k0 = self.nz[0]
            np.multiply(xb[(p + 1 + l0) % r], -k0, out=dst)
            for m, km in self.nz[1:]:
                np.multiply(xb[(p + 1 + m) % r], km, out=self.tmp)
                dst -= self.tmp
            dst += h
        else:
            np.copyto(dst, h)
        self.p = (p + 1) % r
        bad = np.zeros(self.runs, dtype=bool)
        if dst.max() > self.threshold or dst.min() < -self.threshold:
            bad = np.any(np.abs(dst) > self.threshold, axis=0) & self.alive
            idx = np.flatnonzero(bad)
            if idx.size:
                self.snap_x[idx] = self.x_now()[idx]
                self.snap_h[idx] = h[:, idx].T
                self.xb[:, :, idx] = 0.0  # zero columns stay zero: no overflow later
                h[:, idx] = 0.0
                self.diverged_at[idx] = j + 1
                self.alive[idx] = False
        if self.last_above is not None:
            self.last_above[_user_spread(self.xb, self.p, self.track) > self.tol] = j + 1
        return bad

    def out(self) -> dict[str, Any]:
        final_x = self.x_now().copy()
        final_h = self.h.T.copy()
        dead = np.flatnonzero(self.diverged_at >= 0)
        final_x[dead] = self.snap_x[dead]
        final_h[dead] = self.snap_h[dead]
        res = {"final_x": final_x, "final_h": final_h, "h0": self.h0.T.copy(),
               "run_max": self.run_max, "sat_count": self.sat_count,
               "first_sat": self.first_sat, "diverged_at": self.diverged_at,
               "halted_at": self.halted_at, "final_beta": self.final_beta}
        if self.last_above is not None:
            res["last_above"] = self.last_above
        if self.X is not None:
            for d in dead:
                later = self.rec >= self.diverged_at[d]
                self.X[later, d] = self.snap_x[d]
                self.H[later, d] = self.snap_h[d]
            res.update(x=self.X, h=self.H)
        return res


def _switching_loop(st: _State, Ms: list[Any], St: np.ndarray, gidx: np.ndarray,
                    beta_tab: np.ndarray, K: int, ideal: bool) -> dict[str, Any]:
    """The paper's protocol with the attempt's Laplacian: ``St`` and ``gidx`` are
    ``(steps+1, runs)``; ``Ms[g]`` is ``cT L_g`` (CSR)."""
    n_att, runs = St.shape
    steps = n_att - 1
    h = st.h
    chi = np.zeros((st.N, runs))
    n = np.zeros(runs, dtype=np.int64)
    for j in range(n_att):
        ex = np.zeros(runs, dtype=bool)
        if j >= 1:
            ok = n <= st.nmax
            ex = St[j] & ok & st.alive
            st.halt(j, St[j] & ~ok)
        sel = np.flatnonzero(ex)
        if sel.size:
            # the encoder of (100) at attempt j, with _zih_loop's operations and order
            allr = sel.size == runs
            hs = h if allr else h[:, sel]
            cs = chi if allr else chi[:, sel]
            bs = beta_tab[n[sel]]
            if ideal:
                np.copyto(cs, hs)
            else:
                nu = hs - cs
                nu /= bs
                cod = np.empty_like(nu)
                m, sat = quantize_into(nu, K, cod, axis=0)
                st.quantized(j, m, sat, sel)
                cod *= bs
                cs += cod
            if not allr:
                chi[:, sel] = cs
            n[sel] += 1
        st.record(j)
        if j == steps:
            st.final_beta[:] = np.where(st.alive, beta_tab[n], st.final_beta)
            break
        if sel.size:
            # (106) with L(g(j)): the runs of each graph in one product
            gs = gidx[j, sel]
            for g in np.unique(gs):
                cols = sel[gs == g]
                if runs == 1:
                    h[:, 0] -= Ms[g] @ chi[:, 0]
                else:
                    hc = h[:, cols]
                    hc -= Ms[g] @ chi[:, cols]
                    h[:, cols] = hc
        bad = st.plant_step(j)
        if bad.any():
            st.final_beta[bad] = beta_tab[n[bad]]
            chi[:, bad] = 0.0
        if not st.alive.any():
            break
    out = st.out()
    out["final_chi"] = chi.T.copy()
    return out


def _per_link_loop(st: _State, ea: np.ndarray, eb: np.ndarray, W: np.ndarray, cT: float,
                   Se: np.ndarray, gidx: np.ndarray, beta_tab: np.ndarray, K: int,
                   ideal: bool) -> dict[str, Any]:
    """Per-link estimates and scalings: ``Se`` is ``(steps+1, E, runs)``, ``W`` the
    graphs' link weights ``(graphs, E)`` (a link absent from the attempt's graph carries
    nothing, as a failed one)."""
    n_att, E, runs = Se.shape
    steps = n_att - 1
    h = st.h
    ya = np.zeros((E, runs))  # at a: b's encoder state for link e
    yb = np.zeros((E, runs))  # at b: a's encoder state for link e
    ne = np.zeros((E, runs), dtype=np.int64)
    inc = sp.csr_array((np.r_[np.ones(E), -np.ones(E)],
                        (np.r_[ea, eb], np.r_[np.arange(E), np.arange(E)])), shape=(st.N, E))
    for j in range(n_att):
        w = W[gidx[j]].T  # (E, runs): the attempt's weights
        ex = np.zeros((E, runs), dtype=bool)
        if j >= 1:
            ok = ne <= st.nmax[None, :]
            tried = Se[j] & (w > 0.0)
            ex = tried & ok & st.alive[None, :]
            st.halt(j, np.any(tried & ~ok, axis=0))
        runs_sel = np.flatnonzero(ex.any(axis=0))
        if runs_sel.size:
            bb = beta_tab[ne]
            for y, src in ((ya, eb), (yb, ea)):
                if ideal:
                    np.copyto(y, h[src], where=ex)
                    continue
                nu = h[src] - y
                nu /= bb
                nu[~ex] = 0.0  # nothing sent: no argument, no saturation
                cod = np.empty_like(nu)
                m, sat = quantize_into(nu, K, cod, axis=0)
                st.quantized(j, m[runs_sel], None if sat is None else sat[runs_sel], runs_sel)
                cod *= bb
                np.add(y, cod, out=y, where=ex)
            ne += ex
        st.record(j)
        if j == steps:
            st.final_beta[:] = np.where(st.alive, beta_tab[ne].min(axis=0), st.final_beta)
            break
        if runs_sel.size:
            # -cT w_e (yb - ya) on a, its opposite on b, for the links that delivered
            d = np.where(ex, (cT * w) * (yb - ya), 0.0)
            h -= inc @ d
        bad = st.plant_step(j)
        if bad.any():
            st.final_beta[bad] = beta_tab[ne[:, bad]].min(axis=0)
            ya[:, bad] = 0.0
            yb[:, bad] = 0.0
        if not st.alive.any():
            break
    out = st.out()
    out["final_chi"] = None
    return out


# ============================================================================ public API
def _graph_index(value: Any, runs: int, n_att: int, graphs: int) -> np.ndarray:
    name = "graph_index"
    if value is None:
        return np.zeros((n_att, runs), dtype=np.int64)
    arr = np.asarray(value)
    if arr.dtype.kind not in "iu" or arr.ndim not in (1, 2) or arr.shape[-1] != n_att:
        raise SimulationError(
            f"must be integers of shape (steps+1,) = ({n_att},) or (runs, steps+1), got "
            f"{arr.dtype} {arr.shape}", field=_f(name))
    if arr.size and (arr.min() < 0 or arr.max() >= graphs):
        raise SimulationError(f"entries must lie in 0..{graphs - 1} (one per graph)",
                              field=_f(name))
    arr = np.broadcast_to(arr.reshape(-1, n_att), (runs, n_att)) if arr.ndim == 1 or \
        arr.shape[0] == 1 else arr
    if arr.shape[0] != runs:
        raise SimulationError(f"has {arr.shape[0]} runs, the success pattern {runs}",
                              field=_f(name))
    return np.ascontiguousarray(arr.T, dtype=np.int64)


def _link_success(value: Any, E: int) -> np.ndarray:
    name = "success"
    arr = np.asarray(value)
    if arr.dtype != np.bool_:
        raise SimulationError(f"must be a bool array, got {arr.dtype}", field=_f(name))
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] != E or arr.shape[1] < 2:
        raise SimulationError(
            f"a per-link pattern has shape (runs, steps+1, E) with E = {E} links of the "
            f"union graph and steps >= 1, got {arr.shape}", field=_f(name))
    if not arr[:, 0, :].all():
        raise SimulationError("attempt 0 (the initialisation v_0 = 0) must succeed on "
                              "every link", field=_f(name))
    return arr


def simulate_zih_beyond(
    canonical: Any,
    k: Any,
    laplacians: Any,
    *,
    x0_user: Any,
    T: float,
    c: float,
    gamma1: float,
    beta0: float,
    K: int,
    success: Any,
    per_link: bool = False,
    graph_index: Any = None,
    one_minus_gamma1: float | None = None,
    record: str | int = "summary",
    ideal: bool = False,
    consensus_tolerance: float | None = None,
    divergence_threshold: float = DIVERGENCE_THRESHOLD,
    track_consensus: bool = False,
) -> BeyondSimulation:
    """Simulate per-link DoS or a switching topology (not covered by Theorems 1-3).

    Parameters
    ----------
    canonical, k, x0_user, T, c, gamma1, beta0, K, one_minus_gamma1
        As in :func:`~zihdesign.sim.simulate_zih_linear`.
    laplacians : Laplacian-like or list of them
        The graphs (same N) the attempts choose from; one graph for per-link DoS on a
        fixed topology.
    success : array_like of bool
        ``(runs, steps+1)`` (or ``(steps+1,)``): the network-wide pattern (switching);
        with ``per_link=True``, ``(runs, steps+1, E)`` (or ``(steps+1, E)``): link e's
        pattern, e in the order of :func:`union_links`. Attempt 0 must succeed.
    per_link : bool
        Per-link DoS: per-link estimates and scalings (module docstring).
    graph_index : array_like of int, optional
        ``(steps+1,)`` or ``(runs, steps+1)``: the graph of each attempt (default 0).
    record : {"summary", "full"} or int
        ``"summary"`` (default), every attempt, or every d-th (states and h only).
    ideal, consensus_tolerance, divergence_threshold, track_consensus
        As in :func:`~zihdesign.sim.simulate_zih_linear`.

    Returns
    -------
    BeyondSimulation
        In the user's coordinates, ``covered_by_theorems = False``.

    Raises
    ------
    SimulationError
        Malformed input; ``err.field`` names the argument.
    """
    av, P, P_inv = _canonical_transform(canonical)
    r = av.shape[0]
    kg = _vector(k, "k", r - 1)
    lap_list = list(laplacians) if isinstance(laplacians, (list, tuple)) else [laplacians]
    if not lap_list:
        raise SimulationError("needs at least one graph", field=_f("laplacians"))
    laps = [_laplacian(L) for L in lap_list]
    N = laps[0].n
    for g, L in enumerate(laps):
        if L.n != N:
            raise SimulationError(f"graph {g} has {L.n} agents, graph 0 has {N}: the "
                                  "graphs must share their agents", field=_f("laplacians"))
    t_s, c_v, b0 = _scalar(T, "T"), _scalar(c, "c"), _scalar(beta0, "beta0")
    k_lev = _check_levels(K)
    g1, lg, omg = _log_gamma1(gamma1, one_minus_gamma1)
    ea, eb, W = union_links(laps)
    E = ea.shape[0]
    if per_link:
        Se = _link_success(success, E)
        S = np.concatenate([np.ones((Se.shape[0], 1), bool), Se[:, 1:].any(axis=2)], axis=1)
        batched_s = np.asarray(success).ndim == 3
    else:
        S, batched_s = _success(success)
        Se = None
    X0u, batched_x = _states(x0_user, "x0_user", N, r)
    S, X0u = _broadcast_runs(S, X0u, "x0_user")
    runs, n_att = S.shape
    steps = n_att - 1
    if Se is not None and Se.shape[0] != runs:
        Se = np.broadcast_to(Se, (runs, *Se.shape[1:]))
    gidx = _graph_index(graph_index, runs, n_att, len(laps))
    if Se is not None:  # an attempt "succeeded" where some link of its graph delivered
        S = S.copy()
        S[:, 1:] = (Se[:, 1:, :] & (W[gidx[1:]].transpose(1, 0, 2) > 0.0)).any(axis=2)
    if record not in ("summary", "full") and not (
            isinstance(record, (int, np.integer)) and not isinstance(record, bool)
            and record >= 1):
        raise SimulationError(f"must be 'summary', 'full' or an int >= 1, got {record!r}",
                              field=_f("record"))
    rec = _record_steps(record, steps)
    X0c = X0u @ P.T
    tol = (CONSENSUS_TOLERANCE_SCALE * max(1.0, float(np.max(np.abs(X0u))))
           if consensus_tolerance is None else float(consensus_tolerance))
    h0_guess = (X0c @ np.r_[kg, 1.0]).T
    nmax = _resolution_nmax(h0_guess, b0, lg, k_lev, ideal)
    # beta(n) for every count the run can reach, from the formula the paper's loop uses
    beta_tab = scaling_fn(b0, lg, np.arange(steps + 2))
    st = _State(kg, X0c, rec, nmax, float(divergence_threshold),
                np.ascontiguousarray(P_inv, float) if track_consensus else None, tol, b0)
    switching = len(laps) > 1
    if per_link:
        variant = "per-link+switching" if switching else "per-link"
        out = _per_link_loop(st, ea, eb, W, c_v * t_s,
                             np.ascontiguousarray(Se.transpose(1, 2, 0)), gidx, beta_tab,
                             k_lev, ideal)
    else:
        variant = "switching"
        Ms = [coupling_operator(L.operator(0), c_v * t_s) for L in laps]
        out = _switching_loop(st, Ms, np.ascontiguousarray(S.T), gidx, beta_tab, k_lev, ideal)

    final = out["final_x"] @ P_inv.T
    v = limit_direction(kg)
    pred = pred_err = None
    if v is not None:
        pred = (out["h0"].mean(axis=1)[:, None] * v[None, :]) @ P_inv.T
        pred_err = np.abs(final - pred[:, None, :]).max(axis=(1, 2))
    final_err = consensus_error(final)
    consensus_attempt = None
    if track_consensus:
        reached = (final_err <= tol) & (out["diverged_at"] < 0)
        consensus_attempt = np.where(reached, np.minimum(out["last_above"] + 1, steps), -1)
    x_rec = out.get("x")
    if x_rec is not None:
        x_rec = x_rec @ P_inv.T
    run_max = np.where(np.isfinite(out["run_max"]), out["run_max"], np.nan)
    if ideal:
        run_max = np.full(runs, np.nan)
    bits = None if ideal else bits_per_sample(k_lev)
    deg = np.bincount(np.r_[ea, eb], minlength=N).max() if E else 0
    link_frac = longest = None
    if Se is not None:
        present = W[gidx[1:]].transpose(1, 0, 2) > 0.0  # (runs, steps, E)
        delivered = Se[:, 1:, :] & present
        link_frac = delivered.sum(axis=(1, 2)) / np.maximum(present.sum(axis=(1, 2)), 1)
        flat = np.concatenate([np.ones((runs, 1, E), bool), delivered], axis=1)
        longest = longest_failure_run(
            np.ascontiguousarray(flat.transpose(0, 2, 1).reshape(runs * E, n_att))
        ).reshape(runs, E).max(axis=1)
    params = {
        "T": t_s, "c": c_v, "gamma1": g1, "one_minus_gamma1": omg, "beta0": b0, "K": k_lev,
        "a": av.tolist(), "k": kg.tolist(), "ideal": bool(ideal), "n_agents": N,
        "divergence_threshold": float(divergence_threshold),
        "resolution_ulps": RESOLUTION_ULPS, "P": P.tolist(), "P_inv": P_inv.tolist(),
        "variant": variant, "graphs": len(laps), "links": int(E),
    }
    return BeyondSimulation(
        scheme="zih-ideal" if ideal else "zih",
        coordinates="user",
        params=to_jsonable(params),
        batched=bool(batched_s or batched_x),
        success=S,
        final_state=final,
        final_mean_state=final.mean(axis=1),
        final_consensus_error=final_err,
        predicted_consensus_state=pred,
        prediction_error=pred_err,
        final_h=out["final_h"],
        final_chi=out["final_chi"],
        final_xhat=None,
        final_beta=out["final_beta"],
        max_quantizer_argument=run_max,
        quantizer_saturations=out["sat_count"],
        first_saturation=out["first_sat"],
        successful_transmissions=np.count_nonzero(S[:, 1:], axis=1).astype(np.int64),
        max_consecutive_losses=longest_failure_run(S),
        diverged_at=out["diverged_at"],
        halted_at=out["halted_at"],
        consensus_tolerance=tol,
        bits_per_link_per_attempt=bits,
        directed_links=2 * int(E),
        record_steps=rec,
        x=x_rec,
        h=out.get("h"),
        consensus_attempt=consensus_attempt,
        variant=variant,
        covered_by_theorems=False,
        not_covered_reason=_reason(variant),
        bits_per_agent_per_attempt=None if bits is None else
        (int(deg) * bits if per_link else bits),
        link_success_fraction=link_frac,
        longest_link_loss_run=longest,
    )
