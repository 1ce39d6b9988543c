"""Safe parsing of user equation text straight into sympy objects.

User text (TOML equations, parameter laws, disturbance signals) is parsed with
:func:`ast.parse`, which only builds a syntax tree and never runs anything, and the tree
is then walked node by node against a whitelist. The sympy expression is built by hand
from the accepted nodes; user text never reaches ``eval``, ``exec``, ``sympify``,
``parse_expr`` or ``lambdify``.

The accepted grammar and the limits are described in ``docs/equations.md``.
"""

from __future__ import annotations

import ast
import keyword
import math
import re
import warnings
from collections.abc import Callable, Mapping

import sympy
from sympy.printing.str import StrPrinter

from zihdesign.errors import EquationError

__all__ = [
    "FUNCTIONS",
    "MAX_CONSTANT",
    "MAX_DEPTH",
    "MAX_EXPONENT",
    "MAX_NAME_LENGTH",
    "MAX_NODES",
    "MAX_TEXT_LENGTH",
    "expression_to_text",
    "parse_expression",
    "validate_name",
]

#: Longest accepted expression text, in characters.
MAX_TEXT_LENGTH = 2000
#: Deepest accepted nesting of syntax-tree nodes (``sin(sin(x))`` has depth 3).
MAX_DEPTH = 100
#: Most syntax-tree expression nodes in one expression.
MAX_NODES = 1000
#: Largest accepted ``|exponent|`` of a numeric exponent, also after sympy merges
#: ``(a**m)**n`` into ``a**(m*n)``.
MAX_EXPONENT = 64
#: Largest magnitude of any numeric constant, literal or folded.
MAX_CONSTANT = 1e300
#: Longest accepted declared name.
MAX_NAME_LENGTH = 64

# Bit length bound for the numerator and denominator of exact rational constants. It keeps
# every exact integer computation small (a 1100-bit number raised to at most 64 is cheap),
# so no input can make sympy grind through huge integers.
_MAX_BITS = 1100

#: Allowed functions and their arity ``(min_args, max_args)``; ``None`` means unbounded.
FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "abs": (1, 1),
    "atan": (1, 1),
    "cos": (1, 1),
    "cosh": (1, 1),
    "exp": (1, 1),
    "log": (1, 1),
    "max": (2, None),
    "min": (2, None),
    "sat": (1, 1),
    "sign": (1, 1),
    "sin": (1, 1),
    "sinh": (1, 1),
    "sqrt": (1, 1),
    "tan": (1, 1),
    "tanh": (1, 1),
}
_ALLOWED_FUNCTIONS_TEXT = ", ".join(sorted(FUNCTIONS))

_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _sat(v: sympy.Expr) -> sympy.Expr:
    # sat(v) = sign(v) * min(1, |v|), written as a clamp: the same function, and the
    # Min/Max form maps one-to-one onto CasADi's fmin/fmax.
    return sympy.Max(sympy.Integer(-1), sympy.Min(sympy.Integer(1), v))


_SYMBOLIC: dict[str, Callable[..., sympy.Expr]] = {
    "abs": sympy.Abs,
    "atan": sympy.atan,
    "cos": sympy.cos,
    "cosh": sympy.cosh,
    "exp": sympy.exp,
    "log": sympy.log,
    "max": sympy.Max,
    "min": sympy.Min,
    "sat": _sat,
    "sign": sympy.sign,
    "sin": sympy.sin,
    "sinh": sympy.sinh,
    "sqrt": sympy.sqrt,
    "tan": sympy.tan,
    "tanh": sympy.tanh,
}

# Functions of constants are folded in double precision: sympy would keep e.g.
# sin(exp(exp(100))) symbolic and later try to evalf it to high precision, which can take
# forever. The exact ones (abs, sign, sat, min, max) stay exact.
_FLOAT_FOLD: dict[str, Callable[[float], float]] = {
    "atan": math.atan,
    "cos": math.cos,
    "cosh": math.cosh,
    "exp": math.exp,
    "log": math.log,
    "sin": math.sin,
    "sinh": math.sinh,
    "sqrt": math.sqrt,
    "tan": math.tan,
    "tanh": math.tanh,
}

# Constructs whose presence inside a symbolic exponent would make a power tower.
_TOWER_CALLS = frozenset({"exp", "sqrt"})

