"""Re-checking a loaded design.json: field validation and the re-derived certificate.

A design.json is data anyone can edit, so nothing it claims is taken on trust: every
field is validated (types, ranges, sizes), the certificate is derived again from the
stored spectrum enclosure, parameters and C_h with zihdesign's own
:func:`zihdesign.theorems.certify` and compared with the stored one, and, when the
graph is at hand, the spectrum is recomputed and compared with the stored one. The
outcome is a :class:`Trust` (see docs/design-json.md, "Trust model").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Literal

from zihdesign._core.budget import MAX_AGENTS, MAX_CHAIN_LENGTH
from zihdesign.errors import SpecError

__all__ = ["RTOL", "Trust", "check_spectrum", "recheck", "validate"]

#: Relative tolerance of the stored against the re-derived condition values and bounds
#: (both come from the same float64 formulas, so honest files agree to rounding).
RTOL = 1e-9
_SPECTRUM_RTOL = 1e-9
_METHODS = ("dense", "closed-form", "sparse", "lobpcg", "given", "box")


def _condition_keys() -> set[str]:
    # from the dataclass itself, so fields a later version adds are accepted
    from zihdesign.theorems import Condition

    return set(Condition.__dataclass_fields__)


@dataclass(frozen=True)
class Trust:
    """How far a design can be trusted.

    Attributes
    ----------
    status : {"computed", "verified", "forged"}
        ``computed``: made in this session by zihdesign. ``verified``: loaded, and the
        re-derived certificate (and spectrum, when checked) matches the stored one.
        ``forged``: loaded, and something stored does not match what it is derived from.
    reason : str
        One line: what was re-checked, or what does not match.
    mismatches : tuple of str
        Each disagreement found (empty unless forged).
    stored : Certificate or None
        The certificate as stored in the file (the claim).
    recertified : Certificate or None
        The certificate derived again from the stored parameters and spectrum.
    spectrum_checked : bool
        Whether the stored spectrum was compared with one recomputed from the graph.
    """

    status: Literal["computed", "verified", "forged"]
    reason: str = ""
    mismatches: tuple[str, ...] = ()
    stored: Any = None
    recertified: Any = None
    spectrum_checked: bool = False

    @property
    def forged(self) -> bool:
        """True when the stored content does not match what it is derived from."""
        return self.status == "forged"

    @property
    def label(self) -> str:
        """``"FORGED/UNVERIFIED"`` for forged designs, else ``""``."""
        return "FORGED/UNVERIFIED" if self.forged else ""

    def line(self) -> str:
        """The one-line explanation the CLI prints when it refuses a forged design."""
        return self.reason

    def to_dict(self) -> dict:
        """JSON-ready summary (not written into design.json)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "mismatches": list(self.mismatches),
            "spectrum_checked": self.spectrum_checked,
        }


# ------------------------------------------------------------------ validation
def _err(path: str, msg: str) -> SpecError:
    return SpecError(msg, field=f"design.json:{path}")


def _number(d: dict, key: str, path: str, *, positive=False, optional=False) -> None:
    v = d.get(key)
    if v is None and optional:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(f"{path}.{key}", f"must be a number, got {_clip(v)}")
    if not math.isfinite(v):
        raise _err(f"{path}.{key}", f"must be finite, got {v!r}")
    if positive and not v > 0:
        raise _err(f"{path}.{key}", f"must be > 0, got {v!r}")


def _int(d: dict, key: str, path: str, lo: int, hi: int | None = None) -> None:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int):
        raise _err(f"{path}.{key}", f"must be an integer >= {lo}, got {_clip(v)}")
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise _err(f"{path}.{key}", f"must be an integer {rng}, got {v!r}")


