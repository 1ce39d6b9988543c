"""The ``zihdesign`` command: a thin layer over the public Python API.

Every outcome is one line on standard error and a typed exit status:

* 0 success, 3 not certified;
* 2 bad input (a spec, a flag, a design.json, an output folder) — the line names the
  file or field and what would be valid; also the CLI framework's usage errors;
* 1 an internal error ("this is a bug in zihdesign, rerun with --debug");
* 130 / 143 interrupted by SIGINT / SIGTERM (nothing half-written is left).

``--debug`` (before the command) shows tracebacks and every warning instead.

Every command takes ``--quiet`` (print nothing but errors: no summary, no "wrote" lines,
no warnings, no progress bars) and ``--json`` (one JSON document on standard output:
what was computed and, for the commands that write files, the files written). Without
them a command prints its summary and then one ``wrote PATH`` line per file it wrote;
floats are printed by :func:`zihdesign._core.fmt.number`. Progress bars appear on a
terminal only (standard error a TTY).
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import warnings
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

try:  # typer >= 0.20 vendors click as typer._click; older typer uses click itself
    from typer._click import exceptions as _click_errors
    from typer._click.core import ParameterSource
    from typer._click.globals import get_current_context
except ImportError:  # pragma: no cover - depends on the installed typer
    from click import exceptions as _click_errors
    from click import get_current_context
    from click.core import ParameterSource

import zihdesign as z
from zihdesign._core.fmt import number
from zihdesign._core.io import LOCK_NAME, lock, stage, to_jsonable
from zihdesign._core.progress import terminal
from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import OutputError, SimulationError, ZihError

app = typer.Typer(
    name="zihdesign",
    help="Certified zooming-in-and-holding quantized consensus under DoS attacks.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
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
        help="Trajectories kept for every run: 'full', N (every N-th attempt), 'final' or "
        "'auto' (default: every attempt while it fits in 256 MB).",
    ),
]
WaitOpt = Annotated[
    bool,
    typer.Option("--wait", help="If another run writes into OUT, wait for it instead of failing."),
]
QuietOpt = Annotated[
    bool,
    typer.Option("--quiet", "-q", help="Print nothing but errors (no summary, no warnings)."),
]
JsonOpt = Annotated[
    bool,
    typer.Option(
        "--json",
        help="Print one JSON document on stdout: what was computed and the files written.",
    ),
]

EXIT_BAD_INPUT = 2
EXIT_NOT_CERTIFIED = 3
EXIT_INTERNAL = 1
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
_MAX_DESIGN_BYTES = 50_000_000  # a design.json with a 1e6-agent spectrum is ~1 KB; edges ~MBs


class _Terminated(BaseException):
    """Raised by the SIGTERM handler so that cleanup (``finally``) blocks run."""


@app.callback()
def _root(
    debug: Annotated[
        bool, typer.Option("--debug", help="Show tracebacks and every warning (for bug reports).")
    ] = False,
) -> None:
    """Certified zooming-in-and-holding quantized consensus under DoS attacks."""


def _debug() -> bool:
    ctx = get_current_context(silent=True)
    return bool(ctx is not None and ctx.find_root().params.get("debug"))


def _say(line: str) -> None:
    typer.echo(line.replace("\n", " "), err=True)


def _flag(name: str) -> bool:
    """The current command's boolean option ``name`` (False outside a command)."""
    ctx = get_current_context(silent=True)
    return bool(ctx is not None and ctx.params.get(name))


def _echo(text: str) -> None:
    """A line of the human-readable output (nothing with --quiet or --json)."""
    if not (_flag("quiet") or _flag("as_json")):
        typer.echo(text)


def _wrote(paths) -> list[str]:
    """Print ``wrote PATH`` for every file written (in the order given, once each)."""
    seen: list[str] = []
    for p in paths:
        if str(p) not in seen:
            seen.append(str(p))
            _echo(f"wrote {p}")
    return seen


def _print_json(doc) -> None:
    typer.echo(json.dumps(to_jsonable(doc), indent=2, allow_nan=True))