_REJECTED: dict[type, str] = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscripts ('[...]')",
    ast.Slice: "slices",
    ast.Lambda: "lambda expressions",
    ast.IfExp: "conditional expressions ('... if ... else ...')",
    ast.ListComp: "comprehensions",
    ast.SetComp: "comprehensions",
    ast.DictComp: "comprehensions",
    ast.GeneratorExp: "comprehensions",
    ast.List: "list displays ('[...]')",
    ast.Tuple: "tuples",
    ast.Set: "set displays ('{...}')",
    ast.Dict: "dict displays ('{...}')",
    ast.Compare: "comparisons",
    ast.BoolOp: "boolean operators ('and'/'or')",
    ast.NamedExpr: "assignment expressions (':=')",
    ast.JoinedStr: "f-strings",
    ast.FormattedValue: "f-strings",
    ast.Starred: "starred expressions ('*')",
    ast.Await: "'await'",
    ast.Yield: "'yield'",
    ast.YieldFrom: "'yield'",
}

_BINOP_TEXT: dict[type, str] = {
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitOr: "|",
    ast.BitAnd: "&",
}


def validate_name(name: object, field: str) -> str:
    """Check a declared name (state, input, disturbance, parameter).

    Parameters
    ----------
    name : object
        The candidate name.
    field : str
        Dotted field used in the error message, e.g. ``"plant.states[0]"``.

    Returns
    -------
    str
        ``name`` unchanged.

    Raises
    ------
    EquationError
        If ``name`` is not a string matching ``^[A-Za-z][A-Za-z0-9_]*$`` of at most
        :data:`MAX_NAME_LENGTH` characters, is a Python keyword, or is the name of an
        allowed function.
    """
    if not isinstance(name, str):
        raise EquationError(f"a name must be a string, got {type(name).__name__}", field=field)
    if len(name) > MAX_NAME_LENGTH:
        raise EquationError(
            f"name {name[:20]!r}... is {len(name)} characters long; the limit is {MAX_NAME_LENGTH}",
            field=field,
        )
    if not _NAME_RE.match(name):
        raise EquationError(
            f"invalid name {name!r}: names start with a letter and contain only letters, "
            "digits and '_' (ASCII)",
            field=field,
        )
    if keyword.iskeyword(name):
        raise EquationError(f"invalid name {name!r}: it is a Python keyword", field=field)
    if name in FUNCTIONS:
        raise EquationError(
            f"invalid name {name!r}: it is the name of a function "
            f"(functions: {_ALLOWED_FUNCTIONS_TEXT})",
            field=field,
        )
    return name


