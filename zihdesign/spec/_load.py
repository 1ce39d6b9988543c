"""Reading spec files and turning pydantic errors into one-line :class:`SpecError`."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import tomllib
from pydantic import ValidationError

from zihdesign._core.io import decode_utf8
from zihdesign.errors import SpecError
from zihdesign.spec._schema import Spec

__all__ = ["MAX_SPEC_BYTES", "load_spec", "plain_data", "spec_hash"]

#: Largest spec file or text :func:`load_spec` reads (bytes; characters for text).
MAX_SPEC_BYTES = 5_000_000
_MAX_BYTES = MAX_SPEC_BYTES
_MAX_DEPTH = 64  # spec arrays nest at most 3 deep (matrices in inline tables)
_TOKENS = re.compile(r"[\"'#\n\[\]{}\\]")


def _decode(raw: bytes, path: Path) -> str:
    """The file as UTF-8 text (TOML requires UTF-8); other encodings fail in one line."""
    return decode_utf8(raw, what=str(path), error=SpecError)


def _check_nesting(text: str) -> None:
    """Refuse arrays / inline tables nested deeper than any spec needs.

    tomllib recurses once per level and would raise RecursionError (a traceback) on a
    few thousand; counting brackets outside strings is a cheap upper bound of the depth.
    """
    if text.count("[") + text.count("{") <= _MAX_DEPTH:
        return
    depth = 0
    quote = None
    skip_to = -1
    for m in _TOKENS.finditer(text):
        i, ch = m.start(), m.group()
        if i < skip_to:
            continue
        if quote is not None:
            if ch == "\\" and quote == '"':
                skip_to = i + 2
            elif ch == quote or ch == "\n":
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            j = text.find("\n", i)
            skip_to = len(text) if j < 0 else j
        elif ch in "[{":
            depth += 1
            if depth > _MAX_DEPTH:
                line = text.count("\n", 0, i) + 1
                raise SpecError(
                    f"arrays or tables nested deeper than {_MAX_DEPTH} levels (line {line}); "
                    "a spec needs at most 3",
                    field="spec",
                )
        elif ch in "]}":
            depth = max(depth - 1, 0)


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _explain(err: ValidationError) -> SpecError:
    errs = err.errors(include_url=False)
    e = errs[0]
    number = (
        len(errs) > 1
        and "int" in e["loc"]
        and tuple("float" if p == "int" else p for p in e["loc"]) == errs[1]["loc"]
    )
    # pydantic reports union members separately ("edges.0.1.int"); keep the real path
    loc = tuple(
        p
        for p in e["loc"]
        if p
        not in ("int", "float", "str", "list[int]", "function-after[_one_source(), GraphSection]")
    )
    loc = tuple(
        p
        for p in loc
        if not (isinstance(p, str) and p.startswith(("function-", "list[", "constrained")))
    )
    typ = e["type"]
    where = _loc(loc)
    if typ == "extra_forbidden":
        parent = _loc(loc[:-1])
        valid = _valid_keys(loc[:-1])
        return SpecError(
            f"unknown key {loc[-1]!r}"
            + (f" in [{parent}]" if parent else "")
            + (f"; valid keys: {', '.join(valid)}" if valid else ""),
            field=where,
        )
    if typ == "missing":
        return SpecError("required key is missing", field=where)
    msg = e["msg"].removeprefix("Value error, ")
    if number:
        msg = "must be a number"
    if msg.startswith("@"):
        key, _, rest = msg[1:].partition(" ")
        where = f"{where}.{key}" if where else key
        msg = f"{key} {rest}"
    if "input" in e and typ not in ("value_error",) and not isinstance(e["input"], (dict, list)):
        msg += f" (got {e['input']!r})"
    return SpecError(msg, field=where or "spec")


def _valid_keys(loc: tuple) -> list[str]:
    model: Any = Spec
    for part in loc:
        if isinstance(part, int):
            continue
        f = model.model_fields.get(part)
        if f is None:
            return []
        ann = f.annotation
        args = getattr(ann, "__args__", ())
        cand = [a for a in (ann, *args) if isinstance(a, type) and hasattr(a, "model_fields")]
        if not cand:
            return []
        model = cand[0]
    return list(model.model_fields)


#: Values plain_data leaves as they are (exact types: numpy's float64 subclasses float).
_SCALARS = frozenset({int, float, str, bool, type(None)})
_NUMPY_KINDS = {"c": "complex", "U": "text", "S": "bytes", "O": "object (ragged or mixed)",
                "M": "datetime", "m": "timedelta"}


class _Refused(Exception):
    """A value plain_data refuses; ``path`` collects the keys and indices on the way out."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message
        self.path: list[str | int] = []


