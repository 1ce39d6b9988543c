"""Reading spec files and turning pydantic errors into one-line :class:`SpecError`."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import tomllib
from pydantic import ValidationError

from ..errors import SpecError
from ._schema import Spec

__all__ = ["load_spec", "spec_hash"]

_MAX_BYTES = 5_000_000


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


def load_spec(source: str | Path | dict) -> Spec:
    """Read and validate a spec.

    Parameters
    ----------
    source : path, TOML text or dict
        A ``.toml`` file, TOML text, or an already-parsed dictionary.

    Raises
    ------
    SpecError
        On unreadable files, TOML syntax errors, unknown keys and wrong types; the
        message names the offending key.
    """
    if isinstance(source, dict):
        data = source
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
            text = path.read_text(encoding="utf-8")
        else:
            text = str(source)
            # TOML text is bounded like a file, before the parser sees it
            if len(text) > _MAX_BYTES:
                raise SpecError(
                    f"spec text is {len(text)} characters, larger than {_MAX_BYTES}", field="spec"
                )
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"invalid TOML: {exc}", field="spec") from None
    try:
        return Spec.model_validate(data)
    except ValidationError as exc:
        raise _explain(exc) from None


def spec_hash(spec: Spec) -> str:
    """SHA-256 of the spec's canonical JSON (for reproducibility records)."""
    return hashlib.sha256(spec.model_dump_json().encode()).hexdigest()
