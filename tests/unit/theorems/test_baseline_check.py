"""Issue 16 item 1: the Feng-Ishii [baseline] table against the paper's conditions.

The bounds are computed here independently of zihdesign: the spectral radius of A from
numpy.roots of its characteristic polynomial (A is a companion matrix, so the polynomial
is read off its last row), Remark 8's bound in closed form, the Schur test of (130) from
the characteristic polynomial of A - lambda B Kc written out for the companion form.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from paper_data import A_AUV, A_AUV_COEF, B_AUV, FI_AUV, KC_AUV, X0_AUV

import zihdesign as z
from zihdesign.errors import SimulationError, SpecError
from zihdesign.sim import simulate_feng_ishii
from zihdesign.theorems import BaselineCheck, check_baseline, feng_ishii_level_bound

EX = Path(__file__).resolve().parents[3] / "examples"


def star(n: int = 5) -> np.ndarray:
    lap = np.zeros((n, n))
    lap[0, 1:] = lap[1:, 0] = -1.0
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return lap


def _auv(**kw) -> BaselineCheck:
    args = dict(Kc=KC_AUV, gamma1=0.9, gamma2=4.8)
    args.update(kw)
    return check_baseline(A_AUV, B_AUV, star(), **args)


def _by_eq(check: BaselineCheck) -> dict[str, list]:
    out: dict[str, list] = {}
    for c in check.conditions:
        out.setdefault(c.equation, []).append(c)
    return out


def test_the_copied_auv_values_against_hand_computed_bounds():
    # A's last row is [-a_1, -a_2, -a_3]: char poly lambda^3 + a_3 lambda^2 + a_2 lambda + a_1
    a1, a2, a3 = A_AUV_COEF
    rho_a = max(abs(np.roots([1.0, a3, a2, a1])))
    assert rho_a == pytest.approx(1.087, abs=5e-4)  # the issue's figure
    # A - lambda B Kc stays a companion matrix: its last row gains -lambda Kc
    kc = np.asarray(KC_AUV, dtype=float)
    closed = max(
        max(abs(np.roots([1.0, a3 + lam * kc[2], a2 + lam * kc[1], a1 + lam * kc[0]])))
        for lam in (1.0, 5.0)  # the star's nonzero Laplacian eigenvalues
    )
    bound8 = math.log(1 / 0.9) / (math.log(4.8) + math.log(1 / 0.9))
    assert bound8 == pytest.approx(0.0629, abs=1e-4)

    check = _auv(dos_level=0.05)
    eq = _by_eq(check)
    g1_pos, g1_lt1 = eq["(125)"][0], eq["(125)"][1]
    assert (g1_pos.value, g1_pos.bound, g1_pos.holds) == (0.9, 0.0, True)
    assert g1_lt1.margin == pytest.approx(0.1) and g1_lt1.holds
    assert eq["(125)"][2].margin == pytest.approx(3.8) and eq["(125)"][2].holds
    (c130,) = eq["(130)"]
    assert c130.value == pytest.approx(closed, rel=1e-9) and c130.holds
    assert c130.margin == pytest.approx(1 - closed, rel=1e-9)
    (c124,) = eq["(124)"]
    assert c124.bound == pytest.approx(rho_a, rel=1e-9) and c124.origin != "paper"
    assert c124.margin == pytest.approx(4.8 - rho_a, rel=1e-9) and c124.holds
    (r8,) = eq["Remark 8"]
    assert r8.bound == pytest.approx(bound8, rel=1e-12)
    assert r8.margin == pytest.approx(bound8 - 0.05, rel=1e-9) and r8.holds
    assert check.holds and not check.failed
    # one home for the formula: the workflow name is the theorems function
    assert z.workflow.feng_ishii_level_bound is feng_ishii_level_bound


def test_the_copied_values_fail_remark_8_at_the_issue_burst_level():
    # bursts of 2 losses every 25 attempts: 8 % DoS, above 0.063 (the issue's failure)
    check = _auv(dos_level=2 / 25)
    assert not check.holds
    assert [c.equation for c in check.failed] == ["Remark 8"]
    assert check.failed[0].margin == pytest.approx(feng_ishii_level_bound(0.9, 4.8) - 0.08)
    assert "NOT met: Remark 8" in check.lines()[-2]


def test_values_outside_125_are_reported_not_hidden():
    check = _auv(gamma1=1.2, gamma2=1.05, dos_level=0.01)
    failed = {c.name for c in check.failed}
    # gamma2 = 1.05 < rho(A) = 1.087 and gamma1 >= 1; Remark 8's bound is undefined
    assert failed == {"gamma1 < 1", "gamma2 > rho(A)",
                      "DoS level < -ln gamma1 / (ln gamma2 - ln gamma1)"}
    r8 = _by_eq(check)["Remark 8"][0]
    assert math.isnan(r8.bound) and not r8.holds
    # an unstable gain fails (130): Kc = 0 leaves A itself, rho(A) > 1
    c130 = _by_eq(_auv(Kc=[0.0, 0.0, 0.0]))["(130)"][0]
    a1, a2, a3 = A_AUV_COEF
    assert c130.value == pytest.approx(max(abs(np.roots([1.0, a3, a2, a1]))), rel=1e-9)
    assert not c130.holds and c130.margin < 0


def test_bad_input_is_a_typed_error_naming_the_field():
    for kw, field in [({"gamma1": 0.0}, "baseline.gamma1"), ({"gamma2": -1.0}, "baseline.gamma2"),
                      ({"gamma2": math.inf}, "baseline.gamma2"),
                      ({"Kc": [1.0, 2.0]}, "baseline.Kc")]:
        with pytest.raises(SpecError) as err:
            _auv(**kw)
        assert err.value.field == field


def test_json_round_trip_and_repr():
    check = _auv(dos_level=0.08)
    back = BaselineCheck.from_dict(json.loads(json.dumps(check.to_dict())))
    assert back == check
    assert back.to_dict()["holds"] is False
    assert repr(check) == "BaselineCheck(holds=False, failed=Remark 8, conditions=6)"
    assert len(_auv().conditions) == 5  # no DoS level, no Remark 8 row


@pytest.mark.parametrize(("kw", "field"), [
    ({"gamma1": 1.0}, "simulate.gamma1"),
    ({"gamma1": 1.5}, "simulate.gamma1"),
    ({"gamma1": 0.0}, "simulate.gamma1"),
    ({"gamma2": 1.0}, "simulate.gamma2"),
    ({"gamma2": 0.9}, "simulate.gamma2"),
])
def test_simulate_feng_ishii_refuses_what_125_excludes(kw, field):
    succ = np.ones(5, dtype=bool)
    with pytest.raises(SimulationError) as err:
        simulate_feng_ishii(A_AUV, B_AUV, star(), success=succ, x0=X0_AUV, **{**FI_AUV, **kw})
    assert err.value.field == field
    # just inside (125) runs
    ok = {"gamma1": 0.999999, "gamma2": 1.000001}[next(iter(kw))]
    simulate_feng_ishii(A_AUV, B_AUV, star(), success=succ, x0=X0_AUV, **{**FI_AUV,
                                                                          next(iter(kw)): ok})


def test_simulate_with_the_baseline_exposes_and_saves_the_check(tmp_path, capsys):
    v = z.simulate(EX / "paper_vb_k1600.toml", baseline="feng-ishii")
    assert isinstance(v.baseline_check, BaselineCheck) and v.baseline_check.holds
    s = v.summary()
    assert s["baseline_check"] == v.baseline_check.to_dict()
    # the Section V-B instants: long-run level 0, 10 of 200 attempts over the horizon
    r8 = _by_eq(v.baseline_check)["Remark 8"][0]
    assert r8.value == 0.0 and "0.05 over the attempts simulated" in r8.note
    assert z.simulate(EX / "paper_vb_k1600.toml").baseline_check is None

    from zihdesign.cli._app import main

    with pytest.raises(SystemExit) as e:
        main(["simulate", str(EX / "paper_vb_k1600.toml"), "--baseline", "feng-ishii",
              "-o", str(tmp_path / "o")])
    assert e.value.code == 0
    out = capsys.readouterr().out.splitlines()
    assert any(line.startswith("baseline check ok   (130)") for line in out)
    assert "baseline check: all conditions met" in out
    saved = json.loads((tmp_path / "o" / "simulation.json").read_text())
    assert BaselineCheck.from_dict(saved["baseline_check"]) == v.baseline_check



@pytest.mark.parametrize(("bad", "field"), [({"gamma1": 1.0}, "baseline.gamma1"),
                                            ({"gamma2": 1.0}, "baseline.gamma2")])
def test_the_spec_entry_point_refuses_them_too(bad, field):
    import tomllib

    table = tomllib.loads((EX / "paper_vb_k1600.toml").read_text())
    table["baseline"] = {**table["baseline"], **bad}
    with pytest.raises(SpecError) as err:
        z.simulate(table, baseline="feng-ishii")
    assert err.value.field == field


def test_a_random_attack_is_checked_at_its_long_run_level():
    import tomllib

    table = tomllib.loads((EX / "paper_vb_k1600.toml").read_text())
    table["dos"] = {"model": "bernoulli", "p": 0.08, "seed": 3}
    v = z.simulate(table, baseline="feng-ishii", runs=4)
    r8 = _by_eq(v.baseline_check)["Remark 8"][0]
    # Bernoulli(p): long-run failed fraction p, above Remark 8's 0.0629 for the AUV values
    assert r8.value == pytest.approx(0.08) and not r8.holds
    observed = 1.0 - np.mean(v.success[:, 1:])
    assert f"{observed:.3g}"[:4] in r8.note
    assert [c.equation for c in v.baseline_check.failed] == ["Remark 8"]
