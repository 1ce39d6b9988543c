"""Input checks shared by the DoS models: every failure is a DosError naming the field."""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Integral, Real
from typing import Any

import numpy as np

from zihdesign.errors import DosError

__all__: list[str] = []

# Slack for comparisons of times measured in sampling periods, so that 9 s / 0.05 s is
# treated as 180 attempts and not 180.00000000000003.
GRID_EPS = 1e-9


def real(value: Any, field: str, *, what: str = "a real number") -> float:
    """``value`` as a finite float; bools and strings are refused, not coerced."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise DosError(f"must be {what}, got {value!r} ({type(value).__name__})", field=field)
    out = float(value)
    if not math.isfinite(out):
        raise DosError(f"must be {what} (finite), got {value!r}", field=field)
    return out


def integer(value: Any, field: str, *, lo: int | None = None) -> int:
    """``value`` as an int (integral floats such as ``3.0`` from TOML are accepted)."""
    if isinstance(value, bool):
        raise DosError(f"must be an integer, got {value!r}", field=field)
    if isinstance(value, Integral):
        out = int(value)
    elif isinstance(value, Real) and math.isfinite(float(value)) and float(value).is_integer():
        out = int(value)
    else:
        raise DosError(f"must be an integer, got {value!r} ({type(value).__name__})", field=field)
    if lo is not None and out < lo:
        raise DosError(f"must be an integer >= {lo}, got {out}", field=field)
    return out


def probability(value: Any, field: str) -> float:
    p = real(value, field, what="a probability in [0, 1]")
    if not 0.0 <= p <= 1.0:
        raise DosError(f"must be a probability in [0, 1], got {p:g}", field=field)
    return p


def duration_range(value: Any, field: str, *, need_positive_hi: bool) -> tuple[float, float]:
    """A ``(lo, hi)`` pair of durations in seconds with ``0 <= lo <= hi``."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise DosError(
            f"must be a pair [lo, hi] of durations in seconds, got {value!r}", field=field
        )
    if len(value) != 2:
        raise DosError(
            f"must be a pair [lo, hi] of durations in seconds, got {len(value)} values",
            field=field,
        )
    lo = real(value[0], f"{field}[0]", what="a duration in seconds")
    hi = real(value[1], f"{field}[1]", what="a duration in seconds")
    if lo < 0 or hi < lo:
        raise DosError(f"needs 0 <= lo <= hi, got [{lo:g}, {hi:g}]", field=field)
    if need_positive_hi and hi <= 0:
        raise DosError(
            f"needs hi > 0, got [{lo:g}, {hi:g}]: attack-free periods that always last 0 s "
            "would let the attack run forever (and the generator never advance)",
            field=field,
        )
    return lo, hi


def choice(value: Any, field: str, valid: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in valid:
        raise DosError(
            f"must be one of {', '.join(repr(v) for v in valid)}, got {value!r}", field=field
        )
    return value


def check_T(T: Any) -> float:
    t = real(T, "T", what="a sampling period in seconds")
    if t <= 0:
        raise DosError(f"sampling period must be > 0 s, got {t:g}", field="T")
    return t


def check_count(value: Any, field: str) -> int:
    return integer(value, field, lo=1)


def as_rng(rng: Any, *, needed: bool, model: str) -> np.random.Generator | None:
    """A Generator from ``rng`` (a Generator or an int seed); never numpy's global state."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        if needed:
            raise DosError(
                f"model {model!r} is random and needs rng (a numpy.random.Generator or an "
                "int seed) so that runs are reproducible",
                field="dos.seed",
            )
        return None
    if isinstance(rng, bool) or not isinstance(rng, Integral) or rng < 0:
        raise DosError(
            f"rng must be a numpy.random.Generator or an int seed >= 0, got {rng!r}",
            field="dos.seed",
        )
    return np.random.default_rng(int(rng))


def ceil_grid(x: float) -> int:
    """ceil(x) for a count of sampling periods, forgiving float error just above an integer."""
    return math.ceil(x - GRID_EPS)
