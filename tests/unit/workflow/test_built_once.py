"""One ``zihdesign design SPEC --verify --report`` run builds each piece once (issue 10).

Spies count the calls of the functions that do the work: the spec's validation
(``Spec.model_validate``, which every parse ends in), the graph's construction
(``Graph.__post_init__``), the eigensolve (``laplacian_spectrum``), the sympy derivation
of the normal form (``plant._strict_feedback.derive_normal_form``) and the C_h bound
(``workflow._problem.ch_bound`` and, below it, ``InitialSet.sup_abs_linear``). On 0.1.0 the
same run counted 2, 3, 2, 3 and 2: the verification rebuilt the problem from the spec and
the report rebuilt the graph and the plant.
"""

from __future__ import annotations

import collections
import functools
from pathlib import Path

import pytest

import zihdesign as z
import zihdesign.graph._graph as graph_module
import zihdesign.plant._strict_feedback as strict_feedback_module
import zihdesign.workflow._problem as problem_module
from zihdesign.graph import Graph
from zihdesign.plant import InitialSet
from zihdesign.spec import Spec
from zihdesign.workflow import Design

ROOT = Path(__file__).resolve().parents[3]
EXAMPLES = ROOT / "examples"
DATA = Path(__file__).with_name("data")
#: A strict-feedback spec small enough for a unit test: eps given (nothing tuned), 40 steps.
SMALL_SF = DATA / "small_strict_feedback.toml"
PIECES = ("spec parse", "graph", "spectrum", "C_h bound")


def _spy(counts: collections.Counter, name: str, fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        counts[name] += 1
        return fn(*args, **kwargs)

    return wrapper


def _install(mp: pytest.MonkeyPatch) -> tuple[collections.Counter, dict]:
    """Count the work; ``at_report`` holds the counts when ``Design.report`` is entered."""
    counts: collections.Counter = collections.Counter()
    at_report: dict = {}
    validate = Spec.model_validate.__func__
    mp.setattr(Spec, "model_validate", classmethod(_spy(counts, "spec parse", validate)))
    mp.setattr(Graph, "__post_init__", _spy(counts, "graph", Graph.__post_init__))
    mp.setattr(  # where Graph.spectrum() calls it
        graph_module,
        "laplacian_spectrum",
        _spy(counts, "spectrum", graph_module.laplacian_spectrum),
    )
    mp.setattr(
        strict_feedback_module,
        "derive_normal_form",
        _spy(counts, "normal form", strict_feedback_module.derive_normal_form),
    )
    mp.setattr(problem_module, "ch_bound", _spy(counts, "C_h bound", problem_module.ch_bound))
    mp.setattr(
        InitialSet,
        "sup_abs_linear",
        _spy(counts, "linear C_h bound", InitialSet.sup_abs_linear),
    )
    report = Design.report

    def snapshot(self, *args, **kwargs):
        at_report.update(counts)
        return report(self, *args, **kwargs)

    mp.setattr(Design, "report", snapshot)
    return counts, at_report


def _cli(args: list[str]) -> int:
    """``zihdesign ARGS`` in this process (as tests/robustness/_cli.py runs it)."""
    from zihdesign.cli import main

    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    return info.value.code or 0


@pytest.fixture(scope="module")
def linear_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("linear")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MPLBACKEND", "Agg")
        counts, at_report = _install(mp)
        code = _cli(["design", EXAMPLES / "auv_k1.toml", "--verify", "--report", "-o", out])
    return code, dict(counts), at_report, out


@pytest.fixture(scope="module")
def strict_feedback_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("strict-feedback")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MPLBACKEND", "Agg")
        counts, at_report = _install(mp)
        code = _cli(["design", SMALL_SF, "--verify", "--report", "-o", out])
    return code, dict(counts), at_report, out


def test_linear_design_verify_report_builds_each_piece_once(linear_run):
    code, counts, at_report, out = linear_run
    assert code == 0 and (out / "design.json").is_file() and (out / "report.html").is_file()
    assert at_report, "the CLI did not write the report through Design.report"
    for piece in PIECES:
        assert counts.get(piece) == 1, (piece, counts)
    assert counts.get("linear C_h bound") == 1, counts
    assert counts.get("normal form", 0) == 0  # linear agents have none


def test_strict_feedback_design_and_verification_build_each_piece_once(strict_feedback_run):
    code, counts, at_report, out = strict_feedback_run
    assert code == 0 and (out / "design.json").is_file() and (out / "report.html").is_file()
    for piece in PIECES:
        assert counts.get(piece) == 1, (piece, counts)
    # up to the report (design, ESO bounds, verification): one derivation
    assert at_report.get("normal form") == 1, at_report


def test_strict_feedback_report_derives_no_normal_form_again(strict_feedback_run):
    # the report is given the problem's plant (workflow.report_inputs): nothing re-derived
    _code, counts, _at_report, _out = strict_feedback_run
    assert counts.get("normal form") == 1, counts


def test_every_api_entry_point_takes_the_problem_and_builds_nothing(monkeypatch):
    # the paper's K = 1600 design: every parameter given (check certifies it), a baseline
    problem = z.build_problem(EXAMPLES / "paper_vb_k1600.toml")
    counts, _ = _install(monkeypatch)
    d = z.design(problem, verify=True, steps=200)
    assert d.problem is problem and d.verification is not None
    z.check(problem)
    z.pareto(problem, K_max=2)
    z.simulate(problem, design=d, runs=2)
    z.simulate(problem)  # designs the problem itself
    z.dos_level_sweep(problem, [0.0, 0.5], runs=2, steps=200)
    z.empirical_margins(problem, beta0_factors=(1.0,), rate_factors=(1.0,), runs=1, steps=200)
    Design.from_dict(d.to_dict(), spec=problem)  # the spectrum check uses the problem's
    assert sum(counts.values()) == 0, counts


def test_normal_form_of_a_problem_is_its_plants(monkeypatch):
    problem = z.build_problem(SMALL_SF)
    counts, _ = _install(monkeypatch)
    nf = z.normal_form(problem)
    assert nf == problem.plant.normal_form_dict() and nf["rho"] == ["x1", "x2"]
    assert counts.get("normal form", 0) == 0


@pytest.mark.parametrize(
    ("args", "pieces"),
    [
        (["simulate", EXAMPLES / "paper_vb_k1600.toml", "-o", "{out}"], PIECES),
        (["simulate", SMALL_SF, "-o", "{out}"], (*PIECES, "normal form")),
        (["certify", EXAMPLES / "paper_vb_k1600.toml"], PIECES),
        (["pareto", EXAMPLES / "auv_k1.toml", "--k-max", "3"], PIECES),
        # the normal form needs the plant only: no spectrum, no C_h
        (["normal-form", SMALL_SF], ("spec parse", "graph", "normal form")),
    ],
    ids=["simulate-linear", "simulate-strict-feedback", "certify", "pareto", "normal-form"],
)
def test_every_command_builds_each_piece_once(tmp_path, monkeypatch, args, pieces):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    counts, _ = _install(monkeypatch)
    code = _cli([str(a).replace("{out}", str(tmp_path / "out")) for a in args])
    assert code in (0, 3)  # 3: the paper's K = 1600 parameters are not certified
    assert {p: counts.get(p, 0) for p in pieces} == dict.fromkeys(pieces, 1), counts
    assert set(counts) - {"linear C_h bound"} <= set(pieces), counts
