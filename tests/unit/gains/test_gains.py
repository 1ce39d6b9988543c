"""Gain selection: Section IV k, Lemma 1 k, ESO gains l (10), (34)."""

from __future__ import annotations

import itertools
import json

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_data import X0_AUV

from zihdesign.errors import GainError
from zihdesign.gains import (
    GainChoice,
    ch_of_box,
    ch_of_states,
    choose_discrete_k,
    choose_eso_gains,
    choose_hurwitz_k,
    default_discrete_poles,
    eso_matrix,
    validate_discrete_k,
    validate_eso_gains,
    validate_hurwitz_k,
)

# Per-test @settings only: a module-level load_profile would override the suite's profile
# (tests/conftest.py) for every test collected after this module.
_SETTINGS = settings(deadline=None, derandomize=True)

# Section V-B initial states (the AUV model (131) is already canonical).
AUV_X0 = X0_AUV
# max_i |h_i(0)| with the paper's k = (-0.25, 0), by hand: agent 3 gives
# -0.25 * 26.76 + 197.66 = 190.97 (above the paper's C_h = 150, see NOTES.md).
AUV_CH_PAPER = 190.97
# Optimum over poles in [-0.5, 0.5] with separation >= 0.1, by hand: on the face p2 = 0.5,
# h_m = p1 (0.5 x_m1 - x_m2) + (x_m3 - 0.5 x_m2); agents 2 and 3 give 164.65 + 16.025 p1
# and 159.955 - 62.03 p1, equal at p1 = -4.695 / 78.055 = -0.060150, value 163.6861
# (the grid search below confirms no better point off that face).
AUV_CH_OPT = 164.65 + 16.025 * (-4.695 / 78.055)
AUV_P1_OPT = -4.695 / 78.055


# ============================================================================ defaults


def test_defaults_reproduce_paper():
    choice = choose_discrete_k(3)
    # Section V-B, poles +-0.5; control.place is exact up to rounding
    assert choice.k == pytest.approx((-0.25, 0.0), abs=1e-15)
    assert choice.poles == (-0.5, 0.5)
    assert choice.method == "place"
    assert choose_hurwitz_k(3).k == (4.0, 4.0)  # Section V-A
    np.testing.assert_array_equal(choose_eso_gains(3), [4.0, 6.0, 4.0, 1.0])  # Section V-A


def test_default_discrete_poles():
    np.testing.assert_array_equal(default_discrete_poles(2), [0.0])
    np.testing.assert_array_equal(default_discrete_poles(3), [-0.5, 0.5])
    np.testing.assert_allclose(default_discrete_poles(5), [-0.5, -1 / 6, 1 / 6, 0.5])
    assert choose_discrete_k(2).k == (0.0,)
    for r in range(2, 9):
        eig = validate_discrete_k(choose_discrete_k(r).k)
        np.testing.assert_allclose(eig, default_discrete_poles(r), atol=1e-10)


def test_hurwitz_default_binomial():
    # (s + 2)^4 = s^4 + 8 s^3 + 24 s^2 + 32 s + 16, so k = (16, 32, 24, 8)
    assert choose_hurwitz_k(5).k == (16.0, 32.0, 24.0, 8.0)
    assert choose_hurwitz_k(5).poles == (-2.0,) * 4


def test_eso_bandwidth_and_poles():
    # (s + 2)^4 = s^4 + 8 s^3 + 24 s^2 + 32 s + 16
    np.testing.assert_array_equal(choose_eso_gains(3, bandwidth=2.0), [8, 24, 32, 16])
    # (s + 1)(s + 2)(s + 3) = s^3 + 6 s^2 + 11 s + 6
    np.testing.assert_allclose(choose_eso_gains(2, poles=[-1, -2, -3]), [6, 11, 6])
    eig = validate_eso_gains(choose_eso_gains(2, poles=[-1, -2, -3]))
    np.testing.assert_allclose(eig, [-3, -2, -1], atol=1e-12)
    with pytest.raises(GainError, match="bandwidth"):
        choose_eso_gains(3, bandwidth=0.0)
    with pytest.raises(GainError, match="open left half-plane"):
        choose_eso_gains(2, poles=[-1, -2, 3])


