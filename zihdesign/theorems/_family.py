"""Family certificates: one parameter set certified for every graph of a family.

A design tolerates k link failures when Theorem 1, 2 or 3 certifies it for every graph
of :class:`~zihdesign.graph.LinkFailureFamily`. :func:`certify_family` decides exactly
that: it runs :func:`~zihdesign.theorems.certify` against each member's own spectrum
(enclosures included), so no monotonicity of any condition in lambda2, lambda_N or d*
is assumed; the family certificate holds iff every member certificate holds.

For Theorems 2 and 3, eps0 of (98) is ``1 - (1 - gamma1)/(c T lambda2)``: it depends
on the member's lambda2, so each member is certified with the eps0 its own lambda2
implies (a family design records none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from zihdesign.graph import LinkFailureFamily
from zihdesign.parameters import ProtocolParameters
from zihdesign.theorems._certify import certify

__all__ = ["MAX_LISTED_FAILURES", "FamilyCertificate", "certify_family"]

#: Failed members listed in a family certificate (all are counted).
MAX_LISTED_FAILURES = 20


def _edges(removed) -> list[list[int]]:
    return [[int(i), int(j)] for i, j in removed]


@dataclass(frozen=True)
class FamilyCertificate:
    """The verdict of one parameter set on every graph of a family.

    Attributes
    ----------
    family : dict
        The family record (``kind``, ``k``, ``members``, ``method``, ``worst_lambda2``,
        ``worst_member``, ...), as in design.json.
    theorem : str
    certified : bool
        Every member certificate holds (with ``required_margin``).
    checked : int
        Certificates decided: every member (``"enumeration"``), or 1, the spectral box
        that holds them all (``"weyl-box"``).
    n_failed : int
        Of those, how many fail.
    failed : tuple of dict
        The first :data:`MAX_LISTED_FAILURES` of them: ``removed`` edges and the
        ``equations`` that fail.
    tightest : dict
        The member with the smallest relative margin: ``removed``, ``lambda2``,
        ``min_rel_margin`` and the ``equation`` that sets it.
    required_margin : float
    """

    family: dict
    theorem: str
    certified: bool
    checked: int
    n_failed: int = 0
    failed: tuple[dict, ...] = ()
    tightest: dict = field(default_factory=dict)
    required_margin: float = 0.0

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``family`` block of design.json)."""
        return {
            **self.family,
            "theorem": self.theorem,
            "certified": self.certified,
            "checked": self.checked,
            "n_failed": self.n_failed,
            "failed": [dict(f) for f in self.failed],
            "tightest": dict(self.tightest),
            "required_margin": self.required_margin,
        }

    @classmethod
    def from_dict(cls, d: dict) -> FamilyCertificate:
        """Inverse of :meth:`to_dict`."""
        own = ("theorem", "certified", "checked", "n_failed", "failed", "tightest",
               "required_margin")
        return cls(
            {k: v for k, v in d.items() if k not in own},
            str(d["theorem"]),
            bool(d["certified"]),
            int(d["checked"]),
            int(d.get("n_failed", 0)),
            tuple(dict(f) for f in d.get("failed", ())),
            dict(d.get("tightest") or {}),
            float(d.get("required_margin", 0.0)),
        )

    def describe(self) -> str:
        """One line: what the family is and whether every member is certified."""
        f = self.family
        head = (
            f"family: any {f.get('k')} link failure(s), {self.checked} graphs by "
            f"{f.get('method')}; worst lambda2 = {float(f.get('worst_lambda2', math.nan)):.10g}"
        )
        if f.get("method") == "weyl-box":
            head = (
                f"family: any {f.get('k')} link failure(s), {f.get('members'):,} graphs in the "
                f"spectral box lambda2 >= {float(f.get('worst_lambda2', math.nan)):.10g} "
                "(Weyl's bound; not enumerated)"
            )
            verdict = "CERTIFIED" if self.certified else "NOT CERTIFIED"
            fails = ", ".join(self.failed[0].get("equations", [])) if self.failed else ""
            return f"{head}: box {verdict}" + (f", failing {fails}" if fails else "")
        if self.certified:
            t = self.tightest
            return (
                f"{head}; every member certified (tightest: "
                f"{_fmt(t.get('removed', []))}, rel margin "
                f"{float(t.get('min_rel_margin', math.nan)):.3g} on {t.get('equation')})"
            )
        first = self.failed[0] if self.failed else {}
        return (
            f"{head}; NOT certified for {self.n_failed} member(s), e.g. "
            f"{_fmt(first.get('removed', []))}: {', '.join(first.get('equations', []))}"
        )

    def __repr__(self) -> str:
        return (
            f"FamilyCertificate(kind={self.family.get('kind')!r}, k={self.family.get('k')}, "
            f"certified={self.certified}, checked={self.checked}, n_failed={self.n_failed})"
        )


def _fmt(removed) -> str:
    if not removed:
        return "the full graph"
    return "without " + ", ".join(f"({i}, {j})" for i, j in removed)


def certify_family(
    params: ProtocolParameters,
    family: LinkFailureFamily,
    *,
    theorem: str,
    C_h_true: float | None = None,
    C_h_source: str = "",
    margin: float = 0.0,
) -> FamilyCertificate:
    """Certify ``params`` against every member of ``family`` (each its own spectrum).

    Parameters
    ----------
    params : ProtocolParameters
        For Theorems 2/3 ``eps0`` is ignored: each member is certified with the eps0
        of (98) its own lambda2 implies.
    family : LinkFailureFamily
        With its member spectra (as :func:`~zihdesign.graph.link_failure_family`
        returns it).
    theorem, C_h_true, C_h_source, margin
        As in :func:`~zihdesign.theorems.certify`.

    Returns
    -------
    FamilyCertificate
    """
    p = params if str(theorem) == "1" else replace(params, eps0=None)
    failed: list[dict] = []
    n_failed = 0
    tight: dict = {}
    if family.method == "weyl-box":
        # not enumerated: one certificate of the spectral box that holds every member
        pairs = [(family.envelope, family.worst_member)]
    else:
        pairs = list(zip(family.spectra, family.removed, strict=True))
    for spec, removed in pairs:
        cert = certify(p, spec, theorem=theorem, C_h_true=C_h_true, C_h_source=C_h_source,
                       margin=margin)
        if not cert.certified:
            n_failed += 1
            if len(failed) < MAX_LISTED_FAILURES:
                eqs = list(dict.fromkeys(c.equation for c in cert.failed))
                failed.append({"removed": _edges(removed), "equations": eqs})
        strict = [c for c in cert.conditions if c.strict]
        if strict:
            low = min(strict, key=lambda c: c.rel_margin)
            if not tight or low.rel_margin < tight["min_rel_margin"]:
                tight = {
                    "removed": _edges(removed),
                    "lambda2": spec.lambda2,
                    "min_rel_margin": float(low.rel_margin),
                    "equation": low.equation,
                }
    return FamilyCertificate(
        family.to_dict(),
        str(theorem),
        n_failed == 0,
        len(pairs),
        n_failed,
        tuple(failed),
        tight,
        float(margin),
    )
