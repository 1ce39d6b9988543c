"""The ``zihdesign`` command: a thin layer over the public Python API."""

from __future__ import annotations

import json
import os
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Annotated

import typer

from ..errors import ZihError

app = typer.Typer(
    name="zihdesign",
    help="Certified zooming-in-and-holding quantized consensus under DoS attacks.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

SpecArg = Annotated[Path, typer.Argument(help="The spec file (TOML, version 1).")]
MaxMemory = Annotated[
    str | None,
    typer.Option(
        "--max-memory",
        help="Memory budget of the request, e.g. 8GiB or 512MB (default 4GiB).",
    ),
]
Record = Annotated[
    str | None,
    typer.Option(
        "--record",
        help="Trajectories kept for run 0: N (every N-th attempt) or 'final'.",
    ),
]


def _fail(exc: Exception) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


def write_atomic(path: Path, text: str | bytes) -> None:
    """Write a file so that a crash never leaves it half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode() if isinstance(text, str) else text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _show_warnings(caught) -> None:
    for w in caught:
        typer.echo(f"warning: {w.message}", err=True)


@app.command()
def design(
    spec: SpecArg,
    out: Annotated[
        Path | None, typer.Option("-o", "--out", help="Output folder for design.json.")
    ] = None,
    verify: Annotated[
        bool, typer.Option("--verify", help="Simulate the design under the spec's [dos].")
    ] = False,
    report: Annotated[
        bool, typer.Option("--report", help="Also write report.html / report.md.")
    ] = False,
    baseline: Annotated[
        str | None, typer.Option("--baseline", help="With --verify: also run 'feng-ishii'.")
    ] = None,
    runs: Annotated[
        int | None, typer.Option("--runs", help="With --verify: Monte-Carlo runs.")
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option("--seed", help="With --verify: seed of patterns and initial states."),
    ] = None,
    objective: Annotated[
        str | None,
        typer.Option(
            "--objective",
            help="rate (smallest gamma1), transmissions (fewest to design.precision) or "
            "bits (fewest levels reaching design.gamma1_max); default design.objective.",
        ),
    ] = None,
    margin: Annotated[
        float | None,
        typer.Option(
            "--margin",
            help="Relative slack on every strict condition (default design.margin = 1e-3; "
            "0 = the supremum).",
        ),
    ] = None,
    record: Record = None,
    max_memory: MaxMemory = None,
) -> None:
    """Synthesize what the spec leaves free, certify it and write OUT/design.json."""
    import zihdesign as z

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            opts = (
                {
                    "baseline": baseline,
                    "runs": runs,
                    "seed": seed,
                    "record": record,
                    "progress": True,
                }
                if verify
                else {}
            )
            if objective is not None and objective not in ("rate", "transmissions", "bits"):
                raise z.SpecError(
                    f"unknown objective {objective!r}; valid: rate, transmissions, bits",
                    field="design.objective",
                )
            d = z.design(
                spec,
                verify=verify,
                objective=objective,
                margin=margin,
                argv=["zihdesign", *sys.argv[1:]],
                max_memory=max_memory,
                **opts,
            )
            if out is not None:
                write_atomic(out / "design.json", d.to_json() + "\n")
                if report:
                    import matplotlib

                    matplotlib.use("Agg")
                    d.report(out, spec=spec)
    except ZihError as exc:
        _fail(exc)
    _show_warnings(caught)
    typer.echo(d.summary())
    if out is not None:
        typer.echo(f"wrote {out / 'design.json'}")
    if not d.certified:
        raise typer.Exit(3)


@app.command()
def certify(
    spec: SpecArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print the certificate as JSON.")] = False,
) -> None:
    """Check the parameters the spec gives; exit 0 if certified, 3 if a condition fails."""
    import zihdesign as z

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            d = z.check(spec, argv=["zihdesign", *sys.argv[1:]])
    except ZihError as exc:
        _fail(exc)
    _show_warnings(caught)
    if as_json:
        typer.echo(json.dumps(d.to_dict()["certificate"], indent=2))
    else:
        typer.echo(d.certificate.table())
    raise typer.Exit(0 if d.certified else 3)


@app.command()
def pareto(
    spec: SpecArg,
    k_max: Annotated[
        int | None, typer.Option("--k-max", help="Largest K (default design.K_max = 16).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    as_csv: Annotated[bool, typer.Option("--csv", help="Print CSV.")] = False,
) -> None:
    """The certified Pareto table: K, levels, bits, gamma1*, c*, beta0, transmissions."""
    import zihdesign as z

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if k_max is not None and k_max < 1:
                raise z.SpecError(f"must be >= 1, got {k_max}", field="--k-max")
            table = z.pareto(spec, K_max=k_max)
    except ZihError as exc:
        _fail(exc)
    _show_warnings(caught)
    if as_json:
        typer.echo(json.dumps(table.to_dict(), indent=2))
    elif as_csv:
        typer.echo(table.to_csv(), nl=False)
    else:
        typer.echo(
            f"Theorem {table.theorem}, N = {table.spectrum.n}; transmissions = successful "
            f"transmissions for beta to shrink by {table.shrink:g}"
        )
        typer.echo(
            f"{'K':>4} {'levels':>6} {'bits':>4} {'1 - gamma1*':>14} {'c*':>12} "
            f"{'eps0':>8} {'beta0':>10} {'transmissions':>14} pareto"
        )
        for r in table.rows:
            eps = f"{r.eps0:.4f}" if r.eps0 is not None else "-"
            typer.echo(
                f"{r.K:>4} {r.levels:>6} {r.bits:>4} {r.one_minus_gamma1:>14.6e} "
                f"{r.c:>12.6g} {eps:>8} {r.beta0:>10.4g} {r.transmissions:>14.6g} "
                f"{'*' if r.pareto else ''}"
            )


@app.command()
def simulate(
    spec: SpecArg,
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")] = Path("out"),
    baseline: Annotated[
        str | None, typer.Option("--baseline", help="Also run 'feng-ishii' on the same attack.")
    ] = None,
    runs: Annotated[
        int | None,
        typer.Option("--runs", help="Monte-Carlo runs (initial states from [initial] box)."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Seed of the DoS patterns and initial states.")
    ] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Transmission attempts.")] = None,
    record: Record = None,
    max_memory: MaxMemory = None,
) -> None:
    """Verify the spec's design by simulation under its [dos] attack.

    Writes OUT/simulation.json, OUT/trajectories.npz and OUT/consensus.png.
    """
    import matplotlib

    matplotlib.use("Agg")
    import zihdesign as z

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            v = z.simulate(
                spec,
                runs=runs,
                seed=seed,
                steps=steps,
                baseline=baseline,
                progress=True,
                record=record,
                max_memory=max_memory,
            )
            paths = v.save(out)
    except ZihError as exc:
        _fail(exc)
    _show_warnings(caught)
    s = v.summary()
    agg = s.get("aggregate")
    typer.echo(f"design: {v.design!r}")
    if agg:
        typer.echo(
            f"runs: {s['runs']}, consensus rate {agg['consensus_rate']:.3f}, worst final "
            f"consensus error {agg['worst_final_consensus_error']:.3g}, runs with "
            f"quantizer saturation {agg['runs_with_saturation']}"
        )
    else:
        typer.echo(
            f"attempts {s['attempts']}, successful {s['successful_transmissions']}, DoS "
            f"fraction {s['dos_fraction']:.3f}, longest loss run {s['max_consecutive_losses']}"
        )
        typer.echo(
            f"final consensus error {s['final_consensus_error']:.6g} "
            f"(consensus reached: {s['consensus_reached']}, tolerance {s['consensus_tolerance']:g}); "
            f"quantizer saturations {s['quantizer_saturations']}"
        )
        if s.get("predicted_consensus_state") is not None:
            typer.echo(
                f"final mean state {s['final_mean_state']}, predicted (127) "
                f"{s['predicted_consensus_state']}"
            )
    if "baseline" in s:
        b = s["baseline"]
        err = b.get("final_consensus_error")
        if isinstance(err, list):
            err = max(err)
        typer.echo(
            f"baseline feng-ishii: final consensus error {err:.6g}, "
            f"bits per link per attempt {b.get('bits_per_link_per_attempt')}"
        )
    for p in paths.values():
        typer.echo(f"wrote {p}")


@app.command()
def report(
    design_json: Annotated[Path, typer.Argument(help="A design.json written by `zihdesign design`.")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="Output folder (default: beside design.json).")] = None,
    spec: Annotated[Path | None, typer.Option("--spec", help="The spec (draws the graph; needed for --verify).")] = None,
    verify: Annotated[bool, typer.Option("--verify", help="Simulate again (needs --spec) for the trajectory plots.")] = False,
    fmt: Annotated[list[str] | None, typer.Option("--format", help="html, md, pdf (repeatable; default all).")] = None,
    as_stored: Annotated[bool, typer.Option("--as-stored", help="Render a design.json whose stored certificate does not match its parameters, marked FORGED/UNVERIFIED.")] = False,
) -> None:
    """Write report.html, report.md and report.pdf for a design.json."""
    import matplotlib

    matplotlib.use("Agg")
    import zihdesign as z

    from ..report import write_report

    try:
        if not design_json.is_file():
            raise z.SpecError(f"no such design file: {design_json}", field="DESIGN_JSON")
        try:
            d = z.Design.from_json(design_json, spec=spec)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ZihError):
                raise
            raise z.SpecError(f"not a zihdesign design.json ({exc})", field="DESIGN_JSON") from None
        if d.trust.forged and not as_stored:
            # exit 3 like an uncertified design: the file claims what its parameters do not
            typer.echo(f"error: {d.trust.line()}", err=True)
            raise typer.Exit(3)
        v = None
        if verify:
            if spec is None:
                raise z.SpecError("--verify needs --spec", field="--verify")
            v = z.simulate(spec, design=d)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            paths = write_report(d, out or design_json.parent, verification=v, spec=spec,
                                 formats=tuple(fmt) if fmt else ("html", "md", "pdf"))
    except ZihError as exc:
        _fail(exc)
    _show_warnings(caught)
    for key, p in paths.items():
        if not key.startswith("figure:"):
            typer.echo(f"wrote {p}")


@app.command("normal-form")
def normal_form(
    spec: SpecArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """The normal form (32) of a strict-feedback plant: rho_j, F, F0 and the inverse map."""
    import zihdesign as z

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            nf = z.normal_form(spec)
    except ZihError as exc:
        _fail(exc)
    _show_warnings(caught)
    if as_json:
        typer.echo(json.dumps(nf, indent=2))
        return
    for j, e in enumerate(nf["rho"], start=1):
        typer.echo(f"rho{j} = {e}")
    typer.echo(f"rho{len(nf['rho']) + 1} = F = {nf['F']}")
    for j, e in enumerate(nf["F0"], start=1):
        typer.echo(f"F0[{j}] = {e}")
    for name, e in nf["inverse"].items():
        typer.echo(f"{name} = {e}")


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except ZihError as exc:  # pragma: no cover - commands catch their own
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
