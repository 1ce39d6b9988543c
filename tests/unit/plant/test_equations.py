"""The whitelist equation parser: grammar, limits, errors, and injection attempts."""

from __future__ import annotations

import ast
import builtins
import math
import os
import subprocess
from pathlib import Path

import pytest
import sympy
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from zihdesign.errors import EquationError
from zihdesign.plant import (
    FUNCTIONS,
    _equations,
    expression_to_text,
    parse_expression,
    validate_name,
)
from zihdesign.plant._equations import MAX_DEPTH, MAX_EXPONENT, MAX_NODES, MAX_TEXT_LENGTH

NAMES = ["x1", "x2", "x3", "z", "u", "w", "p1", "p2", "p3", "t", "i"]
SYM = {n: sympy.Symbol(n, real=True) for n in NAMES}
x1, x2, x3, z, u, w, p1, p2, p3, t, i = (SYM[n] for n in NAMES)


def parse(text, **kw):
    return parse_expression(text, names=SYM, field="plant.equations.x3", **kw)


def error_of(text, **kw) -> str:
    with pytest.raises(EquationError) as info:
        parse(text, **kw)
    msg = str(info.value)
    assert "\n" not in msg, "error messages are one line"
    assert msg.startswith("plant.equations.x3: ")
    return msg


# ------------------------------------------------------------------------- the grammar
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x1 + x2", x1 + x2),
        ("x1 - x2*x3/2", x1 - x2 * x3 / 2),
        ("-p3*x3 - p1*x2 - p2*x2^3 + u + z + w", -p3 * x3 - p1 * x2 - p2 * x2**3 + u + z + w),
        ("-(x3^2 + w^2)*z", -(x3**2 + w**2) * z),
        ("x1^2 + 1", x1**2 + 1),  # '^' is power, binding tighter than '+'
        ("-x1^2", -(x1**2)),  # and tighter than unary minus, like '**'
        ("2^3^2", sympy.Integer(512)),  # right-associative
        ("x1**2", x1**2),
        ("2^-1 * x1", x1 / 2),
        ("+x1", x1),
        ("((x1))", x1),
        ("0.4*x1", sympy.Rational(2, 5) * x1),  # literals are exact rationals
        ("1e-3", sympy.Rational(1, 1000)),
        ("1_000 + 0x10", sympy.Integer(1016)),
        ("sin(x1) + cos(x2) + tan(x3)", sympy.sin(x1) + sympy.cos(x2) + sympy.tan(x3)),
        ("exp(x1) * log(x2) / sqrt(x3)", sympy.exp(x1) * sympy.log(x2) / sympy.sqrt(x3)),
        ("tanh(x1) + sinh(x1) + cosh(x1)", sympy.tanh(x1) + sympy.sinh(x1) + sympy.cosh(x1)),
        ("atan(x1) + abs(x2) + sign(x3)", sympy.atan(x1) + sympy.Abs(x2) + sympy.sign(x3)),
        ("min(x1, x2, 3)", sympy.Min(x1, x2, 3)),
        ("max(x1, x2)", sympy.Max(x1, x2)),
        ("sat(x1)", sympy.Max(-1, sympy.Min(1, x1))),
        ("x1^p1", x1**p1),  # symbolic exponents are allowed
        ("sin(i*t)/(2*i)", sympy.sin(i * t) / (2 * i)),
        ("x1\n + x2", x1 + x2),  # newlines (TOML multi-line strings) are whitespace
        ("(x1^8)^8", x1**64),
        ("abs(-2)*x1", 2 * x1),  # exact folding of abs/sign/min/max/sat of constants
        ("sat(3) + sat(-0.5) + min(1, 2) + max(1, 2) + sign(-4)", sympy.Rational(5, 2)),
    ],
)
def test_accepted(text, expected):
    assert parse(text) == expected


def test_numbers_as_input():
    assert parse(3) == 3
    assert parse(0.25) == sympy.Rational(1, 4)
    with pytest.raises(EquationError, match="boolean"):
        parse(True)
    with pytest.raises(EquationError, match="expected an expression string"):
        parse(None)


def test_functions_of_constants_fold_in_double_precision():
    e = parse("sin(1)*x1 + sqrt(2)")
    coeff = e.coeff(x1)
    assert isinstance(coeff, sympy.Float)
    assert float(coeff) == math.sin(1)
    assert float(e - coeff * x1) == math.sqrt(2)


def test_sat_is_unit_saturation():
    e = parse("sat(x1)")
    for v in (-3.0, -1.0, -0.25, 0.0, 0.5, 1.0, 7.5):
        expected = math.copysign(min(1.0, abs(v)), v) if v else 0.0
        assert float(e.xreplace({x1: sympy.Float(v)})) == expected