def parse_expression(
    text: str | int | float,
    *,
    names: Mapping[str, sympy.Symbol],
    field: str,
    hints: Mapping[str, str] | None = None,
) -> sympy.Expr:
    """Parse equation text into a sympy expression, accepting only a whitelisted grammar.

    Parameters
    ----------
    text : str, int or float
        The expression, e.g. ``"-p3*x3 - p1*x2 - p2*x2^3 + u + z + w"``. A plain int or
        float (not bool) is accepted as a constant.
    names : mapping of str to sympy.Symbol
        The declared names and the symbols they stand for; any other name is rejected.
    field : str
        Dotted field used in error messages, e.g. ``"plant.equations.x3"``.
    hints : mapping of str to str, optional
        Extra explanations for names that are deliberately not declared here (e.g.
        ``{"t": "time enters through a disturbance signal"}``).

    Returns
    -------
    sympy.Expr
        The expression built from the syntax tree. Literal numbers are exact rationals
        (``0.4`` becomes ``2/5``); functions of constants are folded in double precision.

    Raises
    ------
    EquationError
        A one-line message naming the offending construct and its 1-based column.
    """
    if isinstance(text, bool):
        raise EquationError("expected an expression string, got a boolean", field=field)
    if isinstance(text, int | float):
        return _Builder(names, field, [], hints)._number(text, None)
    if not isinstance(text, str):
        raise EquationError(
            f"expected an expression string, got {type(text).__name__}", field=field
        )
    source, columns = _prepare(text, field)
    tree = _parse(source, columns, field)
    builder = _Builder(names, field, columns, hints)
    builder.check_size(tree)
    expr = _settle(builder.build(tree))
    if expr.has(sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
        raise EquationError(
            "the expression is undefined or infinite (a division by zero?)", field=field
        )
    return expr


def _settle(expr: sympy.Expr) -> sympy.Expr:
    """Fold numeric Min/Max left unevaluated inside another Min/Max.

    sympy's Min/Max simplification can leave numeric arguments unevaluated, e.g.
    ``min(x1, sat(x1))`` builds ``Min(x1, Max(-1, 1))``; the text of that reads back as
    ``Min(1, x1)``. Folding them makes the expression the canonical form its own text
    parses to (the same function either way).
    """
    return expr.replace(
        lambda a: isinstance(a, (sympy.Min, sympy.Max)) and a.is_number, lambda a: a.func(*a.args)
    )


def _prepare(text: str, field: str) -> tuple[str, list[int]]:
    """Check characters and rewrite ``^`` to ``**``; return the source and a column map."""
    if len(text) > MAX_TEXT_LENGTH:
        raise EquationError(
            f"expression is {len(text)} characters long; the limit is {MAX_TEXT_LENGTH}",
            field=field,
        )
    if not text.strip():
        raise EquationError("empty expression", field=field)
    out: list[str] = []
    columns: list[int] = []  # columns[k] = 0-based position in `text` of source char k
    for pos, ch in enumerate(text):
        code = ord(ch)
        if code > 126:
            raise EquationError(
                f"non-ASCII character {ch!r} at column {pos + 1} is not allowed", field=field
            )
        if ch in "\t\n\r":
            # Whitespace of any kind is just a separator; turning it into a space keeps the
            # text on one line, so node columns map back to positions in the user's text.
            ch = " "
        elif code < 32 or code == 127:
            raise EquationError(
                f"control character {ch!r} at column {pos + 1} is not allowed", field=field
            )
        elif ch == "#":
            raise EquationError(f"comments ('#') at column {pos + 1} are not allowed", field=field)
        if ch == "^":
            # '^' is power. It must become '**' before parsing: as Python's XOR it would
            # bind more loosely than '+', so 'x^2 + 1' would parse as x^(2 + 1).
            out.append("**")
            columns.extend((pos, pos))
        else:
            out.append(ch)
            columns.append(pos)
    columns.append(len(text))  # for positions just past the end
    return "".join(out), columns


def _parse(source: str, columns: list[int], field: str) -> ast.expr:
    try:
        with warnings.catch_warnings():
            # Parsing may emit SyntaxWarnings about the (rejected anyway) input.
            warnings.simplefilter("ignore")
            module = ast.parse(source, mode="exec")
    except SyntaxError as exc:
        col = ""
        if exc.offset is not None and exc.lineno in (None, 1):
            k = min(max(exc.offset - 1, 0), len(columns) - 1)
            col = f" at column {columns[k] + 1}"
        msg = exc.msg.splitlines()[0] if exc.msg else "invalid syntax"
        raise EquationError(f"syntax error{col}: {msg}", field=field) from None
    except (RecursionError, MemoryError, ValueError):
        raise EquationError(
            "the expression could not be parsed (nested too deeply)", field=field
        ) from None
    body = module.body
    for stmt in body:
        if not isinstance(stmt, ast.Expr):
            kind = type(stmt).__name__.lower()
            col = columns[min(stmt.col_offset, len(columns) - 1)] + 1
            raise EquationError(
                f"statements are not allowed (found '{kind}' at column {col}); "
                "write a single expression",
                field=field,
            )
    if len(body) != 1:
        raise EquationError(
            f"only a single expression is allowed, found {len(body)} separated by ';'",
            field=field,
        )
    return body[0].value


def _clip(name: str, limit: int = 40) -> str:
    # Names in messages are user text; keep the one-line messages short.
    return name if len(name) <= limit else name[: limit - 3] + "..."


def _bits(q: sympy.Rational) -> int:
    return max(abs(int(q.p)).bit_length(), int(q.q).bit_length())


class _Builder:
    """Walks a whitelisted syntax tree and builds the sympy expression."""

    def __init__(
        self,
        names: Mapping[str, sympy.Symbol],
        field: str,
        columns: list[int],
        hints: Mapping[str, str] | None,
    ) -> None:
        self.names = names
        self.field = field
        self.columns = columns
        self.hints = hints or {}

    # ---------------------------------------------------------------- helpers
    def _col(self, node: ast.AST | None) -> str:
        if node is None or not self.columns:
            return ""
        k = min(getattr(node, "col_offset", 0), len(self.columns) - 1)
        return f"column {self.columns[k] + 1}"

    def _at(self, node: ast.AST | None) -> str:
        col = self._col(node)
        return f" ({col})" if col else ""

    def _error(self, message: str) -> EquationError:
        return EquationError(message, field=self.field)

    def _not_allowed(self, what: str, node: ast.AST | None, extra: str = "") -> EquationError:
        # Descriptions in the plural ("string literals") take "are".
        verb = "are" if what.split(" (")[0].endswith("s") else "is"
        return self._error(f"{what} {verb} not allowed{self._at(node)}{extra}")

    # ------------------------------------------------------------ size limits
    def check_size(self, tree: ast.expr) -> None:
        """Reject trees with too many nodes or nesting deeper than :data:`MAX_DEPTH`."""
        count = 0
        stack: list[tuple[ast.AST, int]] = [(tree, 1)]
        while stack:  # iterative, so a deep tree cannot exhaust Python's recursion limit
            node, depth = stack.pop()
            if isinstance(node, ast.expr):
                count += 1
                if count > MAX_NODES:
                    raise self._error(f"expression too large: more than {MAX_NODES} syntax nodes")
                if depth > MAX_DEPTH:
                    raise self._error(
                        f"expression nested too deeply{self._at(node)}: more than "
                        f"{MAX_DEPTH} levels"
                    )
            stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))

    # ------------------------------------------------------------- numbers
    def _check_number(self, value: sympy.Expr, node: ast.AST | None) -> sympy.Expr:
        if isinstance(value, sympy.Rational):
            if _bits(value) > _MAX_BITS or abs(value) > sympy.Integer(10) ** 300:
                raise self._error(
                    f"numeric constant out of range{self._at(node)}: |value| must be at "
                    f"most {MAX_CONSTANT:g} (with at most {_MAX_BITS} bits)"
                )
            return value
        if isinstance(value, sympy.Float):
            v = float(value)
            if not math.isfinite(v) or abs(v) > MAX_CONSTANT:
                raise self._error(
                    f"numeric constant out of range{self._at(node)}: |value| must be at "
                    f"most {MAX_CONSTANT:g}"
                )
            return value
        if value.has(sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
            raise self._error(f"undefined constant (a division by zero?){self._at(node)}")
        if value.is_number:  # pragma: no cover - folding keeps constants plain numbers
            raise self._error(f"unsupported constant {value}{self._at(node)}")
        return value

    def _number(self, value: int | float, node: ast.AST | None) -> sympy.Expr:
        if isinstance(value, int):
            if value.bit_length() > _MAX_BITS:
                raise self._error(f"integer literal too large{self._at(node)}")
            return self._check_number(sympy.Integer(value), node)
        if not math.isfinite(value):
            raise self._error(
                f"numeric literal out of range{self._at(node)}: |value| must be at most "
                f"{MAX_CONSTANT:g}"
            )
        # The shortest decimal that reads back as this float, as an exact rational:
        # 0.4 -> 2/5, so hand-written coefficients cancel exactly in the normal form.
        return self._check_number(sympy.Rational(repr(value)), node)

    # ------------------------------------------------------------- the walk
    def build(self, node: ast.expr) -> sympy.Expr:
        """Translate one accepted node (recursively) into sympy."""
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            return self._name(node)
        if isinstance(node, ast.BinOp):
            return self._binop(node)
        if isinstance(node, ast.UnaryOp):
            return self._unaryop(node)
        if isinstance(node, ast.Call):
            return self._call(node)
        if isinstance(node, ast.Attribute):
            raise self._not_allowed(f"attribute access '.{_clip(node.attr)}'", node)
        what = _REJECTED.get(type(node), f"'{type(node).__name__}' expressions")
        raise self._not_allowed(what, node)

    def _constant(self, node: ast.Constant) -> sympy.Expr:
        value = node.value
        if isinstance(value, bool):
            raise self._not_allowed("boolean literals ('True'/'False')", node)
        if isinstance(value, int | float):
            return self._number(value, node)
        if isinstance(value, str):
            raise self._not_allowed("string literals", node)
        if isinstance(value, bytes):
            raise self._not_allowed("bytes literals", node)
        if isinstance(value, complex):
            raise self._not_allowed("complex literals ('1j')", node)
        if value is None:
            raise self._not_allowed("'None'", node)
        if value is Ellipsis:
            raise self._not_allowed("'...'", node)
        raise self._not_allowed(f"literal of type {type(value).__name__}", node)

    def _unknown_name(self, name: str, node: ast.AST) -> EquationError:
        if name in self.hints:
            return self._error(
                f"name '{name}'{self._at(node)} is not allowed here: {self.hints[name]}"
            )
        declared = list(self.names)
        shown = ", ".join(declared[:30]) + (", ..." if len(declared) > 30 else "")
        return self._error(
            f"unknown name '{_clip(name)}'{self._at(node)}; declared: {shown or '(none)'}"
        )

    def _name(self, node: ast.Name) -> sympy.Expr:
        if node.id in self.names:
            return self.names[node.id]
        if node.id in FUNCTIONS:
            raise self._error(
                f"function '{node.id}'{self._at(node)} must be called, e.g. {node.id}(x)"
            )
        raise self._unknown_name(node.id, node)

    def _unaryop(self, node: ast.UnaryOp) -> sympy.Expr:
        if isinstance(node.op, ast.Not):
            raise self._not_allowed("'not'", node)
        if isinstance(node.op, ast.Invert):
            raise self._not_allowed("operator '~'", node)
        operand = self.build(node.operand)
        if isinstance(node.op, ast.USub):
            return self._check_number(-operand, node) if operand.is_Number else -operand
        return operand

    def _binop(self, node: ast.BinOp) -> sympy.Expr:
        op = node.op
        if type(op) in _BINOP_TEXT:
            raise self._not_allowed(f"operator '{_BINOP_TEXT[type(op)]}'", node)
        left = self.build(node.left)
        right = self.build(node.right)
        if isinstance(op, ast.Pow | ast.BitXor):
            return self._power(left, right, node)
        if isinstance(op, ast.Add):
            result = left + right
        elif isinstance(op, ast.Sub):
            result = left - right
        elif isinstance(op, ast.Mult):
            result = left * right
        elif isinstance(op, ast.Div):
            if right.is_Number and right == 0:
                raise self._error(f"division by zero{self._at(node)}")
            result = left / right
        else:  # pragma: no cover - every ast operator is handled above
            raise self._not_allowed(f"operator {type(op).__name__}", node)
        return self._check_number(result, node) if result.is_Number else result

    def _power(self, base: sympy.Expr, exp: sympy.Expr, node: ast.BinOp) -> sympy.Expr:
        if exp.is_Number:
            if abs(exp) > MAX_EXPONENT:
                raise self._error(
                    f"exponent {exp} is too large{self._at(node)}: numeric exponents must "
                    f"satisfy |exponent| <= {MAX_EXPONENT}"
                )
            if base.is_Number:
                return self._fold_power(base, exp, node)
            # Bound what sympy computes eagerly: it merges (a**m)**n into a**(m*n) and
            # raises a numeric coefficient c in (c*a)**n to the n-th power.
            for factor in sympy.Mul.make_args(base):
                if isinstance(factor, sympy.Rational):
                    if _bits(factor) * abs(exp) > _MAX_BITS:
                        raise self._error(
                            f"numeric constant out of range{self._at(node)}: "
                            f"({float(factor):.3g})**{exp} is too large"
                        )
                elif isinstance(factor, sympy.Float):
                    mag = abs(float(factor))
                    if mag > 0 and abs(math.log10(mag)) * abs(float(exp)) > 300:
                        raise self._error(
                            f"numeric constant out of range{self._at(node)}: "
                            f"({float(factor):.3g})**{exp} is too large"
                        )
                elif factor.is_Pow and factor.exp.is_Number:
                    combined = factor.exp * exp
                    if abs(combined) > MAX_EXPONENT:
                        raise self._error(
                            f"combined exponent {combined} is too large{self._at(node)}: "
                            f"|exponent| must be at most {MAX_EXPONENT}"
                        )
            return base**exp
        if self._has_power(node.right):
            raise self._error(
                f"power towers are not allowed{self._at(node)}: a non-numeric exponent may "
                "not itself contain '**', '^', exp or sqrt"
            )
        return base**exp

    @staticmethod
    def _has_power(node: ast.AST) -> bool:
        for sub in ast.walk(node):
            if isinstance(sub, ast.BinOp) and isinstance(sub.op, ast.Pow | ast.BitXor):
                return True
            if (
                isinstance(sub, ast.Call)
                and isinstance(sub.func, ast.Name)
                and sub.func.id in _TOWER_CALLS
            ):
                return True
        return False

    def _fold_power(self, base: sympy.Expr, exp: sympy.Expr, node: ast.AST) -> sympy.Expr:
        if base == 0 and exp < 0:
            raise self._error(f"0 raised to a negative power (division by zero){self._at(node)}")
        if isinstance(exp, sympy.Integer) and isinstance(base, sympy.Rational):
            if _bits(base) * abs(int(exp)) > _MAX_BITS * 2:
                raise self._error(f"numeric constant out of range{self._at(node)}")
            return self._check_number(base**exp, node)
        b, e = float(base), float(exp)
        if b < 0 and not float(e).is_integer():
            raise self._error(
                f"negative base raised to a fractional power{self._at(node)} "
                "(the result is not real)"
            )
        try:
            value = math.pow(b, e)
        except (OverflowError, ValueError):
            raise self._error(f"numeric constant out of range{self._at(node)}") from None
        return self._check_number(sympy.Float(value), node)

    def _call(self, node: ast.Call) -> sympy.Expr:
        func = node.func
        if isinstance(func, ast.Attribute):
            raise self._not_allowed(f"attribute access '.{_clip(func.attr)}'", func)
        if not isinstance(func, ast.Name):
            raise self._not_allowed(
                "calling anything but a function name",
                node,
                f"; allowed functions: {_ALLOWED_FUNCTIONS_TEXT}",
            )
        name = _clip(func.id)
        if name not in FUNCTIONS:
            if name in self.names:
                raise self._error(
                    f"'{name}'{self._at(node)} is a variable, not a function; allowed "
                    f"functions: {_ALLOWED_FUNCTIONS_TEXT}"
                )
            raise self._not_allowed(
                f"call to '{name}'", node, f"; allowed functions: {_ALLOWED_FUNCTIONS_TEXT}"
            )
        if node.keywords:
            raise self._error(
                f"keyword arguments are not allowed (in the call to '{name}'"
                f"{', ' + self._col(node) if self._col(node) else ''})"
            )
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise self._not_allowed("starred arguments ('*')", arg)
        lo, hi = FUNCTIONS[name]
        n = len(node.args)
        if n < lo or (hi is not None and n > hi):
            need = f"exactly {lo}" if lo == hi else f"at least {lo}"
            plural = "" if lo == 1 and lo == hi else "s"
            raise self._error(f"{name}() takes {need} argument{plural}, got {n}{self._at(node)}")
        args = [self.build(a) for a in node.args]
        if all(a.is_Number for a in args):
            return self._fold_call(name, args, node)
        return _SYMBOLIC[name](*args)

    def _fold_call(self, name: str, args: list[sympy.Expr], node: ast.AST) -> sympy.Expr:
        if name not in _FLOAT_FOLD:
            # abs, sign, sat, min, max of plain numbers: exact and cheap in sympy.
            return self._check_number(_SYMBOLIC[name](*args), node)
        try:
            value = _FLOAT_FOLD[name](float(args[0]))
        except ValueError:
            raise self._error(
                f"{name}({args[0]}) is undefined{self._at(node)} (outside the domain)"
            ) from None
        except OverflowError:
            raise self._error(f"{name}({args[0]}) overflows{self._at(node)}") from None
        return self._check_number(sympy.Float(value), node)


class _TextPrinter(StrPrinter):
    """sympy's str syntax, but with the function names of the equation grammar."""

    def _print_Abs(self, expr: sympy.Expr) -> str:
        return f"abs({self._print(expr.args[0])})"

    def _print_Min(self, expr: sympy.Expr) -> str:
        return "min(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Max(self, expr: sympy.Expr) -> str:
        return "max(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Float(self, expr: sympy.Float) -> str:
        # Floats here are folded doubles; print all their digits so the text reads back
        # to the same double.
        return repr(float(expr))


def expression_to_text(expr: sympy.Expr) -> str:
    """Render an expression in the equation grammar (sympy's str syntax).

    The text reads back with :func:`parse_expression` to the same expression; folded
    floating-point constants read back as the exact decimal of the double.

    Parameters
    ----------
    expr : sympy.Expr
        An expression built by :func:`parse_expression` or derived from one
        (derivatives, substitutions).

    Returns
    -------
    str
        E.g. ``"-p3*x3 - p1*x2 - p2*x2**3 + u + w + z"``.
    """
    return _TextPrinter().doprint(expr)
