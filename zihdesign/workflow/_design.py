"""The result of :func:`zihdesign.design`: parameters, certificate and what led to them."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zihdesign._core.budget import MAX_DESIGN_JSON_BYTES
from zihdesign._core.fmt import Summary, number
from zihdesign._core.io import check_outputs, parse_json, read_json, write_atomic
from zihdesign._version import __version__
from zihdesign.dos import make_dos_model
from zihdesign.errors import GraphError, SpecError
from zihdesign.graph import Graph, Spectrum, link_failure_family
from zihdesign.parameters import ProtocolParameters
from zihdesign.report import plot_design, render_html, write_report
from zihdesign.sim._interface import run_figures
from zihdesign.spec import MAX_SPEC_BYTES, dump_spec_toml
from zihdesign.theorems import Certificate, FamilyCertificate
from zihdesign.workflow._blocks import (
    ChBound,
    EsoBlock,
    GainsBlock,
    Provenance,
    SolverInfo,
    VerificationRecord,
    codesign_lines,
)
from zihdesign.workflow._export import export_design
from zihdesign.workflow._horizon import Horizon, horizon_of
from zihdesign.workflow._native import to_spec
from zihdesign.workflow._problem import Problem, box_spectrum, build_graph
from zihdesign.workflow._reporting import report_inputs
from zihdesign.workflow._trust import Trust, recheck, recheck_family, validate

__all__ = ["Design"]


#: The design.json keys :meth:`Design.from_dict` reads itself; the others go through
#: ``extras`` (typed blocks for gains, reproducibility, objective, normal_form, eso; any
#: further key kept verbatim in ``other``).
_TOP_KEYS = (
    "zihdesign_version",
    "name",
    "graph",
    "parameters",
    "synthesized",
    "C_h",
    "certificate",
    "solver",
    "plant",
    "verification",
)
#: The set's file digests: checked by from_json, rewritten on save (never kept).
_OUTPUTS = "outputs"


def _block(value, cls, what: str):
    """``value`` as a ``cls`` block: kept if it is one, parsed if it is a mapping."""
    if value is None or isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls.from_dict(value)
    raise SpecError(f"must be an object, got {type(value).__name__}", field=f"design.json:{what}")


def _plain(value, what: str) -> dict | None:
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise SpecError(f"must be an object, got {type(value).__name__}", field=f"design.json:{what}")
    return dict(value)


def _verification(value, simulation) -> VerificationRecord | None:
    if simulation is not None:
        return VerificationRecord(run=simulation)
    if value is None or isinstance(value, VerificationRecord):
        return value
    if isinstance(value, Mapping):
        return VerificationRecord.from_dict(value)
    return VerificationRecord(run=value)  # a Verification of this session


def _stored_graph(block: Mapping) -> Graph:
    """The graph of a design.json ``graph.edges`` list (field errors name design.json)."""
    try:
        return Graph.from_edges(block["edges"], n=block["N"], where="design.json:graph.edges")
    except GraphError as exc:
        where = exc.field or "graph.edges"
        msg = str(exc).removeprefix(f"{where}: ")
        if not where.startswith("design.json:"):
            where = f"design.json:{where}"
        raise SpecError(msg, field=where) from None


def _family_at_hand(block, spec, graph, spectrum):
    """The link-failure family a loaded ``family`` block claims, rebuilt from the graph
    at hand (None without a graph, or when the block's k is malformed: validated later)."""
    if not isinstance(block, Mapping):
        return None
    k = block.get("k")
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        return None
    if isinstance(spec, Problem):
        if spec.family is not None and spec.family.k == k:
            return spec.family
        if not spec.has_graph:
            return None
        return link_failure_family(spec.graph, k, spectrum=spec.spectrum)
    if graph is None:
        return None
    return link_failure_family(graph, k, spectrum=spectrum)


@dataclass(frozen=True, eq=False, init=False)
class Design:
    """A protocol design: certified parameters with everything needed to trust them.

    Attributes
    ----------
    name : str or None
        The spec's name.
    spectrum : Spectrum
        lambda2, lambda_N, d* of the graph.
    parameters : ProtocolParameters
    certificate : Certificate
        ``certificate.certified`` says whether the chosen theorem certifies the design.
    synthesized : tuple of str
        The parameters the toolbox chose (the rest came from the spec).
    C_h : ChBound
        The C_h used and where it came from (``value``, ``source``, ``true_bound``).
    solver : SolverInfo
        How the synthesis found the parameters (empty for :func:`~zihdesign.check`).
    plant : dict or None
        The agent model (and its canonical form) as JSON.
    verification : VerificationRecord or None
        The verification, held once: the live :class:`~zihdesign.Verification` of this
        session, or the summary stored in a design.json.
    gains : GainsBlock or None
        How k was chosen.
    eso : EsoBlock or None
        The ESO settings (eps, l, M) of a strict-feedback design and how they were found.
    objective : dict or None
        The synthesis objective and margin.
    normal_form : dict or None
        The normal form (32) of a strict-feedback plant, as text.
    provenance : Provenance or None
        Spec hash, Python and package versions and the command (``reproducibility``).
    other : dict
        Further top-level keys of a loaded design.json, kept as they are.
    version : str
        The zihdesign version that made the design.
    trust : Trust
        ``computed`` for a design made in this session; for a loaded design.json
        ``verified`` or ``forged`` (see :meth:`from_dict` and docs/design-json.md).
        ``certificate`` of a loaded design is always the re-derived one; the stored
        claim is ``trust.stored``.
    problem : Problem or None
        The problem the design was made from in this session (not serialized): the
        report draws its graph and later simulations reuse it.
    family : FamilyCertificate or None
        ``[design] tolerate_link_failures = k``: the verdict on every graph left by at
        most k link failures (design.json ``family``); :attr:`certified` needs it too.

    Notes
    -----
    The constructor also takes the 0.1.0 forms: dicts for the blocks, and ``extras``
    (a dict with ``gains``, ``reproducibility``, ``objective``, ``normal_form``,
    ``eso`` and further keys), which is split into the typed blocks.
    """

    name: str | None
    spectrum: Spectrum
    parameters: ProtocolParameters
    certificate: Certificate
    synthesized: tuple[str, ...]
    C_h: ChBound
    solver: SolverInfo
    plant: dict | None
    verification: VerificationRecord | None
    gains: GainsBlock | None
    eso: EsoBlock | None
    objective: dict | None
    normal_form: dict | None
    provenance: Provenance | None
    other: dict
    version: str
    trust: Trust = field(repr=False, compare=False)
    problem: Any = field(repr=False, compare=False)
    family: FamilyCertificate | None = None

    def __init__(
        self,
        name: str | None,
        spectrum: Spectrum,
        parameters: ProtocolParameters,
        certificate: Certificate,
        synthesized: Sequence[str] = (),
        C_h: ChBound | Mapping | None = None,
        solver: SolverInfo | Mapping | None = None,
        plant: Mapping | None = None,
        verification: Any = None,
        extras: Mapping | None = None,
        version: str = __version__,
        *,
        gains: GainsBlock | Mapping | None = None,
        eso: EsoBlock | Mapping | None = None,
        objective: Mapping | None = None,
        normal_form: Mapping | None = None,
        provenance: Provenance | Mapping | None = None,
        other: Mapping | None = None,
        trust: Trust | None = None,
        problem: Any = None,
        simulation: Any = None,
        family: FamilyCertificate | Mapping | None = None,
    ) -> None:
        blocks: dict[str, Any] = {
            "gains": gains,
            "reproducibility": provenance,
            "objective": objective,
            "normal_form": normal_form,
            "eso": eso,
            "family": family,
        }
        rest = dict(other or {})
        for key, value in (extras or {}).items():
            if key in blocks:
                blocks[key] = value
            elif key != _OUTPUTS:
                rest[key] = value
        if C_h is None:
            C_h = ChBound(parameters.C_h, "given")
        put = object.__setattr__
        put(self, "name", name)
        put(self, "spectrum", spectrum)
        put(self, "parameters", parameters)
        put(self, "certificate", certificate)
        put(self, "synthesized", tuple(synthesized))
        put(self, "C_h", _block(C_h, ChBound, "C_h"))
        put(self, "solver", _block(solver, SolverInfo, "solver") or SolverInfo())
        put(self, "plant", None if plant is None else _plain(plant, "plant"))
        put(self, "verification", _verification(verification, simulation))
        put(self, "gains", _block(blocks["gains"], GainsBlock, "gains"))
        put(self, "eso", _block(blocks["eso"], EsoBlock, "eso"))
        put(self, "objective", _plain(blocks["objective"], "objective"))
        put(self, "normal_form", _plain(blocks["normal_form"], "normal_form"))
        put(self, "provenance", _block(blocks["reproducibility"], Provenance, "reproducibility"))
        put(self, "other", rest)
        put(self, "version", str(version))
        put(self, "trust", trust or Trust("computed", "made in this session by zihdesign"))
        put(self, "problem", problem)
        put(self, "family", _block(blocks["family"], FamilyCertificate, "family"))

    @property
    def extras(self) -> dict[str, Any]:
        """The further design.json blocks as 0.1.0 dicts (``gains``, ``reproducibility``,
        ``objective``, ``normal_form``, ``eso``, ...); a fresh dict each time."""
        out: dict[str, Any] = {
            "gains": None if self.gains is None else self.gains.to_dict(),
            "reproducibility": None if self.provenance is None else self.provenance.to_dict(),
        }
        if self.objective:
            out["objective"] = dict(self.objective)
        if self.normal_form is not None:
            out["normal_form"] = dict(self.normal_form)
        if self.eso is not None:
            out["eso"] = self.eso.to_dict()
        if self.family is not None:
            out["family"] = self.family.to_dict()
        out.update(self.other)
        return out

    @property
    def simulation(self) -> Any:
        """The :class:`~zihdesign.Verification` of this session (None when loaded or unverified)."""
        return None if self.verification is None else self.verification.run

    @property
    def certified(self) -> bool:
        """Whether the certificate holds (and, for a family design, every member's)."""
        return self.certificate.certified and (self.family is None or self.family.certified)

    @property
    def status(self) -> str:
        """``"certified"`` or ``"not certified"``."""
        return "certified" if self.certified else "not certified"

    def spec_toml(self) -> str:
        """The spec of this design as TOML text, to make it again with the CLI.

        Native objects (a networkx graph, a python-control plant, numpy arrays) appear
        as the tables they were converted to, so ``load_spec(design.spec_toml())`` is the
        spec the design was made from and ``zihdesign design spec.toml`` remakes it.

        Returns
        -------
        str
            The text recorded in design.json (``reproducibility.spec_toml``), else the
            spec of this session's problem written out.

        Raises
        ------
        SpecError
            A loaded design.json that records no spec text: written before it was
            recorded, or its spec longer than :data:`~zihdesign.spec.MAX_SPEC_BYTES`
            (field ``design.json:reproducibility``).
        """
        if self.provenance is not None and self.provenance.spec_toml is not None:
            return self.provenance.spec_toml
        if self.problem is not None:
            return dump_spec_toml(self.problem.spec)
        raise SpecError(
            "this design.json records no spec text (written by an older zihdesign, or "
            f"the spec's TOML is longer than {MAX_SPEC_BYTES:,} bytes); use the spec file "
            "it was made from",
            field="design.json:reproducibility",
        )

    def to_dict(self) -> dict[str, Any]:
        """The design.json content."""
        out = {
            "zihdesign_version": self.version,
            "name": self.name,
            "graph": self._graph_block(),
            "parameters": self.parameters.to_dict(),
            "synthesized": list(self.synthesized),
            "C_h": self.C_h.to_dict(),
            "certificate": self.certificate.to_dict(),
            "solver": self.solver.to_dict(),
            "plant": self.plant,
            "verification": None if self.verification is None else self.verification.to_dict(),
        }
        out.update(self.extras)
        horizon = self.horizon()
        if horizon is not None:
            out["horizon"] = horizon.to_dict()
        return out

    def _graph_block(self) -> dict[str, Any]:
        """The spectrum, and the weighted edges of a co-designed graph (docs/codesign.md)."""
        out = self.spectrum.to_dict()
        codesign = self.other.get("codesign")
        if isinstance(codesign, Mapping) and isinstance(codesign.get("edges"), list):
            out["edges"] = [list(e) for e in codesign["edges"]]
        return out

    def horizon(self, dos=None, *, tolerance: float | None = None) -> Horizon | None:
        """The predicted successful transmissions (and attempts) to reach the consensus
        tolerance (see :mod:`zihdesign.workflow._horizon`; a conservative bound).

        Parameters
        ----------
        dos : DosModel or dict, optional
            The attack whose expected attempts to give (a :class:`~zihdesign.dos.DosModel`
            or a ``[dos]`` table); default the spec's.
        tolerance : float, optional
            Default ``[simulate] tolerance`` or the simulator's.

        Returns
        -------
        Horizon or None
            None for a loaded design.json that stored no horizon (made before 0.2).
        """
        if isinstance(dos, Mapping):
            dos = make_dos_model(dos)
        if self.problem is not None:
            try:
                return horizon_of(self.problem, self, tolerance=tolerance, dos=dos)
            except (ArithmeticError, ValueError):  # e.g. an uncertified gamma1 >= 1: none
                return None
        stored = self.other.get("horizon")
        if not isinstance(stored, Mapping) or tolerance is not None:
            return None
        try:
            h = Horizon.from_dict(stored)
        except (KeyError, TypeError, ValueError):
            return None
        return h.with_dos(dos, self.parameters.T) if dos is not None else h

    def to_json(self, path: str | Path | None = None, *, indent: int = 2) -> str:
        """JSON text of :meth:`to_dict`; also written to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=indent, allow_nan=True)
        if path is not None:
            write_atomic(path, text + "\n")
        return text

    @classmethod
    def from_dict(cls, d: dict, *, spec=None, graph=None) -> Design:
        """Rebuild a design from design.json content, re-checking what it claims.

        Every field is validated first (types, ranges, the length of ``k``); then the
        certificate is derived again from the stored spectrum enclosure, parameters and
        C_h with :func:`zihdesign.theorems.certify` and compared with the stored one.
        With ``spec`` or ``graph`` the spectrum is also recomputed from the graph and
        compared. The outcome is in ``trust``; ``certificate`` is the re-derived one.

        Parameters
        ----------
        d : dict
            design.json content.
        spec : Problem, Spec, path or TOML text, optional
            The spec the design came from (its graph is rebuilt for the spectrum check;
            a :class:`Problem` brings its spectrum, solved when it was built).
        graph : Graph, optional
            The communication graph (instead of ``spec``).

        Raises
        ------
        SpecError
            A field is missing, of the wrong type, out of range or over budget (the
            message names it, e.g. ``design.json:graph.N``). A forged certificate is
            not an error here: it is reported by ``trust`` (``zihdesign report``
            refuses it).
        """
        validate(d)
        spectrum = Spectrum.from_dict(d["graph"])
        params = ProtocolParameters.from_dict(d["parameters"])
        try:
            stored = Certificate.from_dict(d["certificate"], parameters=params, spectrum=spectrum)
        except (KeyError, TypeError) as exc:
            raise SpecError(f"malformed condition ({exc})", field="design.json:certificate") from None
        fresh_spectrum = None
        if isinstance(spec, Problem):
            fresh_spectrum = spec.spectrum  # solved when the problem was built
        elif graph is None and spec is not None:
            section = to_spec(spec).graph
            fresh_spectrum = box_spectrum(section)  # a spectral box: no graph to build
            if fresh_spectrum is None:
                graph = build_graph(section)
        if graph is None and fresh_spectrum is None and d["graph"].get("edges") is not None:
            # a co-designed graph travels with its weights: recompute its spectrum
            graph = _stored_graph(d["graph"])
        if graph is not None and fresh_spectrum is None:
            fresh_spectrum = graph.spectrum()
        trust, cert = recheck(d, params, spectrum, stored, fresh_spectrum=fresh_spectrum)
        trust, family = recheck_family(
            d, params, trust, family=_family_at_hand(d.get("family"), spec, graph, fresh_spectrum)
        )
        verification = d.get("verification")
        if verification is not None and not isinstance(verification, Mapping):
            raise SpecError(
                f"must be an object, got {type(verification).__name__}",
                field="design.json:verification",
            )
        return cls(
            d.get("name"),
            spectrum,
            params,
            cert,
            tuple(d.get("synthesized", ())),
            ChBound.from_dict(d.get("C_h", {})),
            SolverInfo.from_dict(d.get("solver") or {}),
            d.get("plant"),
            verification,
            # the family block is the re-derived one (or the checked claim), never the raw
            {k: v for k, v in d.items() if k not in _TOP_KEYS and k != "family"},
            str(d.get("zihdesign_version", __version__)),
            trust=trust,
            family=family,
        )

    @classmethod
    def from_json(cls, source: str | Path, *, spec=None, graph=None) -> Design:
        """Read a design.json file (or JSON text) and re-check it (see :meth:`from_dict`).

        Files larger than 16 MiB are refused before they are read. When the file has an
        ``outputs`` block (it was published with a report set), the sha256 of every
        listed companion is checked first.

        Raises
        ------
        SpecError
            The file is too large or a field is invalid.
        OutputError
            The file is missing, not UTF-8, not JSON, nested too deeply, or a companion
            listed in ``outputs`` does not belong to it.
        """
        p = Path(source) if not str(source).lstrip().startswith("{") else None
        if p is None:
            text = str(source)
            if len(text) > MAX_DESIGN_JSON_BYTES:
                raise SpecError(
                    f"design JSON text is {len(text)} characters > budget "
                    f"{MAX_DESIGN_JSON_BYTES}",
                    field="design.json",
                )
            return cls.from_dict(parse_json(text, what="design JSON"), spec=spec, graph=graph)
        if p.is_file() and p.stat().st_size > MAX_DESIGN_JSON_BYTES:
            raise SpecError(
                f"{p} is {p.stat().st_size} bytes > budget {MAX_DESIGN_JSON_BYTES} (16 MiB); a "
                "design.json is a few kB",
                field="design.json",
            )
        d = read_json(p)
        check_outputs(p.parent, d, p.name)
        return cls.from_dict(d, spec=spec, graph=graph)

    def summary(self) -> Summary:
        """The design.json figures, printing as the readable lines the CLI shows."""
        p = self.parameters
        s = self.spectrum
        lines = [
            f"zihdesign {self.version} — {self.name or 'design'}",
            f"graph: N = {s.n}, lambda2 = {s.lambda2:.10g}, lambda_N = {s.lambda_max:.10g}, "
            f"d* = {s.max_degree:g} ({s.method})",
            f"quantizer: K = {p.K}, {p.levels} levels, {p.bits} bits per link and attempt; T = {p.T:g} s",
            f"c = {p.c:.10g}, gamma1 = {p.gamma1:.12g} (1 - gamma1 = {p.one_minus_gamma1:.6g}), "
            f"beta0 = {p.beta0:.6g}, C_h = {p.C_h:.6g}"
            + (f", eps0 = {p.eps0:.6g}" if p.eps0 is not None else ""),
            f"k = {list(p.k)}; synthesized: {', '.join(self.synthesized) or 'nothing'}",
            f"successful transmissions to shrink beta by 10^3: {p.transmissions_to_shrink():.6g}",
        ]
        horizon = self.horizon()
        if horizon is not None:
            lines.append(horizon.line())
        obj = self.objective
        if obj:
            line = f"objective: {obj['objective']}, margin {obj['margin']:g}"
            if obj.get("supremum"):
                line += " (the supremum: the design sits on a bound; rounded values may not certify)"
            if "transmissions_to_precision" in obj:
                line += (
                    f"; {obj['transmissions_to_precision']:.6g} successful transmissions until "
                    f"beta <= {obj['precision']:.6g}"
                )
            if "gamma1_max" in obj:
                line += f"; fewest levels with gamma1 <= {obj['gamma1_max']:g}"
            lines.append(line)
        codesign = self.other.get("codesign")
        if isinstance(codesign, Mapping):
            lines += codesign_lines(codesign)
        lines.append(self.certificate.table())
        beyond = getattr(self.problem, "beyond", None)
        if beyond is not None:  # docs/beyond.md: simulated, never certified
            lines.append(f"NOT covered: the certificate is the one of [graph] under a "
                         f"network-wide attack; the spec's {beyond.kind()} is not covered "
                         "by Theorems 1-3 (simulate or campaign it: docs/beyond.md)")
        if self.family is not None:
            lines.append(self.family.describe())
        if self.trust.forged:
            # a loaded design.json whose stored certificate does not match: say it first
            lines.insert(1, f"FORGED/UNVERIFIED: {self.trust.reason}")
        eso = None if self.eso is None else self.eso.to_dict()
        if eso:
            lines.append(
                f"ESO: eps = {number(eso.get('eps'))}, l = {number(eso.get('l'))}, M = "
                f"{number([float(m) for m in eso.get('M') or []], 4)} (given: "
                f"{', '.join(eso.get('given') or []) or 'none'})"
            )
            for msg in (eso.get("bounds") or {}).get("messages") or []:
                lines.append(f"  bound: {msg}")
            tuning = eso.get("tuning")
            if tuning:
                for t in tuning.get("trials", []):
                    lines.append(
                        f"  eps = {t.get('eps'):<8g} success rate {t.get('success_rate', 0):.2f}"
                        + (f"  ({t.get('failures')})" if t.get("failures") else "")
                    )
                lines.append(f"  chosen eps: {number(tuning.get('chosen'))}")
        if self.verification:
            v = self.verification.summary()
            if v.get("runs") == 1:  # one run's figures, not lists of one (simulation.json 2)
                v = run_figures(v)
            lines.append(
                f"verification: consensus_reached = {v.get('consensus_reached')}, "
                f"final consensus error = {number(v.get('final_consensus_error'))}, "
                f"quantizer saturations = {number(v.get('quantizer_saturations'))}, "
                f"DoS fraction = {number(v.get('dos_fraction'))}"
            )
        return Summary(self.to_dict(), lines[1:], title=lines[0])

    def report(self, path: str | Path, *, spec=None, graph=None, pareto=None, problem=None,
               campaign=None, **kw) -> dict:
        """Write report.html, report.md and report.pdf into the folder ``path``.

        The report is given what this session already has: the verification run and
        the problem the design was made from (its graph and plant: nothing is rebuilt
        from the spec). ``spec``, ``graph``, ``pareto`` and ``problem`` go to
        :func:`zihdesign.workflow.report_inputs`; further keyword arguments
        (``verification``, ``paper``, ``formats``, ``index``, or any of what
        ``report_inputs`` returns, e.g. ``graph_source``) to
        :func:`zihdesign.report.write_report`. ``campaign`` (a
        :class:`~zihdesign.Campaign`) adds a section with its summary table and figure.
        """
        kw.setdefault("verification", self.simulation)
        inputs = report_inputs(self, spec=spec, graph=graph, pareto=pareto,
                               problem=problem if problem is not None else self.problem,
                               campaign=campaign)
        return write_report(self, path, **{**inputs, **kw})  # what the caller gave wins

    def export_c(self, directory: str | Path, *, allow_uncertified: bool = False):
        """Write one agent's protocol as a self-contained C99 library into ``directory``.

        The files are ``zih_agent.h`` (the design constants, the agent struct, no malloc,
        no mutable global, no I/O), ``zih_agent.c`` (encoder, decoders, scaling table,
        holding rule, consensus input and, for linear designs, the agent's plant model),
        ``zih_sim.c`` (linear designs: the whole network on standard input/output),
        ``zih_test.c``, a ``Makefile`` (``make``, ``make check``), a ``README.md`` with
        the call sequence, and ``export.json`` listing their sha256. The C performs the
        Python simulator's float64 operations in the same order (docs/deploy.md).

        Parameters
        ----------
        directory : str or Path
            The output folder (created; the set is published atomically).
        allow_uncertified : bool
            Export a design whose certificate does not hold (or a forged design.json).

        Returns
        -------
        CExport
            The files written and the library's constants.

        Raises
        ------
        SpecError
            The design is not certified (field ``export.status``), its K needs more than
            :data:`~zihdesign.codegen.BITS_MAX` bits (``export.K``), or its scaling table
            would be too long (``export.gamma1``).
        OutputError
            The folder cannot be written.
        """
        return export_design(self, directory, allow_uncertified=allow_uncertified)

    def _repr_html_(self) -> str:
        return render_html(self)

    def plot(self, **kw):
        """The certificate margins: one bar per condition, relative to its bound.

        Keyword arguments go to :func:`zihdesign.report.plot_design` (``ax``). The
        trajectories of a verification are ``design.simulation.plot()``.

        Returns
        -------
        ResultPlot
            A pyplot figure (Jupyter displays it), its axes and bars.
        """
        return plot_design(self, **kw)

    def __repr__(self) -> str:
        p = self.parameters
        return (
            f"Design({self.name!r}, theorem={self.certificate.theorem}, {self.status}, "
            f"K={p.K}, c={p.c:.6g}, gamma1=1-{p.one_minus_gamma1:.6g}, beta0={p.beta0:.6g})"
        )