def _show_warnings(caught) -> None:
    """The toolbox's own warnings one line each; third-party ones as one summary line
    (nothing with --quiet)."""
    if _flag("quiet"):
        return
    ours = [w for w in caught if issubclass(w.category, ZihWarning)]
    theirs = [w for w in caught if not issubclass(w.category, ZihWarning)]
    seen = set()
    for w in ours:
        msg = str(w.message)
        if msg not in seen:
            seen.add(msg)
            _say(f"warning: {msg}")
    if theirs and _debug():
        for w in theirs:
            _say(f"warning: {w.category.__name__}: {w.message} ({w.filename}:{w.lineno})")
    elif theirs:
        origin = Counter(_origin(w.filename) for w in theirs)
        _say(
            f"warning: {len(theirs)} warning{'s' if len(theirs) != 1 else ''} from "
            f"{'/'.join(sorted(origin))} suppressed (rerun with --debug)"
        )


def _origin(filename: str) -> str:
    parts = Path(filename).parts
    if "site-packages" in parts:
        i = parts.index("site-packages")
        if i + 1 < len(parts):
            return parts[i + 1].removesuffix(".py").split("-")[0]
    return Path(filename).stem


#: Library field paths of the values the flags set, by flag. The library names the spec's
#: field (simulate.runs is [simulate] runs or the runs argument); when the user typed the
#: flag, the line names the flag instead of blaming the spec file. design.K_max and
#: max_memory keep their library names (a K range or budget refused as a request).
_FLAG_FIELDS = {
    "--runs": ("simulate.runs", "campaign.runs"),
    "--steps": ("simulate.steps", "loopback.steps"),
    "--seed": ("simulate.seed", "campaign.seed"),
    "--dos": ("loopback.dos",),
    "--attempt-timeout": ("loopback.attempt_timeout",),
    "--timeout": ("loopback.timeout",),
    "--agent": ("loopback.agent",),
    "--chunk": ("campaign.chunk",),
    "--workers": ("workers",),
    "--scheduler": ("scheduler",),
    "--record": ("simulate.record",),
    "--verify": ("verify",),
    "--target": ("export.target",),
}


def _flag_of(field: str) -> str | None:
    """The flag the user typed that set ``field``, if any (a field the spec set keeps
    its spec path: the same name in [simulate] or [design] is the file's, not a flag's)."""
    ctx = get_current_context(silent=True)
    if ctx is None:
        return None
    for param in ctx.command.params:
        if ctx.get_parameter_source(param.name) is not ParameterSource.COMMANDLINE:
            continue
        for flag in param.opts:
            if field in _FLAG_FIELDS.get(flag, ()):
                return flag
    return None