def _clip(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _dict(d: dict, key: str, path: str = "") -> dict:
    v = d.get(key)
    where = f"{path}.{key}" if path else key
    if not isinstance(v, dict):
        raise _err(
            where,
            "required object is missing" if v is None else f"must be an object, got {_clip(v)}",
        )
    return v


def _enclosure(g: dict, value_key: str) -> None:
    key = f"{value_key}_bounds"
    b = g.get(key)
    if not (isinstance(b, list) and len(b) == 2):
        raise _err(f"graph.{key}", f"must be [lo, hi], got {_clip(b)}")
    for x in b:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x <= 0:
            raise _err(f"graph.{key}", f"must hold finite positive numbers, got {_clip(b)}")
    lo, hi = b
    if not lo <= g[value_key] <= hi:
        raise _err(
            f"graph.{key}",
            f"must enclose {value_key} = {g[value_key]!r} (lo <= value <= hi), got {_clip(b)}",
        )


def validate(d: Any) -> None:
    """Check the types, ranges and sizes of design.json content before it is used.

    Raises
    ------
    SpecError
        Naming the field (``design.json:graph.N``) and what would be valid.
    """
    if not isinstance(d, dict):
        raise _err("(top level)", f"must be a JSON object, got {type(d).__name__}")
    g = _dict(d, "graph")
    _int(g, "N", "graph", 2, MAX_AGENTS)
    for key in ("lambda2", "lambda_max", "max_degree"):
        _number(g, key, "graph", positive=True)
    _enclosure(g, "lambda2")
    _enclosure(g, "lambda_max")
    if not g["lambda2"] <= g["lambda_max"]:
        raise _err("graph.lambda2", f"must be <= lambda_max = {g['lambda_max']!r}")
    if g.get("method") not in _METHODS:
        raise _err(
            "graph.method", f"must be one of {', '.join(_METHODS)}, got {_clip(g.get('method'))}"
        )

    p = _dict(d, "parameters")
    _number(p, "T", "parameters", positive=True)
    _int(p, "K", "parameters", 1)
    for key in ("c", "beta0", "C_h"):
        _number(p, key, "parameters")
    _number(p, "one_minus_gamma1", "parameters", optional=True)
    _number(p, "gamma1", "parameters", optional=p.get("one_minus_gamma1") is not None)
    _number(p, "eps0", "parameters", optional=True)
    k = p.get("k", [])
    if not isinstance(k, list):
        raise _err("parameters.k", f"must be a list of numbers, got {_clip(k)}")
    # checked before any element is touched: a 100k-entry k once asked for 74.5 GiB
    if len(k) > MAX_CHAIN_LENGTH - 1:
        raise _err(
            "parameters.k",
            f"has {len(k)} entries > budget {MAX_CHAIN_LENGTH - 1} (chain length r <= "
            f"{MAX_CHAIN_LENGTH})",
        )
    for i, v in enumerate(k):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _err(f"parameters.k[{i}]", f"must be a finite number, got {_clip(v)}")

    c = _dict(d, "certificate")
    if str(c.get("theorem")) not in ("1", "2", "3"):
        raise _err("certificate.theorem", f"must be 1, 2 or 3, got {_clip(c.get('theorem'))}")
    if not isinstance(c.get("certified"), bool):
        raise _err(
            "certificate.certified", f"must be true or false, got {_clip(c.get('certified'))}"
        )
    rm = c.get("required_margin")
    if rm is not None and (
        isinstance(rm, bool)
        or not isinstance(rm, (int, float))
        or not (math.isfinite(rm) and 0 <= rm < 1)
    ):
        raise _err("certificate.required_margin", f"must be a number in [0, 1), got {_clip(rm)}")
    conds = c.get("conditions")
    if not isinstance(conds, list) or len(conds) > 64:
        raise _err("certificate.conditions", "must be a list of at most 64 conditions")
    for i, cd in enumerate(conds):
        here = f"certificate.conditions[{i}]"
        if not isinstance(cd, dict):
            raise _err(here, f"must be an object, got {_clip(cd)}")
        keys = _condition_keys()
        extra = set(cd) - keys
        if extra:
            raise _err(
                here, f"unknown key {sorted(extra)[0]!r}; valid keys: {', '.join(sorted(keys))}"
            )
        for key in ("name", "equation", "relation"):
            if not isinstance(cd.get(key), str):
                raise _err(f"{here}.{key}", f"must be a string, got {_clip(cd.get(key))}")
        if not isinstance(cd.get("holds"), bool):
            raise _err(f"{here}.holds", f"must be true or false, got {_clip(cd.get('holds'))}")
        for key in ("value", "bound", "margin"):
            v = cd.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise _err(f"{here}.{key}", f"must be a number, got {_clip(v)}")
    ch = d.get("C_h", {})
    if not isinstance(ch, dict):
        raise _err("C_h", f"must be an object, got {_clip(ch)}")
    _number(ch, "value", "C_h", optional=True)
    _number(ch, "true_bound", "C_h", optional=True)


# ------------------------------------------------------------------ re-derivation
def _close(a: float, b: float, rtol: float = RTOL) -> bool:
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= rtol * max(abs(a), abs(b), 1e-300)


def _fmt_eqs(conds) -> str:
    return ", ".join(dict.fromkeys(c.equation for c in conds)) or "none"


def recheck(raw: dict, params, spectrum, stored, *, fresh_spectrum=None) -> tuple[Trust, Any]:
    """Re-derive the certificate of loaded design.json content and compare.

    Parameters
    ----------
    raw : dict
        The validated design.json content.
    params : ProtocolParameters
    spectrum : Spectrum
        The stored spectrum (with its enclosures).
    stored : Certificate
        The stored certificate.
    fresh_spectrum : Spectrum, optional
        The spectrum recomputed from the graph (spec or edges at hand).

    Returns
    -------
    (Trust, Certificate)
        The trust status and the re-derived certificate (the one to show).
    """
    from zihdesign.theorems import certify

    problems: list[str] = []
    p = raw["parameters"]
    if p.get("gamma1") is not None and p.get("one_minus_gamma1") is not None:
        g, omg = float(p["gamma1"]), float(p["one_minus_gamma1"])
        # gamma1 is the rounded convenience copy: it must equal 1 - one_minus_gamma1
        if abs(g - (1.0 - omg)) > 4 * 2.0**-52:
            problems.append(
                f"gamma1 = {g!r} disagrees with one_minus_gamma1 = {omg!r} (1 - it = {1 - omg!r})"
            )
    if p.get("levels") is not None and p["levels"] != params.levels:
        problems.append(f"levels = {p['levels']!r} but K = {params.K} gives {params.levels}")
    if p.get("bits") is not None and p["bits"] != params.bits:
        problems.append(f"bits = {p['bits']!r} but K = {params.K} gives {params.bits}")
    ch = raw.get("C_h", {})
    if ch.get("value") is not None and not _close(ch["value"], params.C_h):
        problems.append(f"C_h.value = {ch['value']!r} but parameters.C_h = {params.C_h!r}")
    true_bound = ch.get("true_bound")
    # the same request as the stored certificate: theorem, true C_h and required margin
    fresh = certify(
        params,
        spectrum,
        theorem=str(stored.theorem),
        C_h_true=None if true_bound is None else float(true_bound),
        C_h_source=str(ch.get("true_bound_over") or ""),
        margin=float(getattr(stored, "required_margin", 0.0) or 0.0),
    )
    if stored.certified != fresh.certified:
        problems.append(
            f"stored certified = {str(stored.certified).lower()}, re-derived "
            f"{'CERTIFIED' if fresh.certified else 'NOT CERTIFIED'}"
        )
    if stored.certified and stored.failed:
        problems.append(f"stored certified = true beside failing {_fmt_eqs(stored.failed)}")
    # pair conditions by equation number and order (names may be reworded between
    # versions; numbers are the paper's)
    pool: dict[str, list] = {}
    for c in fresh.conditions:
        pool.setdefault(c.equation, []).append(c)
    for c in stored.conditions:
        mates = pool.get(c.equation)
        if not mates:
            problems.append(
                f"stored condition {c.equation} is not a condition of Theorem {fresh.theorem}"
            )
            continue
        f = mates.pop(0)
        if c.holds != f.holds:
            problems.append(
                f"{c.equation} stored holds = {str(c.holds).lower()}, re-derived "
                f"{str(f.holds).lower()}"
            )
        elif not (_close(c.value, f.value) and _close(c.bound, f.bound)):
            problems.append(
                f"{c.equation} stored value/bound {c.value:.10g}/{c.bound:.10g}, re-derived "
                f"{f.value:.10g}/{f.bound:.10g}"
            )
    if fresh_spectrum is not None:
        problems += check_spectrum(spectrum, fresh_spectrum)
    verdict = "CERTIFIED" if fresh.certified else "NOT CERTIFIED"
    if fresh.failed:
        verdict += f", failing {_fmt_eqs(fresh.failed)}"
    if problems:
        reason = (
            "the stored certificate does not match its parameters: re-certified "
            f"{verdict} ({'; '.join(problems[:3])}"
            + (f"; and {len(problems) - 3} more" if len(problems) > 3 else "")
            + ")"
        )
        if fresh_spectrum is not None and any(m.startswith("spectrum") for m in problems):
            reason = reason.replace(
                "the stored certificate does not match its parameters",
                "the stored certificate or spectrum does not match its graph and parameters",
            )
        return Trust(
            "forged", reason, tuple(problems), stored, fresh, fresh_spectrum is not None
        ), fresh
    what = "certificate and spectrum" if fresh_spectrum is not None else "certificate"
    reason = f"the stored {what} re-derived by zihdesign: {verdict}"
    return Trust("verified", reason, (), stored, fresh, fresh_spectrum is not None), fresh


def check_spectrum(stored, fresh) -> list[str]:
    """Disagreements between a stored spectrum and one recomputed from the graph.

    The recomputed eigenvalues must lie within the stored enclosures and the stored
    ones within the recomputed enclosures (widened by a relative ``1e-9``), and a stored
    spectrum may claim a proof (:attr:`Spectrum.proven`) only if the recomputed one has it.
    """
    out = []
    if stored.n != fresh.n:
        return [f"spectrum: stored N = {stored.n}, the graph has {fresh.n}"]
    if stored.proven and not fresh.proven:
        out.append(
            f"spectrum: stored method {stored.method!r} claims a proven lambda2, but the graph's "
            f"spectrum is {fresh.method!r} (lambda2's lower end not proven)"
        )
    if not _close(stored.max_degree, fresh.max_degree):
        out.append(
            f"spectrum: stored d* = {stored.max_degree!r}, the graph has {fresh.max_degree!r}"
        )
    for name, sv, sb, fv, fb in (
        ("lambda2", stored.lambda2, stored.lambda2_bounds, fresh.lambda2, fresh.lambda2_bounds),
        (
            "lambda_N",
            stored.lambda_max,
            stored.lambda_max_bounds,
            fresh.lambda_max,
            fresh.lambda_max_bounds,
        ),
    ):
        tol = _SPECTRUM_RTOL * max(abs(fv), abs(sv))
        inside = sb[0] - tol <= fv <= sb[1] + tol and fb[0] - tol <= sv <= fb[1] + tol
        if not inside:
            out.append(
                f"spectrum: stored {name} = {sv!r} [{sb[0]!r}, {sb[1]!r}], the graph gives "
                f"{fv!r} [{fb[0]!r}, {fb[1]!r}]"
            )
    return out


def recheck_family(raw: dict, params, trust: Trust, *, family=None) -> tuple[Trust, Any]:
    """Re-derive the ``family`` block of loaded design.json content (if any) and compare.

    Parameters
    ----------
    raw : dict
        The validated design.json content.
    params : ProtocolParameters
    trust : Trust
        The outcome of :func:`recheck` (extended with the family's verdict).
    family : LinkFailureFamily, optional
        The family rebuilt from the graph at hand; without it the stored family claim
        cannot be re-derived (the member spectra are not stored) and ``trust.reason``
        says so.

    Returns
    -------
    (Trust, FamilyCertificate or None)
        The family certificate to show: the re-derived one when ``family`` is given,
        else the stored claim.

    Raises
    ------
    SpecError
        The block is malformed (field ``design.json:family``).
    """
    from zihdesign.theorems import FamilyCertificate, certify_family

    block = raw.get("family")
    if block is None:
        return trust, None
    if not isinstance(block, dict):
        raise _err("family", f"must be an object, got {_clip(block)}")
    if block.get("kind") != "link-failures":
        raise _err("family.kind", f"must be 'link-failures', got {_clip(block.get('kind'))}")
    _int(block, "k", "family", 1)
    _int(block, "checked", "family", 1)
    _int(block, "n_failed", "family", 0)
    for key in ("theorem", "certified"):
        if key not in block:
            raise _err(f"family.{key}", "required key is missing")
    try:
        stored = FamilyCertificate.from_dict(block)
    except (KeyError, TypeError, ValueError) as exc:
        raise _err("family", f"malformed family block ({exc})") from None
    if family is None:
        note = "; the link-failure family claim is not re-derived (give the spec or graph)"
        return replace(trust, reason=trust.reason + note), stored
    ch = raw.get("C_h", {})
    true_bound = ch.get("true_bound")
    fresh = certify_family(
        params,
        family,
        theorem=stored.theorem,
        C_h_true=None if true_bound is None else float(true_bound),
        C_h_source=str(ch.get("true_bound_over") or ""),
        margin=stored.required_margin,
    )
    problems = []
    if int(block["k"]) != family.k:
        problems.append(f"family: stored k = {block['k']}, the spec's {family.k}")
    if block.get("members") != fresh.family["members"]:
        problems.append(
            f"family: stored members = {_clip(block.get('members'))}, the graph has "
            f"{fresh.family['members']}"
        )
    if stored.certified != fresh.certified or stored.n_failed != fresh.n_failed:
        problems.append(
            f"family: stored certified = {str(stored.certified).lower()} with "
            f"{stored.n_failed} failing, re-derived {str(fresh.certified).lower()} with "
            f"{fresh.n_failed}"
        )
    if not problems:
        return replace(trust, reason=trust.reason + "; link-failure family re-derived"), fresh
    reason = (
        "the stored link-failure family does not match its graph and parameters ("
        + "; ".join(problems)
        + ")"
    )
    if trust.forged:
        reason = trust.reason + "; and " + reason
    return (
        Trust("forged", reason, trust.mismatches + tuple(problems), trust.stored,
              trust.recertified, trust.spectrum_checked),
        fresh,
    )
