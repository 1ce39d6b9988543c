"""``[design] tolerate_link_failures = k`` through the workflow and the CLI (issue 14).

The AUV agents of Section V-B on a 5-ring (edge connectivity 2) instead of the star
(edge connectivity 1). Each member of the family is rebuilt here from the remaining
edges and checked with numpy and with the public ``certify``.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign.cli._app import main
from zihdesign.errors import GraphError, SpecError
from zihdesign.graph import Graph
from zihdesign.theorems import certify

RING = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1]]
STAR = "edges = [[1, 2], [1, 3], [1, 4], [1, 5]]"


def _spec(k: int | None = None, edges=RING) -> str:
    text = (EXAMPLES / "auv_k1.toml").read_text()
    assert STAR in text
    text = text.replace(STAR, f"edges = {edges}")
    if k is not None:
        text = text.replace('theorem = "3"\n', f'theorem = "3"\ntolerate_link_failures = {k}\n')
    return text


def _ring_lambda2(n_edges_removed: int) -> float:
    lap = np.zeros((5, 5))
    for i, j in RING[n_edges_removed:]:
        lap[i - 1, j - 1] = lap[j - 1, i - 1] = -1
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return float(np.linalg.eigvalsh(lap)[1])


@pytest.fixture(scope="module")
def designs():
    return z.design(_spec()), z.design(_spec(1))


def test_ring_k1_certifies_every_member(designs):
    d0, d1 = designs
    assert d0.family is None and d1.certified and d1.family.certified
    fam = d1.family.family
    assert fam["kind"] == "link-failures" and fam["method"] == "enumeration"
    assert fam["k"] == 1 and fam["members"] == 6 == d1.family.checked
    # every member of the 5-ring minus one edge is the 5-path: lambda2 = 4 sin^2(pi/10)
    assert fam["worst_lambda2"] == pytest.approx(4 * np.sin(np.pi / 10) ** 2, rel=1e-12)
    assert fam["worst_lambda2"] == pytest.approx(_ring_lambda2(1), rel=1e-12)
    assert len(fam["worst_member"]) == 1 and fam["worst_member"][0] in [sorted(e) for e in RING]
    p = d1.parameters
    assert p.eps0 is None  # eps0 of (98) is each member's own
    for j in (0, 1):
        for removed in itertools.combinations(range(5), j):
            rest = [e for t, e in enumerate(RING) if t not in removed]
            cert = certify(p, Graph.from_edges(rest, n=5).spectrum(), theorem="3", margin=1e-3)
            assert cert.certified, (removed, [c.equation for c in cert.failed])
    # the design for the ring alone is faster than the family's, and not certified for it
    assert d1.parameters.one_minus_gamma1 < d0.parameters.one_minus_gamma1
    paths = [Graph.from_edges(RING[:t] + RING[t + 1:], n=5).spectrum() for t in range(5)]
    assert not any(
        certify(d0.parameters.replace(eps0=None), s, theorem="3", margin=1e-3).certified
        for s in paths
    )


def test_ring_k2_and_star_refused():
    with pytest.raises(GraphError, match="edge connectivity is 2") as e:
        z.design(_spec(2))
    assert e.value.field == "design.tolerate_link_failures"
    with pytest.raises(GraphError, match="edge connectivity is 1"):
        z.design(_spec(1, edges=[[1, 2], [1, 3], [1, 4], [1, 5]]))
    with pytest.raises(GraphError, match="edge connectivity is 2"):
        z.check(_spec(), tolerate_link_failures=2)


def test_keyword_override_is_recorded(designs):
    d = z.design(_spec(), tolerate_link_failures=1)
    assert d.family.family == designs[1].family.family
    assert "tolerate_link_failures = 1" in d.spec_toml()
    with pytest.raises(SpecError, match="integer >= 0"):
        z.design(_spec(), tolerate_link_failures=-1)


def test_family_round_trips_through_design_json(designs, tmp_path):
    d1 = designs[1]
    path = tmp_path / "design.json"
    d1.to_json(path)
    raw = json.loads(path.read_text())
    assert raw["family"]["k"] == 1 and raw["family"]["certified"] is True
    back = z.Design.from_json(path)
    assert back.family.to_dict() == d1.family.to_dict()
    assert back.certified and "not re-derived" in back.trust.reason
    checked = z.Design.from_json(path, spec=_spec(1))
    assert checked.trust.status == "verified" and "family re-derived" in checked.trust.reason
    assert checked.family.to_dict() == d1.family.to_dict()
    # a forged claim: the family block says a member fails where none does
    raw["family"]["certified"], raw["family"]["n_failed"] = False, 2
    forged = z.Design.from_dict(raw, spec=_spec(1))
    assert forged.trust.forged and "link-failure family" in forged.trust.reason
    assert forged.family.certified  # the re-derived verdict is the one shown


def test_check_reports_a_failing_member(designs):
    # the ring-only parameters, checked for the family: the paths fail
    p = designs[0].parameters
    text = _spec(1).replace(
        'k = [-0.25, 0.0]\n',
        f"k = [-0.25, 0.0]\nc = {p.c!r}\none_minus_gamma1 = {p.one_minus_gamma1!r}\n"
        f"beta0 = {p.beta0!r}\n",
    )
    d = z.check(text)
    assert d.certificate.certified and not d.family.certified and not d.certified
    assert d.family.n_failed == 5
    assert "NOT certified for 5 member(s)" in str(d.summary())


def _run(capsys, *args):
    with pytest.raises(SystemExit) as e:
        main([*map(str, args)])
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def test_cli(tmp_path, capsys):
    spec = tmp_path / "ring.toml"
    spec.write_text(_spec())
    code, out, err = _run(capsys, "design", spec, "--tolerate-link-failures", "1",
                          "-o", tmp_path / "out")
    assert code == 0, err
    assert "every member certified" in out
    assert json.loads((tmp_path / "out" / "design.json").read_text())["family"]["members"] == 6
    code, out, err = _run(capsys, "design", spec, "--tolerate-link-failures", "2")
    assert code == 2 and out == ""
    assert err.strip().count("\n") == 0 and "edge connectivity is 2" in err
    code, out, err = _run(capsys, "check", spec, "--tolerate-link-failures", "-3")
    assert code == 2 and "design.tolerate_link_failures" in err and err.strip().count("\n") == 0


WEYL = """[graph]
family = "complete"
n = 40
[network]
T = 0.05
K = 1
[initial]
C_h = 45
[design]
theorem = "1"
tolerate_link_failures = 2
"""


def test_over_the_enumeration_bound_the_weyl_box_certifies(tmp_path):
    d = z.design(WEYL)
    assert d.certified and d.family.family["method"] == "weyl-box"
    assert d.family.family["members"] == 304_591
    assert d.family.family["envelope"]["method"] == "box"
    d0 = z.design(WEYL.replace("tolerate_link_failures = 2\n", ""))
    assert d.parameters.one_minus_gamma1 < d0.parameters.one_minus_gamma1
    path = tmp_path / "design.json"
    d.to_json(path)
    back = z.Design.from_json(path, spec=WEYL)
    assert back.trust.status == "verified" and "family re-derived" in back.trust.reason
    # the design for the full graph alone is not certified for the box
    with_box = z.check(
        WEYL.replace('theorem = "1"\n', f'theorem = "1"\nc = {d0.parameters.c!r}\n'
                     f"one_minus_gamma1 = {d0.parameters.one_minus_gamma1!r}\n"
                     f"beta0 = {d0.parameters.beta0!r}\n")
    )
    assert with_box.certificate.certified and not with_box.family.certified