def test_hints_for_reserved_names():
    names = {k: v for k, v in SYM.items() if k != "t"}
    with pytest.raises(EquationError, match=r"'t' .* is not allowed here: time enters via w"):
        parse_expression("x1 + t", names=names, field="f", hints={"t": "time enters via w"})


@pytest.mark.parametrize(
    "text",
    [
        "x1 + x2",
        "-p3*x3 - p1*x2 - p2*x2^3 + u + z + w",
        "sat(x1) + abs(x2) - min(x1, x3, w) + max(u, 2)",
        "exp(-x1^2/2)*sqrt(abs(x2)) + atan(x3)/log(2 + x1^2)",
        "x1^-2 + x2^(1/3) + x3^p1 + 1.5e-7",
        "sin(1)*x1",
    ],
)
def test_text_round_trip(text):
    e = parse(text)
    assert parse(expression_to_text(e)) == _decimal_floats(e)


# --------------------------------------------------------------------- error messages
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("foo + 1", "unknown name 'foo' (column 1); declared: x1, x2, x3, z, u, w"),
        ("x1 + sin", "function 'sin' (column 6) must be called"),
        ("x1(2)", "'x1' (column 1) is a variable, not a function"),
        ("sin(x1, x2)", "sin() takes exactly 1 argument, got 2"),
        ("exp()", "exp() takes exactly 1 argument, got 0"),
        ("min(x1)", "min() takes at least 2 arguments, got 1"),
        ("sin(x=1)", "keyword arguments are not allowed (in the call to 'sin', column 1)"),
        ("x1 % 2", "operator '%' is not allowed"),
        ("x1 // 2", "operator '//' is not allowed"),
        ("x1 @ x2", "operator '@' is not allowed"),
        ("x1 | x2", "operator '|' is not allowed"),
        ("x1 & x2", "operator '&' is not allowed"),
        ("x1 << 2", "operator '<<' is not allowed"),
        ("~x1", "operator '~' is not allowed"),
        ("not x1", "'not' is not allowed"),
        ("x1 < x2", "comparisons are not allowed"),
        ("x1 and x2", "boolean operators ('and'/'or') are not allowed"),
        ("x1 if x2 else x3", "conditional expressions"),
        ("lambda: 0", "lambda expressions are not allowed"),
        ("[x for x in ()]", "comprehensions are not allowed"),
        ("(x1, x2)", "tuples are not allowed"),
        ("[x1]", "list displays"),
        ("{x1}", "set displays"),
        ("{x1: 1}", "dict displays"),
        ('"abc"', "string literals are not allowed"),
        ("b'abc'", "bytes literals are not allowed"),
        ("1j", "complex literals"),
        ("True", "boolean literals"),
        ("None", "'None' is not allowed"),
        ("...", "'...' is not allowed"),
        ("x1[0]", "subscripts ('[...]') are not allowed"),
        ("x1.real", "attribute access '.real' is not allowed (column 1)"),
        ("*x1", "starred expressions"),
        ("sin(*x1)", "starred arguments ('*') are not allowed (column 5)"),
        ("f'{x1}'", "f-strings are not allowed"),
        ("(x1 := 1)", "assignment expressions (':=') are not allowed"),
        ("x1; import os", "statements are not allowed (found 'import' at column 5)"),
        ("x1; x2", "only a single expression is allowed, found 2"),
        ("import os", "statements are not allowed"),
        ("x1 = 2", "statements are not allowed (found 'assign'"),
        ("x1 ^= 2", "statements are not allowed"),
        ("x1 +", "syntax error at column 5"),
        ("x1 ^ ^ 2", "syntax error"),
        ("x1 # comment", "comments ('#') at column 4 are not allowed"),
        ("x1 + \u00e9", "non-ASCII character"),
        ("x1 + \x00", "control character"),
        ("   ", "empty expression"),
        ("1/0", "division by zero (column 1)"),
        ("x1/(x2 - x2)", "division by zero"),
        ("0^-1", "division by zero"),
        ("(-8)^(1/3)", "negative base raised to a fractional power"),
        ("sqrt(-1)", "sqrt(-1) is undefined"),
        ("log(0)", "log(0) is undefined"),
        ("exp(1000)", "exp(1000) overflows"),
        ("1e999", "numeric literal out of range"),
        ("1e300 * 1e300", "numeric constant out of range"),
        ("x1^65", f"|exponent| <= {MAX_EXPONENT}"),
        ("x1^-65", f"|exponent| <= {MAX_EXPONENT}"),
        ("(x1^8)^16", "combined exponent 128 is too large"),
        ("((x1^64*x2)^64*x3)^64", "combined exponent 4096"),
        ("(1e300*x1)^64", "numeric constant out of range"),
        ("x1^(x2^2)", "power towers are not allowed"),
        ("x1^exp(x2)", "power towers are not allowed"),
    ],
)
def test_rejected_with_message(text, needle):
    assert needle in error_of(text)


