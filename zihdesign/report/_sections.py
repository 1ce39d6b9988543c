"""The sections of a report, built from the objects the caller hands in.

Nothing here computes a design, reads a spec or builds a graph: the design, its
verification (any :class:`~zihdesign.sim.SimulationResult`), the graph, the Pareto table
and the plant equations arrive ready; this module turns them into tables, formulas and
figures.
"""

from __future__ import annotations

import io
import shlex
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from zihdesign._core.fmt import plus_minus
from zihdesign._core.warnings import warn
from zihdesign._version import __version__
from zihdesign.report._latex import _REL, _gamma1_text, _Math, fmt
from zihdesign.report._model import (
    FIG_DPI,
    MAX_DRAWN_AGENTS,
    Cell,
    PlantEquations,
    ReportFigure,
    Table,
)
from zihdesign.report._plant import _PlantSections
from zihdesign.report._plots import (
    _figure,
    plot_beta,
    plot_eso,
    plot_monte_carlo,
    plot_quantizer,
)
from zihdesign.sim._interface import run_figures

__all__: list[str] = []


def _figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=FIG_DPI, metadata={"Software": None})
    return buf.getvalue()


def _detach(fig) -> None:
    """Forget a pyplot-managed figure (``plt.close`` of a bare Figure does nothing)."""
    import matplotlib.pyplot as plt

    plt.close(fig)