@contextlib.contextmanager
def _guard(source: Path | None = None) -> Iterator[list]:
    """Run a command body: every exception becomes one line and a typed exit status.

    ``source`` is the input file the command read (a spec or design.json); errors about
    its content are prefixed with its path, errors about a flag's value name the flag.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield caught
        except (typer.Exit, _click_errors.ClickException):
            _show_warnings(caught)
            raise
        except BrokenPipeError:  # `zihdesign certify x | head`: the framework exits quietly
            raise
        except OutputError as exc:
            _say(f"error: {exc}")
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except ZihError as exc:
            # errors about the input file's content name the file; flag errors the flag
            field = str(exc.field)
            flag = _flag_of(field)
            if flag is not None:
                text = str(exc).removeprefix(f"{field}: ")
                _say(f"error: {flag}: {text}")
                raise typer.Exit(EXIT_BAD_INPUT) from None
            named = (
                source is None
                or str(source) in str(exc)
                or field.startswith("-")
                or field.startswith(f"{Path(source).name}:")  # e.g. "design.json:graph.N"
            )
            prefix = "" if named else f"{source}: "
            _say(f"error: {prefix}{exc}")
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except Exception as exc:
            signalled = _signal_inside(exc)
            if signalled is not None:  # e.g. a Ctrl-C that an import wrapped in RuntimeError
                raise signalled from None
            if _debug():
                raise
            _say(
                f"error: internal error ({type(exc).__name__}: {exc}); this is a bug in "
                "zihdesign, rerun with --debug for the traceback"
            )
            raise typer.Exit(EXIT_INTERNAL) from None
    _show_warnings(caught)


def _signal_inside(exc: BaseException) -> BaseException | None:
    """The KeyboardInterrupt or SIGTERM that ``exc`` wraps, if any.

    Python turns an exception raised in ``__set_name__`` (pydantic and others run them
    at import time) into a RuntimeError whose cause is the original: a Ctrl-C during
    such an import must still end as an interruption, not as an internal error.
    """
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, (KeyboardInterrupt, _Terminated)):
            return type(e)()
        e = e.__cause__ or e.__context__
    return None


@contextlib.contextmanager
def _out_lock(out: Path, wait: bool) -> Iterator[None]:
    """Hold OUT's lock for the whole command; a folder this run created is removed again
    if the run writes nothing into it (so a failed run leaves no trace)."""
    created = not out.exists() and not out.is_symlink()
    try:
        with lock(out, command="zihdesign " + " ".join(sys.argv[1:]), wait=wait,
                  on_wait=lambda h: _say(f"waiting for {out}: in use by {h}"),
                  hint="wait for it, use another -o folder, or pass --wait"):
            yield
    finally:
        if created and out.is_dir():
            with contextlib.suppress(OSError):
                if [p.name for p in out.iterdir()] == [LOCK_NAME]:
                    (out / LOCK_NAME).unlink()
                    out.rmdir()


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Keep C-level prints (CasADi, IPOPT, compilers) off the terminal during a library
    call: file descriptor 2 goes to an anonymous temporary file. If the call fails, the
    error line is all the user sees; if it succeeds, one warning line says how much was
    held back. With --debug nothing is redirected."""
    if _debug():
        yield
        return
    import os
    import tempfile

    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no usable stderr descriptor (e.g. some embedded runners)
        yield
        return
    with tempfile.TemporaryFile() as sink:  # unnamed: nothing is left on disk
        # progress bars still go to the real terminal (a second handle on it)
        term = os.fdopen(os.dup(saved), "w", buffering=1, encoding="utf-8", errors="replace")
        os.dup2(sink.fileno(), 2)
        failed = True
        try:
            with terminal(term):
                yield
            failed = False
        finally:
            term.close()
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            if not failed:
                sink.seek(0)
                held = sink.read().decode("utf-8", "replace").strip()
                if held:
                    n = held.count("\n") + 1
                    _say(f"warning: {n} line{'s' if n != 1 else ''} of output from compiled "
                         "libraries held back (rerun with --debug)")


