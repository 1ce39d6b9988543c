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

__all__ = ["load_spec", "plain_data", "spec_hash"]

_MAX_BYTES = 5_000_000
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


def plain_data(value: Any, where: str = "spec", *, _depth: int = 0) -> Any:
    """``value`` with numpy arrays and scalars as the Python lists and numbers TOML gives.

    Mappings become dicts and tuples lists, recursively; a numpy integer becomes an
    ``int``, a floating scalar a ``float`` (NaN and inf kept: the fields' own checks
    refuse them where they are invalid), ``np.bool_`` a ``bool``, an array nested lists
    of those. Anything else is left for the schema to judge.

    Raises
    ------
    SpecError
        A numpy array or scalar of complex, string, object or datetime type (field
        ``where``, a dotted path such as ``plant.A``), or data nested deeper than any
        spec needs.
    """
    if _depth > _MAX_DEPTH:
        raise SpecError(f"nested deeper than {_MAX_DEPTH} levels; a spec needs at most 3",
                        field=where)
    if isinstance(value, Mapping):
        return {
            k: plain_data(v, f"{where}.{k}" if where else str(k), _depth=_depth + 1)
            for k, v in value.items()
        }
    if isinstance(value, (list, tuple)):
        return [plain_data(v, f"{where}[{i}]", _depth=_depth + 1) for i, v in enumerate(value)]
    if isinstance(value, (np.ndarray, np.generic)):
        kind = value.dtype.kind
        if kind not in "biuf":
            what = {"c": "complex", "U": "text", "S": "bytes", "O": "object (ragged or mixed)",
                    "M": "datetime", "m": "timedelta"}.get(kind, str(value.dtype))
            raise SpecError(
                f"must hold real numbers, got a numpy {what} "
                + ("array" if isinstance(value, np.ndarray) else "scalar")
                + f" (dtype {value.dtype})",
                field=where,
            )
        # tolist() gives Python ints, floats and bools at every depth
        return value.tolist()
    return value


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
