"""Build DoS models from ``[dos]`` spec tables."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from zihdesign.dos._models import (
    Bernoulli,
    BoundedLosses,
    DosModel,
    FailedInstants,
    GilbertElliott,
    NoDos,
    Periodic,
    SustainedAttack,
)
from zihdesign.dos._persis_tesi import PersisTesi
from zihdesign.dos._validate import integer
from zihdesign.errors import DosError

__all__ = ["MODELS", "MODEL_KEYS", "PAPER_SCENARIOS", "make_dos_model"]

_CLASSES: dict[str, type[DosModel]] = {
    cls.name: cls
    for cls in (
        NoDos,
        FailedInstants,
        SustainedAttack,
        BoundedLosses,
        PersisTesi,
        Bernoulli,
        GilbertElliott,
        Periodic,
    )
}

#: Valid values of the ``model`` key of a ``[dos]`` table.
MODELS: tuple[str, ...] = tuple(_CLASSES)


def _keys(cls: type[DosModel]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    fs = [f for f in dataclasses.fields(cls) if not f.name.startswith("_")]  # type: ignore[arg-type]
    required = tuple(
        f.name for f in fs
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    return tuple(f.name for f in fs), required


_KEYS = {name: _keys(cls) for name, cls in _CLASSES.items()}

#: Parameter keys each model accepts (besides ``model`` and ``seed``).
MODEL_KEYS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {name: keys for name, (keys, _) in _KEYS.items()}
)

#: The DoS scenarios of the paper's Section V as ``[dos]`` tables (``seed`` is ours).
PAPER_SCENARIOS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    # V-A, K = 10: "maximal duration of the DoS is limited by 9 seconds", ~90 %.
    "V-A-90": MappingProxyType({"model": "sustained", "attack": [0, 9], "free": [0, 1]}),
    # V-A, K = 1: attacks U[0, 95] s, attack-free periods U[0, 5] s, ~95 %.
    "V-A-95": MappingProxyType({"model": "sustained", "attack": [0, 95], "free": [0, 5]}),
    # V-B, low level (~5 %): transmissions fail at these k.
    "V-B-5": MappingProxyType({"model": "instants", "fail": [10, 30, 45, 70, 85, 105, 125,
                                                             145, 165, 185]}),
    # V-B, high level (~95 %): the text gives only the level; we reuse the V-A generator.
    "V-B-95": MappingProxyType({"model": "sustained", "attack": [0, 95], "free": [0, 5]}),
})


def _canonical(name: str) -> str:
    return name.strip().lower().replace("_", "-")


def make_dos_model(table: Mapping[str, Any], *, where: str = "dos") -> DosModel:
    """Build a DoS model from a spec table such as a TOML ``[dos]`` section.

    Parameters
    ----------
    table : mapping
        ``model`` (one of :data:`MODELS`; case and ``_``/``-`` are not significant) and
        that model's keys (:data:`MODEL_KEYS`). A ``seed`` key is accepted (it must be
        an int >= 0) and ignored: the caller turns it into the ``rng`` of ``sample``.
    where : str
        Dotted path of the table, used as the prefix of error fields.

    Returns
    -------
    DosModel

    Raises
    ------
    DosError
        Unknown model or key, missing required key, wrong type or out-of-range value;
        the field is ``<where>.<key>``.
    """
    if not isinstance(table, Mapping):
        raise DosError(f"a [dos] table must be a table (dict), got {type(table).__name__}",
                       field=where)
    for key in table:
        if not isinstance(key, str):
            raise DosError(f"keys must be strings, got {key!r}", field=where)
    if "model" not in table:
        raise DosError(f"missing key 'model'; valid models: {', '.join(MODELS)}",
                       field=f"{where}.model")
    raw = table["model"]
    if not isinstance(raw, str):
        raise DosError(f"must be a string, one of {', '.join(MODELS)}; got {raw!r}",
                       field=f"{where}.model")
    name = _canonical(raw)
    if name not in _CLASSES:
        raise DosError(f"unknown DoS model {raw!r}; valid models: {', '.join(MODELS)}",
                       field=f"{where}.model")
    if "seed" in table:
        integer(table["seed"], f"{where}.seed", lo=0)
    keys, required = _KEYS[name]
    params = {k: v for k, v in table.items() if k not in ("model", "seed")}
    for key in params:
        if key not in keys:
            valid = ", ".join(("model", "seed", *keys))
            raise DosError(
                f"unknown key {key!r} for DoS model {name!r}; valid keys: {valid}",
                field=f"{where}.{key}",
            )
    for key in required:
        if key not in params:
            raise DosError(f"DoS model {name!r} requires key {key!r}", field=f"{where}.{key}")
    return _CLASSES[name](**params, _where=where)