def test_long_names_are_clipped_in_messages():
    for text in ("a" * 500 + " + x1", "x1." + "a" * 500, "a" * 500 + "(x1)"):
        msg = error_of(text)
        assert "a" * 41 not in msg and "..." in msg


def test_error_columns_refer_to_the_original_text():
    # '^' becomes '**' internally; the column still points into the user's text.
    assert "unknown name 'foo' (column 11)" in error_of("x1^2 + x2^foo")
    assert "(column 8)" in error_of("x1^2 + x2.real")


# ---------------------------------------------------------------------------- limits
def test_text_length_limit():
    ok = "+".join(["x1"] * 30)
    assert parse(ok) == 30 * x1
    assert f"the limit is {MAX_TEXT_LENGTH}" in error_of("x" * (MAX_TEXT_LENGTH + 1))


def test_depth_limit():
    assert parse("sin(" * (MAX_DEPTH - 2) + "x1" + ")" * (MAX_DEPTH - 2)) is not None
    assert "nested too deeply" in error_of("sin(" * 150 + "x1" + ")" * 150)
    assert "nested too deeply" in error_of("-" * 1990 + "x1")
    assert "syntax error" in error_of("(" * 300 + "x1" + ")" * 300)  # the parser's own cap


def test_node_limit():
    group = "(" + "+".join(["1"] * 40) + ")"
    text = "+".join([group] * 24)
    assert len(text) <= MAX_TEXT_LENGTH
    assert f"more than {MAX_NODES} syntax nodes" in error_of(text)


def test_exponent_bounds():
    assert parse(f"x1^{MAX_EXPONENT}") == x1**MAX_EXPONENT
    assert parse(f"2^{MAX_EXPONENT}") == 2**MAX_EXPONENT


# ---------------------------------------------------------------------------- names
@pytest.mark.parametrize("name", ["x", "x1", "X_2", "theta_dot", "a" * 64, "match", "case"])
def test_valid_names(name):
    assert validate_name(name, "plant.states[0]") == name


@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("1x", "invalid name"),
        ("_x", "invalid name"),
        ("x-1", "invalid name"),
        ("x y", "invalid name"),
        ("", "invalid name"),
        ("\u03b8", "invalid name"),
        ("lambda", "Python keyword"),
        ("if", "Python keyword"),
        ("None", "Python keyword"),
        ("sin", "name of a function"),
        ("sat", "name of a function"),
        ("a" * 65, "the limit is 64"),
        (3, "must be a string"),
    ],
)
def test_invalid_names(name, needle):
    with pytest.raises(EquationError) as info:
        validate_name(name, "plant.states[0]")
    assert needle in str(info.value)
    assert str(info.value).startswith("plant.states[0]: ")


def test_every_function_has_an_arity_and_a_translation():
    assert set(FUNCTIONS) == set(_equations._SYMBOLIC)
    for name, (lo, hi) in FUNCTIONS.items():
        args = ", ".join(["x1", "x2", "x3"][:lo])
        assert parse(f"{name}({args})").free_symbols <= {x1, x2, x3}
        assert hi is None or hi == lo


# --------------------------------------------------------------------- injection attempts
@pytest.fixture
def tripwires(monkeypatch, tmp_path):
    """Make every way of running code loud, and give a sentinel file that must not appear."""
    calls: list[str] = []
    real_compile = builtins.compile

    def guarded_compile(source, filename, mode, flags=0, *args, **kwargs):
        # ast.parse goes through compile() with PyCF_ONLY_AST; anything else would compile
        # code objects from user text.
        if not flags & ast.PyCF_ONLY_AST:
            calls.append(f"compile({source!r})")
        return real_compile(source, filename, mode, flags, *args, **kwargs)

    def trap(name):
        def _trap(*args, **kwargs):
            calls.append(name)
            raise AssertionError(f"{name} was called")

        return _trap

    monkeypatch.setattr(builtins, "compile", guarded_compile)
    for name in ("eval", "exec", "open", "input", "breakpoint"):
        monkeypatch.setattr(builtins, name, trap(name))
    monkeypatch.setattr(os, "system", trap("os.system"))
    monkeypatch.setattr(os, "popen", trap("os.popen"))
    monkeypatch.setattr(subprocess, "Popen", trap("subprocess.Popen"))
    monkeypatch.setattr(sympy, "sympify", trap("sympy.sympify"))
    monkeypatch.setattr(sympy, "lambdify", trap("sympy.lambdify"))
    monkeypatch.setattr(sympy, "parse_expr", trap("sympy.parse_expr"), raising=False)
    sentinel = tmp_path / "hacked"
    return calls, sentinel