def test_eso_matrix_structure():
    E = eso_matrix([4, 6, 4, 1])
    expected = np.array([[-4, 1, 0, 0], [-6, 0, 1, 0], [-4, 0, 0, 1], [-1, 0, 0, 0]], float)
    np.testing.assert_array_equal(E, expected)
    np.testing.assert_allclose(np.poly(E), [1, 4, 6, 4, 1], atol=1e-12)


# ============================================================================ validation


def test_discrete_complex_rejected():
    # s^2 + 0.5: eigenvalues +-0.707i, inside the circle but complex
    with pytest.raises(GainError, match="complex eigenvalues") as exc:
        validate_discrete_k((0.5, 0.0))
    msg = str(exc.value)
    assert msg.startswith("design.k: ") and "0.707107j" in msg
    assert "not inside" not in msg and "repeated" not in msg


def test_discrete_repeated_rejected():
    # (s - 0.5)^2 = s^2 - s + 0.25
    with pytest.raises(GainError, match=r"repeated eigenvalues .*separation tolerance 1e-06"):
        validate_discrete_k((0.25, -1.0))
    # Poles 1e-4 apart are distinct by default but repeated under a coarser tolerance.
    k = np.poly([0.3, 0.3001])[1:][::-1]
    validate_discrete_k(k)
    with pytest.raises(GainError, match="repeated"):
        validate_discrete_k(k, separation=1e-3, field="spec.k")


def test_discrete_outside_unit_circle_rejected():
    # (s - 0.5)(s - 1.5) = s^2 - 2 s + 0.75
    with pytest.raises(GainError, match=r"not inside the unit circle \[1\.5\]") as exc:
        validate_discrete_k((0.75, -2.0))
    assert "[0.5, 1.5]" in str(exc.value)
    # exactly on the circle: (s - 1)(s + 0.5) = s^2 - 0.5 s - 0.5
    with pytest.raises(GainError, match="not inside"):
        validate_discrete_k((-0.5, -0.5))


@pytest.mark.parametrize("bad", [[], [[1, 2]], [np.nan], ["a"], [1j]])
def test_malformed_k(bad):
    with pytest.raises(GainError):
        validate_discrete_k(bad)


def test_hurwitz_validation():
    roots = validate_hurwitz_k((4, 4))
    np.testing.assert_allclose(roots, [-2, -2], atol=1e-7)
    with pytest.raises(GainError, match=r"s\^2 \+ 0 s \+ 1 has roots \[") as exc:
        validate_hurwitz_k((1.0, 0.0))  # s^2 + 1: on the imaginary axis
    assert "Hurwitz" in str(exc.value)
    with pytest.raises(GainError, match=r"\[1\]"):
        validate_hurwitz_k((-1.0,))  # s - 1
    with pytest.raises(GainError, match="Hurwitz"):
        validate_hurwitz_k((-2.0, 1.0))  # s^2 + s - 2 = (s + 2)(s - 1)


def test_hurwitz_complex_poles_and_acker():
    # (s + 1 - j)(s + 1 + j) = s^2 + 2 s + 2
    choice = choose_hurwitz_k(3, poles=[-1 + 1j, -1 - 1j])
    np.testing.assert_allclose(choice.k, [2.0, 2.0])
    with pytest.raises(GainError, match="conjugation"):
        choose_hurwitz_k(3, poles=[-1 + 1j, -2])
    with pytest.raises(GainError, match="Hurwitz"):
        choose_hurwitz_k(3, poles=[-1, 0.5])
    # Ackermann via python-control directly on the shift pair, as an independent check.
    A0 = np.diag(np.ones(3), 1)
    B0 = np.eye(4)[:, [3]]
    p = [-1.0, -1.0, -3.0, -3.0]
    np.testing.assert_allclose(
        choose_hurwitz_k(5, poles=p).k, np.ravel(control.acker(A0, B0, p)), rtol=1e-12
    )