class _Builder(_PlantSections):
    """Builds every section of one report (see :func:`zihdesign.report.build_report`)."""

    def __init__(self, design: Any, *, verification: Any = None, graph: Any = None,
                 graph_source: str | None = None, pareto: Any = None, pareto_note: str = "",
                 paper: tuple | None = None, equations: PlantEquations | None = None,
                 campaign: Mapping[str, Any] | None = None) -> None:
        self.d = design
        self.campaign = campaign
        self.verification = verification
        self.graph = graph
        self.graph_source = graph_source
        self.pareto = pareto
        self.pareto_note = pareto_note
        self.paper = paper
        self.equations = equations
        self.math = _Math()
        self.figures: list[ReportFigure] = []
        self.notes: list[str] = []  # problems drawing the report (shown at the end)

    # ---------------------------------------------------------------- helpers
    def add_figure(self, name: str, caption: str, make: Callable[[], Any]) -> ReportFigure | None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fig = make()
                fig = getattr(fig, "figure", fig)  # a ResultPlot wraps its Figure
                png = _figure_png(fig)
        except Exception as exc:  # one figure failing must not lose the report
            msg = f"figure '{name}' could not be drawn: {type(exc).__name__}: {exc}"
            self.notes.append(msg)
            warn(msg)
            return None
        _detach(fig)
        f = ReportFigure(name, caption, png, fig)
        self.figures.append(f)
        return f

    # ---------------------------------------------------------------- header
    def header(self) -> dict:
        d, p = self.d, self.d.parameters
        cert = d.certificate
        title = d.name or "zihdesign design"
        tx = p.transmissions_to_shrink()
        key = [
            ("agents N", fmt(d.spectrum.n)),
            ("quantizer", f"K = {p.K}: {p.levels} levels, {p.bits} bits per link and attempt"),
            ("sampling period T", f"{fmt(p.T)} s"),
            ("gain c", fmt(p.c, 10)),
            ("zooming rate γ₁", _gamma1_text(p)),
            ("β₀", fmt(p.beta0, 8)),
            ("successful transmissions for β to shrink by 10³", fmt(tx)),
        ]
        codesign = (getattr(d, "other", None) or {}).get("codesign")
        if isinstance(codesign, Mapping):
            key.append(("link weights", _codesign_text(codesign)))
        verdict = f"Theorem {cert.theorem}: {'CERTIFIED' if cert.certified else 'NOT CERTIFIED'}"
        trust = d.trust
        forged = bool(trust.forged)
        if forged:
            # a forged design.json rendered --as-stored: say so on every page (the title
            # is in every PDF page footer and the HTML/Markdown heading), and show the
            # re-derived certificate beside the stored claim
            claim = trust.stored
            title = f"FORGED/UNVERIFIED — {title}"
            verdict = (
                f"FORGED/UNVERIFIED — re-derived Theorem {cert.theorem}: "
                f"{'CERTIFIED' if cert.certified else 'NOT CERTIFIED'}; the file claims "
                f"{'CERTIFIED' if claim is not None and claim.certified else 'NOT CERTIFIED'}"
            )
        return {
            "title": title,
            "on_bound": self._on_bound_line(),
            "theorem": cert.theorem,
            "certified": bool(cert.certified) and not forged,
            "forged": forged,
            "trust_reason": trust.reason if forged else "",
            "status": "certified" if cert.certified else "not certified",
            "verdict": verdict,
            "failed": [f"{c.equation} {c.name}" for c in cert.failed],
            "key": Table.kv(key),
            "version": d.version,
        }

    def _supremum(self) -> bool:
        return bool(((self.d.extras or {}).get("objective") or {}).get("supremum"))

    def _on_bound_line(self) -> str:
        """One sentence naming the certified conditions the design sits on (or "")."""
        cert = self.d.certificate
        # strict conditions only: a non-strict one met with equality (a computed C_h is
        # the true bound) is attained, which its row says; it is no weakness of the design
        on = [c for c in cert.conditions
              if c.strict and c.meets(cert.required_margin) and c.at_bound]
        if not on:
            return ""
        what = "; ".join(f"{c.equation} {c.name}" for c in on)
        head = ("Supremum, margin 0: the design sits on the bound of " if self._supremum()
                else "On the bound: ")
        return head + what + " (relative margin ≤ 1e-6; the condition holds with no room)."

    # ---------------------------------------------------------------- graph
    def graph_section(self) -> dict:
        s = self.d.spectrum
        graph = self.graph
        fig = None
        note = ""
        if graph is not None:
            large = graph.n > MAX_DRAWN_AGENTS
            if large:
                note = (f"N = {graph.n} agents is too many to draw (more than {MAX_DRAWN_AGENTS}): "
                        "the histogram of the agents' degrees is shown instead.")
                cap = f"Degree histogram of the {graph.n}-agent communication graph."
            else:
                cap = f"The communication graph ({graph.n} agents, {graph.n_edges} edges)."

            def make():
                fig, axes = _figure((5.0, 3.0) if large else (4.6, 3.4))
                graph.plot(ax=axes[0, 0], max_nodes=MAX_DRAWN_AGENTS)
                return fig

            fig = self.add_figure("graph", cap, make)
        elif s.method == "box":
            note = (f"A spectral box, not one graph: the design is certified for every graph of "
                    f"N = {s.n} agents with λ₂ ≥ {fmt(s.lambda2_bounds[0], 10)}, λ_N ≤ "
                    f"{fmt(s.lambda_max_bounds[1], 10)} and d* ≤ {fmt(s.max_degree, 10)} "
                    "(docs/families.md); there is no graph to draw or simulate.")
        else:
            note = ("The graph is not drawn: design.json records only its spectrum, and the spec "
                    "it came from was not found. Pass graph= or spec= to draw it.")
        rows = [("agents N", fmt(s.n))]
        if graph is not None:
            deg = np.asarray(graph.degrees, dtype=float)
            rows += [("edges", fmt(graph.n_edges)),
                     ("degree min / mean / max", f"{fmt(deg.min())} / {fmt(deg.mean(), 4)} / {fmt(deg.max())}")]
        rows += [
            ("λ₂ (algebraic connectivity)", fmt(s.lambda2, 12)),
            ("λ₂ enclosure", plus_minus(*s.lambda2_bounds)),
            ("λ_N (largest Laplacian eigenvalue)", fmt(s.lambda_max, 12)),
            ("λ_N enclosure", plus_minus(*s.lambda_max_bounds)),
            ("d* (largest degree)", fmt(s.max_degree, 12)),
            ("eigenvalue method", s.method),
        ]
        if graph is not None and self.graph_source:
            rows.append(("graph drawn from", self.graph_source))
        family = getattr(self.d, "family", None)
        if family is not None:
            rows.append(("link failures", family.describe()))
        return {"figure": fig, "note": note,
                "table": Table.kv(rows, "Graph spectrum. The certificate evaluates every "
                                        "condition at the worst corner of the enclosures.")}

    # ---------------------------------------------------------------- network
    def network_section(self) -> Table:
        d, p = self.d, self.d.parameters
        syn = set(d.synthesized)

        def how(name):
            return Cell("synthesized" if name in syn else "given", "")

        omg = p.one_minus_gamma1
        ch = d.C_h or {}
        rows = [
            ("T", "sampling period (s)", fmt(p.T), Cell("given")),
            ("K", "quantizer range (20)", fmt(p.K), how("K")),
            ("2K + 1", "quantization levels", fmt(p.levels), Cell("")),
            ("bits", "per link and attempt, ⌈log₂(2K + 1)⌉", fmt(p.bits), Cell("")),
            ("c", "consensus gain", fmt(p.c, 12), how("c")),
            ("γ₁", "zooming rate of β (82)", _gamma1_text(p, short=True), how("gamma1")),
            ("1 − γ₁", "kept exactly", fmt(omg, 12), how("gamma1")),
        ]
        if p.eps0 is not None:
            rows.append(("ε₀", "existence variable of (98)", fmt(p.eps0, 10), how("eps0")))
        rows += [
            ("β₀", "initial scaling β(0)", fmt(p.beta0, 12), how("beta0")),
            ("C_h", f"bound on max_i |h_i(0)| ({ch.get('source') or 'given'})", fmt(p.C_h, 10),
             Cell("given" if ch.get("source") == "given" else "computed")),
        ]
        if ch.get("true_bound") is not None:
            over = ch.get("true_bound_over") or "the initial states"
            rows.append(("sup |h_i(0)|", f"true bound over {over}", fmt(ch["true_bound"], 10),
                         Cell("computed")))
        rows.append(("", "successful transmissions for β to shrink by 10³",
                     fmt(p.transmissions_to_shrink()), Cell("")))
        cells = [(Cell(a, "sym"), b, Cell(c, "num"), e) for a, b, c, e in rows]
        return Table.make(("symbol", "meaning", "value", "source"), cells,
                          "Network, quantizer and protocol parameters.")

    def solver_rows(self) -> list[tuple[str, str]]:
        s = self.d.solver or {}
        if not s:
            return []
        st = s.get("statuses") or {}
        return [("solver calls", fmt(s.get("calls"))),
                ("solver statuses", ", ".join(f"{k}: {v}" for k, v in st.items()) or "—"),
                ("retries / fallbacks", f"{fmt(s.get('retries'))} / {fmt(s.get('fallbacks'))}")]

    # ---------------------------------------------------------------- certificate
    def certificate_section(self) -> dict:
        cert = self.d.certificate
        rows = []
        req = cert.required_margin
        supremum = self._supremum()
        for i, c in enumerate(cert.conditions, 1):
            ok = c.meets(req)
            verdict = "pass" if ok else ("thin" if c.holds else "FAIL")
            cls = "pass" if ok else "fail"
            if ok and c.at_bound:  # holds, with no room: say so rather than a bare "pass"
                verdict = "supremum, margin 0" if supremum and c.strict else "on the bound"
                cls = "bound"
            own = c.origin != "paper"
            rows.append((
                Cell(str(i), "num"), Cell(c.equation + (" *" if own else ""), "ref"),
                Cell(c.name, "cond"),
                Cell(fmt(c.value, 10), "num"), Cell(_REL.get(c.relation, c.relation), "rel"),
                Cell(fmt(c.bound, 10), "num"), Cell(fmt(c.margin, 3), "num"),
                Cell(fmt(c.rel_margin, 3) if c.strict else "—", "num"),
                Cell(verdict, cls),
                Cell(c.decided_by, ""), Cell(c.note or "", "note"),
            ))
        caption = (
            f"Theorem {cert.theorem}: every condition, decided independently of the optimizer. "
            "The margin is in the units of the inequality (positive: it holds); the relative "
            "margin is over the condition's scale"
            + (f", and every strict condition must keep at least {fmt(req, 3)}" if req > 0 else "")
            + "."
        )
        if any(c.origin != "paper" for c in cert.conditions):
            caption += (" * zihdesign's own condition: the first interval of the proof, derived "
                        "in docs/proofs.md (not among the paper's).")
        table = Table.make(("#", "eq.", "condition", "value", "rel.", "bound", "margin",
                            "rel. margin", "holds", "decided by", "note"), rows, caption, "cert")
        notes = list(cert.notes)
        if cert.eso_headroom is not None:
            notes.append(cert.eso_headroom.describe() + " (docs/proofs.md, step 5)")
        obj = (self.d.extras or {}).get("objective") or {}
        if obj.get("supremum"):
            notes.append("margin 0: this design is the supremum and sits on a bound; its "
                         "parameters rounded for printing may not be certified.")
        return {"table": table, "notes": notes, "verdict": self.header()["verdict"],
                "n": len(cert.conditions), "n_failed": len(cert.failed)}

    # ---------------------------------------------------------------- pareto
    def pareto_section(self) -> dict | None:
        p = self.d.parameters
        table = self.pareto
        if table is None:
            if not self.pareto_note:
                return None
            return {"figure": None, "table": None, "note": self.pareto_note}
        label = f"this design, K = {p.K} ({self.d.status})"
        chosen = (p.bits, p.one_minus_gamma1, p.transmissions_to_shrink(table.shrink), label)
        paper = self.paper

        def make():
            fig, axes = _figure((9.0, 3.4), ncols=2)
            # the star at the design's own values: it need not be the table's optimum
            table.plot(ax=list(axes[0]), chosen=chosen, paper=paper)
            return fig

        fig = self.add_figure(
            "pareto",
            "Certified trade-off: bits per link against the fastest certified zooming rate "
            "1 − γ₁* (left) and against the successful transmissions for β to shrink by "
            f"{table.shrink:g} (right). Star: this design"
            + ("; square: " + str(paper[3]) if paper is not None else "") + ".", make)
        rows = [(Cell(fmt(r.K), "num"), Cell(fmt(r.levels), "num"), Cell(fmt(r.bits), "num"),
                 Cell(fmt(r.one_minus_gamma1, 6), "num"), Cell(fmt(r.c, 6), "num"),
                 Cell(fmt(r.eps0, 4), "num"), Cell(fmt(r.beta0, 6), "num"),
                 Cell(fmt(r.transmissions), "num"), Cell("★" if r.pareto else "", "pass"))
                for r in table.rows]
        t = Table.make(("K", "levels", "bits", "1 − γ₁*", "c*", "ε₀", "β₀", "transmissions", "Pareto"),
                       rows, f"Fastest certified design for each K (transmissions: successful "
                             f"transmissions for β to shrink by {table.shrink:g}).")
        return {"figure": fig, "table": t, "note": self.pareto_note}

    # ---------------------------------------------------------------- verification
    def verification_section(self) -> dict | None:
        v = self.verification
        if v is None and not self.d.verification:
            return None
        summary = v.summary() if v is not None else dict(self.d.verification)
        figs: list[ReportFigure] = []
        notes: list[str] = []
        if v is not None:
            # the tuned baseline when one was computed: the fairer comparison
            tuned = getattr(v, "baseline_tuned_trace", None)
            baseline = tuned if tuned is not None else v.baseline_trace
            which = _baseline_name(summary.get("baseline_tuned") if tuned is not None else None)
            what = ("δ_i1(kT) = x_i1 − mean_j x_j1" if self._plant_kind() == "linear"
                    else "the outputs y_i(t)")
            cap = (f"Consensus under attack: {what}; failed attempts (DoS) shaded"
                   + (f"; left: {which} on the same attack and initial states."
                      if baseline is not None else "."))
            K = self.d.parameters.K

            def consensus():
                if tuned is not None:
                    return v.trace.plot(baseline=tuned)
                return v.plot()

            made = [
                self.add_figure("consensus", cap, consensus),
                self.add_figure("beta", "The scaling function β; under DoS it is held "
                                "(zooming-in and holding)"
                                + (" while the baseline's zooms out" if baseline is not None else "")
                                + ".", lambda: plot_beta(v, baseline)),
                self.add_figure("quantizer", "Quantizer arguments of the delivered samples "
                                "against the quantizer range ±(K + 1/2): no saturation "
                                "while they stay inside.", lambda: plot_quantizer(v, K)),
            ]
            if v.signal("eso_error") is not None:
                tau0 = summary.get("eso_transient_tau0")
                made.append(self.add_figure(
                    "eso", "Extended-state-observer errors, largest over the agents, per "
                    "estimated state.", lambda: plot_eso(v, tau0=tau0)))
            if v.runs > 1:
                errs = v.final_consensus_error
                tol = summary.get("consensus_tolerance")
                made.append(self.add_figure(
                    "montecarlo", f"Final consensus errors of the {v.runs} Monte-Carlo runs.",
                    lambda: plot_monte_carlo(errs, tol)))
            figs = [f for f in made if f is not None]
        else:
            notes.append("design.json keeps the simulation summary only: pass the Verification "
                         "(zihdesign.simulate(...)) to draw the trajectories.")
        tables = [_outcome_table(summary)]
        if summary.get("aggregate") and summary.get("runs", 1) > 1:
            agg = summary["aggregate"]
            tables.append(Table.kv([(_label(k), fmt(val, 6)) for k, val in agg.items()],
                                   f"Monte-Carlo summary over {summary.get('runs', '?')} runs."))
        dos = summary.get("dos")
        if dos:
            tables.append(Table.kv([(_label(k), fmt(val) if not isinstance(val, str) else val)
                                    for k, val in dos.items()],
                                   "Attack model, seeds and horizon of the simulation."))
        return {"figures": figs, "tables": tables, "notes": notes,
                "certified": summary.get("certified", self.d.certified)}

    # ---------------------------------------------------------------- campaign
    def campaign_section(self) -> dict | None:
        """The campaign's table (one row per sweep point) and its figure, as given.

        ``self.campaign`` is ``{"summary": campaign_summary(...) dict, "figure": a
        ResultPlot or Figure or None, "source": where it came from}``.
        """
        c = self.campaign
        if not c:
            return None
        summary = c["summary"]
        params = list(summary.get("parameters", []))
        schemes = [n for n in ("zihdesign", "baseline")
                   if any(e.get(n) for e in summary["points"])]
        head = [*params, "runs"]
        for n in schemes:
            who = "" if len(schemes) == 1 else (" (ours)" if n == "zihdesign" else " (baseline)")
            head += [f"consensus{who}", f"95 % interval{who}", f"saturated{who}"]
        head.append("median final error")
        timed = any(((e.get("zihdesign") or {}).get("time_to_consensus") or {}).get("q50")
                    is not None for e in summary["points"])
        if timed:
            head.append("time to consensus, s (median [5 %, 95 %])")
        rows = []
        for e in summary["points"]:
            vals = [Cell(fmt(e["values"].get(k), 6), "num") for k in params]
            if not e.get("certified", True):
                rows.append((*vals, Cell("not certified, not simulated", "fail"),
                             *[Cell("") for _ in head[len(params) + 1:]]))
                continue
            row = [*vals, Cell(fmt(e["runs"]), "num")]
            for n in schemes:
                st = e.get(n) or {}
                rate, iv = st.get("consensus_rate"), st.get("consensus_interval")
                row += [Cell("—" if rate is None else f"{st['consensus']}/{st['runs']} = "
                             f"{fmt(rate, 4)}", "num"),
                        Cell("—" if iv is None else f"[{fmt(iv[0], 4)}, {fmt(iv[1], 4)}]",
                             "num"),
                        Cell(fmt(st.get("saturation_rate"), 4), "num")]
            med = ((e.get("zihdesign") or {}).get("final_consensus_error") or {}).get("q50")
            row.append(Cell(fmt(med, 4), "num"))
            if timed:
                q = (e.get("zihdesign") or {}).get("time_to_consensus") or {}
                row.append(Cell("—" if q.get("q50") is None else
                                f"{fmt(q['q50'], 4)} [{fmt(q['q05'], 4)}, {fmt(q['q95'], 4)}]",
                                "num"))
            rows.append(tuple(row))
        total = summary.get("runs", sum(e["runs"] for e in summary["points"]))
        table = Table.make(head, rows, f"Campaign{' ' + str(c['source']) if c.get('source') else ''}"
                           f": {total} runs; consensus rate with its Wilson score 95 % interval, "
                           "runs with at least one quantizer saturation, median final "
                           "consensus error of our scheme"
                           + (" and its time to consensus (from the attempt on which the "
                              "error stays within tolerance) over the runs that reached it"
                              if timed else "") + ".")
        fig = None
        if c.get("figure") is not None:
            given = c["figure"]
            fig = self.add_figure(
                "campaign", "Consensus rate of the campaign's runs with its 95 % Wilson "
                "interval against the swept parameter"
                + (" (the paper's ~0.07 breakdown of the baseline and Remark 8's bound "
                   "marked)" if params == ["dos_level"] else "") + ".", lambda: given)
        return {"table": table, "figure": fig}

    def _plant_kind(self) -> str | None:
        """``"linear"``, ``"strict-feedback"`` or None, from the design's plant block."""
        plant = self.d.plant or {}
        if plant.get("type"):
            return plant["type"]
        if "A" in plant:
            return "linear"
        return "strict-feedback" if plant or self.d.extras.get("normal_form") else None

    # ---------------------------------------------------------------- reproducibility
    def reproducibility_section(self) -> Table:
        rep = self.d.extras.get("reproducibility") or {}
        rows: list[tuple[str, Any]] = [("zihdesign (design)", self.d.version),
                                       ("zihdesign (report)", __version__)]
        if rep.get("spec_sha256"):
            rows.append(("spec SHA-256", Cell(rep["spec_sha256"], "code hash")))
        cmd = rep.get("command")
        if cmd:
            rows.append(("command", Cell(shlex.join(str(c) for c in cmd)
                                         if isinstance(cmd, list) else str(cmd), "code")))
        if rep.get("python"):
            rows.append(("Python", rep["python"]))
        pk = rep.get("packages") or {}
        if pk:
            rows.append(("packages", ", ".join(f"{k} {v}" for k, v in pk.items())))
        summary = None
        if self.verification is not None:
            summary = self.verification.summary()
        elif self.d.verification:
            summary = self.d.verification
        if summary and summary.get("dos"):
            dos = summary["dos"]
            for key, lab in (("seed", "DoS pattern seed"), ("initial_states_seed", "initial states seed"),
                             ("runs", "Monte-Carlo runs"), ("steps", "attempts simulated")):
                if key in dos:
                    rows.append((lab, fmt(dos[key])))
        rows += self.solver_rows()
        rows.append(("synthesized", ", ".join(self.d.synthesized) or "nothing (given parameters)"))
        return Table.kv([(k, v if isinstance(v, Cell) else Cell(str(v), "")) for k, v in rows],
                        "What it takes to make this design again.")


