"""Tests of zihdesign.dos: patterns, attack models, the De Persis–Tesi checker, spec tables."""

from __future__ import annotations

import json
import math
import time
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zihdesign._core.warnings import ZihWarning
from zihdesign.dos import (
    MODEL_KEYS,
    MODELS,
    PAPER_SCENARIOS,
    PAPER_VB_FAILED,
    Bernoulli,
    BoundedLosses,
    DosModel,
    DosPattern,
    FailedInstants,
    GilbertElliott,
    NoDos,
    Periodic,
    PersisTesi,
    PersisTesiFigures,
    SustainedAttack,
    batch_summary,
    make_dos_model,
    persis_tesi_figures,
    persis_tesi_omega,
    shade_attacks,
)
from zihdesign.errors import DosError

# Deterministic example generation and no .hypothesis/ database in the shared checkout.
HYP = settings(max_examples=40, deadline=None, derandomize=True, database=None)

T_PAPER = 0.05  # the paper's sampling period in Section V-A

# One table per model (and per notable option), used by the cross-model tests.
TABLES = [
    {"model": "none"},
    {"model": "instants", "fail": [3, 1, 7]},
    {"model": "sustained", "attack": [0, 9], "free": [0, 1]},
    {"model": "sustained", "attack": [0.5, 2], "free": [0, 0.3], "start": "attack"},
    {"model": "sustained", "attack": [0, 2], "free": [0, 0.1], "free_covers_attempt": False},
    {"model": "bounded", "max_consecutive": 4, "mode": "random", "p": 0.7},
    {"model": "bounded", "max_consecutive": 3, "mode": "worst"},
    {"model": "persis-tesi", "eta": 2, "tau_D": 0.3, "kappa": 0.5, "T_D": 2, "mode": "greedy"},
    {"model": "persis-tesi", "eta": 2, "tau_D": 0.3, "kappa": 0.5, "T_D": 2, "mode": "random"},
    {"model": "bernoulli", "p": 1.0},
    {"model": "gilbert-elliott", "p_gb": 0.1, "p_bg": 0.3, "start": "bad"},
    {
        "model": "gilbert-elliott",
        "p_gb": 0.1,
        "p_bg": 0.3,
        "loss_good": 0.1,
        "loss_bad": 0.8,
        "start": "stationary",
    },
    {"model": "periodic", "period": 1.0, "duration": 0.5},
]


def _ids(tables):
    return [f"{t['model']}-{i}" for i, t in enumerate(tables)]


# =========================================================================== DosPattern
def _hand_pattern() -> DosPattern:
    #        k: 0  1  2  3  4  5  6  7  8  9
    ok = np.array([1, 0, 0, 1, 0, 1, 1, 0, 0, 0], dtype=bool)
    return DosPattern(ok, 0.5, "custom", {"note": "hand"})


def test_pattern_figures_hand_computed():
    p = _hand_pattern()
    assert p.n_attempts == len(p) == 10
    assert p.failed_fraction == pytest.approx(0.6)
    assert p.successful_transmissions == 4
    # The trailing run 7..9 is still open; it counts (conservative for A4).
    assert p.max_consecutive_losses == 3
    assert p.max_interval == pytest.approx(2.0)
    assert p.n_attacks == 3
    assert p.failed_attempts().tolist() == [1, 2, 4, 7, 8, 9]
    assert p.successful_attempts().tolist() == [0, 3, 5, 6]
    assert p.failure_runs() == [(1, 2), (4, 1), (7, 3)]
    assert p.attack_intervals() == [(0.5, 1.5), (2.0, 2.5), (3.5, 5.0)]
    assert p.attempt_times()[-1] == pytest.approx(4.5)
    s = p.summary()
    assert {
        k: s[k]
        for k in (
            "failed_fraction",
            "max_consecutive_losses",
            "successful_transmissions",
            "n_attempts",
        )
    } == {
        "failed_fraction": pytest.approx(0.6),
        "max_consecutive_losses": 3,
        "successful_transmissions": 4,
        "n_attempts": 10,
    }
    json.dumps(s)


def test_pattern_without_failures_and_single_attempt():
    p = DosPattern(np.ones(1, dtype=bool), 0.1)
    assert p.failed_fraction == 0.0
    assert p.max_consecutive_losses == 0
    assert p.attack_intervals() == []
    assert p.summary()["n_attacks"] == 0


def test_pattern_is_immutable_and_copies_input():
    ok = np.array([True, False, True])
    p = DosPattern(ok, 1.0)
    ok[1] = True
    assert not p.success[1]
    with pytest.raises(ValueError):
        p.success[1] = True
    with pytest.raises(AttributeError):
        p.T = 2.0  # type: ignore[misc]


def test_pattern_accepts_0_1_integers():
    p = DosPattern(np.array([1, 0, 1]), 1.0)
    assert p.success.dtype == np.bool_
    assert p.failed_attempts().tolist() == [1]


