"""``zihdesign export``: a design's agents as a C99 library, gathered from its problem."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from zihdesign.codegen import CExport, eso_inputs, write_c_library
from zihdesign.errors import SpecError
from zihdesign.workflow._problem import as_problem

__all__ = ["TARGETS", "check_target", "export_design"]

#: The export targets: C99 only for now.
TARGETS = ("c",)


def _problem(design: Any) -> Any:
    """The problem the design was made from: this session's, or its recorded spec's."""
    problem = design.problem if design.problem is not None else as_problem(design.spec_toml())
    if problem.graph.n != design.spectrum.n:
        raise SpecError(
            f"the recorded spec has {problem.graph.n} agents, the design {design.spectrum.n}",
            field="design.json:reproducibility.spec_toml",
        )
    return problem


def check_target(target: str) -> None:
    if target not in TARGETS:
        raise SpecError(f"unknown target {target!r}; valid: {', '.join(TARGETS)}",
                        field="export.target")


def export_design(
    design: Any,
    directory: str | Path,
    *,
    target: str = "c",
    allow_uncertified: bool = False,
) -> CExport:
    """Write the agent library of ``design`` into ``directory`` (see :meth:`Design.export_c`)."""
    check_target(target)
    if not allow_uncertified and (not design.certified or design.trust.forged):
        status = "forged" if design.trust.forged else design.status
        raise SpecError(
            f"the design is {status} ({design.trust.reason or design.certificate.theorem}); "
            "export it anyway with allow_uncertified=True (--allow-uncertified)",
            field="export.status",
        )
    problem = _problem(design)
    status = "forged" if design.trust.forged else design.status
    prov = design.provenance
    info = {
        "design": design.name or "unnamed",
        "certificate": f"Theorem {design.certificate.theorem}",
        "status": status,
        "spec sha256": (prov.spec_sha256 if prov is not None and prov.spec_sha256 else "unknown"),
    }
    if problem.canonical is not None:
        return write_c_library(directory, design.parameters, problem.graph.laplacian,
                               canonical=problem.canonical, info=info)
    if design.eso is None:
        raise SpecError(
            "a strict-feedback design is exported with its ESO settings (eps, l, M); this "
            "design.json has none: make it with zihdesign design, which tunes eps",
            field="design.json:eso",
        )
    st = design.eso.settings.check(problem.plant.relative_degree)
    eso = eso_inputs(eps=st.eps, l=st.l, M=st.M, T=design.parameters.T)
    return write_c_library(directory, design.parameters, problem.graph.laplacian, eso=eso,
                           info=info)