_LABELS = {
    "status": "status",
    "diverged_at": "diverged at",
    "horizon": "horizon (s)",
    "final_time": "final time (s)",
    "attempts": "transmission attempts",
    "successful_transmissions": "successful transmissions",
    "dos_fraction": "DoS fraction (failed attempts)",
    "max_consecutive_losses": "longest run of losses",
    "bits_per_link_per_attempt": "bits per link and attempt",
    "quantizer_saturations": "quantizer saturations (|argument| > K + 1/2)",
    "max_quantizer_argument": "largest |quantizer argument|",
    "final_consensus_error": "final consensus error max_ij ‖x_i − x_j‖∞",
    "final_consensus_error_rho": "final consensus error in ρ",
    "consensus_tolerance": "consensus tolerance",
    "consensus_reached": "consensus reached",
    "final_mean_state": "final mean state",
    "predicted_consensus_state": "predicted consensus state (127)",
    "final_mean_rho": "final mean ρ",
    "eso_transient_tau0": "ESO transient τ₀ (s)",
    "eso_error_after_transient": "largest ESO error after τ₀",
    "eso_error_after_transient_by_state": "largest ESO error after τ₀, per state",
    "eso_saturation_after_transient": "ESO saturation after τ₀",
    "eso_saturation_count_after_transient": "ESO saturations after τ₀",
    "consensus_rate": "consensus rate",
    "runs_reaching_consensus": "runs reaching consensus",
    "worst_final_consensus_error": "worst final consensus error",
    "median_final_consensus_error": "median final consensus error",
    "runs_with_saturation": "runs with quantizer saturation",
    "diverged_runs": "diverged runs",
    "mean_dos_fraction": "mean DoS fraction",
}
_SKIP = {"dos", "baseline", "aggregate", "scheme", "certified", "runs", "format_version",
         "baseline_tuned", "bits"}