@pytest.mark.parametrize(
    ("success", "T", "match"),
    [
        ([False, True], 1.0, "attempt 0 must succeed"),
        ([[True, False]], 1.0, "1-D"),
        ([], 1.0, "at least one attempt"),
        ([1, 2], 1.0, "booleans"),
        ([True, False], 0.0, "sampling period must be > 0"),
        ([True, False], float("nan"), "finite"),
        ([True, False], "0.1", "sampling period"),
    ],
)
def test_pattern_rejects_bad_input(success, T, match):
    with pytest.raises(DosError, match=match):
        DosPattern(np.asarray(success), T)


def test_pattern_from_failed():
    p = DosPattern.from_failed([2, 5], 8, T=0.1, model="instants", params={"fail": [2, 5]})
    assert p.failed_attempts().tolist() == [2, 5]
    assert DosPattern.from_failed([], 3, T=0.1).failed_fraction == 0
    with pytest.raises(DosError, match=r"0\.\.7"):
        DosPattern.from_failed([8], 8, T=0.1)
    with pytest.raises(DosError, match="attempt 0 must succeed"):
        DosPattern.from_failed([0], 8, T=0.1)
    with pytest.raises(DosError, match="integers"):
        DosPattern.from_failed([1.5], 8, T=0.1)


def test_pattern_json_round_trip():
    p = _hand_pattern()
    d = json.loads(json.dumps(p.to_dict()))
    assert d["failed_runs"] == [[1, 2], [4, 1], [7, 3]]
    q = DosPattern.from_dict(d)
    assert q == p
    assert hash(q) == hash(p)
    assert q != DosPattern(p.success, 0.25, p.model, p.params)


@given(bits=st.lists(st.booleans(), min_size=0, max_size=60), seed=st.integers(0, 2**32 - 1))
@HYP
def test_pattern_round_trip_any(bits, seed):
    ok = np.array([True, *bits])
    p = DosPattern(ok, 0.05, "bernoulli", {"p": 0.5, "seed": seed})
    assert DosPattern.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    # Figures agree with a direct Python computation.
    longest = cur = 0
    for v in ok:
        cur = 0 if v else cur + 1
        longest = max(longest, cur)
    assert p.max_consecutive_losses == longest
    assert p.failed_fraction == pytest.approx((~ok).sum() / ok.size)
    assert batch_summary(ok[None, :])["max_consecutive_losses"][0] == longest


@pytest.mark.parametrize(
    ("d", "match"),
    [
        ({"T": 1, "n_attempts": 4}, "missing key"),
        ({"T": 1, "n_attempts": 4, "failed_runs": [], "colour": 1}, "unknown key 'colour'"),
        ({"T": 1, "n_attempts": 4, "failed_runs": [[3, 2]]}, "goes past"),
        ({"T": 1, "n_attempts": 4, "failed_runs": [[0, 1]]}, ">= 1"),
        ({"T": 1, "n_attempts": 4, "failed_runs": [[1]]}, "start, length"),
        ({"T": 1, "n_attempts": 0, "failed_runs": []}, ">= 1"),
    ],
)
def test_pattern_from_dict_rejects(d, match):
    with pytest.raises(DosError, match=match):
        DosPattern.from_dict(d)


def test_pattern_repr_is_readable():
    r = repr(_hand_pattern())
    assert r.startswith("DosPattern('custom'") and "failed=60.0%" in r
    assert "max_consecutive_losses=3" in r


def test_batch_summary_matches_patterns():
    batch = BoundedLosses(3, p=0.6).sample_batch(7, 300, T=0.1, rng=11)
    s = batch_summary(batch)
    for i, row in enumerate(batch):
        p = DosPattern(row, 0.1)
        assert s["max_consecutive_losses"][i] == p.max_consecutive_losses
        assert s["failed_fraction"][i] == pytest.approx(p.failed_fraction)
        assert s["successful_transmissions"][i] == p.successful_transmissions
    with pytest.raises(DosError, match="attempt 0"):
        batch_summary(np.zeros((2, 3), dtype=bool))
    with pytest.raises(DosError, match="2-D boolean"):
        batch_summary(np.ones(3, dtype=bool))


# =========================================================================== shading
def test_shade_attacks_draws_one_band_per_run():
    from matplotlib.figure import Figure

    p = _hand_pattern()
    ax = Figure().subplots()
    coll = shade_attacks(ax, p)
    paths = coll.get_paths()
    assert len(paths) == 3
    xs = sorted((float(pa.vertices[:, 0].min()), float(pa.vertices[:, 0].max())) for pa in paths)
    assert xs == [(0.5, 1.5), (2.0, 2.5), (3.5, 5.0)]
    assert ax.get_xlim() == (0.0, 5.0)
    ax2 = Figure().subplots()
    ax2.plot([0, 20], [1, 2])
    coll2 = shade_attacks(ax2, p, time="attempts", facecolor="red", label=None)
    xs2 = sorted(float(pa.vertices[:, 0].min()) for pa in coll2.get_paths())
    assert xs2 == [1.0, 4.0, 7.0]
    assert ax2.get_xlim()[1] >= 20  # an axes that already has data keeps its limits
    with pytest.raises(DosError, match="'seconds' or 'attempts'"):
        shade_attacks(ax, p, time="hours")
    assert len(shade_attacks(ax, NoDos().sample(5, T=1.0)).get_paths()) == 0


