"""A Spec written back as TOML text: ``load_spec(dump_spec_toml(spec)) == spec``.

Only the shapes a spec holds are written (no dates, no arrays of tables): strings as
TOML basic strings with every escape TOML requires, floats by ``repr`` (the shortest
text that reads back as the same double, so the round trip is exact), ``inf`` / ``nan``
as TOML spells them, integers, booleans, arrays (a matrix one row per line), and the
free-form ``[plant]`` / ``[dos]`` tables with their nested tables as sub-tables
(``[plant.equations]``) or inline tables (inside arrays, and where a nested table is
followed by further keys: the key order is kept, so the spec's SHA-256 is too). TOML has no null: a key whose
value is None is left out, which means the same as not giving it in every table.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import BaseModel

from zihdesign.errors import SpecError
from zihdesign.spec._schema import Spec

__all__ = ["dump_spec_toml"]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
#: Escapes TOML defines by name; every other control character is written \\uXXXX.
_NAMED = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
          "\r": "\\r"}
#: A matrix (array of arrays) longer than this on one line is written one row per line.
_LINE = 88


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _NAMED:
            out.append(_NAMED[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _key(k: Any, where: str) -> str:
    if not isinstance(k, str):
        raise SpecError(f"table keys must be strings, got {k!r}", field=where)
    return k if _BARE_KEY.match(k) else _string(k)


def _float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    # repr is the shortest text that reads back as the same double ("1e-07", "0.1",
    # "1e+16"); each is a valid TOML float (it always holds a "." or an exponent)
    return repr(x)


def _value(v: Any, where: str) -> str:
    """One TOML value (inline: arrays and inline tables on one line)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _float(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, BaseModel):  # a nested section, e.g. [graph] spectral_box
        v = _section(v)
    if isinstance(v, Mapping):
        items = [
            f"{_key(k, where)} = {_value(x, f'{where}.{k}')}" for k, x in v.items() if x is not None
        ]
        return "{" + ", ".join(items) + "}" if items else "{}"
    if isinstance(v, Sequence):
        return "[" + ", ".join(_value(x, f"{where}[{i}]") for i, x in enumerate(v)) + "]"
    raise SpecError(
        f"cannot be written as TOML: {type(v).__name__} (numbers, strings, booleans, "
        "lists and tables only)",
        field=where,
    )


def _assignment(key: str, v: Any, where: str) -> str:
    text = _value(v, where)
    if (
        len(text) > _LINE
        and isinstance(v, Sequence)
        and not isinstance(v, str)
        and v
        and all(isinstance(row, Sequence) and not isinstance(row, str) for row in v)
    ):
        # a matrix: one row per line (TOML allows newlines inside arrays)
        rows = ",\n".join("  " + _value(row, f"{where}[{i}]") for i, row in enumerate(v))
        text = "[\n" + rows + ",\n]"
    return f"{_key(key, where)} = {text}"


def _table(lines: list[str], header: str, table: Mapping[str, Any], where: str) -> None:
    """``[header]`` with its keys, then its trailing sub-tables as ``[header.key]``.

    A sub-table followed by further plain keys is written inline (``key = {...}``), so the
    keys keep their order: the spec's SHA-256 hashes its JSON, in which order counts.
    """
    items = [(k, v) for k, v in table.items() if v is not None]
    last_plain = max((i for i, (_, v) in enumerate(items) if not isinstance(v, Mapping)),
                     default=-1)
    scalars, subs = items[: last_plain + 1], items[last_plain + 1 :]
    if lines:
        lines.append("")
    lines.append(f"[{header}]")
    for k, v in scalars:
        lines.append(_assignment(k, v, f"{where}.{k}"))
    for k, v in subs:
        _table(lines, f"{header}.{_key(k, where)}", v, f"{where}.{k}")


def _section(model: BaseModel) -> dict[str, Any]:
    """The keys of a section worth writing: those given, and those off their default."""
    out: dict[str, Any] = {}
    given = model.model_fields_set
    for name, info in type(model).model_fields.items():
        v = getattr(model, name)
        if v is None:
            continue
        if name not in given and not info.is_required() and v == info.get_default(
            call_default_factory=True
        ):
            continue
        out[name] = v
    return out


def dump_spec_toml(spec: Spec) -> str:
    """The TOML text of a spec; :func:`~zihdesign.spec.load_spec` of it gives ``spec`` back.

    Parameters
    ----------
    spec : Spec
        A validated spec (native objects, e.g. a networkx graph or a
        ``control.StateSpace``, have been converted to its tables already).

    Returns
    -------
    str
        ``version`` and ``name`` first, then the tables in the order of docs/spec.md;
        tables left at their defaults are not written.

    Raises
    ------
    SpecError
        When a free-form table (``[plant]``, ``[dos]``) holds a value TOML cannot
        express (e.g. an arbitrary object); the field names it.
    """
    if not isinstance(spec, Spec):
        raise SpecError(f"expected a Spec, got {type(spec).__name__}", field="spec")
    lines: list[str] = [f"version = {spec.version}"]
    if spec.name is not None:
        lines.append(f"name = {_string(spec.name)}")
    for name in type(spec).model_fields:
        if name in ("version", "name"):
            continue
        v = getattr(spec, name)
        if v is None:
            continue
        table = _section(v) if isinstance(v, BaseModel) else v
        if not table and name not in spec.model_fields_set:
            continue
        _table(lines, name, table, name)
    return "\n".join(lines) + "\n"
