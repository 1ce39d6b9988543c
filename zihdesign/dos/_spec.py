"""The ``[dos]`` spec vocabulary: model names, their keys, the paper's scenarios.

:func:`make_dos_model` itself lives in :mod:`zihdesign.dos._base`, below the models,
so that :meth:`DosModel.from_dict` can call it; this module sits above every model and
lists their keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

# The model modules are imported so that every model is registered before MODEL_KEYS
# reads the registry.
from zihdesign.dos import _models, _persis_tesi  # noqa: F401
from zihdesign.dos._base import MODELS, make_dos_model, model_keys

__all__ = ["MODELS", "MODEL_KEYS", "PAPER_SCENARIOS", "make_dos_model"]

#: Parameter keys each model accepts (besides ``model`` and ``seed``).
MODEL_KEYS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {name: model_keys(name)[0] for name in MODELS}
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