# =========================================================================== all models
@pytest.mark.parametrize("table", TABLES, ids=_ids(TABLES))
def test_every_model_keeps_attempt_0_and_batch_shape(table):
    model = make_dos_model(table)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        batch = model.sample_batch(6, 250, T=0.1, rng=123)
    assert batch.shape == (6, 250)
    assert batch.dtype == np.bool_
    assert batch[:, 0].all()
    # Reproducible from the same seed; an int seed equals a Generator built from it.
    np.testing.assert_array_equal(batch, model.sample_batch(6, 250, T=0.1, rng=123))
    np.testing.assert_array_equal(
        batch, model.sample_batch(6, 250, T=0.1, rng=np.random.default_rng(123))
    )
    # sample() is the first row of a one-run batch, with the model's name and params.
    p = model.sample(250, T=0.1, rng=5)
    np.testing.assert_array_equal(p.success, model.sample_batch(1, 250, T=0.1, rng=5)[0])
    assert p.model == model.name and p.params == model.params()
    # The model's Omega, when it has one, holds.
    omega = model.omega(0.1)
    if omega is not None:
        assert batch_summary(batch)["max_consecutive_losses"].max() <= omega


@pytest.mark.parametrize(
    "table",
    [
        t
        for t in TABLES
        if t["model"] not in ("none", "instants", "periodic")
        and t.get("mode") not in ("worst", "greedy")
        and t.get("p") != 1.0
    ],
    ids=lambda t: t["model"],
)
def test_random_models_differ_between_seeds_and_need_rng(table):
    model = make_dos_model(table)
    a = model.sample_batch(4, 400, T=0.1, rng=1)
    b = model.sample_batch(4, 400, T=0.1, rng=2)
    assert not np.array_equal(a, b)
    with pytest.raises(DosError, match="needs rng"):
        model.sample(10, T=0.1)


def test_sampling_arguments_are_checked():
    m = Bernoulli(0.2)
    with pytest.raises(DosError, match="runs"):
        m.sample_batch(0, 10, T=0.1, rng=0)
    with pytest.raises(DosError, match="n_attempts"):
        m.sample_batch(2, 0, T=0.1, rng=0)
    with pytest.raises(DosError, match="n_attempts"):
        m.sample(2.5, T=0.1, rng=0)
    with pytest.raises(DosError, match="T"):
        m.sample(10, T=-1, rng=0)
    with pytest.raises(DosError, match="int seed"):
        m.sample(10, T=0.1, rng=-3)
    with pytest.raises(DosError, match="int seed"):
        m.sample(10, T=0.1, rng="seed")
    assert NoDos().sample(10, T=0.1).failed_fraction == 0  # deterministic: no rng needed


def test_batches_are_fast():
    # 1000 runs x 4000 attempts must be well under 0.5 s; best of 3 so that a busy shared
    # machine does not make the test flaky.
    models = [
        SustainedAttack((0, 9), (0, 1)),
        BoundedLosses(5, p=0.5),
        Bernoulli(0.3),
        GilbertElliott(0.05, 0.2),
        PersisTesi(2, 0.5, 1.0, 3, mode="random"),
    ]
    for model in models:
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            model.sample_batch(1000, 4000, T=T_PAPER, rng=0)
            best = min(best, time.perf_counter() - t0)
        assert best < 0.5, (model, best)


# =========================================================================== instants
def test_failed_instants_paper_list():
    m = FailedInstants(PAPER_VB_FAILED)
    p = m.sample(200, T=0.1)
    assert p.failed_attempts().tolist() == list(PAPER_VB_FAILED)
    assert p.failed_fraction == pytest.approx(0.05)  # the paper's "~5 %"
    assert p.max_consecutive_losses == 1 == m.omega(0.1)
    assert FailedInstants((7, 2, 3)).fail == (2, 3, 7)
    assert FailedInstants((7, 2, 3)).omega(1.0) == 2
    assert FailedInstants(()).sample(3, T=1).failed_fraction == 0


@pytest.mark.parametrize(
    ("fail", "match"),
    [
        ((0, 3), "attempt 0 is always successful"),
        ((3, -1), "k >= 1"),
        ((2, 5, 2), "listed twice"),
        ((1.5,), "integer"),
        ((True,), "integer"),
        ("10", "list of attempt indices"),
    ],
)
def test_failed_instants_rejects(fail, match):
    with pytest.raises(DosError, match=match) as info:
        FailedInstants(fail)
    assert info.value.field.startswith("dos.fail")


def test_failed_instants_beyond_horizon_is_an_error():
    with pytest.raises(DosError, match="n_attempts >= 186") as info:
        FailedInstants(PAPER_VB_FAILED).sample(185, T=0.1)
    assert info.value.field == "dos.fail"