@app.command()
def design(
    spec: SpecArg,
    out: Annotated[
        Path | None, typer.Option("-o", "--out", help="Output folder for design.json.")
    ] = None,
    verify: Annotated[
        bool, typer.Option("--verify", help="Simulate the design under the spec's [dos] attack.")
    ] = False,
    report: Annotated[
        bool,
        typer.Option(
            "--report",
            help="With -o: also write the report set into OUT: report.html (one "
            "self-contained page), report.md with its PNG figures, and report.pdf.",
        ),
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
    steps: Annotated[
        str | None,
        typer.Option(
            "--steps",
            help="With --verify: transmission attempts, or 'auto' (the horizon the design "
            "predicts for the tolerance, x 1.25).",
        ),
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
    tolerate: Annotated[
        int | None,
        typer.Option(
            "--tolerate-link-failures",
            help="Certify for every graph left by removing any K edges (default "
            "design.tolerate_link_failures = 0; docs/families.md).",
            metavar="K",
        ),
    ] = None,
    optimize_weights: Annotated[
        bool,
        typer.Option(
            "--optimize-weights",
            help="Co-design the link weights on the spec's edges first (an SDP; "
            "docs/codesign.md), as [design] weights = \"optimize\"; reports the gain over "
            "uniform weights.",
        ),
    ] = False,
    record: Record = None,
    max_memory: MaxMemory = None,
    wait: WaitOpt = False,
    quiet: QuietOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Synthesize what the spec leaves free, certify it and write OUT/design.json.

    With --report, design.json and the report files are published as one set.
    """
    with _guard(spec):
        verify_kw = {"baseline": baseline, "runs": runs, "seed": seed, "record": record,
                     "steps": _steps(steps)} if verify else {}
        written: list = []
        with _out_lock(out, wait) if out is not None else contextlib.nullcontext():
            with _quiet():
                d = z.design(
                    spec,
                    verify=verify,
                    objective=objective,
                    margin=margin,
                    tolerate_link_failures=tolerate,
                    optimize_weights=optimize_weights,
                    argv=["zihdesign", *sys.argv[1:]],
                    max_memory=max_memory,
                    progress=not quiet,
                    **verify_kw,
                )
            if out is not None:
                if report:
                    import matplotlib

                    matplotlib.use("Agg")
                    written = _report_files(d.report(out, spec=spec))
                else:
                    with stage(out, "design.json") as st:
                        st.publish(d.to_dict())
                    written = [out / "design.json"]
        if as_json:
            _print_json({"design": d.to_dict(), "files": [str(p) for p in written]})
        else:
            _echo(str(d.summary()))
            _wrote(written)
        if not d.certified:
            raise typer.Exit(EXIT_NOT_CERTIFIED)


def _steps(value: str | None) -> int | str | None:
    """``--steps``: a whole number of attempts or ``auto``."""
    if value is None or value.strip().lower() == "auto":
        return None if value is None else "auto"
    text = value.strip().replace("_", "")
    if text.isdigit():
        return int(text)
    raise SimulationError(f"must be a whole number of attempts or 'auto', got {value!r}",
                   field="simulate.steps")


def _report_files(paths: dict) -> list:
    """The files of a published report set, design.json first, then the report pages and
    the figures (every file the set wrote)."""
    order = ["design", "html", "md", "pdf"]
    keys = [k for k in order if k in paths] + sorted(k for k in paths if k not in order)
    return [paths[k] for k in keys]


def certify(
    spec: SpecArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print the certificate as JSON.")] = False,
    tolerate: Annotated[
        int | None,
        typer.Option(
            "--tolerate-link-failures",
            help="Certify for every graph left by removing any K edges (default "
            "design.tolerate_link_failures = 0; docs/families.md).",
            metavar="K",
        ),
    ] = None,
    quiet: QuietOpt = False,
) -> None:
    """Check the parameters the spec gives; exit 0 if certified, 3 if a condition fails.

    `zihdesign check` is the same command (the API name: zihdesign.check).
    """
    with _guard(spec):
        with _quiet():
            d = z.check(
                spec, tolerate_link_failures=tolerate, argv=["zihdesign", *sys.argv[1:]]
            )
        if as_json:
            doc = d.to_dict()
            _print_json(doc["certificate"] if d.family is None else
                        {**doc["certificate"], "family": doc["family"]})
        else:
            _echo(d.certificate.table())
            if d.family is not None:
                _echo(d.family.describe())
        raise typer.Exit(0 if d.certified else EXIT_NOT_CERTIFIED)


app.command("certify")(certify)
app.command(
    "check",
    help="Same as certify (the name of the API function zihdesign.check): check the "
    "parameters the spec gives; exit 0 if certified, 3 if a condition fails.",
)(certify)


@app.command()
def pareto(
    spec: SpecArg,
    k_max: Annotated[
        int | None, typer.Option("--k-max", help="Largest K (default design.K_max = 16).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the table as JSON.")] = False,
    as_csv: Annotated[bool, typer.Option("--csv", help="Print CSV.")] = False,
    quiet: QuietOpt = False,
) -> None:
    """The certified Pareto table: K, levels, bits, gamma1*, c*, beta0, transmissions."""
    with _guard(spec):
        with _quiet():
            table = z.pareto(spec, K_max=k_max, progress=not quiet)
        _print_pareto(table, as_json, as_csv)


def _print_pareto(table, as_json: bool, as_csv: bool) -> None:
    if as_json:
        _print_json(table.to_dict())
        return
    if as_csv:
        if not _flag("quiet"):
            typer.echo(table.to_csv(), nl=False)
        return
    _echo(
        f"Theorem {table.theorem}, N = {table.spectrum.n}; transmissions = successful "
        f"transmissions for beta to shrink by {number(table.shrink)}"
    )
    head = ("K", "levels", "bits", "1 - gamma1*", "c*", "eps0", "beta0", "transmissions")
    rows = [
        (str(r.K), str(r.levels), str(r.bits), number(r.one_minus_gamma1),
         number(r.c), number(r.eps0, 4), number(r.beta0, 4), number(r.transmissions),
         "*" if r.pareto else "")
        for r in table.rows
    ]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    _echo("  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True)) + "  pareto")
    for r in rows:
        _echo(("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=False)) + "  " + r[-1])
              .rstrip())


@app.command()
def simulate(
    spec: SpecArg,
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")] = Path("out"),
    baseline: Annotated[
        str | None, typer.Option("--baseline", help="Also run 'feng-ishii' on the same attack.")
    ] = None,
    runs: Annotated[
        int | None,
        typer.Option("--runs", help="Monte-Carlo runs (initial states from the [initial] box)."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Seed of the DoS patterns and initial states.")
    ] = None,
    steps: Annotated[
        str | None,
        typer.Option(
            "--steps",
            help="Transmission attempts, or 'auto': the horizon the design predicts for "
            "the consensus tolerance under the [dos] attack, x 1.25.",
        ),
    ] = None,
    record: Record = None,
    max_memory: MaxMemory = None,
    tune_baseline: Annotated[
        bool,
        typer.Option("--tune-baseline", help="Also search the baseline's gamma2, K and Kc "
                     "under the [dos] attack ([baseline.tune]) and run the best point "
                     "(simulation.json's baseline_tuned)."),
    ] = False,
    equal_bits: Annotated[
        bool,
        typer.Option("--equal-bits", help="Give the baseline zihdesign's bits per link and "
                     "attempt (its K the largest with r ceil(log2(2K+1)) <= them)."),
    ] = False,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Dask worker processes of the --tune-baseline search "
                     "(default 1: in-process)."),
    ] = 1,
    wait: WaitOpt = False,
    quiet: QuietOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Verify the spec's design by simulation under its [dos] attack.

    Writes OUT/simulation.json, OUT/trajectories.npz and OUT/consensus.png as one set
    (simulation.json last, with the sha256 of the other two).
    """
    import matplotlib

    matplotlib.use("Agg")
    with _guard(spec):
        with _out_lock(out, wait):
            with _quiet():
                v = z.simulate(
                    spec,
                    runs=runs,
                    seed=seed,
                    steps=_steps(steps),
                    baseline=baseline,
                    progress=not quiet,
                    record=record,
                    max_memory=max_memory,
                    tune_baseline=tune_baseline,
                    equal_bits=equal_bits,
                    workers=workers,
                )
            paths = v.save(out)
        if as_json:
            _print_json({"simulation": v.summary().to_dict(),
                         "files": [str(p) for p in paths.values()]})
        else:
            _echo(str(v.summary()))
            _wrote(paths.values())


@app.command()
def campaign(
    spec: SpecArg,
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")] = Path("out"),
    runs: Annotated[
        int | None, typer.Option("--runs", help="Runs per sweep point (default [campaign] runs).")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Seed of every run's streams.")
    ] = None,
    chunk: Annotated[
        int | None, typer.Option("--chunk", help="Runs per chunk file (results do not depend on it).")
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Dask worker processes (default one per core; 1: in-process)."),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="tcp://HOST:PORT of an existing Dask scheduler "
                     "(default $ZIHDESIGN_SCHEDULER, else a local cluster)."),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Keep the finished chunks of an interrupted run.")
    ] = False,
    baseline: Annotated[
        str | None, typer.Option("--baseline", help="Also run 'feng-ishii' on every attack.")
    ] = None,
    steps: Annotated[
        str | None, typer.Option("--steps", help="Attempts per run, or 'auto' (each point's horizon).")
    ] = None,
    wait: WaitOpt = False,
    quiet: QuietOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Run a verification campaign: seeded Monte-Carlo runs per [campaign] sweep point.

    Writes OUT/runs/chunk-NNNNN.parquet (one row per run) as each chunk finishes and
    OUT/runs/manifest.json after each; Ctrl-C or SIGTERM keeps every finished chunk, and
    --resume continues.
    """
    with _guard(spec):
        with _out_lock(out, wait):
            try:
                with _quiet():
                    c = z.campaign(
                        spec, out=out, runs=runs, seed=seed, chunk=chunk, workers=workers,
                        scheduler=scheduler, resume=resume, progress=not quiet,
                        baseline=baseline, steps=_steps(steps),
                    )
            except (KeyboardInterrupt, _Terminated):
                # unlike the other commands' sets, finished chunks are kept on purpose
                kept = len(list((out / "runs").glob("chunk-*.parquet")))
                _say(f"stopped: {kept} finished chunk file{'s' if kept != 1 else ''} kept in "
                     f"{out / 'runs'}; continue with --resume")
                raise
            s = c.summary()
        cr = c.chunks
        by_id = {int(f.stem.rpartition("-")[2]): f for f in cr.files}
        paths = [by_id[i] for i in cr.written] + [cr.manifest]
        summary_file = Path(out) / "campaign.json"
        if summary_file.exists():  # written by the campaign once every chunk is in
            paths.append(summary_file)
        if as_json:
            _print_json({"campaign": c.to_dict(), "summary": dict(s), "chunks": cr.to_dict(),
                         "files": [str(p) for p in paths]})
            return
        _echo(str(s))
        _echo(f"{cr.runs:,} runs in {cr.seconds:.1f} s ({cr.runs_per_second:,.1f} runs/s "
              f"computed now); {len(cr.written)} chunks written, {len(cr.kept)} kept")
        _wrote(paths)


@app.command()
def report(
    design_json: Annotated[Path, typer.Argument(help="A design.json written by `zihdesign design`.")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="Output folder (default: beside design.json).")] = None,
    spec: Annotated[Path | None, typer.Option("--spec", help="The spec (draws the graph; needed for --verify).")] = None,
    verify: Annotated[bool, typer.Option("--verify", help="Simulate again (needs --spec) for the trajectory plots.")] = False,
    fmt: Annotated[list[str] | None, typer.Option("--format", help="html, md or pdf: report.html, report.md (+ PNG figures), report.pdf (repeatable; default all three).")] = None,
    as_stored: Annotated[bool, typer.Option("--as-stored", help="Render a design.json whose stored certificate does not match its parameters, marked FORGED/UNVERIFIED.")] = False,
    campaign: Annotated[Path | None, typer.Option("--campaign", help="A campaign's output folder (zihdesign campaign -o OUT): adds its summary table and figure.")] = None,
    wait: WaitOpt = False,
    quiet: QuietOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Write report.html, report.md (with its PNG figures) and report.pdf for a design.json.

    design.json is published again with them, as one set.
    """
    import matplotlib

    matplotlib.use("Agg")
    with _guard(design_json):
        target = out or design_json.parent
        with _out_lock(target, wait):
            with _quiet() if verify else contextlib.nullcontext():
                d, paths = z.workflow.report_design_json(
                    design_json, target, spec=spec, verify=verify, as_stored=as_stored,
                    formats=tuple(fmt) if fmt else ("html", "md", "pdf"), campaign=campaign,
                )
        if paths is None:
            # exit 3 like an uncertified design: the file claims what its parameters do not
            _say(f"error: {d.trust.line()}")
            raise typer.Exit(EXIT_NOT_CERTIFIED)
        files = _report_files(paths)
        if as_json:
            _print_json({"design": d.name, "certified": d.certified, "trust": d.trust.status,
                         "files": [str(p) for p in files]})
        else:
            _wrote(files)


@app.command()
def export(
    design_json: Annotated[Path, typer.Argument(help="A design.json written by `zihdesign design`.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder of the library.")],
    target: Annotated[str, typer.Option("--target", help="What to write: c (a C99 library of one agent, its Makefile and, for linear designs, the host program zih_sim).")] = "c",
    allow_uncertified: Annotated[bool, typer.Option("--allow-uncertified", help="Export a design whose certificate does not hold (or a forged design.json).")] = False,
    wait: WaitOpt = False,
    quiet: QuietOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Export each agent's protocol as a dependency-free C99 library (docs/deploy.md).

    Writes zih_agent.h, zih_agent.c, zih_sim.c (linear designs), zih_test.c, a Makefile
    (`make`, `make check`), README.md and export.json into OUT.
    """
    with _guard(design_json):
        with _out_lock(out, wait):
            d, ex = z.workflow.export_design_json(design_json, out, target=target,
                                                  allow_uncertified=allow_uncertified)
        files = [out / f for f in (*ex.files, "export.json")]
        if as_json:
            _print_json({"design": d.name, "certified": d.certified, "export": ex.to_dict(),
                         "files": [str(p) for p in files]})
            return
        _echo(f"{ex.kind} agent library: N = {ex.n_agents}, r = {ex.order}, K = {ex.K}, "
              f"{ex.bits} bits a symbol, {ex.datagram_bytes}-byte datagrams ({d.status}); "
              f"build it with `make -C {out}`")
        _wrote(files)


@app.command()
def loopback(
    design_json: Annotated[Path, typer.Argument(help="A design.json of a linear design (`zihdesign design`).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder: loopback.json and the built agent/.")],
    steps: Annotated[int | None, typer.Option("--steps", help="Attempts, 1..100000 (default 400).")] = None,
    dos: Annotated[str | None, typer.Option("--dos", help="A [dos] table replacing the spec's, as TOML inline-table text, e.g. 'model = \"bounded\", max_consecutive = 4, mode = \"random\", p = 0.5'.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of the DoS pattern and initial states (as `zihdesign simulate --seed`).")] = None,
    attempt_timeout: Annotated[float, typer.Option("--attempt-timeout", help="Seconds a process waits for the next message before the run stops.")] = 5.0,
    timeout: Annotated[float | None, typer.Option("--timeout", help="Seconds the whole run may take (default 60 + steps x 0.055).")] = None,
    agent: Annotated[Path | None, typer.Option("--agent", help="Run the library exported into this folder by `zihdesign export` (checked to be this design's; `make` brings it up to date) instead of exporting into OUT/agent.")] = None,
    allow_uncertified: Annotated[bool, typer.Option("--allow-uncertified", help="Run a design whose certificate does not hold.")] = False,
    wait: WaitOpt = False,
    quiet: QuietOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Run the exported C agents as separate processes over UDP on 127.0.0.1 through a jammer.

    Exports and builds the agent program into OUT/agent (a C compiler is needed), starts
    one process per agent and a relay that drops the datagrams of the attempts the DoS
    pattern jams, and writes OUT/loopback.json with equals_simulation: whether the final
    states equal `zihdesign simulate` on the same pattern (docs/deploy.md, "Loopback").
    Exit 1 when they do not.
    """
    with _guard(design_json):
        with _out_lock(out, wait):
            res = z.loopback(design_json, out, steps=steps, dos=dos, seed=seed,
                             attempt_timeout=attempt_timeout, timeout=timeout,
                             agent=agent, allow_uncertified=allow_uncertified)
        path = out / "loopback.json"
        if as_json:
            _print_json({"loopback": res.to_dict(), "files": [str(path)]})
        else:
            _echo(res.summary())
            _wrote([path])
    if not res.equals_simulation:
        _say("error: the loopback run does not equal the simulation (see loopback.json)")
        raise typer.Exit(EXIT_INTERNAL)


@app.command("normal-form")
def normal_form(
    spec: SpecArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    quiet: QuietOpt = False,
) -> None:
    """The normal form (32) of a strict-feedback plant: rho_j, F, F0 and the inverse map."""
    with _guard(spec):
        with _quiet():
            nf = z.normal_form(spec)
        _print_normal_form(nf, as_json)


def _print_normal_form(nf: dict, as_json: bool) -> None:
    if as_json:
        _print_json(nf)
        return
    for j, e in enumerate(nf["rho"], start=1):
        _echo(f"rho{j} = {e}")
    _echo(f"rho{len(nf['rho']) + 1} = F = {nf['F']}")
    for j, e in enumerate(nf["F0"], start=1):
        _echo(f"F0[{j}] = {e}")
    for name, e in nf["inverse"].items():
        _echo(f"{name} = {e}")


def _on_sigterm(signum, frame) -> None:
    raise _Terminated


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: run the command and exit with its typed status.

    Usage errors of the CLI framework (unknown flag, missing argument, bad number)
    become one line and status 2; SIGINT and SIGTERM become status 130 and 143 after
    the command's cleanup has run.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    if debug:  # accepted anywhere on the line, as users type it after the command
        args = ["--debug", *(a for a in args if a != "--debug")]
    try:
        with contextlib.suppress(ValueError):  # not in the main thread: keep the default
            signal.signal(signal.SIGTERM, _on_sigterm)
        command = typer.main.get_command(app)
        code = command.main(args=args, prog_name="zihdesign", standalone_mode=False)
    except _click_errors.UsageError as exc:
        hint = f" (see zihdesign {exc.ctx.info_name if exc.ctx else ''} --help)".replace(
            "zihdesign zihdesign", "zihdesign")
        _say(f"error: {exc.format_message()}{hint}")
        code = EXIT_BAD_INPUT
    except _click_errors.ClickException as exc:
        _say(f"error: {exc.format_message()}")
        code = EXIT_BAD_INPUT
    except (KeyboardInterrupt, typer.Abort):
        _say("error: interrupted (SIGINT); no partial output was left")
        code = EXIT_SIGINT
    except _Terminated:
        _say("error: terminated (SIGTERM); no partial output was left")
        code = EXIT_SIGTERM
    except Exception as exc:  # a command's own guard missed it
        signalled = _signal_inside(exc)
        if isinstance(signalled, KeyboardInterrupt):
            code = EXIT_SIGINT
        elif signalled is not None:
            _say("error: terminated (SIGTERM); no partial output was left")
            code = EXIT_SIGTERM
        elif debug:
            raise
        else:
            _say(f"error: internal error ({type(exc).__name__}: {exc}); this is a bug in "
                 "zihdesign, rerun with --debug for the traceback")
            code = EXIT_INTERNAL
    if code == EXIT_SIGINT:  # typer turns KeyboardInterrupt into exit status 130 itself
        _say("error: interrupted (SIGINT); no partial output was left")
    if code in (EXIT_SIGINT, EXIT_SIGTERM):
        _forget_interrupt()
    if argv is None:  # the console script, not a caller in its own process (tests)
        # the command is over, its set published or rolled back: a late signal has
        # nothing left to stop and would only turn the status into a death by signal
        # during the interpreter's teardown
        with contextlib.suppress(ValueError):
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
    sys.exit(code if isinstance(code, int) else 0)


def _forget_interrupt() -> None:
    """Keep CPython from turning our exit status 130 into a death by SIGINT.

    A KeyboardInterrupt that passed through code run by ``PyRun_*`` (some extension
    modules' import) sets CPython's "unhandled KeyboardInterrupt" flag even though the
    CLI handled it, and the interpreter then kills itself with SIGINT at exit (status
    -2, no cleanup message for the caller). Running any code through ``PyRun_*``
    resets the flag.
    """
    try:
        import ctypes

        ctypes.pythonapi.PyRun_SimpleString(b"pass")
    except (ImportError, AttributeError, OSError):  # pragma: no cover - not CPython
        pass
