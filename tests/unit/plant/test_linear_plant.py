"""Linear agents (99): validation, canonical form, h (16) and the consensus value (127)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_data import A_AUV, B_AUV, K_AUV_GAINS, X0_AUV

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import GainError, PlantError
from zihdesign.plant import (
    CanonicalForm,
    LinearPlant,
    controllability_matrix,
    h_values,
    predicted_consensus_state,
    predicted_consensus_state_user,
    warn_if_trivial,
)

# The AUV example of Section V-B, (131): already in controllable canonical form.
AUV_A, AUV_B, AUV_K, AUV_X0 = A_AUV, B_AUV, tuple(K_AUV_GAINS), X0_AUV

#: Tolerance on P A P^-1 = A_c and P B = e_r, relative to 1 + ||A_c|| + ||A||, for the
#: well-conditioned transformations generated below (cond(S) <= 16).
TRANSFORM_TOL = 1e-10

# Per-test @settings only: a module-level load_profile would override the suite's profile
# (tests/conftest.py) for every test collected after this module.
_SETTINGS = settings(deadline=None, derandomize=True)


def _well_conditioned(rng: np.random.Generator, r: int) -> np.ndarray:
    """Random S = U diag(s) V^T with singular values in [0.5, 2], so cond(S) <= 4."""
    u, _ = np.linalg.qr(rng.standard_normal((r, r)))
    v, _ = np.linalg.qr(rng.standard_normal((r, r)))
    return u @ np.diag(rng.uniform(0.5, 2.0, r)) @ v.T


def _companion(a: np.ndarray) -> np.ndarray:
    r = a.size
    M = np.diag(np.ones(r - 1), 1)
    M[-1] = -a
    return M


# ============================================================================ (127)


def test_auv_consensus_value_matches_paper():
    """(127), Section V-B: the final consensus value is [133.40, 133.40, 133.40]."""
    plant = LinearPlant(AUV_A, AUV_B)
    canon = plant.canonical()
    x_inf = predicted_consensus_state(canon, AUV_K, AUV_X0)
    np.testing.assert_allclose(x_inf, [133.40, 133.40, 133.40], atol=0.005)
    # By hand: h_i(0) = -0.25 x_i1 + x_i3 = 98.6725, 156.6375, 190.97, 61.7875, -7.8175,
    # so h* = 500.25 / 5 = 100.05; A~ = [[0, 1], [0.25, 0]], (I - A~)^-1 B~ = [4/3, 4/3]
    # and 1 + A~_2 (I - A~)^-1 B~ = 1 + 0.25 * 4/3 = 4/3, hence x = 4/3 * 100.05 = 133.4.
    np.testing.assert_allclose(
        h_values(AUV_K, AUV_X0), [98.6725, 156.6375, 190.97, 61.7875, -7.8175], atol=1e-12
    )
    np.testing.assert_allclose(x_inf, np.full(3, 100.05 * 4 / 3), rtol=1e-14)


def test_auv_consensus_in_user_coordinates():
    rng = np.random.default_rng(7)
    S = _well_conditioned(rng, 3)  # x_c = S x
    S_inv = np.linalg.inv(S)
    plant = LinearPlant(S_inv @ AUV_A @ S, S_inv @ AUV_B)
    x0_user = AUV_X0 @ S_inv.T
    x_inf = predicted_consensus_state_user(plant, AUV_K, x0_user)
    np.testing.assert_allclose(S @ x_inf, np.full(3, 100.05 * 4 / 3), rtol=1e-10)
    np.testing.assert_allclose(plant.canonical().P, S, atol=1e-10)


def test_consensus_batches_and_errors():
    canon = LinearPlant(AUV_A, AUV_B).canonical()
    batch = np.stack([AUV_X0, 2 * AUV_X0])
    out = predicted_consensus_state(canon, AUV_K, batch)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out[1], 2 * out[0])
    with pytest.raises(PlantError, match="x0"):
        predicted_consensus_state(canon, AUV_K, AUV_X0[0])
    with pytest.raises(GainError, match="r - 1 = 2"):
        predicted_consensus_state(canon, (0.1,), AUV_X0)
    with pytest.raises(GainError, match="repeated"):
        predicted_consensus_state(canon, (0.25, -1.0), AUV_X0)  # double pole at 0.5


def test_consensus_direction_matches_eigendecomposition():
    """Gamma Lambda^dag Gamma^-1 B~ of (129), computed literally, equals the linear solve."""
    k = np.array([0.006, -0.11, -0.3])  # poles of A~ real and distinct (checked below)
    A_t = _companion(k)
    lam, V = np.linalg.eig(A_t)  # A~ = V diag(lam) V^-1, i.e. Gamma = V^-1
    assert np.all(np.isreal(lam)) and np.all(np.abs(lam) < 1)
    lam = lam.real
    V = V.real
    top = V @ np.diag(1 / (1 - lam)) @ np.linalg.solve(V, np.eye(3)[:, -1])
    expected = np.concatenate([top, [1 - k @ top]])
    canon = LinearPlant.from_canonical([0.1, 0.2, 0.3, 0.4]).canonical()
    x0 = np.random.default_rng(3).normal(size=(6, 4))
    h_star = h_values(k, x0).mean()
    np.testing.assert_allclose(
        predicted_consensus_state(canon, k, x0), expected * h_star, rtol=1e-12
    )


# ============================================================================ canonical


def test_canonical_input_gives_exact_identity():
    canon = LinearPlant(AUV_A, AUV_B.reshape(3, 1)).canonical()
    assert canon.is_identity
    assert np.array_equal(canon.P, np.eye(3)) and np.array_equal(canon.P_inv, np.eye(3))
    np.testing.assert_array_equal(canon.a, [-0.216, 1.502, -2.286])
    np.testing.assert_array_equal(canon.A_c, AUV_A)
    np.testing.assert_array_equal(canon.B_c, AUV_B)


@_SETTINGS
@given(
    a=st.lists(st.floats(-3, 3, allow_nan=False), min_size=2, max_size=6),
    seed=st.integers(0, 2**32 - 1),
)
def test_canonical_transformation_random(a, seed):
    a = np.array(a)
    r = a.size
    rng = np.random.default_rng(seed)
    S = _well_conditioned(rng, r)
    S_inv = np.linalg.inv(S)
    A_c = _companion(a)
    e_r = np.eye(r)[:, -1]
    A, B = S_inv @ A_c @ S, S_inv @ e_r  # x_c = S x maps (A, B) to (A_c, e_r)
    plant = LinearPlant(A, B)
    canon = plant.canonical()
    scale = 1 + np.linalg.norm(A_c) + np.linalg.norm(A)
    assert np.linalg.norm(canon.P @ A @ canon.P_inv - canon.A_c) <= TRANSFORM_TOL * scale * r
    assert np.linalg.norm(canon.P @ B - e_r) <= TRANSFORM_TOL * r
    # The transformation into (99) is unique, so P recovers S and a recovers a.
    np.testing.assert_allclose(canon.P, S, atol=1e-9 * scale)
    np.testing.assert_allclose(canon.a, a, atol=1e-9 * scale)
    x = rng.normal(size=(2, 5, r))
    np.testing.assert_allclose(canon.to_user(canon.to_canonical(x)), x, atol=1e-12 * scale)
    # (127) is coordinate free: the same canonical initial states give the same limit.
    k = np.poly(np.linspace(-0.4, 0.4, r - 1))[1:][::-1]
    x0_c = rng.normal(size=(4, r))
    ref = predicted_consensus_state(CanonicalForm(a=a, P=np.eye(r), P_inv=np.eye(r)), k, x0_c)
    got = predicted_consensus_state_user(plant, k, x0_c @ S_inv.T)
    np.testing.assert_allclose(S @ got, ref, atol=1e-9 * scale * (1 + np.abs(ref).max()))


def test_canonical_transformation_gaussian_pairs():
    """Generic (A, B): check against the characteristic polynomial, computed independently."""
    rng = np.random.default_rng(2024)
    for r in (2, 3, 4, 5):
        for _ in range(10):
            A = rng.standard_normal((r, r))
            B = rng.standard_normal(r)
            canon = LinearPlant(A, B).canonical()
            cond = np.linalg.cond(canon.P)
            tol = 1e-12 * cond * (1 + np.linalg.norm(A))
            np.testing.assert_allclose(canon.P @ A @ canon.P_inv, canon.A_c, atol=tol)
            np.testing.assert_allclose(canon.P @ B, np.eye(r)[:, -1], atol=tol)
            # det(sI - A) = s^r + a_r s^(r-1) + ... + a_1
            np.testing.assert_allclose(canon.a, np.poly(A)[1:][::-1], atol=1e-8 * cond)


def test_state_axis_checks():
    canon = LinearPlant(AUV_A, AUV_B).canonical()
    with pytest.raises(PlantError, match="last axis"):
        canon.to_canonical(np.zeros((3, 2)))
    with pytest.raises(PlantError, match="last axis"):
        h_values(AUV_K, np.zeros((5, 2)))
    assert h_values(AUV_K, np.zeros((2, 4, 3))).shape == (2, 4)


# ============================================================================ validation


def test_uncontrollable_pair_names_rank():
    A = np.diag([1.0, 2.0, 3.0])
    B = np.array([1.0, 1.0, 0.0])
    with pytest.raises(PlantError, match=r"rank 2 < r = 3") as exc:
        LinearPlant(A, B)
    assert exc.value.field == "plant"
    assert "controllab" in str(exc.value)


def test_rank_ignores_state_units():
    """Scaling one state by 1e-8 (a change of units) keeps a controllable pair controllable."""
    D = np.diag([1.0, 1e-8, 1.0])
    D_inv = np.diag([1.0, 1e8, 1.0])
    plant = LinearPlant(D @ AUV_A @ D_inv, D @ AUV_B)
    np.testing.assert_allclose(plant.canonical().a, [-0.216, 1.502, -2.286], rtol=1e-9)


def test_multi_input_rejected():
    with pytest.raises(PlantError, match="multi-input: the theory is single-input") as exc:
        LinearPlant(AUV_A, np.eye(3)[:, :2])
    assert exc.value.field == "plant.B"


@pytest.mark.parametrize(
    ("A", "B", "match", "where"),
    [
        (np.zeros((2, 3)), [0, 1], "square", "plant.A"),
        (np.zeros(3), [0, 1], "square", "plant.A"),
        (AUV_A, [0, 1], "length r = 3", "plant.B"),
        (AUV_A, [[0, 0, 1]], "length r = 3", "plant.B"),
        (AUV_A, np.zeros((3, 1, 1)), "length r = 3", "plant.B"),
        ([[0.5]], [1.0], "r = 1", "plant.A"),
        ([[0, 1], [np.nan, 0]], [0, 1], "non-finite", "plant.A"),
        ([[0, 1], [1j, 0]], [0, 1], "complex", "plant.A"),
        ([["0", "1"], ["1", "0"]], [0, 1], "real numbers", "plant.A"),
        ([[0, 1], [1]], [0, 1], "real numbers", "plant.A"),
        ([[0, 1], [1, 0]], [0, np.inf], "non-finite", "plant.B"),
    ],
)
def test_malformed_plants(A, B, match, where):
    with pytest.raises(PlantError, match=match) as exc:
        LinearPlant(A, B)
    assert exc.value.field == where
    assert str(exc.value).startswith(where + ": ")


@pytest.mark.parametrize("T", [0, -1.0, float("nan"), float("inf"), "1", True])
def test_bad_sampling_period(T):
    with pytest.raises(PlantError) as exc:
        LinearPlant(AUV_A, AUV_B, T=T)
    assert exc.value.field == "plant.T"


# ============================================================================ Schur, io


def test_schur_stable_warns():
    stable = LinearPlant.from_canonical([0.0, 0.1, -0.2])  # s^3 - 0.2 s^2 + 0.1 s
    assert stable.is_schur
    with pytest.warns(ZihWarning, match=r"consensus is trivial with u = 0 \(Section IV"):
        assert warn_if_trivial(stable) is True


def test_unstable_and_marginal_do_not_warn():
    integrator = LinearPlant([[1.0, 1.0], [0.0, 1.0]], [0.0, 1.0])  # eigenvalues exactly 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_if_trivial(LinearPlant(AUV_A, AUV_B)) is False
        assert warn_if_trivial(integrator) is False
    assert not integrator.is_schur
    assert LinearPlant(AUV_A, AUV_B).spectral_radius > 1


def test_round_trips_and_repr():
    plant = LinearPlant(AUV_A, AUV_B, T=0.5)
    again = LinearPlant.from_dict(json.loads(json.dumps(plant.to_dict())))
    assert again == plant and hash(again) == hash(plant)
    assert again.T == 0.5 and again.B.shape == (3,)
    canon = LinearPlant(np.array([[1.0, 2.0], [3.0, 4.0]]), [1.0, 0.5]).canonical()
    canon2 = CanonicalForm.from_dict(json.loads(json.dumps(canon.to_dict())))
    assert canon2 == canon
    assert "r=3" in repr(plant) and "T=0.5" in repr(plant)
    assert repr(plant.canonical()).startswith("CanonicalForm(r=3")
    with pytest.raises(ValueError, match="read-only"):
        plant.A[0, 0] = 1.0
    with pytest.raises(PlantError, match="missing"):
        LinearPlant.from_dict({"A": AUV_A.tolist()})


def test_controllability_matrix_columns():
    C = controllability_matrix(AUV_A, AUV_B)
    np.testing.assert_allclose(C[:, 2], AUV_A @ AUV_A @ AUV_B)
