"""Number formatting and the one summary type shared by every result, the CLI and the report.

Every result's ``summary()`` returns a :class:`Summary`: a read-only mapping of the
figures (what simulation.json / design.json hold) that prints as readable lines. A script
can index it (``s["consensus_rate"]``), serialise it (``s.to_dict()``) and print it
(``print(s)``); Jupyter shows the lines.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = ["Summary", "compact", "number", "numbers"]


def number(v: Any, digits: int = 6) -> str:
    """One value for a message, a table or a summary line.

    ``None`` is an em dash, booleans are yes/no, integers exact, floats to ``digits``
    significant digits with ``-0`` shown as ``0``, complex values as ``a + bj`` and
    sequences as ``[a, b, ...]``.
    """
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    if isinstance(v, (complex, np.complexfloating)):
        v = complex(v)
        if abs(v.imag) <= 1e-12 * max(abs(v.real), 1e-300):
            return number(v.real, digits)
        sign = "+" if v.imag >= 0 else "−"
        return f"{number(v.real, digits)} {sign} {number(abs(v.imag), digits)}j"
    if isinstance(v, (list, tuple, np.ndarray)):
        return numbers(v, digits)
    return str(v)


def numbers(values: Any, digits: int = 6) -> str:
    """A list of values as ``[a, b, ...]`` (see :func:`number`)."""
    arr = np.atleast_1d(np.asarray(values))
    if arr.dtype == object:
        return "[" + ", ".join(number(x, digits) for x in arr.tolist()) + "]"
    return "[" + ", ".join(number(x, digits) for x in arr.ravel()) + "]"


def compact(values: Any, digits: int = 6) -> str:
    """A list of numbers for an error message or a repr: ``[a, b+cj, ...]``, no ``-0``."""
    arr = np.atleast_1d(np.asarray(values))
    if np.iscomplexobj(arr):
        parts = []
        for v in arr:
            # Adding 0.0 turns -0.0 into 0.0 so that messages do not show "-0".
            re, im = v.real + 0.0, v.imag + 0.0
            if im == 0:
                parts.append(f"{re:.{digits}g}")
            else:
                parts.append(f"{re:.{digits}g}{im:+.{digits}g}j")
        return "[" + ", ".join(parts) + "]"
    return "[" + ", ".join(f"{float(v) + 0.0:.{digits}g}" for v in arr) + "]"


class Summary(Mapping[str, Any]):
    """The figures of a result, as a read-only mapping that prints as readable lines.

    Parameters
    ----------
    data : Mapping
        The figures (JSON-ready values). Copied; later changes to ``data`` are not seen.
    lines : sequence of str
        The human-readable rendering, one line each.
    title : str, optional
        A first line naming the result.
    """

    __slots__ = ("_data", "_lines", "_title")

    def __init__(self, data: Mapping[str, Any], lines: Sequence[str], *, title: str = "") -> None:
        self._data = dict(data)
        self._lines = tuple(str(x) for x in lines)
        self._title = str(title)

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    @property
    def lines(self) -> tuple[str, ...]:
        """The readable lines (without the title)."""
        return self._lines

    @property
    def text(self) -> str:
        """The title and the lines, joined by newlines (what ``print`` shows)."""
        return "\n".join(([self._title] if self._title else []) + list(self._lines))

    def to_dict(self) -> dict[str, Any]:
        """A plain (mutable) copy of the figures."""
        return dict(self._data)

    def __str__(self) -> str:
        return self.text

    def __repr__(self) -> str:
        return self.text

    def _repr_pretty_(self, p: Any, cycle: bool) -> None:  # IPython
        p.text(self.text)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Summary):
            return self._data == other._data
        if isinstance(other, Mapping):
            return self._data == dict(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]


__all__ += ["plus_minus"]  # appended here, beside the function, to keep the edit local


def plus_minus(lo: float, hi: float, digits: int = 15) -> str:
    """An enclosure ``[lo, hi]`` as ``value ± half-width``, e.g. ``1 ± 2e-14``.

    The half-width is printed to one significant digit, rounded up, and the value (the
    midpoint) to the decimal place of that digit (at most ``digits`` significant
    digits, trailing zeros dropped: ``1.00000000000000 ± 2e-14`` is ``1 ± 2e-14``). The
    printed interval contains ``[lo, hi]``, the value's own rounding included, up to a
    millionth of its width (so float noise such as a half-width of ``2.000000000002e-14``
    does not print as ``3e-14``). A point enclosure is ``value ± 0``; non-finite bounds
    are printed as ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : float
        The bounds, ``lo <= hi``.
    digits : int
        Most significant digits of the value.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        ``lo > hi`` (not an enclosure) or ``digits < 1``.
    """
    lo, hi = float(lo), float(hi)
    if digits < 1:
        raise ValueError(f"digits must be >= 1, got {digits}")
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"[{number(lo, digits)}, {number(hi, digits)}]"
    if lo > hi:
        raise ValueError(f"not an enclosure: lo = {lo!r} > hi = {hi!r}")
    # exact (rational) arithmetic: in floats the midpoint's own rounding is as large as
    # the half-width of an enclosure a few ulps wide
    d_half = (Fraction(hi) - Fraction(lo)) / 2
    d_mid = Fraction(lo) + d_half
    mid, half = float(d_mid), float(d_half)
    if half == 0:
        return f"{number(mid, digits)} ± 0"
    e = math.floor(math.log10(half))
    if mid == 0:
        value, err = "0", abs(d_mid)
    else:
        places = math.floor(math.log10(abs(mid))) - e + 1  # significant digits down to 10^e
        if e >= 0 and abs(mid) < 1e15 and places <= digits:
            value = f"{round(mid / 10**e) * 10**e:.0f}"  # 20, not %g's 2e+01
        else:
            value = number(mid, max(1, min(digits, places)))
        err = abs(Fraction(value) - d_mid)
    # the printed value is off the midpoint by err: widen by it, then round up
    ratio = float((d_half + err) / Fraction(10) ** e) * (1 - 1e-6)
    lead = math.ceil(ratio)
    if lead >= 10:  # one digit at the next place up (the value keeps its digits)
        lead, e = math.ceil(ratio / 10), e + 1
    if 0 <= e <= 15:
        width = str(lead * 10**e)
    elif -4 <= e < 0:
        width = f"{lead * 10.0**e:.{-e}f}"
    else:
        width = f"{lead * 10.0**e:.0e}"  # 5e+18, 2e-14, as %g prints them
    return f"{value} ± {width}"