def _plain(value: Any, depth: int) -> Any:
    if depth > _MAX_DEPTH:
        raise _Refused(f"nested deeper than {_MAX_DEPTH} levels; a spec needs at most 3")
    t = type(value)
    if t in _SCALARS:
        return value
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            try:
                out[k] = v if type(v) in _SCALARS else _plain(v, depth + 1)
            except _Refused as exc:
                exc.path.append(str(k))
                raise
        return out
    if t is list or t is tuple:
        # copy on write: a list of plain rows (a million edges) is walked, not rebuilt
        new = None
        for i, v in enumerate(value):
            tv = type(v)
            if tv in _SCALARS or (tv is list and _SCALARS.issuperset(map(type, v))):
                continue  # a plain row (the map runs in C: no call per edge)
            try:
                p = _plain(v, depth + 1)
            except _Refused as exc:
                exc.path.append(i)
                raise
            if p is not v:
                if new is None:
                    new = list(value)
                new[i] = p
        if new is not None:
            return new
        return list(value) if t is tuple else value
    if isinstance(value, (list, tuple)):  # subclasses (e.g. named tuples)
        return _plain(list(value), depth)
    if isinstance(value, (np.ndarray, np.generic)):
        kind = value.dtype.kind
        if kind not in "biuf":
            what = _NUMPY_KINDS.get(kind, str(value.dtype))
            shape = "array" if isinstance(value, np.ndarray) else "scalar"
            raise _Refused(f"must hold real numbers, got a numpy {what} {shape} "
                           f"(dtype {value.dtype})")
        # tolist() gives Python ints, floats and bools at every depth
        return value.tolist()
    return value


def plain_data(value: Any, where: str = "spec") -> Any:
    """``value`` with numpy arrays and scalars as the Python lists and numbers TOML gives.

    Mappings become dicts and tuples lists, recursively; a numpy integer becomes an
    ``int``, a floating scalar a ``float`` (NaN and inf kept: the fields' own checks
    refuse them where they are invalid), ``np.bool_`` a ``bool``, an array nested lists
    of those. Anything else is left for the schema to judge. Lists that hold nothing to
    convert are returned as they are (not copied).

    Raises
    ------
    SpecError
        A numpy array or scalar of complex, string, object or datetime type, or data
        nested deeper than any spec needs; the field is the dotted path below ``where``
        (e.g. ``plant.A``, ``graph.edges[3]``).
    """
    try:
        return _plain(value, 0)
    except _Refused as exc:
        field = where
        for part in reversed(exc.path):
            field += f"[{part}]" if isinstance(part, int) else (f".{part}" if field else part)
        raise SpecError(exc.message, field=field or "spec") from None


def load_spec(source: str | Path | dict) -> Spec:
    """Read and validate a spec.

    Parameters
    ----------
    source : path, TOML text or dict
        A ``.toml`` file, TOML text, or an already-parsed dictionary (numpy arrays and
        scalars in it are read as the lists and numbers they hold; see
        :func:`plain_data`).

    Raises
    ------
    SpecError
        On unreadable files, TOML syntax errors, unknown keys and wrong types; the
        message names the offending key.
    """
    if isinstance(source, Mapping):
        data = plain_data(source, "")
    else:
        text = None
        if isinstance(source, Path) or (
            isinstance(source, str) and "\n" not in source and source.endswith(".toml")
        ):
            path = Path(source)
            if not path.is_file():
                raise SpecError(f"no such spec file: {path}", field="spec")
            if path.stat().st_size > _MAX_BYTES:
                raise SpecError(f"spec file is larger than {_MAX_BYTES} bytes", field="spec")
            try:
                raw = path.read_bytes()
            except OSError as exc:
                raise SpecError(f"cannot read {path} ({exc.strerror})", field="spec") from None
            text = _decode(raw, path)
        else:
            text = str(source)
            # TOML text is bounded like a file, before the parser sees it
            if len(text) > _MAX_BYTES:
                raise SpecError(
                    f"spec text is {len(text)} characters, larger than {_MAX_BYTES}", field="spec"
                )
        _check_nesting(text)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"invalid TOML: {exc}", field="spec") from None
        except RecursionError:  # pragma: no cover - _check_nesting refuses such text first
            raise SpecError(f"invalid TOML: nested deeper than {_MAX_DEPTH} levels",
                            field="spec") from None
    try:
        return Spec.model_validate(data)
    except ValidationError as exc:
        raise _explain(exc) from None


def spec_hash(spec: Spec) -> str:
    """SHA-256 of the spec's canonical JSON (for reproducibility records)."""
    return hashlib.sha256(spec.model_dump_json().encode()).hexdigest()