def _attacks(sentinel: Path) -> list[str]:
    s = str(sentinel)
    return [
        f"__import__('os').system('touch {s}')",
        "__import__('os').system('echo hacked')",
        f"__import__('pathlib').Path('{s}').touch()",
        "().__class__.__bases__[0].__subclasses__()",
        "x1.__class__.__mro__[-1].__subclasses__()",
        "open('/etc/passwd')",
        f"open('{s}', 'w')",
        "eval('1')",
        "exec('import os')",
        "compile('1', 'f', 'eval')",
        "getattr(x1, '__class__')",
        "globals()",
        "lambda: 0",
        f"(lambda: open('{s}', 'w'))()",
        "x1 if x2 else x3",
        "[x for x in ()]",
        f"[open('{s}', 'w') for _ in (1,)]",
        '"abc"',
        "x1.real",
        "exp(x1)**10**10",
        "9**9**9**9",
        "9^9^9^9",
        "2**2**2**2**2**2",
        "x" * 100_000,
        "x1 + " * 1000 + "x1",
        f"x1; import os; os.system('touch {s}')",
        f"x1\nimport os\nos.system('touch {s}')",
        f'f\'{{open("{s}", "w")}}\'',
        f"(y := open('{s}', 'w'))",
        "sin(x1).__class__",
        "sin.__globals__",
        "sympy.sympify('x')",
        "x1[0]",
        "{**{}}",
        "*x1,",
        "yield x1",
        "await x1",
        "sin(x1, key=__import__('os'))",
        "print('hi')",
        "x1 @ x2",
        "x1 < x2 < x3",
        "__builtins__",
        "\\x41",
        "x1 \\\n + x2; __import__('os')",
    ]


def test_injection_attempts_are_rejected_and_nothing_runs(tripwires):
    calls, sentinel = tripwires
    attacks = _attacks(sentinel)
    for text in attacks:
        with pytest.raises(EquationError) as info:
            parse_expression(text, names=SYM, field="plant.equations.x3")
        assert "\n" not in str(info.value), text
    assert calls == [], calls
    assert not sentinel.exists()


def test_valid_text_runs_nothing_either(tripwires):
    calls, _ = tripwires
    parse("-p3*x3 - p1*x2 - p2*x2^3 + u + z + w + sat(x1) + min(x1, x2)")
    assert calls == []


def test_sources_never_evaluate_text():
    """The parser and the plant module never call eval-like functions at all."""
    banned = {
        "eval",
        "exec",
        "compile",
        "sympify",
        "parse_expr",
        "lambdify",
        "__import__",
        "S",
        "simplify_logic",
        "parse",
    }
    here = Path(_equations.__file__).parent
    for path in (
        here / "_equations.py",
        here / "_strict_feedback.py",
        here / "_normal_form.py",
        here / "_lowering.py",
    ):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
                owner = (
                    f.value.id
                    if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                    else None
                )
                if (owner, name) in {("ast", "parse"), ("re", "compile")}:
                    # ast.parse builds a syntax tree and re.compile a regex: neither runs code.
                    continue
                assert name not in banned, f"{path.name}:{node.lineno} calls {name}"


@settings(
    max_examples=300, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=60))
def test_fuzz_only_equation_errors(text):
    try:
        e = parse_expression(text, names=SYM, field="f")
    except EquationError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(e, sympy.Expr)
        assert not e.has(sympy.zoo, sympy.nan, sympy.oo)


_leaf = st.sampled_from(["x1", "x2", "p1", "2", "0.5", "3"])


def _combine(children):
    binary = st.tuples(children, st.sampled_from(["+", "-", "*", "/"]), children).map(
        lambda a: f"({a[0]} {a[1]} {a[2]})"
    )
    power = st.tuples(children, st.integers(-3, 3)).map(lambda a: f"({a[0]})^{a[1]}")
    call = st.tuples(
        st.sampled_from(["sin", "cos", "exp", "tanh", "atan", "abs", "sat"]), children
    ).map(lambda a: f"{a[0]}({a[1]})")
    pair = st.tuples(st.sampled_from(["min", "max"]), children, children).map(
        lambda a: f"{a[0]}({a[1]}, {a[2]})"
    )
    return binary | power | call | pair


def _decimal_floats(e: sympy.Expr) -> sympy.Expr:
    # Folded doubles print as their shortest decimal, which reads back as an exact rational.
    return e.replace(lambda a: isinstance(a, sympy.Float), lambda a: sympy.Rational(repr(float(a))))


@settings(
    max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(st.recursive(_leaf, _combine, max_leaves=8))
@example("min(x1, sat(x1))")  # sympy left Max(-1, 1) unevaluated inside Min (found by this test)
def test_random_expressions_round_trip(text):
    try:
        e = parse(text)
    except EquationError:
        return  # e.g. a division by a constant zero
    assert parse(expression_to_text(e)) == _decimal_floats(e)
