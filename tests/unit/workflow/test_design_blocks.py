"""The typed Design: its blocks, design.json unchanged, summary text unchanged (issue 10).

``data/design-0.1.0-*.json`` were written by zihdesign 0.1.0 (``zihdesign design SPEC
--verify -o OUT``) and ``data/design-0.1.0-*.txt`` hold what that command printed.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import tomllib

import zihdesign as z
from zihdesign._core.fmt import Summary, number
from zihdesign.eso import EsoSettings
from zihdesign.workflow import (
    ChBound,
    Design,
    EsoBlock,
    GainsBlock,
    Provenance,
    SolverInfo,
    VerificationRecord,
)

ROOT = Path(__file__).resolve().parents[3]
DATA = Path(__file__).with_name("data")
OLD = {
    "linear": DATA / "design-0.1.0-auv_k1-verified",
    "strict-feedback": DATA / "design-0.1.0-small-strict-feedback-verified",
}


def _old(kind: str) -> tuple[dict, str]:
    base = str(OLD[kind])
    d = json.loads(Path(base + ".json").read_text())
    return d, Path(base + ".txt").read_text().rstrip("\n")


def _as_issue_11_prints(printed: str, d: Design) -> str:
    """The 0.1.0 text with what issue 11 changed and nothing else: the certificate table
    with columns as wide as their cells, floats through ``number()`` and the horizon line."""
    lines = printed.split("\n")
    i = next(j for j, line in enumerate(lines) if line.startswith("Theorem "))
    j = i + 1
    while j < len(lines) and lines[j].startswith("  "):
        j += 1
    lines[i:j] = d.certificate.table().split("\n")
    out = []
    for line in lines:
        if line.startswith("verification:"):
            line = re.sub(r"final consensus error = ([^,]+)",
                          lambda m: f"final consensus error = {number(float(m.group(1)))}", line)
        if line.startswith("ESO:"):
            line = re.sub(r"\[([^\]]*)\]",
                          lambda m: number([float(x) for x in m.group(1).split(",")]), line)
        out.append(line)
        if line.startswith("successful transmissions to shrink") and d.horizon() is not None:
            out.append(d.horizon().line())
    return "\n".join(out)


def _json(d: dict) -> str:
    return json.dumps(d, indent=2, allow_nan=True)


@pytest.mark.parametrize("kind", OLD)
def test_a_0_1_0_design_json_loads_typed_and_writes_back_the_same_text(kind):
    raw, printed = _old(kind)
    d = Design.from_dict(raw)
    assert d.trust.status == "verified"
    assert isinstance(d.C_h, ChBound) and isinstance(d.solver, SolverInfo)
    assert isinstance(d.gains, GainsBlock) and isinstance(d.provenance, Provenance)
    assert isinstance(d.verification, VerificationRecord) and d.simulation is None
    assert d.C_h.value == raw["C_h"]["value"] and d.C_h.true_bound == raw["C_h"]["true_bound"]
    assert d.provenance.spec_sha256 == raw["reproducibility"]["spec_sha256"]
    # key for key, in the same order: design.json keeps its format (``outputs`` is the
    # published set's digest block, rewritten on every save)
    expected = {k: v for k, v in raw.items() if k != "outputs"}
    assert _json(d.to_dict()) == _json(expected)
    # what `zihdesign design` printed in 0.1.0, from the loaded file (issue 11's changes)
    assert str(d.summary()) == _as_issue_11_prints(printed, d)


def test_the_strict_feedback_design_carries_frozen_eso_settings():
    raw, _ = _old("strict-feedback")
    d = Design.from_dict(raw)
    assert isinstance(d.eso, EsoBlock)
    s = d.eso.settings
    assert isinstance(s, EsoSettings)
    assert (s.eps, list(s.l), list(s.M)) == (raw["eso"]["eps"], raw["eso"]["l"], raw["eso"]["M"])
    assert s.source == "design.extras.eso"
    with pytest.raises(AttributeError):
        s.eps = 1.0  # frozen
    assert d.extras["eso"] == raw["eso"]  # the 0.1.0 dict view


def test_a_fresh_design_prints_the_0_1_0_text():
    _, printed = _old("linear")
    d = z.design(ROOT / "examples" / "auv_k1.toml", verify=True)
    s = d.summary()
    assert isinstance(s, Summary)
    assert str(s) == _as_issue_11_prints(printed, d)
    assert d.horizon().line() in str(s)
    assert s["C_h"] == d.C_h.to_dict() and s["parameters"] == d.parameters.to_dict()


def test_design_holds_its_verification_once():
    d = z.design(ROOT / "examples" / "paper_vb_k1600.toml", verify=True)
    v = d.simulation
    assert isinstance(v, z.Verification)
    assert d.verification.run is v and d.verification.stored is None
    assert d.to_dict()["verification"] == v.summary()
    back = Design.from_dict(json.loads(d.to_json()))
    assert back.simulation is None and back.verification.stored is not None
    assert back.verification.summary()["consensus_reached"] == v.summary()["consensus_reached"]


def _chosen_k_spec() -> dict:
    spec = tomllib.loads((ROOT / "examples" / "auv_k1.toml").read_text())
    del spec["design"]["k"]  # placed by the documented default
    return spec


def test_round_trip_of_a_design_with_chosen_gains():
    d = z.design(_chosen_k_spec())
    assert d.gains.choice is not None and d.gains.method == "place"
    again = Design.from_dict(d.to_dict())
    assert again.trust.status == "verified"
    assert _json(again.to_dict()) == _json(d.to_dict())
    assert again.gains.choice == d.gains.choice


@pytest.mark.parametrize(
    "block",
    [
        ChBound(190.97, "the initial states", 190.97, "the initial states"),
        ChBound(10.0, "given"),
        SolverInfo("closed form (97)-(98)", 0.001, 1),
        SolverInfo(),
        GainsBlock("given"),
        Provenance("0" * 64, "3.11.0", {"numpy": "2.0"}, ("zihdesign", "design", "x.toml")),
        EsoBlock(EsoSettings(0.01, (3.0, 3.0, 1.0), (1.0, 2.0, 3.0)), ("eps",), {"margin": 1.2}),
    ],
    ids=lambda b: type(b).__name__,
)
def test_every_block_round_trips_and_reads_as_its_dict(block):
    d = block.to_dict()
    again = type(block).from_dict(d)
    assert again.to_dict() == d
    assert dict(block) == d and len(block) == len(d)  # the 0.1.0 mapping access


@pytest.mark.parametrize(
    ("cls", "bad", "field"),
    [
        (ChBound, {"value": "abc"}, "design.json:C_h"),
        (SolverInfo, {"rounding_attempts": "many"}, "design.json:solver"),
        (GainsBlock, {"k": [1.0], "poles": "x", "method": 3}, "design.json:gains"),
        (GainsBlock, [1, 2], "design.json:gains"),
        (Provenance, {"command": "rm -rf /"}, "design.json:reproducibility"),
        (EsoBlock, {"eps": 0.01, "l": [1.0, -1.0], "M": [1, 2]}, "design.json:eso"),
        (EsoBlock, {"eps": -1, "l": [2.0, 1.0], "M": [1, 2]}, "design.json:eso"),
        (EsoBlock, {"l": [2.0, 1.0]}, "design.json:eso"),
    ],
)
def test_malformed_blocks_name_their_field(cls, bad, field):
    with pytest.raises(z.SpecError) as info:
        cls.from_dict(bad)
    assert info.value.field == field


def test_the_0_1_0_constructor_forms_still_build_typed_designs():
    d = z.design(ROOT / "examples" / "paper_vb_k1600.toml")
    extras = {**d.extras, "custom": {"a": 1}}
    old_style = Design(
        d.name,
        d.spectrum,
        d.parameters,
        d.certificate,
        d.synthesized,
        d.C_h.to_dict(),
        d.solver.to_dict(),
        d.plant,
        None,
        extras,
    )
    assert isinstance(old_style.C_h, ChBound) and isinstance(old_style.provenance, Provenance)
    assert old_style.other == {"custom": {"a": 1}}
    # the horizon is computed from the session's problem, which old_style was not given
    fresh = {k: v for k, v in d.to_dict().items() if k != "horizon"}
    assert old_style.to_dict() == {**fresh, "custom": {"a": 1}}
    assert old_style.horizon() is None and d.horizon() is not None
    # dataclasses.replace with the 0.1.0 ``extras`` keyword replaces the typed block
    import dataclasses

    eso = {"eps": 0.02, "l": [2.0, 1.0], "M": [1.0, 2.0]}
    with_eso = dataclasses.replace(d, extras={**d.extras, "eso": eso})
    assert with_eso.eso.settings.eps == 0.02 and with_eso.gains == d.gains