# =========================================================================== sustained
def _sustained_reference(model: SustainedAttack, n: int, T: float, seed: int) -> np.ndarray:
    """Attempt-by-attempt rendering of the sustained model from the same random draws."""
    rng = np.random.default_rng(seed)
    a_lo, a_hi = (x / T for x in model.attack)
    f_lo, f_hi = (x / T for x in model.free)
    intervals, t = [], 0.0
    if model.start == "attack":
        d = rng.uniform(a_lo, a_hi, 1)[0]
        intervals.append((0.0, d))
        t = d
    while t < n:
        b = t + rng.uniform(f_lo, f_hi, 1)[0]
        if model.free_covers_attempt and not any(t <= k < b for k in range(int(t), int(b) + 2)):
            b = math.ceil(t) + 1.0
        d = rng.uniform(a_lo, a_hi, 1)[0]
        intervals.append((b, b + d))
        t = b + d
    return np.array([k == 0 or not any(s <= k < e for s, e in intervals) for k in range(n)])


@pytest.mark.parametrize(
    "model",
    [
        SustainedAttack((0, 9), (0, 1)),
        SustainedAttack((0.2, 1), (0, 0.2), start="attack"),
        SustainedAttack((0, 1), (0, 0.08), free_covers_attempt=False),
    ],
    ids=["paper-90", "start-attack", "no-cover"],
)
def test_sustained_matches_reference(model):
    for seed in (0, 1, 2):
        got = model.sample(600, T=T_PAPER, rng=seed).success
        np.testing.assert_array_equal(got, _sustained_reference(model, 600, T_PAPER, seed))


def test_sustained_95_percent():
    # attack U[0, 95] s, free U[0, 5] s: by renewal-reward the attacked fraction is
    # 47.5 / (47.5 + 2.5) = 0.95. 50 runs x 5000 s give ~5000 attack/free cycles; the
    # per-cycle spread (sd ~ 0.039) makes the standard error ~ 0.0006, and the finite
    # horizon and the attempt grid bias the estimate by < 0.002, so +-0.005 is a safe
    # tolerance (over 8 sd) that still tells 95 % from 94.5 %.
    model = make_dos_model(PAPER_SCENARIOS["V-A-95"])
    assert model.attacked_fraction() == pytest.approx(0.95)
    batch = model.sample_batch(50, 100_000, T=T_PAPER, rng=2024)
    assert abs((~batch).mean() - 0.95) < 0.005


def test_sustained_90_percent_at_most_180_losses():
    # "the maximal duration of the DoS is limited by 9 seconds, i.e., the number of
    # consecutive packet losses is no larger than 180" (T = 0.05 s), "~90 %" of the time:
    # 4.5 / (4.5 + 0.5). 20 runs x 2000 s = 8000 cycles, standard error ~ 0.0008,
    # tolerance 0.005 for the same reasons as above.
    model = make_dos_model(PAPER_SCENARIOS["V-A-90"])
    assert model.omega(T_PAPER) == 180
    batch = model.sample_batch(20, 40_000, T=T_PAPER, rng=7)
    runs = batch_summary(batch)["max_consecutive_losses"]
    assert runs.max() <= 180
    assert runs.max() >= 175  # the bound is reached, not just respected
    assert abs((~batch).mean() - 0.90) < 0.005


def test_sustained_without_cover_can_merge_attacks():
    # Free periods shorter than T can fall between two attempts and glue two attacks
    # together: that is why free_covers_attempt defaults to True.
    model = SustainedAttack((0, 9), (0, 1), free_covers_attempt=False)
    assert model.omega(T_PAPER) is None
    runs = batch_summary(model.sample_batch(20, 40_000, T=T_PAPER, rng=7))
    assert runs["max_consecutive_losses"].max() > 180
    assert SustainedAttack((0, 9), (0.05, 1), free_covers_attempt=False).omega(T_PAPER) == 180


def test_sustained_degenerate_ranges():
    assert SustainedAttack((0, 0), (0, 1)).sample(500, T=0.1, rng=0).failed_fraction == 0
    assert SustainedAttack((0, 0), (0, 1)).omega(0.1) == 0
    # Attack-free periods of 0 s still let one attempt through (cover rule).
    p = SustainedAttack((1, 1), (0, 1e-12)).sample(100, T=0.1, rng=0)
    assert p.max_consecutive_losses <= 10 and p.failed_fraction > 0.85


@pytest.mark.parametrize(
    ("kwargs", "field", "match"),
    [
        ({"attack": (5, 1), "free": (0, 1)}, "dos.attack", "0 <= lo <= hi"),
        ({"attack": (-1, 1), "free": (0, 1)}, "dos.attack", "0 <= lo <= hi"),
        ({"attack": (0, 1), "free": (0, 0)}, "dos.free", "hi > 0"),
        ({"attack": (0, 1, 2), "free": (0, 1)}, "dos.attack", "pair"),
        ({"attack": "0-9", "free": (0, 1)}, "dos.attack", "pair"),
        ({"attack": (0, "9"), "free": (0, 1)}, "dos.attack[1]", "duration"),
        ({"attack": (0, math.inf), "free": (0, 1)}, "dos.attack[1]", "finite"),
        ({"attack": (0, 1), "free": (0, 1), "start": "on"}, "dos.start", "'free', 'attack'"),
        (
            {"attack": (0, 1), "free": (0, 1), "free_covers_attempt": 1},
            "dos.free_covers_attempt",
            "true or false",
        ),
    ],
)
def test_sustained_rejects(kwargs, field, match):
    with pytest.raises(DosError, match=match) as info:
        SustainedAttack(**kwargs)
    assert info.value.field == field


