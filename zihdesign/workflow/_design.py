"""The result of :func:`zihdesign.design`: parameters, certificate and what led to them."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zihdesign._core.budget import MAX_DESIGN_JSON_BYTES
from zihdesign._version import __version__
from zihdesign.errors import SpecError
from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters
from zihdesign.theorems import Certificate
from zihdesign.workflow._trust import Trust

__all__ = ["Design"]


@dataclass(frozen=True, eq=False)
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
    C_h : dict
        ``{"value", "source", "true_bound"}``: the C_h used and where it came from.
    solver : dict
        Solver calls, statuses, retries and fallbacks of the synthesis.
    plant : dict or None
        The agent model (and its canonical / normal form) as JSON.
    verification : dict or None
        The simulation summary when the design was verified.
    extras : dict
        Further JSON blocks (``normal_form``, ``gains``, ``pareto``, ``reproducibility``).
    trust : Trust
        ``computed`` for a design made in this session; for a loaded design.json
        ``verified`` or ``forged`` (see :meth:`from_dict` and docs/design-json.md).
        ``certificate`` of a loaded design is always the re-derived one; the stored
        claim is ``trust.stored``.
    """

    name: str | None
    spectrum: Spectrum
    parameters: ProtocolParameters
    certificate: Certificate
    synthesized: tuple[str, ...]
    C_h: dict
    solver: dict = field(default_factory=dict)
    plant: dict | None = None
    verification: dict | None = None
    extras: dict = field(default_factory=dict)
    version: str = __version__
    #: The full :class:`~zihdesign.Verification` when the design was verified in this
    #: session (not serialized; design.json keeps its summary in ``verification``).
    simulation: Any = field(default=None, repr=False, compare=False)
    #: Whether the content was made here, or loaded and re-checked (not serialized).
    trust: Trust = field(
        default_factory=lambda: Trust("computed", "made in this session by zihdesign"),
        repr=False,
        compare=False,
    )

    @property
    def certified(self) -> bool:
        """Whether the certificate holds."""
        return self.certificate.certified

    @property
    def status(self) -> str:
        """``"certified"`` or ``"not certified"``."""
        return "certified" if self.certified else "not certified"

    def to_dict(self) -> dict[str, Any]:
        """The design.json content."""
        graph = self.spectrum.to_dict()
        out = {
            "zihdesign_version": self.version,
            "name": self.name,
            "graph": graph,
            "parameters": self.parameters.to_dict(),
            "synthesized": list(self.synthesized),
            "C_h": dict(self.C_h),
            "certificate": self.certificate.to_dict(),
            "solver": dict(self.solver),
            "plant": self.plant,
            "verification": self.verification,
        }
        out.update(self.extras)
        return out

    def to_json(self, path: str | Path | None = None, *, indent: int = 2) -> str:
        """JSON text of :meth:`to_dict`; also written to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=indent, allow_nan=True)
        if path is not None:
            from zihdesign._core.io import write_atomic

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
        spec : Spec, path or TOML text, optional
            The spec the design came from (its graph is rebuilt for the spectrum check).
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
        from zihdesign.workflow._trust import recheck, validate

        validate(d)
        spectrum = Spectrum.from_dict(d["graph"])
        params = ProtocolParameters.from_dict(d["parameters"])
        try:
            stored = Certificate.from_dict(d["certificate"], parameters=params, spectrum=spectrum)
        except (KeyError, TypeError) as exc:
            raise SpecError(f"malformed condition ({exc})", field="design.json:certificate") from None
        fresh_spectrum = None
        if graph is None and spec is not None:
            from zihdesign.spec import load_spec
            from zihdesign.workflow._api import build_graph

            graph = build_graph(load_spec(spec).graph)
        if graph is not None:
            fresh_spectrum = graph.spectrum()
        trust, cert = recheck(d, params, spectrum, stored, fresh_spectrum=fresh_spectrum)
        known = {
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
            "outputs",  # the set's file digests: checked by from_json, rewritten on save
        }
        return cls(
            d.get("name"),
            spectrum,
            params,
            cert,
            tuple(d.get("synthesized", ())),
            dict(d.get("C_h", {})),
            dict(d.get("solver", {})),
            d.get("plant"),
            d.get("verification"),
            {k: v for k, v in d.items() if k not in known},
            str(d.get("zihdesign_version", __version__)),
            trust=trust,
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
        from zihdesign._core.io import check_outputs, parse_json, read_json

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

    def summary(self) -> str:
        """A readable multi-line summary (what the CLI prints)."""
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
        obj = self.extras.get("objective")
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
        lines.append(self.certificate.table())
        if self.trust.forged:
            # a loaded design.json whose stored certificate does not match: say it first
            lines.insert(1, f"FORGED/UNVERIFIED: {self.trust.reason}")
        eso = self.extras.get("eso")
        if eso:
            lines.append(
                f"ESO: eps = {eso.get('eps')}, l = {eso.get('l')}, M = "
                f"{[round(float(m), 4) for m in eso.get('M') or []]} (given: "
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
                lines.append(f"  chosen eps: {tuning.get('chosen')}")
        if self.verification:
            v = self.verification
            lines.append(
                f"verification: consensus_reached = {v.get('consensus_reached')}, "
                f"final consensus error = {v.get('final_consensus_error')}, "
                f"quantizer saturations = {v.get('quantizer_saturations')}, "
                f"DoS fraction = {v.get('dos_fraction')}"
            )
        return "\n".join(lines)

    def report(self, path: str | Path, *, spec=None, graph=None, pareto=None, problem=None,
               **kw) -> dict:
        """Write report.html, report.md and report.pdf into the folder ``path``.

        ``spec``, ``graph``, ``pareto`` and ``problem`` go to
        :func:`zihdesign.workflow.report_inputs` (what the report draws); further keyword
        arguments (``verification``, ``paper``, ``formats``, ``index``) to
        :func:`zihdesign.report.write_report`. The verification of this session, if any,
        is included.
        """
        from zihdesign.report import write_report
        from zihdesign.workflow._reporting import report_inputs

        kw.setdefault("verification", self.simulation)
        inputs = report_inputs(self, spec=spec, graph=graph, pareto=pareto, problem=problem)
        return write_report(self, path, **inputs, **kw)

    def _repr_html_(self) -> str:
        from zihdesign.report import render_html

        return render_html(self)

    def plot(self, **kw):
        """Plot the verification trajectories if present, else the certificate margins."""
        from zihdesign.report._plots import plot_design

        return plot_design(self, **kw)

    def __repr__(self) -> str:
        p = self.parameters
        return (
            f"Design({self.name!r}, theorem={self.certificate.theorem}, {self.status}, "
            f"K={p.K}, c={p.c:.6g}, gamma1=1-{p.one_minus_gamma1:.6g}, beta0={p.beta0:.6g})"
        )
