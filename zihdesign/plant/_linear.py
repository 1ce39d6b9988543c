"""Known linear discrete-time agents (Section IV of the paper) and their canonical form.

The paper assumes every agent is already in the controllable canonical form (99)::

    x(k+1) = A x(k) + B u(k),   A = companion, last row [-a_1, ..., -a_r],   B = e_r.

:class:`LinearPlant` accepts any controllable single-input pair (A, B) and
:meth:`LinearPlant.canonical` returns the similarity transformation into (99), so that
the transmitted variable h (16), the consensus value (127) and the protocol (101) can
be evaluated in the coordinates the theory is written in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zihdesign._core.warnings import warn
from zihdesign.errors import GainError, PlantError
from zihdesign.gains._common import as_k as _as_k
from zihdesign.gains._common import companion as _companion
from zihdesign.gains._common import fmt as _fmt
from zihdesign.gains._discrete import validate_discrete_k

__all__ = [
    "CANONICAL_RTOL",
    "CONTROLLABILITY_RTOL",
    "SCHUR_MARGIN",
    "CanonicalForm",
    "LinearPlant",
    "controllability_matrix",
    "h_values",
    "predicted_consensus_state",
    "predicted_consensus_state_user",
    "warn_if_trivial",
]

#: Singular values of the row-equilibrated controllability matrix at or below
#: ``CONTROLLABILITY_RTOL * sigma_max`` count as zero. Stricter than numpy's default
#: ``r * eps`` because the canonical transformation inverts that matrix: a pair that is
#: controllable only at the level of rounding gives a meaningless P.
CONTROLLABILITY_RTOL = 1e-10

#: Relative residual allowed in ``P A P^-1 = A_c`` and ``P B = e_r`` when the
#: canonical form is built; above it the transformation is rejected as unreliable.
CANONICAL_RTOL = 1e-8

#: A is called Schur stable when its spectral radius is below ``1 - SCHUR_MARGIN``; the
#: margin keeps eigenvalues on the unit circle (integrators) from passing through rounding.
SCHUR_MARGIN = 1e-9


def _numeric_array(value: Any, where: str, what: str) -> np.ndarray:
    """Convert to a float array, rejecting strings, booleans, complex and ragged input."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise PlantError(f"{what} must be an array of real numbers ({exc})", field=where) from exc
    if raw.dtype == object:
        raise PlantError(
            f"{what} must be an array of real numbers (a list of equal-length rows)",
            field=where,
        )
    if raw.dtype.kind == "c":
        raise PlantError(f"{what} must be real, got complex entries", field=where)
    if raw.dtype.kind not in "iuf":
        raise PlantError(
            f"{what} must be an array of real numbers, got dtype {raw.dtype}", field=where
        )
    arr = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise PlantError(f"{what} has non-finite entries (nan or inf)", field=where)
    return arr


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The controllability matrix ``[B, AB, …, A^(r-1) B]`` of a single-input pair.

    Parameters
    ----------
    A : (r, r) array
    B : (r,) array

    Returns
    -------
    (r, r) array
        Column j is ``A^j B``.
    """
    r = A.shape[0]
    cols = [np.asarray(B, dtype=np.float64).reshape(r)]
    for _ in range(r - 1):
        cols.append(A @ cols[-1])
    return np.column_stack(cols)


def _numerical_rank(C: np.ndarray) -> tuple[int, np.ndarray]:
    """Rank by SVD after scaling each row to unit norm.

    Row scaling makes the rank invariant to a change of state units (x -> D x with D
    diagonal), which otherwise decides whether a small singular value looks "zero".
    """
    norms = np.linalg.norm(C, axis=1)
    scaled = C / np.where(norms > 0, norms, 1.0)[:, None]
    sv = np.linalg.svd(scaled, compute_uv=False)
    if sv[0] == 0:
        return 0, sv
    return int(np.sum(sv > CONTROLLABILITY_RTOL * sv[0])), sv


def _readonly(arr: np.ndarray) -> np.ndarray:
    # + 0.0 maps -0.0 to 0.0, so that equal objects (np.array_equal) also hash equally.
    arr = np.array(arr, dtype=np.float64) + 0.0
    arr.setflags(write=False)
    return arr


# ============================================================================ canonical form


@dataclass(frozen=True, eq=False, repr=False)
class CanonicalForm:
    """The controllable canonical form (99) of a single-input plant.

    ``x_c = P x`` maps user coordinates to canonical ones and ``x = P_inv x_c`` back, with
    ``P A P_inv = A_c`` and ``P B = B_c = e_r``.

    Attributes
    ----------
    a : (r,) array
        ``a_1, ..., a_r``; the last row of ``A_c`` is ``[-a_1, ..., -a_r]`` and the
        characteristic polynomial of A is ``s^r + a_r s^(r-1) + ... + a_1``.
    P, P_inv : (r, r) arrays
        The similarity transformation and its inverse.
    """

    a: np.ndarray
    P: np.ndarray
    P_inv: np.ndarray

    def __post_init__(self) -> None:
        a = np.asarray(self.a, dtype=np.float64).reshape(-1)
        r = a.shape[0]
        P = np.asarray(self.P, dtype=np.float64)
        P_inv = np.asarray(self.P_inv, dtype=np.float64)
        for name, M in (("P", P), ("P_inv", P_inv)):
            if M.shape != (r, r):
                raise PlantError(
                    f"{name} must have shape ({r}, {r}) to match len(a) = {r}, got {M.shape}",
                    field=f"canonical.{name}",
                )
        object.__setattr__(self, "a", _readonly(a))
        object.__setattr__(self, "P", _readonly(P))
        object.__setattr__(self, "P_inv", _readonly(P_inv))

    @property
    def r(self) -> int:
        """State dimension (relative degree) r."""
        return int(self.a.shape[0])

    @property
    def A_c(self) -> np.ndarray:
        """Companion matrix of (99): ones on the superdiagonal, last row ``-a``."""
        return _companion(self.a)

    @property
    def B_c(self) -> np.ndarray:
        """``e_r`` as a vector of shape (r,)."""
        e = np.zeros(self.r)
        e[-1] = 1.0
        return e

    @property
    def is_identity(self) -> bool:
        """True when the user coordinates already are the canonical ones (P = I exactly)."""
        return bool(np.array_equal(self.P, np.eye(self.r)))

    def _check_state(self, x: Any, where: str) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 0 or arr.shape[-1] != self.r:
            raise PlantError(
                f"the state must be on the last axis with length r = {self.r}, "
                f"got an array of shape {arr.shape}",
                field=where,
            )
        return arr

    def to_canonical(self, x: Any) -> np.ndarray:
        """``x_c = P x`` for states on the last axis (any leading batch dimensions)."""
        return self._check_state(x, "x") @ self.P.T

    def to_user(self, x_c: Any) -> np.ndarray:
        """``x = P_inv x_c`` for states on the last axis (any leading batch dimensions)."""
        return self._check_state(x_c, "x_c") @ self.P_inv.T

    def to_dict(self) -> dict:
        """JSON-ready description (``A_c`` and ``B_c`` are included for readers only)."""
        return {
            "a": self.a.tolist(),
            "A_c": self.A_c.tolist(),
            "B_c": self.B_c.tolist(),
            "P": self.P.tolist(),
            "P_inv": self.P_inv.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CanonicalForm:
        """Inverse of :meth:`to_dict`."""
        return cls(a=np.asarray(d["a"]), P=np.asarray(d["P"]), P_inv=np.asarray(d["P_inv"]))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CanonicalForm):
            return NotImplemented
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in ("a", "P", "P_inv"))

    def __hash__(self) -> int:
        return hash((self.a.tobytes(), self.P.tobytes(), self.P_inv.tobytes()))

    def __repr__(self) -> str:
        kind = "identity" if self.is_identity else f"cond(P)={np.linalg.cond(self.P):.3g}"
        return f"CanonicalForm(r={self.r}, a={_fmt(self.a)}, {kind})"


def _canonical_form(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> CanonicalForm:
    """Transformation into (99) via the controllability matrix.

    With ``q^T`` the last row of ``C^-1`` (``q^T A^j B = 0`` for j < r-1 and 1 for
    j = r-1), the rows of ``P`` are ``q^T, q^T A, ..., q^T A^(r-1)``. Then
    ``P B = e_r`` and ``P A P^-1`` is the companion matrix whose last row
    ``q^T A^r P^-1`` equals ``-a`` (Cayley-Hamilton). The transformation is unique.
    """
    r = A.shape[0]
    e_r = np.zeros(r)
    e_r[-1] = 1.0
    shift = np.diag(np.ones(r - 1), 1)
    if np.array_equal(B, e_r) and np.array_equal(A[:-1], shift[:-1]):
        # Already (99): return the exact identity rather than an LU round trip of it.
        return CanonicalForm(a=-A[-1].copy(), P=np.eye(r), P_inv=np.eye(r))
    q = np.linalg.solve(C.T, e_r)
    rows = [q]
    for _ in range(r - 1):
        rows.append(rows[-1] @ A)
    P = np.vstack(rows)
    P_inv = np.linalg.solve(P, np.eye(r))
    a = -(rows[-1] @ A) @ P_inv
    canon = CanonicalForm(a=a, P=P, P_inv=P_inv)
    scale = 1.0 + np.linalg.norm(canon.A_c) + np.linalg.norm(A)
    res_A = np.linalg.norm(P @ A @ P_inv - canon.A_c) / scale
    res_B = np.linalg.norm(P @ B - e_r)
    res_I = np.linalg.norm(P @ P_inv - np.eye(r))
    worst = max(res_A, res_B, res_I)
    if not worst <= CANONICAL_RTOL:
        raise PlantError(
            "the transformation to controllable canonical form (99) is numerically "
            f"unreliable: relative residual {worst:.2e} > {CANONICAL_RTOL:g} "
            f"(cond(P) = {np.linalg.cond(P):.3g}); rescale the states or give the model "
            "in canonical form",
            field="plant",
        )
    return canon


# ============================================================================ the plant


@dataclass(frozen=True, eq=False, repr=False)
class LinearPlant:
    """A known single-input discrete-time agent ``x(k+1) = A x(k) + B u(k)`` (99).

    Parameters
    ----------
    A : (r, r) array_like
        State matrix; real and finite.
    B : (r,) or (r, 1) array_like
        Input vector; stored with shape (r,). More than one column is rejected: the
        theory is single-input.
    T : float, keyword-only
        Sampling period (> 0); the paper's ``x_i((k+1)T)``.

    Raises
    ------
    PlantError
        Malformed A, B or T (field ``plant.A``, ``plant.B``, ``plant.T``), r < 2, or an
        uncontrollable pair (field ``plant``). Controllability uses the numerical rank of
        the row-equilibrated controllability matrix ``[B, AB, ..., A^(r-1) B]``: singular
        values at or below ``CONTROLLABILITY_RTOL * sigma_max`` (1e-10) count as zero.

    Notes
    -----
    A Schur-stable A is accepted silently: call :func:`warn_if_trivial` where the
    triviality matters (e.g. before a synthesis or simulation), so that building or
    round-tripping a plant never warns.
    """

    A: np.ndarray
    B: np.ndarray
    T: float = field(default=1.0, kw_only=True)

    def __post_init__(self) -> None:
        A = _numeric_array(self.A, "plant.A", "A")
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise PlantError(f"A must be a square matrix, got shape {A.shape}", field="plant.A")
        r = A.shape[0]
        if r == 0:
            raise PlantError("A is empty", field="plant.A")
        B = _numeric_array(self.B, "plant.B", "B")
        if B.ndim == 2 and B.shape[0] == r and B.shape[1] > 1:
            raise PlantError(
                f"B has {B.shape[1]} columns (shape {B.shape}); multi-input: the theory is "
                "single-input",
                field="plant.B",
            )
        if not (B.shape == (r,) or B.shape == (r, 1)):
            raise PlantError(
                f"B must be a vector of length r = {r} (shape ({r},) or ({r}, 1)), "
                f"got shape {B.shape}",
                field="plant.B",
            )
        B = B.reshape(r)
        if r < 2:
            raise PlantError(
                "r = 1 is outside the theory: h in (16) needs gains k_1..k_{r-1}, and "
                "with r = 1 there is no k; need r >= 2",
                field="plant.A",
            )
        T = self.T
        if isinstance(T, bool) or not isinstance(T, (int, float, np.integer, np.floating)):
            raise PlantError(f"T must be a positive number, got {T!r}", field="plant.T")
        T = float(T)
        if not (np.isfinite(T) and T > 0):
            raise PlantError(f"T must be finite and > 0, got {T!r}", field="plant.T")
        C = controllability_matrix(A, B)
        rank, sv = _numerical_rank(C)
        if rank < r:
            raise PlantError(
                f"(A, B) is not controllable: the controllability matrix [B, AB, ..., "
                f"A^{r - 1}B] has numerical rank {rank} < r = {r} (SVD of the row-equilibrated "
                f"matrix, singular values <= {CONTROLLABILITY_RTOL:g}*sigma_max count as zero; "
                f"singular values {_fmt(sv, 3)})",
                field="plant",
            )
        object.__setattr__(self, "A", _readonly(A))
        object.__setattr__(self, "B", _readonly(B))
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "_canon", _canonical_form(self.A, self.B, C))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_canonical(cls, a: Sequence[float], *, T: float = 1.0) -> LinearPlant:
        """Plant already in the form (99) from ``a_1, ..., a_r`` (last row ``-a``)."""
        a_arr = _numeric_array(a, "plant.a", "a").reshape(-1)
        if a_arr.size < 2:
            raise PlantError(
                f"need r >= 2 coefficients a_1..a_r, got {a_arr.size}", field="plant.a"
            )
        e_r = np.zeros(a_arr.size)
        e_r[-1] = 1.0
        return cls(_companion(a_arr), e_r, T=T)

    # ----------------------------------------------------------------- properties
    @property
    def r(self) -> int:
        """State dimension r."""
        return int(self.A.shape[0])

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A."""
        return np.linalg.eigvals(self.A)

    @property
    def spectral_radius(self) -> float:
        """max ``|eig(A)|``."""
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def is_schur(self) -> bool:
        """True when every eigenvalue of A has modulus below ``1 - SCHUR_MARGIN``."""
        return self.spectral_radius < 1.0 - SCHUR_MARGIN

    def canonical(self) -> CanonicalForm:
        """The controllable canonical form (99) and the transformation into it.

        See :class:`CanonicalForm`; ``P`` is the identity exactly when (A, B) is already
        in canonical form.
        """
        return self._canon  # type: ignore[attr-defined]

    # ----------------------------------------------------------------- serialization
    def to_dict(self) -> dict:
        """JSON-ready description ``{"A": [[...]], "B": [...], "T": ...}``."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "T": self.T}

    @classmethod
    def from_dict(cls, d: dict) -> LinearPlant:
        """Inverse of :meth:`to_dict`."""
        missing = [k for k in ("A", "B") if k not in d]
        if missing:
            raise PlantError(f"missing key(s) {missing}", field="plant")
        return cls(d["A"], d["B"], T=d.get("T", 1.0))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LinearPlant):
            return NotImplemented
        return (
            np.array_equal(self.A, other.A)
            and np.array_equal(self.B, other.B)
            and self.T == other.T
        )

    def __hash__(self) -> int:
        return hash((self.A.tobytes(), self.B.tobytes(), self.T))

    def __repr__(self) -> str:
        if self.r <= 4:
            body = f"A={_fmt_matrix(self.A)}, B={_fmt(self.B, 4)}"
        else:
            body = f"a={_fmt(self.canonical().a, 4)}"
        return f"LinearPlant(r={self.r}, T={self.T:g}, {body}, rho(A)={self.spectral_radius:.4g})"


def _fmt_matrix(M: np.ndarray) -> str:
    return "[" + ", ".join(_fmt(row, 4) for row in M) + "]"


def warn_if_trivial(plant: LinearPlant, *, stacklevel: int = 2) -> bool:
    """Warn (:class:`~zihdesign._core.warnings.ZihWarning`) when A is Schur stable.

    Section IV of the paper considers only A with an eigenvalue on or outside the unit
    circle: otherwise ``u = 0`` already gives state consensus, whatever the network and
    the DoS attacks do.

    Returns
    -------
    bool
        ``plant.is_schur``.
    """
    if plant.is_schur:
        warn(f"A is Schur stable (spectral radius {plant.spectral_radius:.4g} < 1): "
             "consensus is trivial with u = 0 (Section IV of the paper)")
        return True
    return False


# ============================================================================ h and (127)


def h_values(k: Any, x_canonical: Any) -> np.ndarray:
    """``h = k_1 x_1 + … + k_{r-1} x_{r-1} + x_r`` on the last axis, (16) with k_r = 1.

    Parameters
    ----------
    k : (r-1,) array_like
    x_canonical : (..., r) array_like
        States in canonical coordinates.

    Returns
    -------
    (...) array
    """
    kk = _as_k(k)
    x = np.asarray(x_canonical, dtype=np.float64)
    if x.ndim == 0 or x.shape[-1] != kk.size + 1:
        raise PlantError(
            f"states must be on the last axis with length r = len(k) + 1 = {kk.size + 1}, "
            f"got shape {x.shape}",
            field="x",
        )
    return x[..., :-1] @ kk + x[..., -1]


def _consensus_direction(k: np.ndarray) -> np.ndarray:
    """The vector multiplying h* in (127).

    ``Gamma Lambda^dag Gamma^-1 = (I - A~)^-1`` because A~ = Gamma^-1 Lambda Gamma, so the
    first r-1 entries are ``(I - A~)^-1 B~`` (a linear solve, no eigendecomposition) and
    the last is ``1 + A~_{r-1} (I - A~)^-1 B~`` with ``A~_{r-1} = -k``.
    """
    n = k.size
    A_t = _companion(k)
    B_t = np.zeros(n)
    B_t[-1] = 1.0
    v = np.linalg.solve(np.eye(n) - A_t, B_t)
    return np.concatenate([v, [1.0 - k @ v]])


def predicted_consensus_state(canonical: CanonicalForm, k: Any, x0_canonical: Any) -> np.ndarray:
    """Final consensus state (127) in canonical coordinates.

    ``lim x_i = [(I - A~)^-1 B~ ; 1 + A~_{r-1} (I - A~)^-1 B~] h*`` with
    ``h* = (1/N) sum_m h_m(0)``: the protocol (101) preserves the average of h because
    ``1^T L = 0`` in (107), and holds it under DoS (110).

    Parameters
    ----------
    canonical : CanonicalForm
        Fixes r (the limit itself does not depend on a).
    k : (r-1,) array_like
        Must satisfy the Section IV requirements (see
        :func:`zihdesign.gains.validate_discrete_k`).
    x0_canonical : (..., N, r) array_like
        Initial states of the N agents in canonical coordinates; leading axes are batches.

    Returns
    -------
    (..., r) array
    """
    kk = _as_k(k)
    if kk.size != canonical.r - 1:
        raise GainError(
            f"k must have r - 1 = {canonical.r - 1} entries, got {kk.size}", field="design.k"
        )
    validate_discrete_k(kk)
    x0 = np.asarray(x0_canonical, dtype=np.float64)
    if x0.ndim < 2 or x0.shape[-1] != canonical.r:
        raise PlantError(
            f"initial states must have shape (..., N, r) with r = {canonical.r}, got {x0.shape}",
            field="x0",
        )
    h_star = h_values(kk, x0).mean(axis=-1)
    return h_star[..., None] * _consensus_direction(kk)


def predicted_consensus_state_user(
    plant: LinearPlant | CanonicalForm, k: Any, x0_user: Any
) -> np.ndarray:
    """Final consensus state (127) with initial and final states in user coordinates.

    Equal to ``P_inv @ predicted_consensus_state(canonical, k, P x0)``; k is always the
    gain of the canonical coordinates, where h (16) is defined.

    Parameters
    ----------
    plant : LinearPlant or CanonicalForm
    k : (r-1,) array_like
    x0_user : (..., N, r) array_like

    Returns
    -------
    (..., r) array
    """
    canon = plant.canonical() if isinstance(plant, LinearPlant) else plant
    x0 = canon.to_canonical(x0_user)
    return canon.to_user(predicted_consensus_state(canon, k, x0))