# =========================================================================== bounded
def _bounded_reference(omega: int, p: float, n: int, seed: int) -> np.ndarray:
    raw = np.random.default_rng(seed).random((1, n))[0] >= p
    out, count = np.ones(n, dtype=bool), 0
    for k in range(1, n):
        if not raw[k] and count < omega:
            out[k], count = False, count + 1
        else:
            count = 0
    return out


@given(omega=st.integers(0, 25), p=st.floats(0, 1), seed=st.integers(0, 2**32 - 1))
@HYP
def test_bounded_never_exceeds_omega(omega, p, seed):
    model = BoundedLosses(omega, mode="random", p=p)
    batch = model.sample_batch(4, 400, T=0.1, rng=seed)
    assert batch[:, 0].all()
    assert batch_summary(batch)["max_consecutive_losses"].max() <= omega
    np.testing.assert_array_equal(
        model.sample(400, T=0.1, rng=seed).success, _bounded_reference(omega, p, 400, seed)
    )


@given(omega=st.integers(0, 40), n=st.integers(1, 3000))
@HYP
def test_bounded_worst_mode(omega, n):
    p = BoundedLosses(omega, mode="worst").sample(n, T=0.1)
    assert p.max_consecutive_losses == min(omega, n - 1)
    runs = [m for _, m in p.failure_runs()]
    assert all(m == omega for m in runs[:-1])  # only the last run may be cut by the horizon
    # Failed fraction -> Omega / (Omega + 1): exactly 1/(Omega+1) - ceil(n/(Omega+1))/n off.
    assert -1.0 / n < p.failed_fraction - omega / (omega + 1) <= 1e-12


def test_bounded_worst_fraction_long_horizon():
    for omega in (1, 9, 180):
        frac = BoundedLosses(omega, mode="worst").sample(200_000, T=T_PAPER).failed_fraction
        assert frac == pytest.approx(omega / (omega + 1), abs=1e-5)


def test_bounded_p1_is_worst():
    a = BoundedLosses(6, mode="random", p=1.0).sample_batch(2, 500, T=0.1, rng=3)
    b = BoundedLosses(6, mode="worst").sample_batch(2, 500, T=0.1)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_consecutive": -1}, "dos.max_consecutive"),
        ({"max_consecutive": 2.5}, "dos.max_consecutive"),
        ({"max_consecutive": True}, "dos.max_consecutive"),
        ({"max_consecutive": 3, "mode": "best"}, "dos.mode"),
        ({"max_consecutive": 3, "p": 1.5}, "dos.p"),
        ({"max_consecutive": 3, "p": "half"}, "dos.p"),
    ],
)
def test_bounded_rejects(kwargs, field):
    with pytest.raises(DosError) as info:
        BoundedLosses(**kwargs)
    assert info.value.field == field


# =========================================================================== bernoulli / GE
def test_bernoulli_fraction():
    # 200k Bernoulli(0.3) draws: standard error 0.001; tolerance 0.01.
    batch = Bernoulli(0.3).sample_batch(20, 10_000, T=0.1, rng=99)
    assert abs((~batch[:, 1:]).mean() - 0.3) < 0.01
    assert Bernoulli(0.0).sample(50, T=0.1, rng=0).failed_fraction == 0
    assert Bernoulli(0.0).omega(0.1) == 0 and Bernoulli(0.5).omega(0.1) is None
    all_lost = Bernoulli(1.0).sample(50, T=0.1, rng=0)
    assert all_lost.failed_attempts().tolist() == list(range(1, 50))
    with pytest.raises(DosError, match=r"\[0, 1\]") as info:
        Bernoulli(-0.1)
    assert info.value.field == "dos.p"


def test_gilbert_elliott_statistics():
    m = GilbertElliott(0.1, 0.25)
    assert m.stationary_bad() == pytest.approx(0.1 / 0.35)
    batch = m.sample_batch(20, 20_000, T=0.1, rng=5)
    # Lag-1 correlation 0.65 inflates the variance ~4.7x: standard error ~ 0.0015.
    assert abs((~batch).mean() - 0.1 / 0.35) < 0.01
    # With loss_bad = 1 and loss_good = 0 the runs of losses are the bad sojourns, which
    # are geometric with mean 1 / p_bg = 4 (~28000 of them: standard error ~ 0.02).
    lengths = [m_ for row in batch for _, m_ in DosPattern(row, 0.1).failure_runs()]
    assert np.mean(lengths) == pytest.approx(4.0, abs=0.15)
    mixed = GilbertElliott(0.1, 0.25, loss_good=0.1, loss_bad=0.8).sample_batch(
        20, 20_000, T=0.1, rng=6
    )
    assert abs((~mixed).mean() - (0.1 * 0.25 + 0.8 * 0.1) / 0.35) < 0.01


