"""``zihdesign report``: the report set of a design.json file, re-checked first."""

from __future__ import annotations

from pathlib import Path

from zihdesign._core.io import check_outputs, read_json
from zihdesign.errors import OutputError, SpecError, ZihError
from zihdesign.report import FORMATS
from zihdesign.spec import load_spec
from zihdesign.workflow._campaign import Campaign
from zihdesign.workflow._design import Design
from zihdesign.workflow._problem import build_graph, build_problem
from zihdesign.workflow._simulate import simulate

__all__ = ["report_design_json"]

#: Largest design.json a report is made of (a 1e6-agent spectrum is ~1 KB; edges ~MBs).
MAX_DESIGN_BYTES = 50_000_000


def report_design_json(
    design_json: str | Path,
    out: str | Path | None = None,
    *,
    spec=None,
    verify: bool = False,
    formats=FORMATS,
    as_stored: bool = False,
    campaign: str | Path | None = None,
) -> tuple[Design, dict[str, Path] | None]:
    """Write the report set of a design.json file (what ``zihdesign report`` does).

    The file is read (at most 50 MB), its companions checked against its ``outputs``
    block and its certificate re-derived (:meth:`Design.from_dict`). A forged file (its
    stored certificate does not match its parameters) is not rendered unless
    ``as_stored``; then every page is marked FORGED/UNVERIFIED.

    Parameters
    ----------
    design_json : path
    out : path, optional
        The output folder (default: the folder of ``design_json``).
    spec : path, optional
        The spec (draws the graph, checks the spectrum; needed for ``verify``).
    verify : bool
        Simulate the design again under the spec's attack for the trajectory figures.
    formats : sequence of {"html", "md", "pdf"}
    as_stored : bool
        Render a forged design.json anyway, marked.
    campaign : path, optional
        The folder a campaign wrote (``zihdesign campaign SPEC -o OUT``): its summary
        table and figure become a section of the report.

    Returns
    -------
    (Design, dict or None)
        The design and the paths written (see :func:`zihdesign.report.write_report`);
        None instead of the paths when the file is forged and ``as_stored`` is False
        (``design.trust.line()`` says why).

    Raises
    ------
    OutputError
        The file is missing, unreadable, not a design.json, or a companion does not
        belong to it.
    SpecError
        A field of the file is invalid, or ``verify`` without ``spec``.
    """
    design_json = Path(design_json)
    if verify and spec is None:
        raise SpecError("needs a spec to simulate", field="verify")
    # the campaign is read first: a wrong folder fails before anything is built
    camp = Campaign.load(campaign) if campaign is not None else None
    raw = read_json(design_json, max_bytes=MAX_DESIGN_BYTES)
    check_outputs(design_json.parent, raw, design_json.name)
    # the spec is read and its graph built once, for the spectrum check and the report
    # (and, with verify, the whole problem, for the simulation too)
    problem = build_problem(spec) if verify else None
    graph = None
    if problem is not None:
        graph = problem.graph if problem.has_graph else None
    elif spec is not None:
        section = load_spec(spec).graph
        # a spectral box has no graph to draw; Design.from_dict checks the box itself
        graph = build_graph(section) if section.spectral_box is None else None
    try:
        boxed = problem is None and spec is not None and graph is None  # a spectral box
        d = Design.from_dict(raw, spec=spec if boxed else problem, graph=graph)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        if isinstance(exc, ZihError):
            raise
        what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
        raise OutputError(f"not a zihdesign design.json ({what})", field=str(design_json)) from None
    if d.trust.forged and not as_stored:
        return d, None
    v = simulate(problem, design=d) if problem is not None else None
    target = Path(out) if out is not None else design_json.parent
    # without a spec the graph's source is what report_inputs found (a spec file named in
    # the recorded command, or the spec TOML recorded in design.json)
    given = {"graph_source": "the spec given"} if graph is not None else {}
    return d, d.report(target, verification=v, graph=graph, problem=problem, index=raw,
                       formats=formats, campaign=camp, **given)
