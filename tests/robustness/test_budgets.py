"""Budgets: every size that scales memory or time is refused before work, in one line.

Each red-team input of issue 9 runs through the real CLI (``python -m zihdesign``,
``timeout=60``) and must exit 2 with one line on stderr naming the spec field and the
estimate; the estimators and the ``--record`` / ``--max-memory`` options are checked
for correct results too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import zihdesign as z
from zihdesign._core import budget as b

ROOT = Path(__file__).resolve().parents[2]
AUV = ROOT / "examples" / "auv_k1.toml"
CAP = 60.0

BASE = """
[graph]
edges = [[1, 2], [1, 3], [1, 4], [1, 5]]
[network]
T = 1.0
K = 1
[plant]
type = "linear"
A = [[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]]
B = [0, 0, 1]
[initial]
states = [[57.55, 181.56, 113.06], [96.21, 32.08, 180.69], [26.76, 75.41, 197.66],
          [71.21, 118.11, 79.59], [108.91, 50.44, 19.41]]
[design]
theorem = "3"
k = [-0.25, 0.0]
"""

NONLINEAR = """
[graph]
edges = [[1, 2], [1, 3]]
[network]
T = 0.05
K = 1
[plant]
type = "strict-feedback"
states = ["x1", "x2"]
input = "u"
[plant.equations]
x1 = "{x1}"
x2 = "u"
[initial]
C_h = 1
"""


def _tanh_product() -> str:
    # 59 tanh factors in ~1000 characters: passes every parser limit, and its second
    # Lie derivative has ~10^7 nodes before sympy could simplify anything
    return "*".join(f"tanh(0.5*x1 + {i}.25)" for i in range(59)) + " + x2"


def _chain(r: int) -> str:
    states = ", ".join(f'"x{i}"' for i in range(1, r + 1))
    eqs = "\n".join(f'x{i} = "x{i + 1}"' for i in range(1, r)) + f'\nx{r} = "u"'
    return (
        "[graph]\nedges = [[1, 2], [1, 3]]\n[network]\nT = 0.05\nK = 1\n"
        f'[plant]\ntype = "strict-feedback"\nstates = [{states}]\ninput = "u"\n'
        f"[plant.equations]\n{eqs}\n[initial]\nC_h = 1\n"
    )


def _tanh_chain() -> str:
    return NONLINEAR.replace('states = ["x1", "x2"]', 'states = ["x1", "x2", "x3"]').replace(
        'x1 = "{x1}"\nx2 = "u"', f'x1 = "{_tanh_product()}"\nx2 = "x3"\nx3 = "u"'
    )


def _cli(*args, timeout=CAP):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "zihdesign", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    return r, time.perf_counter() - t0


def _tuning(extra: str) -> str:
    return NONLINEAR.replace('x1 = "{x1}"', 'x1 = "x2"') + extra


# (id, command, spec text or None for examples/auv_k1.toml, extra args, expected line start)
CASES = [
    (
        "simulate-steps",
        "simulate",
        None,
        ["--steps", "1000000000000"],
        "error: simulate.steps: 1000000000000 steps x 1 runs x 5 agents x 3 states",
    ),
    (
        "spec-simulate-steps",
        "simulate",
        BASE + "[simulate]\nsteps = 1000000000000\n",
        [],
        "error: simulate.steps: 1000000000000 steps",
    ),
    (
        "design-verify-steps",
        "design",
        BASE + "[simulate]\nsteps = 1000000000000\n",
        ["--verify"],
        "error: simulate.steps: 1000000000000 steps",
    ),
    (
        "simulate-runs",
        "simulate",
        None,
        ["--runs", "1000000000"],
        "error: simulate.runs: 40000 steps x 1000000000 runs",
    ),
    (
        "max-memory-lowered",
        "simulate",
        None,
        ["--steps", "100000000", "--max-memory", "100MB"],
        "error: simulate.steps: 100000000 steps x 1 runs",
    ),
    (
        "max-memory-malformed",
        "simulate",
        None,
        ["--max-memory", "lots"],
        "error: max_memory: must be a memory size",
    ),
    (
        "record-zero",
        "simulate",
        None,
        ["--record", "0"],
        "error: simulate.record: must be a positive integer N",
    ),
    (
        "tuning-runs",
        "design",
        _tuning("[tuning]\nruns = 10000000\n"),
        [],
        "error: tuning.runs: tuning work",
    ),
    (
        "tuning-horizon",
        "design",
        _tuning("[tuning]\nhorizon = 1e12\n"),
        [],
        "error: tuning.horizon: tuning work",
    ),
    (
        "tuning-horizon-inf",
        "design",
        _tuning("[tuning]\nhorizon = inf\n"),
        [],
        "error: tuning.horizon: horizon must be finite and > 0",
    ),
    (
        "eps-grid-tiny",
        "design",
        _tuning("[tuning]\neps_grid = [1e-300]\n"),
        [],
        "error: tuning.eps_grid: eps_grid must be a non-empty list in [1e-12, 1)",
    ),
    (
        "design-eps-tiny",
        "design",
        _tuning("[design]\neps = 1e-300\n"),
        [],
        "error: design.eps: eps must lie in [1e-12, 1)",
    ),
    (
        "pareto-k-max",
        "pareto",
        None,
        ["--k-max", "10000000"],
        "error: design.K_max: K_max (10000000 syntheses at a few ms each) = 10000000 > budget 4096",
    ),
    (
        "spec-K_max",
        "pareto",
        BASE.replace("k = [-0.25, 0.0]", "k = [-0.25, 0.0]\nK_max = 100000"),
        [],
        "error: design.K_max: K_max must lie in [1, 4096]",
    ),
    (
        "complete-100k",
        "certify",
        '[graph]\nfamily = "complete"\nn = 100000\n[network]\nT = 1.0\nK = 1\n[initial]\nC_h = 1\n'
        '[design]\nc = 0.1\ngamma1 = 0.9\nbeta0 = 10\ntheorem = "1"\n',
        [],
        "error: graph.n: undirected edges = 4999950000 > budget 20000000",
    ),
    (
        "ring-10M",
        "certify",
        '[graph]\nfamily = "ring"\nn = 10000000\n[network]\nT = 1.0\nK = 1\n[initial]\nC_h = 1\n',
        [],
        "error: graph.n: agents N = 10000000 > budget 1000000",
    ),
    (
        "edges-huge-index",
        "certify",
        "[graph]\nedges = [[1, 1000000000000000]]\n[network]\nT = 1.0\nK = 1\n[initial]\nC_h = 1\n",
        [],
        "error: graph.edges[0]: agents N = 1000000000000000 > budget 1000000",
    ),
    (
        "rtol-1e-17",
        "design",
        BASE + "rtol = 1e-17\n",
        [],
        "error: design.rtol: rtol must lie in [8.88e-16 (4 machine epsilons), 0.01)",
    ),
    (
        "tanh-product-normal-form",
        "normal-form",
        _tanh_chain(),
        [],
        "error: plant.equations: the normal form is too large: F would have up to",
    ),
    (
        "tanh-product-certify",
        "certify",
        _tanh_chain(),
        [],
        "error: plant.equations: the normal form is too large",
    ),
    (
        "chain-300",
        "normal-form",
        _chain(300),
        [],
        "error: plant.states: chain length r = 300 > budget 32",
    ),
    (
        "chain-300-design",
        "design",
        _chain(300),
        [],
        "error: plant.states: chain length r = 300 > budget 32",
    ),
]


#: The cases that also run through a real subprocess (one per family: each costs ~3 s
#: of interpreter start-up on this machine); every case runs in-process below.
CLI_CASES = {
    "simulate-steps",
    "design-verify-steps",
    "simulate-runs",
    "max-memory-malformed",
    "tuning-runs",
    "eps-grid-tiny",
    "pareto-k-max",
    "complete-100k",
    "edges-huge-index",
    "rtol-1e-17",
    "tanh-product-normal-form",
    "chain-300",
}
_FLAGS = {"--steps": int, "--runs": int, "--k-max": int, "--max-memory": str, "--record": str}
_KW = {
    "--steps": "steps",
    "--runs": "runs",
    "--k-max": "K_max",
    "--max-memory": "max_memory",
    "--record": "record",
}


def _spec(tmp_path, text):
    if text is None:
        return AUV
    spec = tmp_path / "spec.toml"
    spec.write_text(text, encoding="utf-8")
    return spec


def _api(cmd, spec, args):
    kw, verify, i = {}, False, 0
    while i < len(args):
        if args[i] == "--verify":
            verify, i = True, i + 1
            continue
        kw[_KW[args[i]]] = _FLAGS[args[i]](args[i + 1])
        i += 2
    if cmd == "simulate":
        return z.simulate(spec, **kw)
    if cmd == "design":
        return z.design(spec, verify=verify, **kw)
    if cmd == "certify":
        return z.check(spec, **kw)
    if cmd == "pareto":
        return z.pareto(spec, **kw)
    return z.normal_form(spec)


@pytest.mark.parametrize(("name", "cmd", "text", "args", "line"), CASES, ids=[c[0] for c in CASES])
def test_refused_in_process(tmp_path, name, cmd, text, args, line):
    t0 = time.perf_counter()
    with pytest.raises(z.ZihError) as info:
        _api(cmd, _spec(tmp_path, text), args)
    assert f"error: {info.value}".startswith(line), str(info.value)
    assert "\n" not in str(info.value)
    assert time.perf_counter() - t0 < CAP


#: CLI cases in the default (fast) run; the rest are marked slow (they still run in CI).
_FAST_CLI = {"simulate-steps", "tanh-product-normal-form"}
CLI = [
    pytest.param(*c, id=c[0], marks=() if c[0] in _FAST_CLI else pytest.mark.slow)
    for c in CASES
    if c[0] in CLI_CASES
]


#: The spec fields the CLI names by their flag when the flag was typed (cli/_app.py).
_TYPED_FLAG = {"simulate.steps": "--steps", "simulate.runs": "--runs",
               "simulate.record": "--record"}


@pytest.mark.parametrize(("name", "cmd", "text", "args", "line"), CLI)
def test_refused_in_one_line_cli(tmp_path, name, cmd, text, args, line):
    argv = [cmd, str(_spec(tmp_path, text)), *args]
    if cmd in ("simulate", "design"):
        argv += ["-o", str(tmp_path / "out")]
    r, seconds = _cli(*argv)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1, r.stderr
    # the CLI names the spec file before a field of its content: "error: PATH: field: ...",
    # and the flag instead of the field when the user typed it: "error: --steps: ..."
    body = lines[0].removeprefix("error: ").removeprefix(f"{argv[1]}: ")
    field = line.removeprefix("error: ").split(": ", 1)[0]
    flag = _TYPED_FLAG.get(field)
    if flag in args:
        line = line.replace(f"error: {field}: ", f"error: {flag}: ", 1)
    assert ("error: " + body).startswith(line), lines[0]
    assert seconds < CAP
    if cmd == "simulate" and "memory" not in name:
        assert "needs ~" in lines[0] and "> budget 4 GiB" in lines[0]


def test_max_memory_override_changes_the_budget():
    with pytest.raises(z.ZihError, match=r"> budget 95.4 MiB"):
        z.simulate(AUV, steps=100_000_000, max_memory="100MB")
    # recording nothing still needs the DoS pattern (3 bytes per attempt): the default
    # refuses 2e9 attempts, a larger budget accepts the estimate (not run: minutes)
    with pytest.raises(z.ZihError, match=r"needs ~5.59 GiB > budget 4 GiB"):
        z.simulate(AUV, steps=2_000_000_000, record="final")
    est = b.Budget(max_memory=10**12).simulation(
        steps=2_000_000_000, runs=1, agents=5, states=3, recorded_instants=2, recorded_runs=1
    )
    assert 4 * 2**30 < est < 10**12


# ------------------------------------------------------------------ correct results
def test_record_decimates_run_zero():
    v = z.simulate(AUV, steps=2000, record=100)
    assert v.summary()["attempts"] == 2000
    rec = v.trace.record_steps
    assert rec[0] == 0 and rec[-1] == 2000 and len(rec) == 21
    full = z.simulate(AUV, steps=2000)
    # decimating what is kept does not change what is simulated
    assert v.summary()["final_consensus_error"] == full.summary()["final_consensus_error"]


def test_record_final_keeps_two_instants(tmp_path):
    v = z.simulate(AUV, steps=500, record="final")
    assert list(v.trace.record_steps) == [0, 500]
    r, _ = _cli("simulate", str(AUV), "--steps", "500", "--record", "final", "-o", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "simulation.json").is_file()


def test_api_max_memory_keyword():
    with pytest.raises(z.ZihError, match=r"needs ~.* > budget 1 KiB"):
        z.simulate(AUV, steps=1000, max_memory=1024)
    with pytest.raises(z.SpecError, match=r"graph\.n: a graph of 2000 agents"):
        z.family("ring", 2000, max_memory="1MB")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("4GiB", 4 * 2**30),
        ("512MB", 512 * 10**6),
        ("8G", 8 * 10**9),
        ("1024", 1024),
        ("1.5KiB", 1536),
    ],
)
def test_parse_memory(text, expected):
    assert b.parse_memory(text) == expected


@pytest.mark.parametrize("text", ["", "-1GB", "4 parsecs", "0", "1e400"])
def test_parse_memory_rejects(text):
    with pytest.raises(z.SpecError, match="max_memory"):
        b.parse_memory(text)


def test_simulation_estimate_is_the_product():
    budget = b.Budget(max_memory=10**18)
    need = budget.simulation(
        steps=999,
        runs=2,
        agents=5,
        states=3,
        recorded_instants=1000,
        recorded_runs=2,
        field="simulate.steps",
    )
    assert need == 3 * 2 * 1000 + 1000 * 2 * 5 * (8 * 3 + 28) + 2 * 5 * (8 * 3 + 28) * 4


def test_family_sizes():
    from zihdesign.graph._families import family_size

    assert family_size("complete", 100_000) == (100_000, 4_999_950_000.0)
    assert family_size("grid", [3, 4]) == (12, 17.0)
    assert family_size("ring", 7) == (7, 7.0)
    assert family_size("petersen", None) == (10, 15.0)
    assert family_size("ring", -3) is None


def test_rtol_floor_terminates_bisection():
    # the smallest accepted rtol still ends every bisection: the design succeeds
    text = BASE + f"rtol = {b.RTOL_FLOOR!r}\n"
    t0 = time.perf_counter()
    d = z.design(text)
    assert d.certified and time.perf_counter() - t0 < CAP


def test_chain_at_budget_is_accepted():
    nf = z.normal_form(_chain(b.MAX_CHAIN_LENGTH))
    assert len(nf["rho"]) == b.MAX_CHAIN_LENGTH


def test_design_json_budget_constants():
    assert b.MAX_DESIGN_JSON_BYTES == 16 * 2**20
    assert b.RTOL_FLOOR == 4 * 2.0**-52


def test_shipped_tuning_fits_the_budget():
    # the Section V-A design's line search (1.44e7 agent-attempts) is within budget
    from zihdesign.workflow._api import _check_tuning

    problem = z.build_problem(ROOT / "examples" / "design_va_nonlinear_k1.toml")
    _check_tuning(problem, b.Budget())
    tun = problem.spec.tuning
    work = len(tun.eps_grid) * tun.runs * round(tun.horizon / problem.spec.network.T) * 5
    assert work <= b.MAX_TUNING_WORK < 10 * work


def test_spec_text_bounded_before_parsing():
    t0 = time.perf_counter()
    with pytest.raises(z.SpecError, match="spec: spec text is 6000006 characters"):
        z.check("x = 1\n" + " " * 6_000_000)
    assert time.perf_counter() - t0 < 5