def test_gilbert_elliott_edge_cases():
    assert GilbertElliott(0.0, 0.5).sample(300, T=0.1, rng=0).failed_fraction == 0
    assert GilbertElliott(0.0, 0.5).omega(0.1) == 0
    stuck = GilbertElliott(0.0, 0.0, start="bad").sample(300, T=0.1, rng=0)
    assert stuck.failed_fraction == pytest.approx(299 / 300)
    with pytest.raises(DosError, match="stationary") as info:
        GilbertElliott(0.0, 0.0, start="stationary")
    assert info.value.field == "dos.start"
    with pytest.raises(DosError) as info:
        GilbertElliott(0.1, 1.2)
    assert info.value.field == "dos.p_bg"


# =========================================================================== periodic
def test_periodic_hand_computed():
    m = Periodic(period=1.0, duration=0.3, offset=0.2)
    p = m.sample(30, T=0.1)
    assert p.failed_attempts().tolist() == [2, 3, 4, 12, 13, 14, 22, 23, 24]
    assert m.omega(0.1) == 3 and m.attacked_fraction() == pytest.approx(0.3)
    # Long horizon: no drift from float error in kT.
    q = Periodic(1.0, 0.5).sample(100_000, T=T_PAPER)
    assert {m_ for _, m_ in q.failure_runs()} == {10} | (
        {9} if q.failure_runs()[0][1] == 9 else set()
    )
    assert q.failed_fraction == pytest.approx(0.5, abs=1e-4)
    assert Periodic(1.0, 0.99).omega(0.05) is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"period": 0, "duration": 0.5}, "dos.period"),
        ({"period": 1, "duration": 1}, "dos.duration"),
        ({"period": 1, "duration": 0}, "dos.duration"),
        ({"period": 1, "duration": 0.5, "offset": -1}, "dos.offset"),
    ],
)
def test_periodic_rejects(kwargs, field):
    with pytest.raises(DosError) as info:
        Periodic(**kwargs)
    assert info.value.field == field


# =========================================================================== Persis–Tesi
def test_persis_tesi_figures_hand_computed():
    #   k: 0 1 2 3 4 5 6 7   (T = 1): attacks [2, 4) and [6, 7) as cells
    p = DosPattern.from_failed([2, 3, 6], 8, T=1.0)
    f = persis_tesi_figures(p, tau_D=4.0, T_D=2.0)
    assert (f.n_attacks, f.attacked_time, f.horizon) == (2, 3.0, 8.0)
    assert f.eta_min == pytest.approx(1.0)  # max(1, 2 - (6 - 2)/4)
    assert f.kappa_min == pytest.approx(1.0)  # window [2, 4]: 2 - 2/2
    assert f.level == pytest.approx(0.5 + 0.25)
    assert f.empirical_level == pytest.approx(3 / 8 + 2 / 8)
    assert persis_tesi_figures(p, tau_D=8.0, T_D=2.0).eta_min == pytest.approx(1.5)
    g = persis_tesi_figures(p, tau_D=4.0, T_D=2.0, convention="instants")
    assert g.attacked_time == pytest.approx(1.0)  # [2, 3] and the instant {6}
    assert g.kappa_min == pytest.approx(0.5)
    assert f.satisfies(1.0, 1.0) and not f.satisfies(0.99, 1.0) and not f.satisfies(1, 0.9)
    # Defaults: the empirical averages horizon/n_attacks and horizon/attacked_time.
    e = persis_tesi_figures(p)
    assert (e.tau_D, e.T_D) == (4.0, pytest.approx(8 / 3))
    none = persis_tesi_figures(DosPattern(np.ones(5, bool), 1.0))
    assert (none.n_attacks, none.eta_min, none.kappa_min, none.level) == (0, 0, 0, 0)
    assert PersisTesiFigures.from_dict(json.loads(json.dumps(none.to_dict()))) == none
    assert PersisTesiFigures.from_dict(json.loads(json.dumps(f.to_dict()))) == f
    assert "eta_min=1" in repr(f)


def _brute_figures(ok: np.ndarray, T: float, tau_D: float, T_D: float, conv: str):
    runs = DosPattern(ok, T).failure_runs()
    s = np.array([a * T for a, _ in runs])
    e = np.array([(a + m - (conv == "instants")) * T for a, m in runs])
    eta = 0.0
    for i in range(len(s)):
        for j in range(i, len(s)):
            eta = max(eta, (j - i + 1) - (s[j] - s[i]) / tau_D)
    # Windows with ends on a grid of T/4 (a superset of all attack starts and ends).
    pts = np.arange(0, ok.size * 4 + 1) * (T / 4)
    tau, t = np.meshgrid(pts, pts, indexing="ij")
    xi = np.zeros_like(tau)
    for a, b in zip(s, e, strict=True):
        xi += np.clip(np.minimum(b, t) - np.maximum(a, tau), 0, None)
    val = np.where(t >= tau, xi - (t - tau) / T_D, -np.inf)
    return eta, max(0.0, float(val.max()))