def test_eso_validation():
    eig = validate_eso_gains([4, 6, 4, 1])
    np.testing.assert_allclose(eig, -np.ones(4), atol=1e-3)  # quadruple root, eps^(1/4)
    with pytest.raises(GainError, match=r"E in \(34\) has eigenvalues") as exc:
        validate_eso_gains([1, -1, 1, 1])
    assert exc.value.field == "design.l"
    with pytest.raises(GainError, match="r \\+ 1 >= 2"):
        validate_eso_gains([1.0])


# ============================================================================ place


@_SETTINGS
@given(
    poles=st.lists(
        st.floats(-0.95, 0.95, allow_nan=False), min_size=1, max_size=6, unique=True
    ).filter(lambda p: len(p) == 1 or np.min(np.diff(np.sort(p))) > 1e-2)
)
def test_place_random_poles(poles):
    r = len(poles) + 1
    choice = choose_discrete_k(r, poles=poles)
    eig = validate_discrete_k(choice.k)
    np.testing.assert_allclose(eig, np.sort(poles), atol=1e-9)
    np.testing.assert_allclose(choice.k, np.poly(poles)[1:][::-1], atol=1e-12)


def test_place_rejects_bad_poles():
    with pytest.raises(GainError, match="exactly 2 poles"):
        choose_discrete_k(3, poles=[0.1])
    with pytest.raises(GainError, match="must be real"):
        choose_discrete_k(3, poles=[0.1 + 0.1j, 0.1 - 0.1j])
    with pytest.raises(GainError, match="repeated"):
        choose_discrete_k(3, poles=[0.2, 0.2])
    with pytest.raises(GainError, match="unit circle"):
        choose_discrete_k(3, poles=[0.2, -1.0])
    with pytest.raises(GainError, match="method"):
        choose_discrete_k(3, method="lqr")
    with pytest.raises(GainError, match="r must be"):
        choose_discrete_k(1)


# ============================================================================ criteria


def test_ch_of_states_auv():
    assert ch_of_states((-0.25, 0.0), AUV_X0) == pytest.approx(AUV_CH_PAPER, abs=1e-12)
    assert choose_discrete_k(3, x0=AUV_X0).criterion_value == pytest.approx(AUV_CH_PAPER)


def test_ch_of_box_exact_not_naive():
    # h = -0.25 x1 + x3 on [0, 200]^3 ranges over [-50, 200], so sup |h| = 200; the naive
    # sum_j max(|k_j lo_j|, |k_j hi_j|) = 50 + 0 + 200 = 250 overestimates it.
    assert ch_of_box((-0.25, 0.0), [0, 0, 0], [200, 200, 200]) == 200.0
    assert ch_of_box((-0.25, 0.0), [-200] * 3, [200] * 3) == 250.0


@_SETTINGS
@given(
    k=st.lists(st.floats(-3, 3, allow_nan=False), min_size=1, max_size=4),
    data=st.data(),
)
def test_ch_of_box_equals_vertex_enumeration(k, data):
    r = len(k) + 1
    lo = np.array(data.draw(st.lists(st.floats(-10, 10), min_size=r, max_size=r)))
    width = np.array(data.draw(st.lists(st.floats(0, 10), min_size=r, max_size=r)))
    hi = lo + width
    kr = np.append(k, 1.0)
    # |h| is convex, so its sup over the box is attained at a vertex.
    brute = max(abs(kr @ np.where(v, hi, lo)) for v in itertools.product([0, 1], repeat=r))
    assert ch_of_box(k, lo, hi) == pytest.approx(brute, rel=1e-12, abs=1e-12)


# ============================================================================ optimize


def test_optimize_auv_beats_paper_choice():
    choice = choose_discrete_k(3, method="optimize", x0=AUV_X0)
    eig = validate_discrete_k(choice.k)
    assert np.all(np.abs(eig) <= 0.5 + 1e-7) and eig[1] - eig[0] >= 0.1 - 1e-7
    assert choice.criterion_value <= AUV_CH_PAPER
    assert choice.criterion_value == pytest.approx(ch_of_states(choice.k, AUV_X0), rel=1e-12)
    assert choice.criterion_value == pytest.approx(AUV_CH_OPT, abs=1e-4)
    np.testing.assert_allclose(choice.poles, [AUV_P1_OPT, 0.5], atol=1e-5)
    assert "C_h" in choice.criterion