def _baseline_name(tuned: Any) -> str:
    """Which baseline a comparison shows: the tuned one (its parameters) or the table's."""
    if isinstance(tuned, Mapping) and tuned.get("parameters"):
        p = tuned["parameters"]
        return (f"the Feng–Ishii baseline tuned under this attack (γ₂ = {fmt(p['gamma2'], 4)}, "
                f"K = {p['K']}, K_c = [{', '.join(fmt(x, 4) for x in p['Kc'])}]; "
                "not the [baseline] table's parameters)")
    return "the Feng–Ishii baseline with the [baseline] table's parameters"


def _codesign_text(block: Mapping[str, Any]) -> str:
    """One line on co-designed link weights (docs/codesign.md) for the key table."""
    if block.get("uniform_optimal"):
        return "uniform: already optimal for the objective on this edge set (SDP search)"
    ratio = (block.get("gain") or {}).get("one_minus_gamma1_ratio")
    shown = fmt(ratio, 4) if isinstance(ratio, (int, float)) else "?"
    return f"co-designed by an SDP search: 1 − γ₁ × {shown} over uniform weights"


def _label(key: str) -> str:
    return _LABELS.get(key, key.replace("_", " "))


def _summary_value(v: Any) -> str:
    if isinstance(v, list) and v and all(isinstance(x, (bool, np.bool_)) for x in v):
        return f"{sum(bool(x) for x in v)} of {len(v)} runs"
    if isinstance(v, list) and len(v) > 6 and all(isinstance(x, (int, float)) or x is None for x in v):
        xs = [x for x in v if x is not None]
        if not xs:
            return "—"
        return f"{fmt(min(xs))} … {fmt(max(xs))} over {len(v)} runs"
    if isinstance(v, list) and v and isinstance(v[0], list) and len(v) > 3:
        return f"per run ({len(v)} runs; see simulation.json)"
    if isinstance(v, dict):  # e.g. the ESO settings: "eps = 0.003, l = [4, 6, 4, 1], ..."
        return ", ".join(f"{k} = {_summary_value(x)}" for k, x in v.items())
    return fmt(v, 8)