@given(
    bits=st.lists(st.booleans(), min_size=0, max_size=30),
    T=st.sampled_from([0.05, 0.5, 1.0]),
    tau_ratio=st.floats(1.0, 20.0),
    T_D=st.floats(1.01, 20.0),
    conv=st.sampled_from(["cells", "instants"]),
)
@HYP
def test_persis_tesi_checker_matches_brute_force(bits, T, tau_ratio, T_D, conv):
    ok = np.array([True, *bits])
    tau_D = tau_ratio * T
    f = persis_tesi_figures(DosPattern(ok, T), tau_D=tau_D, T_D=T_D, convention=conv)
    eta, kappa = _brute_figures(ok, T, tau_D, T_D, conv)
    assert f.eta_min == pytest.approx(eta, abs=1e-9)
    assert f.kappa_min == pytest.approx(kappa, abs=1e-9)


@given(
    eta=st.floats(0.5, 6.0),
    tau_ratio=st.floats(1.01, 30.0),
    kappa_ratio=st.floats(0.0, 60.0),
    T_D=st.floats(1.01, 10.0),
    mode=st.sampled_from(["greedy", "random"]),
    seed=st.integers(0, 2**32 - 1),
)
@HYP
def test_persis_tesi_patterns_pass_the_checker(eta, tau_ratio, kappa_ratio, T_D, mode, seed):
    T = T_PAPER
    model = PersisTesi(eta, tau_ratio * T, kappa_ratio * T, T_D, mode=mode)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ZihWarning)
        batch = model.sample_batch(3, 600, T=T, rng=seed)
    general = persis_tesi_omega(eta, model.tau_D, model.kappa, T_D, T)
    for row in batch:
        p = DosPattern(row, T, model.name, model.params())
        for conv in ("cells", "instants"):
            assert persis_tesi_figures(p, convention=conv).satisfies(eta, model.kappa)
        assert p.max_consecutive_losses <= model.omega(T)
        if general is not None:
            assert p.max_consecutive_losses <= general


def test_persis_tesi_greedy_is_tight_and_deterministic():
    T = T_PAPER
    model = PersisTesi(eta=2, tau_D=0.5, kappa=1.0, T_D=3)
    batch = model.sample_batch(3, 4000, T=T)
    assert (batch == batch[0]).all()
    p = model.sample(4000, T=T)
    f = persis_tesi_figures(p)
    assert (f.tau_D, f.T_D) == (0.5, 3.0)  # the model's own, read from the pattern
    assert f.satisfies(2, 1.0)
    assert f.kappa_min == pytest.approx(1.0)  # the duration budget is used in full
    assert p.max_consecutive_losses == model.omega(T) == 30  # 1 * 3 / (2 * 0.05)
    assert model.level(T) == pytest.approx(1 / 3 + 0.1)
    # A long-run attacked fraction near 1/T_D: the attacker uses its duration budget.
    assert f.attacked_fraction == pytest.approx(1 / 3, abs=0.02)
    assert persis_tesi_omega(2, 0.5, 1.0, 3, T) == 1 + math.floor(1.1 / (T * (1 - 1 / 3 - 0.1)))
    assert persis_tesi_omega(1, 0.1, 1.0, 2, 0.05) is None  # level = 1


def test_persis_tesi_no_attack_possible_warns():
    with pytest.warns(ZihWarning, match="allow no attack"):
        p = PersisTesi(eta=0.5, tau_D=1, kappa=1, T_D=2).sample(100, T=0.1)
    assert p.failed_fraction == 0
    with pytest.warns(ZihWarning):
        PersisTesi(eta=3, tau_D=1, kappa=0.01, T_D=2).sample(100, T=0.1)


@pytest.mark.parametrize(
    ("kwargs", "field", "match"),
    [
        ({"eta": -1, "tau_D": 1, "kappa": 1, "T_D": 2}, "dos.eta", ">= 0"),
        ({"eta": 1, "tau_D": 0, "kappa": 1, "T_D": 2}, "dos.tau_D", "> 0"),
        ({"eta": 1, "tau_D": 1, "kappa": -1, "T_D": 2}, "dos.kappa", ">= 0"),
        ({"eta": 1, "tau_D": 1, "kappa": 1, "T_D": 1}, "dos.T_D", "> 1"),
        ({"eta": 1, "tau_D": 1, "kappa": 1, "T_D": 2, "mode": "max"}, "dos.mode", "greedy"),
    ],
)
def test_persis_tesi_rejects(kwargs, field, match):
    with pytest.raises(DosError, match=match) as info:
        PersisTesi(**kwargs)
    assert info.value.field == field


def test_persis_tesi_tau_D_must_exceed_T():
    with pytest.raises(DosError, match="exceed the sampling period") as info:
        PersisTesi(eta=1, tau_D=0.05, kappa=1, T_D=2).sample(10, T=0.05)
    assert info.value.field == "dos.tau_D"


def test_persis_tesi_figures_rejects():
    p = DosPattern.from_failed([1], 3, T=1.0)
    with pytest.raises(DosError, match="cells"):
        persis_tesi_figures(p, convention="grid")
    with pytest.raises(DosError, match="> 0"):
        persis_tesi_figures(p, tau_D=-1.0)
    with pytest.raises(DosError, match="DosPattern"):
        persis_tesi_figures(p.success)  # type: ignore[arg-type]


