"""CLI text (issue 11): --quiet, --json, help brackets, number formats, the files written,
the certificate table's alignment, --steps auto and the one-line horizon warning."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

import zihdesign as z
from zihdesign._core.fmt import number
from zihdesign._core.io import LOCK_NAME
from zihdesign.cli import app
from zihdesign.cli._app import main

ROOT = Path(__file__).resolve().parents[2]
EX = ROOT / "examples"
runner = CliRunner()
COMMANDS = ("design", "certify", "check", "pareto", "simulate", "report", "normal-form")


def _run(capsys, *args) -> tuple[int, str, str]:
    """The console entry point in this process: (status, stdout, stderr)."""
    with pytest.raises(SystemExit) as e:
        main([*map(str, args)])
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def _files(folder: Path) -> set[str]:
    """The files in ``folder``, but the OUT lock (the folder's, not an output)."""
    return {str(p) for p in folder.rglob("*") if p.is_file() and p.name != LOCK_NAME}


# ------------------------------------------------------------------------ help text
def _help_sources(name: str) -> list[str]:
    import typer

    cmd = typer.main.get_command(app).commands[name]
    texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
    return texts


@pytest.mark.parametrize("name", COMMANDS)
def test_every_help_renders_its_bracketed_words(name):
    res = runner.invoke(app, [name, "--help"], terminal_width=200)
    assert res.exit_code == 0
    flat = " ".join(res.output.split())
    words = {w for t in _help_sources(name) for w in re.findall(r"\[[A-Za-z_]+\]", t)}
    for w in words:
        assert w in flat, f"{name} --help lost {w}"
    for opt in ("--quiet", "--json"):
        assert opt in flat


def test_the_bracketed_tables_are_in_simulate_and_design_help():
    sim = " ".join(runner.invoke(app, ["simulate", "--help"], terminal_width=200).output.split())
    assert "under its [dos] attack" in sim and "the [initial] box" in sim
    des = " ".join(runner.invoke(app, ["design", "--help"], terminal_width=200).output.split())
    assert "[dos] attack" in des
    assert all(f in des for f in ("report.html", "report.md", "report.pdf"))


# ------------------------------------------------------------------------ files written
def test_design_report_prints_every_file_it_wrote(tmp_path, capsys):
    out = tmp_path / "o"
    code, stdout, _ = _run(capsys, "design", EX / "design_vb_k1600.toml", "-o", out, "--report")
    assert code == 0
    wrote = [line.removeprefix("wrote ") for line in stdout.splitlines()
             if line.startswith("wrote ")]
    assert len(wrote) == len(set(wrote))
    assert set(wrote) == _files(out)
    assert {Path(p).name for p in wrote} >= {"design.json", "report.html", "report.md",
                                             "report.pdf"}


def test_simulate_and_report_print_every_file_they_wrote(tmp_path, capsys):
    out = tmp_path / "s"
    code, stdout, _ = _run(capsys, "simulate", EX / "design_vb_k1600.toml", "-o", out)
    assert code == 0
    wrote = {line.removeprefix("wrote ") for line in stdout.splitlines()
             if line.startswith("wrote ")}
    assert wrote == _files(out)
    d = tmp_path / "d"
    assert _run(capsys, "design", EX / "design_vb_k1600.toml", "-o", d)[0] == 0
    code, stdout, _ = _run(capsys, "report", d / "design.json", "--format", "html")
    assert code == 0
    wrote = {line.removeprefix("wrote ") for line in stdout.splitlines()}
    assert wrote == _files(d)  # design.json is published again with the page


# ------------------------------------------------------------------------ --json / --quiet
def test_json_is_one_document_with_what_was_computed_and_the_files(tmp_path, capsys):
    out = tmp_path / "o"
    code, stdout, _ = _run(capsys, "design", EX / "design_vb_k1600.toml", "-o", out, "--json")
    assert code == 0
    doc = json.loads(stdout)
    assert doc["design"]["parameters"]["K"] == 1600
    assert set(doc["files"]) == _files(out)
    code, stdout, _ = _run(capsys, "simulate", EX / "design_vb_k1600.toml", "-o",
                           tmp_path / "s", "--json")
    doc = json.loads(stdout)
    assert doc["simulation"]["consensus_reached"] == [True]  # simulation.json: per-run lists
    assert set(doc["files"]) == _files(tmp_path / "s")
    for args in (("certify", EX / "paper_va_k10.toml"), ("pareto", EX / "auv_k1.toml",
                 "--k-max", "2"), ("normal-form", EX / "paper_va_nonlinear_k1.toml")):
        code, stdout, _ = _run(capsys, *args, "--json")
        assert code == 0
        json.loads(stdout)


def test_quiet_prints_nothing_but_errors(tmp_path, capsys):
    # 2000 attempts are too short for auv_k1: without --quiet that is a warning line
    code, stdout, stderr = _run(capsys, "simulate", EX / "auv_k1.toml", "-o", tmp_path / "a",
                                "--steps", "2000")
    assert code == 0 and stdout and stderr.startswith("warning: consensus not reached in 1 of 1 runs: steps = 2,000 gives")
    code, stdout, stderr = _run(capsys, "simulate", EX / "auv_k1.toml", "-o", tmp_path / "b",
                                "--steps", "2000", "--quiet")
    assert (code, stdout, stderr) == (0, "", "")
    assert (tmp_path / "b" / "simulation.json").is_file()
    for args in (("certify", EX / "paper_va_k10.toml"), ("pareto", EX / "auv_k1.toml",
                 "--k-max", "2"), ("design", EX / "design_vb_k1600.toml")):
        assert _run(capsys, *args, "--quiet") == (0, "", "")
    code, stdout, stderr = _run(capsys, "certify", tmp_path / "missing.toml", "--quiet")
    assert code == 2 and stdout == "" and stderr.startswith("error:")


# ------------------------------------------------------------------------ horizon
def test_the_short_horizon_warning_is_one_line(tmp_path, capsys):
    _, _, stderr = _run(capsys, "simulate", EX / "auv_k1.toml", "-o", tmp_path / "a",
                        "--steps", "2000")
    lines = [line for line in stderr.splitlines() if "expected successes" in line]
    assert len(lines) == 1
    assert "the design needs ~2,161" in lines[0] and "--steps auto (~54,025;" in lines[0]


def test_steps_auto_uses_the_predicted_horizon(tmp_path, capsys):
    code, stdout, stderr = _run(capsys, "simulate", EX / "design_vb_k1600.toml", "-o",
                                tmp_path / "a", "--steps", "auto", "--json")
    assert code == 0 and "expected successes" not in stderr
    h = z.design(EX / "design_vb_k1600.toml").horizon()
    assert json.loads(stdout)["simulation"]["attempts"] == math.ceil(1.25 * h.expected_attempts)
    code, _, stderr = _run(capsys, "simulate", EX / "auv_k1.toml", "--steps", "soon", "-o",
                           tmp_path / "b")
    assert code == 2 and stderr.startswith("error: --steps: must be a whole number")


# ------------------------------------------------------------------------ number formats
RAW_FLOAT = re.compile(r"\d\.\d{12,}")  # a repr: 13+ digits after the point
DICT = re.compile(r"\{'|\{\"|\{\s*$|[^x]\{[a-z_]+:")


@pytest.mark.parametrize(
    "args",
    [
        ("design", "auv_k1.toml", "--verify", "--steps", "3000"),
        ("design", "design_vb_k1600.toml", "--verify"),
        ("design", "design_va_k10.toml"),
        ("certify", "paper_vb_k1.toml"),
        ("certify", "paper_va_k10.toml"),
        ("certify", "paper_va_nonlinear_k1.toml"),
        ("pareto", "auv_k1.toml", "--k-max", "4"),
        ("simulate", "auv_k1.toml", "--steps", "3000", "--runs", "3"),
        ("simulate", "design_vb_k1600.toml", "--baseline", "feng-ishii"),
    ],
)
def test_cli_output_has_no_raw_float_reprs_or_dicts(args, tmp_path, capsys):
    cmd, spec, *rest = args
    extra = ["-o", tmp_path / "o"] if cmd == "simulate" else []
    code, stdout, stderr = _run(capsys, cmd, EX / spec, *rest, *extra)
    assert code in (0, 3), stderr
    for line in (stdout + stderr).splitlines():
        assert not RAW_FLOAT.search(line), line
        assert not DICT.search(line.replace("max{", "")), line


# ------------------------------------------------------------------------ the table
def test_the_certificate_table_stays_aligned_with_long_names_and_values():
    cert = z.check(EX / "paper_vb_k1.toml").certificate
    long = [
        dataclasses.replace(cert.conditions[0], name="a condition with a very long name " * 3,
                            value=1.2345678901234e-300, bound=-9.87654321e200, note="n"),
        dataclasses.replace(cert.conditions[1], name="short", value=123456789012.0),
        *cert.conditions[2:],
    ]
    cert = dataclasses.replace(cert, conditions=tuple(long))
    rows = cert.table().splitlines()[1 : 1 + len(long)]
    offsets = {"value end": set(), "bound": set(), "margin": set()}
    for c, row in zip(long, rows, strict=True):
        name_end = row.index(c.name) + len(c.name)
        value = number(c.value, 8)
        vi = row.index(value, name_end)
        offsets["value end"].add(vi + len(value))
        bi = row.index(number(c.bound, 8), vi + len(value) + 1 + len(c.relation))
        offsets["bound"].add(bi)
        offsets["margin"].add(row.index("margin ", bi))
    assert all(len(s) == 1 for s in offsets.values()), offsets