def _one_run(s: Any) -> Any:
    """simulation.json 2 keeps one run's figures as lists of one: show the figures."""
    # a Verification's summary() is a read-only Mapping (not a dict), design.json's a dict
    if not isinstance(s, Mapping) or s.get("runs") != 1:
        return s
    return run_figures(s)


def _outcome_table(summary: dict) -> Table:
    summary = _one_run(summary)
    tuned = summary.get("baseline_tuned")
    tuned = tuned if isinstance(tuned, Mapping) and "final_consensus_error" in tuned else None
    base = _one_run(tuned if tuned is not None else summary.get("baseline"))
    keys = [k for k in _LABELS if k in summary or (base and k in base)]
    keys += [k for k in summary if k not in _LABELS and k not in _SKIP]
    keys = [k for k in keys if k not in _SKIP]
    rows = []
    for k in keys:
        row = [_label(k), Cell(_summary_value(summary.get(k)), "num")]
        if base is not None:
            row.append(Cell(_summary_value(base.get(k)), "num"))
        rows.append(row)
    ours = "zooming-in and holding"
    if base is not None:
        header = ("figure", ours, "Feng–Ishii baseline" + (", tuned" if tuned else ""))
        cap = (f"Simulation outcome beside {_baseline_name(tuned)} (zooming-in/zooming-out) "
               "on the same attack and initial states.")
        bits = summary.get("bits")
        if isinstance(bits, Mapping):
            theirs = bits.get("baseline_tuned" if tuned else "baseline")
            cap += (f" Bits per link and attempt: ours {bits.get('zih')}, the baseline's "
                    f"{theirs}" + (" (equal bits)" if bits.get("equal_bits") else "") + ".")
    else:
        header = ("figure", ours)
        cap = "Simulation outcome."
    if summary.get("certified") is False:
        cap += " The simulated design is not certified: a good run does not prove it."
    return Table.make(header, rows, cap, "kv")