def test_optimize_auv_against_grid_search():
    """Independent brute force over the feasible poles (grid step 0.0025)."""
    g = np.linspace(-0.5, 0.5, 401)
    p1, p2 = np.meshgrid(g, g, indexing="ij")
    k1, k2 = p1 * p2, -(p1 + p2)
    h = k1[..., None] * AUV_X0[:, 0] + k2[..., None] * AUV_X0[:, 1] + AUV_X0[:, 2]
    ch = np.abs(h).max(axis=-1)
    ch[p2 - p1 < 0.1] = np.inf
    choice = choose_discrete_k(3, method="optimize", x0=AUV_X0)
    assert choice.criterion_value <= ch.min() + 1e-9
    assert ch.min() - choice.criterion_value < 0.1  # the grid is close to the optimum


def test_optimize_box_and_higher_order():
    box = ([0.0] * 3, [200.0] * 3)
    choice = choose_discrete_k(3, method="optimize", box=box)
    validate_discrete_k(choice.k)
    # h(0, 0, 200) = 200 whatever k is, so 200 is a lower bound, and the paper's k attains it.
    assert choice.criterion_value == pytest.approx(200.0, abs=1e-6)
    rng = np.random.default_rng(11)
    x0 = rng.uniform(-5, 5, size=(7, 5))
    default = choose_discrete_k(5, x0=x0)
    opt = choose_discrete_k(5, method="optimize", x0=x0, p_max=0.8, s_min=0.05, seed=3)
    eig = validate_discrete_k(opt.k)
    assert np.min(np.diff(eig)) >= 0.05 - 1e-7 and np.max(np.abs(eig)) <= 0.8 + 1e-7
    assert opt.criterion_value <= default.criterion_value
    r2 = choose_discrete_k(2, method="optimize", x0=[[1.0, 2.0], [3.0, -1.0]])
    validate_discrete_k(r2.k)
    # h = k1 x1 + x2 with |p| = |k1| <= 0.5: max(|k1 + 2|, |3 k1 - 1|) is minimal where
    # k1 + 2 = -(3 k1 - 1), i.e. k1 = -0.25, value 1.75.
    assert r2.criterion_value == pytest.approx(1.75, abs=1e-6)


def test_optimize_argument_errors():
    with pytest.raises(GainError, match="needs x0"):
        choose_discrete_k(3, method="optimize")
    with pytest.raises(GainError, match="not both"):
        choose_discrete_k(3, method="optimize", x0=AUV_X0, box=([0] * 3, [1] * 3))
    with pytest.raises(GainError, match="do not fit"):
        choose_discrete_k(5, method="optimize", x0=np.ones((2, 5)), p_max=0.1, s_min=0.1)
    with pytest.raises(GainError, match="p_max"):
        choose_discrete_k(3, method="optimize", x0=AUV_X0, p_max=1.0)
    with pytest.raises(GainError, match="shape"):
        choose_discrete_k(3, method="optimize", x0=np.ones((2, 4)))
    with pytest.raises(GainError, match="lo"):
        choose_discrete_k(3, method="optimize", box=([1, 0, 0], [0, 1, 1]))


# ============================================================================ result


def test_gain_choice_round_trip():
    for choice in (
        choose_discrete_k(3, x0=AUV_X0),
        choose_hurwitz_k(3, poles=[-1 + 1j, -1 - 1j]),
    ):
        again = GainChoice.from_dict(json.loads(json.dumps(choice.to_dict())))
        assert again == choice
    text = repr(choose_discrete_k(3, x0=AUV_X0))
    assert text == "GainChoice(k=[-0.25, 0], poles=[-0.5, 0.5], method='place', criterion=190.97)"
