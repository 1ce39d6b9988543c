#!/usr/bin/env python
"""Mutation testing for zihdesign's core mathematics (issue 8).

Each mutant is one small change of one expression or statement in a target (a comparison
or arithmetic operator swapped, a constant nudged, min <-> max, floor <-> ceil, an
argument of min/max dropped, a condition negated, an ``if`` branch removed, two adjacent
arguments swapped, ...). The mutated module is written into a temporary COPY of the
repository (``zihdesign/``, ``tests/``, ``pyproject.toml``; never the working tree) and the
tests that cover the target run there with ``PYTHONPATH=<copy>``. A mutant that makes a
test fail (or time out) is *killed*; one that passes every test *survives* and is printed
with file:line, the original line and the mutated expression. Survivors listed in
``tools/mutation-equivalent.txt`` are *equivalent* (no test can tell them apart from the
original); the score is killed / (all - equivalent).

Usage::

    nice -n 10 python tools/mutation.py --list                 # targets and mutant counts
    nice -n 10 python tools/mutation.py --target quantities    # run one target
    nice -n 10 python tools/mutation.py --target all --jobs 1 --max-mutants 50

The mutated module is regenerated with :func:`ast.unparse` (comments are dropped, the code
is the same); a baseline run of the unmutated, unparsed module must pass first.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import copy
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EQUIVALENT_FILE = Path(__file__).resolve().parent / "mutation-equivalent.txt"
PYTEST_OPTS = ["-x", "-q", "-p", "no:cacheprovider", "-o", "addopts=", "--no-header"]

_ORACLE = ["tests/oracle"]
# fast, value-asserting tests first: with -x a killed mutant usually stops within seconds
_THEOREMS = ["tests/unit/test_regressions_math.py", "tests/unit/theorems/test_theorems.py",
             "tests/unit/protocol/test_quantizer_scaling.py", *_ORACLE, "tests/unit/theorems/test_first_interval.py"]

#: name -> (file, functions or None for the whole module, pytest selection)
TARGETS: dict[str, dict] = {
    "quantities": dict(file="zihdesign/theorems/_quantities.py", functions=None,
                       tests=_THEOREMS),
    # the decisions, not the tables and JSON round trips
    "certify": dict(file="zihdesign/theorems/_certify.py",
                    functions=["Condition.meets", "Certificate.failed",
                               "Certificate.min_rel_margin", "_margin", "_default_scale",
                               "_decide", "_implied_eps0", "certify", "_headroom",
                               "beta0_infimum", "_kmin"],
                    tests=_THEOREMS),
    "quantizer": dict(
        file="zihdesign/protocol/_quantizer.py",
        functions=["_check_levels", "bits_per_sample", "quantize", "quantize_into"],
        tests=["tests/unit/test_regressions_math.py", "tests/unit/protocol/test_quantizer_scaling.py",
               "tests/unit/sim/test_simulate_linear.py", "-k", "quantiz or saturat or bits"],
    ),
    "scaling-linear": dict(
        file="zihdesign/sim/_linear_loop.py",
        functions=["_schedule", "_zih_loop:beta"],
        tests=["tests/unit/protocol/test_quantizer_scaling.py", "tests/unit/sim/test_simulate_linear.py"],
    ),
    "scaling-nonlinear": dict(
        file="zihdesign/sim/_nl_build.py",
        functions=["_Builder._update:beta|qv|arg"],
        tests=["tests/unit/protocol/test_quantizer_scaling.py", "tests/unit/sim/test_simulate_nonlinear.py"],
    ),
    # the protocol's one homes (docs/architecture.md): scaling (82)/(100), the consensus
    # law and the limit (127)
    "scaling": dict(
        file="zihdesign/protocol/_scaling.py",
        functions=None,
        tests=["tests/unit/protocol", "tests/unit/sim/test_simulate_linear.py"],
    ),
    "consensus": dict(
        file="zihdesign/protocol/_consensus.py",
        functions=["consensus_term", "coupling_operator", "_gains", "limit_direction",
                   "consensus_limit"],
        tests=["tests/unit/protocol", "tests/unit/sim/test_simulate_linear.py"],
    ),
    "dos": dict(
        file="zihdesign/dos/_models.py",
        functions=["_fill_intervals", "SustainedAttack._batch", "SustainedAttack.omega",
                   "Periodic._batch", "Periodic.omega", "BoundedLosses.omega",
                   "FailedInstants.omega"],
        tests=["tests/unit/test_regressions_math.py", "tests/unit/dos/test_dos.py", "-k",
               "omega or sustained or periodic or bounded or failed or fill or attack"],
    ),
    "dos-pattern": dict(
        file="zihdesign/dos/_pattern.py",
        functions=["failure_runs", "failure_spans", "longest_failure_run", "_run_position",
                   "batch_summary"],
        tests=["tests/unit/dos/test_failure_runs.py", "tests/unit/test_regressions_math.py",
               "tests/unit/dos/test_dos.py"],
    ),
    "spectrum": dict(
        file="zihdesign/graph/_spectrum.py",
        functions=["_dense", "_sparse", "_lanczos_max", "laplacian_spectrum"],
        tests=["tests/unit/test_regressions_math.py", "-k", "spectrum or enclosure or sparse",
               "tests/unit/graph/test_graph.py"],
    ),
}


# --------------------------------------------------------------------------- mutants
@dataclasses.dataclass
class Mutant:
    file: str
    scope: str  # qualified function name, or "<module>"
    lineno: int
    before: str  # the original expression / statement (unparsed)
    after: str  # the mutated one
    op: str
    source: str = ""  # the whole mutated module
    status: str = "pending"
    seconds: float = 0.0

    @property
    def key(self) -> str:
        return f"{self.file} | {self.scope} | {self.before} | {self.after}"


_CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
             ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
             ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
             ast.FloorDiv: ast.Div, ast.Pow: ast.Mult}
_FUNC_SWAP = {"min": "max", "max": "min", "minimum": "maximum", "maximum": "minimum",
              "fmin": "fmax", "fmax": "fmin", "floor": "ceil", "ceil": "floor",
              "amin": "amax", "amax": "amin", "nanmin": "nanmax", "nanmax": "nanmin",
              "any": "all", "all": "any"}
_FUNC_MODULES = {"math", "np", "numpy", "ca", "mpmath"}


def _const_mutation(v):
    if isinstance(v, bool):
        return not v
    if isinstance(v, int):
        return {0: 1, 1: 0}.get(v, v + 1)
    if isinstance(v, float):
        if v == 0.0:
            return 1.0
        if v == 1.0:
            return 0.0
        if v == 0.5:
            return 1.0
        return v * 2
    return None


def _func_name(call: ast.Call) -> tuple[str | None, bool]:
    """(name, is_builtin) of a call we know how to swap."""
    f = call.func
    if isinstance(f, ast.Name) and f.id in _FUNC_SWAP and f.id in ("min", "max", "any", "all"):
        return f.id, True
    if (isinstance(f, ast.Attribute) and f.attr in _FUNC_SWAP and isinstance(f.value, ast.Name)
            and f.value.id in _FUNC_MODULES):
        return f.attr, False
    return None, False


def _mutations(node: ast.AST) -> Iterator[tuple[str, ast.AST]]:
    """(operator name, replacement node) for one node; the node itself is not modified."""
    if isinstance(node, ast.Compare):
        for i, op in enumerate(node.ops):
            if type(op) in _CMP_SWAP:
                new = copy.deepcopy(node)
                new.ops[i] = _CMP_SWAP[type(op)]()
                yield "compare", new
    elif isinstance(node, (ast.BinOp, ast.AugAssign)) and type(node.op) in _BIN_SWAP:
        new = copy.deepcopy(node)
        new.op = _BIN_SWAP[type(node.op)]()
        yield "arith", new
    elif isinstance(node, ast.BoolOp):
        new = copy.deepcopy(node)
        new.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        yield "boolop", new
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.Not)):
        yield "unary-drop", copy.deepcopy(node.operand)
    elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        v = _const_mutation(node.value)
        if v is not None:
            yield "constant", ast.Constant(v)
    elif isinstance(node, ast.Call):
        name, builtin = _func_name(node)
        if name:
            new = copy.deepcopy(node)
            if builtin:
                new.func.id = _FUNC_SWAP[name]
            else:
                new.func.attr = _FUNC_SWAP[name]
            yield "func-swap", new
            if name in ("min", "max") and len(node.args) >= 2 and not node.keywords:
                for i in range(len(node.args)):
                    rest = [a for j, a in enumerate(node.args) if j != i]
                    if len(rest) == 1:
                        yield "drop-arg", copy.deepcopy(rest[0])
                    else:
                        new = copy.deepcopy(node)
                        new.args = copy.deepcopy(rest)
                        yield "drop-arg", new
        # swap adjacent positional arguments that are both plain names (same kind, cheap)
        for i in range(len(node.args) - 1):
            a, b = node.args[i], node.args[i + 1]
            if isinstance(a, ast.Name) and isinstance(b, ast.Name) and a.id != b.id:
                new = copy.deepcopy(node)
                new.args[i], new.args[i + 1] = new.args[i + 1], new.args[i]
                yield "swap-args", new
    elif isinstance(node, (ast.If, ast.While)):
        new = copy.deepcopy(node)
        new.test = ast.UnaryOp(ast.Not(), copy.deepcopy(node.test))
        yield "negate", new
        if isinstance(node, ast.If):
            new = copy.deepcopy(node)
            new.body = [ast.Pass()]
            yield "drop-if-body", new
            if node.orelse:
                new = copy.deepcopy(node)
                new.orelse = []
                yield "drop-else", new
    elif isinstance(node, ast.IfExp):
        new = copy.deepcopy(node)
        new.test = ast.UnaryOp(ast.Not(), copy.deepcopy(node.test))
        yield "negate", new


def _short(node: ast.AST) -> str:
    if isinstance(node, (ast.If, ast.While)):
        head = ast.unparse(node).splitlines()
        body = ast.unparse(node.body[0]).splitlines()[0] if node.body else ""
        els = " else: ..." if getattr(node, "orelse", None) else ""
        return f"{head[0]} {body}{' ...' if len(node.body) > 1 else ''}{els}"
    return ast.unparse(node)


def _scopes(tree: ast.Module) -> Iterator[tuple[str, ast.AST]]:
    """(qualified name, function node) for every function and method."""
    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                q = f"{prefix}{child.name}"
                yield q, child
                yield from walk(child, q + ".")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
    yield from walk(tree, "")


def _skip(node: ast.AST, parents: dict) -> bool:
    """Nodes not worth mutating: docstrings, f-strings, annotations, error messages."""
    p = parents.get(node)
    while p is not None:
        if isinstance(p, (ast.JoinedStr,)):
            return True
        if isinstance(p, ast.Raise):
            return True
        if isinstance(p, (ast.arg,)) or (isinstance(p, ast.AnnAssign) and node is p.annotation):
            return True
        if isinstance(p, ast.Call) and isinstance(p.func, ast.Name) and p.func.id in (
                "SpecError", "SimulationError", "DosError", "GraphError", "GainError"):
            return True
        p = parents.get(p)
    return False


def generate(file: str, functions: list[str] | None, root: Path = ROOT) -> list[Mutant]:
    """Every mutant of ``file`` (restricted to ``functions``; ``name:regex`` keeps only
    mutants whose original source line matches ``regex``)."""
    src = (root / file).read_text()
    tree = ast.parse(src)
    lines = src.splitlines()
    parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
    wanted: dict[str, str | None] = {}
    if functions is not None:
        for f in functions:
            name, _, rx = f.partition(":")
            wanted[name] = rx or None
    regions: list[tuple[str, ast.AST, str | None]] = []
    if functions is None:
        regions.append(("<module>", tree, None))
    else:
        found = dict(_scopes(tree))
        for name, rx in wanted.items():
            if name not in found:
                raise SystemExit(f"{file}: no function {name!r}")
            regions.append((name, found[name], rx))
    scope_of: dict[ast.AST, str] = {}
    for q, fn in _scopes(tree):
        for n in ast.walk(fn):
            scope_of[n] = q  # innermost wins: inner functions are visited later
    out: list[Mutant] = []
    seen: set[str] = set()
    for _name, region, rx in regions:
        for node in ast.walk(region):
            if not hasattr(node, "lineno") or _skip(node, parents):
                continue
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                continue  # docstring
            line = lines[node.lineno - 1]
            if rx and not re.search(rx, line):
                continue
            for op, new in _mutations(node):
                with _substituted(parents[node], node, new):
                    try:
                        code = ast.unparse(tree)
                        compile(code, file, "exec")
                    except (SyntaxError, ValueError, TypeError):
                        continue
                if code in seen:
                    continue
                seen.add(code)
                out.append(Mutant(file, scope_of.get(node, "<module>"), node.lineno,
                                  _short(node), _short(new), op, code))
    return out


@contextlib.contextmanager
def _substituted(parent: ast.AST, node: ast.AST, new: ast.AST):
    """Put ``new`` where ``node`` is in ``parent`` for the duration of the block."""
    for field, value in ast.iter_fields(parent):
        if value is node:
            setattr(parent, field, new)
            try:
                yield
            finally:
                setattr(parent, field, node)
            return
        if isinstance(value, list):
            for i, v in enumerate(value):
                if v is node:
                    value[i] = new
                    try:
                        yield
                    finally:
                        value[i] = node
                    return
    raise AssertionError("node not found in its parent")  # pragma: no cover


# --------------------------------------------------------------------------- running
_DIRS = ("zihdesign", "tests", "examples", "docs")  # tests read examples/ and docs/


def _make_copy(root: Path, dirs: tuple[str, ...] = _DIRS) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix="zih-mut-"))
    for d in dirs:
        if not (root / d).exists():
            continue
        shutil.copytree(root / d, tmp / d, ignore=shutil.ignore_patterns("__pycache__"))
    for f in ("pyproject.toml",):
        if (root / f).exists():
            shutil.copy2(root / f, tmp / f)
    return tmp


#: Third-party modules imported once by the tool so that each forked mutant run only
#: imports zihdesign itself (the tool never imports zihdesign: the child must load the copy).
_PREIMPORT = ("numpy", "scipy.linalg", "scipy.sparse.linalg", "scipy.optimize", "sympy",
              "mpmath", "networkx", "cvxpy", "casadi", "pydantic", "typer", "rich",
              "jinja2", "matplotlib", "hypothesis", "pytest", "control")


def _preimport() -> None:
    import importlib

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS threads across fork()
    os.environ.setdefault("MPLBACKEND", "Agg")
    for name in _PREIMPORT:
        try:
            importlib.import_module(name)
        except Exception:  # an optional dependency: the child imports it if it needs it
            pass


def _child(copy_root: Path, tests: list[str], trace_file: str | None) -> None:
    """Body of a forked run (never returns)."""
    code = 3
    try:
        os.setpgid(0, 0)  # its own process group: a timeout kills its subprocesses too
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.chdir(copy_root)
        os.environ.update(PYTHONPATH=str(copy_root), PYTHONDONTWRITEBYTECODE="1",
                          ZIH_MUTATION="1")
        os.environ.pop("CI", None)
        sys.path.insert(0, str(copy_root))
        sys.dont_write_bytecode = True
        import pytest

        if trace_file:
            # co_filename is the path the import system used: copy_root/<file>; comparing
            # strings (not realpaths) keeps the per-call cost of the tracer small
            target = trace_file.rsplit("::", 1)[0]
            hit: set[int] = set()

            def local(frame, event, arg):
                if event == "line":
                    hit.add(frame.f_lineno)
                return local

            def glob(frame, event, arg):
                if frame.f_code.co_filename == target:
                    hit.add(frame.f_lineno)
                    return local
                return None

            sys.settrace(glob)
            code = int(pytest.main([*PYTEST_OPTS, *tests]))
            sys.settrace(None)
            Path(trace_file.rsplit("::", 1)[1]).write_text(" ".join(map(str, sorted(hit))))
        else:
            code = int(pytest.main([*PYTEST_OPTS, *tests]))
    except BaseException:  # whatever happens, the parent only needs an exit code
        code = 3
    finally:
        os._exit(code)


def _run_forked(copy_root: Path, tests: list[str], timeout: float,
                trace_file: str | None = None) -> tuple[int | None, float]:
    import signal

    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        _child(copy_root, tests, trace_file)
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status), time.monotonic() - t0
        if time.monotonic() - t0 > timeout:
            for target in (-pid, pid):  # the child's own process group, then the child
                try:
                    os.kill(target, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            os.waitpid(pid, 0)
            return None, time.monotonic() - t0
        time.sleep(0.05)


def _run_subprocess(copy_root: Path, tests: list[str], timeout: float) -> tuple[int | None, float]:
    # ZIH_MUTATION selects the hypothesis profile without shrinking (tests/conftest.py):
    # a mutant only needs to be caught, not explained
    env = dict(os.environ, PYTHONPATH=str(copy_root), PYTHONDONTWRITEBYTECODE="1",
               ZIH_MUTATION="1")
    env.pop("CI", None)
    t0 = time.monotonic()
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", *PYTEST_OPTS, *tests],
                           cwd=copy_root, env=env, capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, time.monotonic() - t0
    return r.returncode, time.monotonic() - t0


def _run_tests(copy_root: Path, tests: list[str], timeout: float, *, fork: bool = True,
               trace_file: str | None = None) -> tuple[str, float]:
    if fork and hasattr(os, "fork"):
        rc, dt = _run_forked(copy_root, tests, timeout, trace_file)
    else:
        rc, dt = _run_subprocess(copy_root, tests, timeout)
    if rc is None:
        return "timeout", dt
    if rc == 0:
        return "survived", dt
    if rc == 5:  # no tests collected: the selection is wrong, not the mutant
        return "error: no tests collected", dt
    return "killed", dt


def load_equivalent(path: Path = EQUIVALENT_FILE) -> dict[str, str]:
    """{mutant key: reason} from ``file | scope | before | after | reason`` lines."""
    eq: dict[str, str] = {}
    if not path.exists():
        return eq
    for raw in path.read_text().splitlines():
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        parts = [p.strip() for p in raw.split(" | ")]
        if len(parts) != 5:
            raise SystemExit(f"{path}: bad line {raw!r}")
        eq[" | ".join(parts[:4])] = parts[4]
    return eq


def run(file: str, functions: list[str] | None, tests: list[str], *, root: Path = ROOT,
        jobs: int = 1, max_mutants: int | None = None, timeout: float | None = None,
        equivalent: dict[str, str] | None = None, verbose: bool = True,
        only_lines: set[int] | None = None, dirs: tuple[str, ...] = _DIRS,
        fork: bool = True, sample: int | None = None) -> dict:
    """Generate and run the mutants of one target; returns the tallies and the mutants."""
    mutants = generate(file, functions, root)
    if only_lines:
        mutants = [m for m in mutants if m.lineno in only_lines]
    if sample and len(mutants) > sample:
        step = len(mutants) / sample
        mutants = [mutants[int(i * step)] for i in range(sample)]
    if max_mutants is not None:
        mutants = mutants[:max_mutants]
    equivalent = load_equivalent() if equivalent is None else equivalent
    copies = [_make_copy(root, dirs) for _ in range(max(1, jobs))]
    try:
        # baseline: the unmutated module, regenerated the same way, must pass
        original = (root / file).read_text()
        base_src = ast.unparse(ast.parse(original))
        (copies[0] / file).write_text(base_src)
        fork = fork and jobs <= 1  # fork() from several threads is not safe
        if fork:
            _preimport()
        status, base_t = _run_tests(copies[0], tests, timeout=timeout or 1800, fork=fork)
        (copies[0] / file).write_text(original)
        covered = None
        if fork and status == "survived":
            # which lines of the ORIGINAL file the tests execute (mutant line numbers are
            # the original's); a mutant on a line never executed cannot be killed
            lines_file = copies[0] / ".mutation-lines"
            st2, _ = _run_tests(copies[0], tests, timeout=20 * base_t + 60, fork=True,
                                trace_file=f"{copies[0] / file}::{lines_file}")
            if st2 == "survived" and lines_file.exists():
                covered = {int(v) for v in lines_file.read_text().split()}
        if status != "survived":
            raise SystemExit(f"baseline run of {file} did not pass ({status}); fix the tests "
                             f"or the selection {tests}")
        limit = timeout or max(30.0, 3 * base_t)
        if verbose:
            print(f"{file}: {len(mutants)} mutants, baseline {base_t:.1f}s, "
                  f"timeout {limit:.0f}s", flush=True)
        free = list(copies)

        def one(m: Mutant) -> Mutant:
            if covered is not None and m.lineno not in covered:
                # the tests never execute this line: no test can kill the mutant
                m.status = "survived"
                m.op += ", line not executed by the tests"
            else:
                c = free.pop()
                try:
                    (c / file).write_text(m.source)
                    m.status, m.seconds = _run_tests(c, tests, limit, fork=fork)
                finally:
                    (c / file).write_text(original)
                    free.append(c)
            if m.status == "survived" and m.key in equivalent:
                m.status = "equivalent"
            if verbose:
                mark = {"killed": ".", "timeout": "t", "equivalent": "e"}.get(m.status, "S")
                print(mark, end="", flush=True)
            return m

        with ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:
            done = list(ex.map(one, mutants))
    finally:
        for c in copies:
            shutil.rmtree(c, ignore_errors=True)
    tally = {s: sum(m.status == s for m in done) for s in
             ("killed", "timeout", "survived", "equivalent")}
    errors = [m for m in done if m.status.startswith("error")]
    denom = len(done) - tally["equivalent"] - len(errors)
    score = (tally["killed"] + tally["timeout"]) / denom if denom else 1.0
    if verbose:
        print()
        for m in done:
            if m.status == "survived" or m.status.startswith("error"):
                print(f"  {m.status.upper()} {m.file}:{m.lineno} [{m.scope}] ({m.op})")
                print(f"      {m.before}")
                print(f"   -> {m.after}")
                print(f"      key: {m.key}")
        print(f"{file}: score {score:.1%} (killed {tally['killed']} + timeout "
              f"{tally['timeout']} of {denom}; survived {tally['survived']}, "
              f"equivalent {tally['equivalent']})", flush=True)
    return dict(score=score, mutants=done, **tally)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", action="append",
                    help=f"one of {', '.join(TARGETS)} or 'all' (repeatable)")
    ap.add_argument("--jobs", type=int, default=1, help="parallel mutants (default 1)")
    ap.add_argument("--list", action="store_true", help="list targets and mutant counts")
    ap.add_argument("--show", action="store_true", help="with --list: print every mutant")
    ap.add_argument("--max-mutants", type=int, default=None, help="the first N mutants only")
    ap.add_argument("--sample", type=int, default=None,
                    help="about N mutants, every k-th in source order (a quick estimate)")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per mutant")
    ap.add_argument("--lines", default=None, help="only mutants on these lines, e.g. 10,12")
    args = ap.parse_args(argv)
    names = args.target or (list(TARGETS) if args.list else None)
    if not names:
        ap.error("give --target NAME (or --list)")
    if "all" in names:
        names = list(TARGETS)
    for n in names:
        if n not in TARGETS:
            ap.error(f"unknown target {n!r}; valid: {', '.join(TARGETS)}")
    if args.list:
        for n in names:
            t = TARGETS[n]
            ms = generate(t["file"], t["functions"])
            print(f"{n:18} {t['file']} {len(ms)} mutants; tests: {' '.join(t['tests'])}")
            if args.show:
                for m in ms:
                    print(f"    {m.lineno:5} [{m.scope}] {m.op}: {m.before}  ->  {m.after}")
        return 0
    lines = {int(v) for v in args.lines.split(",")} if args.lines else None
    worst = 1.0
    for n in names:
        t = TARGETS[n]
        res = run(t["file"], t["functions"], t["tests"], jobs=args.jobs,
                  max_mutants=args.max_mutants, timeout=args.timeout, only_lines=lines,
                  sample=args.sample)
        worst = min(worst, res["score"])
    return 0 if worst == 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