# =========================================================================== spec tables
def test_models_and_keys():
    assert MODELS == (
        "none",
        "instants",
        "sustained",
        "bounded",
        "persis-tesi",
        "bernoulli",
        "gilbert-elliott",
        "periodic",
    )
    assert set(MODEL_KEYS) == set(MODELS)
    assert MODEL_KEYS["sustained"] == ("attack", "free", "start", "free_covers_attempt")
    assert {t["model"] for t in TABLES} == set(MODELS)


@pytest.mark.parametrize("table", TABLES, ids=_ids(TABLES))
def test_spec_round_trip(table):
    model = make_dos_model({**table, "seed": 3})
    assert isinstance(model, DosModel)
    d = json.loads(json.dumps(model.to_dict()))
    assert d["model"] == table["model"]
    again = make_dos_model(d)
    assert again == model
    assert DosModel.from_dict(d) == model
    assert repr(again) == repr(model)
    np.testing.assert_array_equal(
        again.sample_batch(2, 100, T=0.1, rng=4), model.sample_batch(2, 100, T=0.1, rng=4)
    )


def test_spec_example_from_brief():
    m = make_dos_model({"model": "sustained", "attack": [0, 95], "free": [0, 5], "seed": 3})
    assert m == SustainedAttack((0.0, 95.0), (0.0, 5.0))
    assert (
        make_dos_model({"model": "Persis_Tesi", "eta": 1, "tau_D": 1, "kappa": 1, "T_D": 2}).name
        == "persis-tesi"
    )
    for name, table in PAPER_SCENARIOS.items():
        assert make_dos_model(dict(table)).name == table["model"], name


@pytest.mark.parametrize(
    ("table", "field", "match"),
    [
        ({"model": "jamming"}, "dos.model", "valid models: none, instants, sustained"),
        ({}, "dos.model", "missing key 'model'"),
        ({"model": 3}, "dos.model", "must be a string"),
        ({"model": "bernoulli", "p": 0.1, "q": 2}, "dos.q", "valid keys: model, seed, p"),
        (
            {"model": "sustained", "attack": [0, 9], "free": [0, 1], "duration": 3},
            "dos.duration",
            "attack, free, start, free_covers_attempt",
        ),
        ({"model": "sustained", "attack": [0, 9]}, "dos.free", "requires key 'free'"),
        ({"model": "instants"}, "dos.fail", "requires key 'fail'"),
        ({"model": "instants", "fail": [0, 10]}, "dos.fail[0]", "always successful"),
        ({"model": "sustained", "attack": [9, 0], "free": [0, 1]}, "dos.attack", "lo <= hi"),
        ({"model": "sustained", "attack": [0, 9], "free": [0, 0]}, "dos.free", "hi > 0"),
        ({"model": "bounded", "max_consecutive": "5"}, "dos.max_consecutive", "integer"),
        ({"model": "bounded", "max_consecutive": 5, "mode": 1}, "dos.mode", "one of"),
        ({"model": "bernoulli", "p": True}, "dos.p", "probability"),
        ({"model": "bernoulli", "p": 0.1, "seed": "x"}, "dos.seed", "integer"),
        ({"model": "bernoulli", "p": 0.1, "seed": -1}, "dos.seed", ">= 0"),
        ({"model": "periodic", "period": 1}, "dos.duration", "requires key"),
        (
            {"model": "persis-tesi", "eta": 1, "tau_d": 1, "kappa": 1, "T_D": 2},
            "dos.tau_d",
            "valid keys",
        ),
        ({"model": "none", "_where": "x"}, "dos._where", "unknown key"),
    ],
)
def test_spec_errors(table, field, match):
    with pytest.raises(DosError, match=match) as info:
        make_dos_model(table)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_spec_errors_use_where_prefix():
    with pytest.raises(DosError) as info:
        make_dos_model({"model": "bounded", "max_consecutive": -2}, where="scenarios[1].dos")
    assert info.value.field == "scenarios[1].dos.max_consecutive"
    assert str(info.value).startswith("scenarios[1].dos.max_consecutive: ")
    with pytest.raises(DosError) as info:
        make_dos_model({"model": "instants", "fail": [5]}, where="x.dos").sample(3, T=1)
    assert info.value.field == "x.dos.fail"
    with pytest.raises(DosError, match="must be a table"):
        make_dos_model([("model", "none")])  # type: ignore[arg-type]


def test_model_registry_holds_one_class_per_spec_name():
    # A model class enters the registry of make_dos_model when its class statement runs.
    # Subclasses (inheriting a name) and user models (a name outside MODELS) stay out, and
    # a second class declaring a taken spec name is an error.
    class Quiet(NoDos):
        pass

    class Jamming(NoDos):
        name = "jamming"

    assert type(make_dos_model({"model": "none"})) is NoDos
    assert Jamming().sample(3, T=1.0).success.all()
    with pytest.raises(DosError, match="unknown DoS model 'jamming'"):
        make_dos_model({"model": "jamming"})
    with pytest.raises(TypeError, match="'none' is already NoDos"):
        type("OtherNone", (DosModel,), {"name": "none"})
    assert type(make_dos_model({"model": "none"})) is NoDos
