"""Campaigns: per-run streams, Parquet chunks, manifest and resume (in-process engine).

The clusters (LocalCluster, external scheduler, killed workers, SIGTERM) are in
tests/robustness/test_campaign_cluster.py.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from campaign_data import auv_campaign_spec
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.dos import Bernoulli
from zihdesign.errors import OutputError, SpecError
from zihdesign.sim import simulate_zih_linear
from zihdesign.workflow import Chunk, campaign_points, map_tasks, run_chunks

SPEC = auv_campaign_spec("AUV campaign test", steps=120, runs=12, seed=5, chunk=5)

# wall times differ between any two runs: everything else must be identical
TIMES = ["wall_time", "baseline_wall_time"]


def _rows(c) -> pd.DataFrame:
    rows = c.runs_table()
    return rows.drop(columns=[t for t in TIMES if t in rows.columns])


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "auv_campaign.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def reference(spec_path, tmp_path_factory):
    """The campaign in one chunk per run, in this process."""
    out = tmp_path_factory.mktemp("ref")
    return z.campaign(spec_path, out=out, workers=1, chunk=1)


def _square(x):
    return x * x


def test_map_tasks_in_process_is_the_serial_loop():
    tasks = [3, -1, 4, 1, -5, 9]
    assert map_tasks(_square, tasks, workers=1) == [t * t for t in tasks]
    assert map_tasks(_square, [], workers=1) == []


def test_rows_do_not_depend_on_chunk_size(spec_path, reference, tmp_path):
    ref = _rows(reference)
    assert ref["run"].tolist() == list(range(12))
    for chunk in (5, 7, 12):
        c = z.campaign(spec_path, out=tmp_path / f"c{chunk}", workers=1, chunk=chunk)
        assert len(c.files()) == -(-12 // chunk)
        pd.testing.assert_frame_equal(_rows(c), ref)
    # the draws differ between runs (a box and a random attack): the check has teeth
    assert ref["final_mean_state_0"].nunique() == 12
    assert ref["success_fraction"].nunique() > 1


def test_consensus_flags_and_times_do_not_depend_on_chunk_size(spec_path, tmp_path):
    """Long enough to reach consensus: the tolerance is one value for the campaign (the
    engine's default would scale with each chunk's largest initial state)."""
    tabs = [_rows(z.campaign(spec_path, out=tmp_path / f"c{chunk}", workers=1, runs=6,
                             chunk=chunk, steps=3000))
            for chunk in (1, 6)]
    pd.testing.assert_frame_equal(tabs[0], tabs[1])
    reached = tabs[0]["consensus_reached"]
    assert reached.any() and (tabs[0].loc[reached, "attempts_to_consensus"] > 0).all()
    doc = json.loads((tmp_path / "c1" / "campaign.json").read_text())
    # 1e-6 max(1, max |x0|) over the box [0, 100]^3
    assert doc["summary"]["points"][0]["zihdesign"]["runs"] == 6
    assert z.Campaign.load(tmp_path / "c1").to_dict()["points"]
    manifest = json.loads((tmp_path / "c1" / "runs" / "manifest.json").read_text())
    assert manifest["meta"]["tolerance"] == pytest.approx(1e-4)


def test_each_row_is_a_literal_single_run_with_its_own_stream(spec_path, reference):
    rows = reference.runs_table().set_index("run")
    d = z.design(spec_path)
    p = d.parameters
    problem = z.build_problem(spec_path)
    for i in (0, 5, 11):
        dos_rng = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(i, 0)))
        x_rng = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(i, 1)))
        success = Bernoulli(0.2).sample_batch(1, 121, T=1.0, rng=dos_rng)
        x0 = 100.0 * x_rng.random((1, 5, 3))
        res = simulate_zih_linear(
            problem.canonical, p.k, problem.graph.laplacian, x0_user=x0, success=success,
            T=p.T, c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
            beta0=p.beta0, K=p.K, record="summary", track_consensus=True,
            consensus_tolerance=1e-6 * 100,  # the campaign's: over the box [0, 100]^3
        )
        row = rows.loc[i]
        assert row["attempts_to_consensus"] == res.consensus_attempt[0]
        att = int(res.consensus_attempt[0])
        assert (row["time_to_consensus"] == att * p.T) if att >= 0 else np.isnan(
            row["time_to_consensus"])
        assert row["success_fraction"] == np.mean(success[0, 1:])
        assert row["final_consensus_error"] == res.final_consensus_error[0]
        assert row["saturations"] == res.quantizer_saturations[0]
        assert row["longest_loss_run"] == res.max_consecutive_losses[0]
        assert bool(row["consensus_reached"]) == bool(res.consensus_reached[0])
        for j in range(3):
            assert row[f"final_mean_state_{j}"] == res.final_mean_state[0, j]
        # the box draw of the run: the mean of its initial states is the consensus limit's
        # starting point, so the final mean of a non-diverged run stays within the box hull
        assert 0 <= x0.min() and x0.max() <= 100


def test_resume_after_deleting_one_chunk_rewrites_only_that_chunk(spec_path, tmp_path):
    first = z.campaign(spec_path, out=tmp_path, workers=1)
    assert first.chunks.written == (0, 1, 2) and first.chunks.kept == ()
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in first.files()}
    (tmp_path / "runs" / "chunk-00001.parquet").unlink()
    again = z.campaign(spec_path, out=tmp_path, workers=1, resume=True)
    assert again.chunks.written == (1,)
    assert again.chunks.kept == (0, 2)
    for p in again.files():
        if p.name != "chunk-00001.parquet":
            assert (p.stat().st_mtime_ns, p.read_bytes()) == before[p.name]
    pd.testing.assert_frame_equal(_rows(again), _rows(first))
    man = json.loads((tmp_path / "runs" / "manifest.json").read_text())
    assert sorted(man["done"]) == ["00000", "00001", "00002"]
    assert man["runs"] == 12


def test_a_damaged_or_foreign_chunk_file_is_detected_and_computed_again(spec_path, tmp_path):
    first = z.campaign(spec_path, out=tmp_path, workers=1)
    ref = _rows(first)
    runs = tmp_path / "runs"
    # a partial write: the file cut in half
    raw = (runs / "chunk-00000.parquet").read_bytes()
    (runs / "chunk-00000.parquet").write_bytes(raw[: len(raw) // 2])
    # another chunk's (valid) file in chunk 2's place: other run ids, other stamp
    (runs / "chunk-00002.parquet").write_bytes((runs / "chunk-00001.parquet").read_bytes())
    with pytest.warns(UserWarning) as caught:
        again = z.campaign(spec_path, out=tmp_path, workers=1, resume=True)
    text = " ".join(str(w.message) for w in caught)
    assert "chunk-00000.parquet is damaged" in text
    assert "chunk-00002.parquet is not this chunk's result" in text
    assert again.chunks.written == (0, 2) and again.chunks.kept == (1,)
    pd.testing.assert_frame_equal(_rows(again), ref)


def test_a_manifest_of_another_seed_is_refused_naming_resume(spec_path, tmp_path):
    z.campaign(spec_path, out=tmp_path, workers=1, runs=4)
    with pytest.raises(OutputError, match=r"another campaign \(different seed\).*--resume"):
        z.campaign(spec_path, out=tmp_path, workers=1, runs=4, seed=6, resume=True)
    with pytest.raises(OutputError, match="pass --resume"):
        z.campaign(spec_path, out=tmp_path, workers=1, runs=4)


def test_sweep_points_and_their_rows(spec_path, tmp_path):
    sweep = {"dos_level": [0.0, 0.5], "K": [1, 3]}
    pts = campaign_points(sweep)
    assert [p["values"] for p in pts] == [
        {"dos_level": 0.0, "K": 1}, {"dos_level": 0.0, "K": 3},
        {"dos_level": 0.5, "K": 1}, {"dos_level": 0.5, "K": 3},
    ]
    c = z.campaign(spec_path, out=tmp_path, workers=1, runs=6, chunk=4, sweep=sweep)
    rows = c.runs_table()
    assert rows["run"].tolist() == list(range(24))
    assert rows.groupby("point_id").size().tolist() == [6, 6, 6, 6]
    lossless = rows[rows["dos_level"] == 0.0]
    assert (lossless["success_fraction"] == 1.0).all()
    assert (lossless["longest_loss_run"] == 0).all()
    # run i meets the same initial states at every point (common random numbers)
    by_index = rows.groupby("index")["final_mean_state_0"]
    lossy = rows[rows["dos_level"] == 0.5]
    assert (lossy["success_fraction"] < 1).all()
    assert by_index.nunique().max() <= 4
    s = c.summary()
    assert s["runs"] == 24 and [p["runs"] for p in s["points"]] == [6, 6, 6, 6]
    for p in s["points"]:
        sel = rows[rows["point_id"] == p["point_id"]]
        assert p["consensus_rate"] == sel["consensus_reached"].mean()
    # a K = 3 design is certified on its own (other parameters than K = 1)
    assert c.points[1]["parameters"] != c.points[0]["parameters"]
    assert z.Campaign.load(tmp_path).to_dict()["points"] == json.loads(
        json.dumps(c.to_dict()["points"]))


def test_a_point_that_cannot_be_certified_is_recorded_not_simulated(spec_path, tmp_path):
    # beta0 fixed far below what Theorem 3 needs for this box: no certificate
    c = z.campaign(spec_path, out=tmp_path, workers=1, runs=3, sweep={"beta0": [1e-3, 5e3]})
    certified = [p["certified"] for p in c.points]
    rows = c.runs_table()
    assert certified.count(False) >= 1
    for p in c.points:
        n = int((rows["point_id"] == p["point_id"]).sum())
        assert n == (3 if p["certified"] else 0)
        if not p["certified"]:
            assert p["reason"]


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"chunk": 13}, "campaign.chunk"),
        ({"runs": 0}, "campaign.runs"),
        ({"sweep": {"gamma": [1]}}, "campaign.sweep"),
        ({"sweep": {"dos_level": [1.0]}}, "campaign.sweep"),
        ({"sweep": {"K": [1.5]}}, "campaign.sweep"),
        ({"sweep": {"K": [1, 1]}}, "campaign.sweep"),
        ({"runs": 5_000_000, "sweep": {"K": [1, 2, 3]}}, "campaign.runs"),
    ],
)
def test_campaign_settings_are_checked_before_any_work(spec_path, tmp_path, overrides, field):
    with pytest.raises(SpecError) as err:
        z.campaign(spec_path, out=tmp_path / "o", workers=1, **overrides)
    assert str(err.value.field).startswith(field)
    assert not (tmp_path / "o").exists()


def test_run_chunks_checks_the_run_ids_a_chunk_returns(tmp_path):
    with pytest.raises(Exception, match="returned run ids"):
        run_chunks(_wrong_ids, None, [Chunk(0, (0, 1), {})], tmp_path, workers=1)


def _wrong_ids(payload, chunk):
    return pd.DataFrame({"run": [7, 8]})


def test_cli_campaign_prints_every_file_written(spec_path, tmp_path):
    from zihdesign.cli import app

    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["campaign", str(spec_path), "-o", str(out), "--workers",
                                   "1", "--runs", "6", "--chunk", "4"])
    assert res.exit_code == 0, res.output
    wrote = [ln.removeprefix("wrote ") for ln in res.output.splitlines()
             if ln.startswith("wrote ")]
    assert sorted(wrote) == sorted(
        [str(out / "runs" / "chunk-00000.parquet"), str(out / "runs" / "chunk-00001.parquet"),
         str(out / "runs" / "manifest.json"), str(out / "campaign.json")])
    # the summary printed is the one of the rows on disk
    assert str(z.Campaign.load(out).summary()) in res.output
    assert "12 runs" not in res.output and "6 runs in" in res.output
    res = CliRunner().invoke(app, ["campaign", str(spec_path), "-o", str(out), "--workers",
                                   "1", "--runs", "6", "--chunk", "4", "--resume", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["chunks"]["kept"] == [0, 1]
    assert doc["files"] == [str(out / "runs" / "manifest.json"), str(out / "campaign.json")]


def test_keyword_form_equals_the_spec_file(reference, tmp_path):
    c = z.campaign(
        out=tmp_path, workers=1, chunk=4, runs=12, seed=5,
        graph={"edges": [[1, 2], [1, 3], [1, 4], [1, 5]]}, T=1.0, K=1,
        plant={"type": "linear", "A": [[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]],
               "B": [0, 0, 1]},
        initial={"box": [[0, 100], [0, 100], [0, 100]]},
        design={"theorem": "3", "k": [-0.25, 0.0]},
        dos={"model": "bernoulli", "p": 0.2}, simulate={"steps": 120},
    )
    # the keyword spec has no name: every row still equals the file's
    pd.testing.assert_frame_equal(_rows(c), _rows(reference))
    with pytest.raises(SpecError, match="not both"):
        z.campaign("x.toml", out=tmp_path / "o", T=1.0)


def test_campaign_to_dict_round_trips(reference):
    doc = json.loads(json.dumps(reference.to_dict()))
    back = z.Campaign.from_dict(doc)
    assert back == reference
    assert back.to_dict() == reference.to_dict()
    assert "12 runs x 1 points" in repr(reference)


def test_a_run_over_the_memory_budget_is_refused_before_any_work(spec_path, tmp_path):
    from zihdesign.errors import SimulationError

    with pytest.raises(SimulationError, match="budget"):
        z.campaign(spec_path, out=tmp_path / "o", workers=1, steps=10**12)
    assert not (tmp_path / "o").exists()


def test_a_bad_or_unreachable_scheduler_is_one_typed_error(monkeypatch):
    import time

    from zihdesign.errors import SimulationError
    from zihdesign.workflow import _engine

    with pytest.raises(SimulationError, match="tcp://HOST:PORT") as err:
        map_tasks(_square, [1, 2], scheduler="127.0.0.1:8786")
    assert err.value.field == "scheduler"
    monkeypatch.setattr(_engine, "CONNECT_TIMEOUT", 2.0)
    with socket_port() as port:  # bound, never listening: nothing answers there
        t0 = time.monotonic()
        with pytest.raises(SimulationError, match="cannot reach") as err:
            map_tasks(_square, [1, 2], scheduler=f"tcp://127.0.0.1:{port}")
        assert err.value.field == "scheduler"
        assert time.monotonic() - t0 < 30


def socket_port():
    import contextlib
    import socket

    @contextlib.contextmanager
    def bound():
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            yield s.getsockname()[1]

    return bound()


@pytest.mark.filterwarnings("ignore:.*not this chunk's result")
def test_foreign_chunk_files_are_never_read_as_rows(spec_path, tmp_path):
    """Another campaign's leftovers in the folder (its manifest deleted) are removed on
    --resume, and runs_table reads only this campaign's stamped chunks."""
    out = tmp_path / "o"
    z.campaign(spec_path, out=out, workers=1, runs=12, chunk=3)
    (out / "runs" / "manifest.json").unlink()
    with pytest.warns(UserWarning, match="not a chunk of this campaign"):
        c = z.campaign(spec_path, out=out, workers=1, runs=6, chunk=3, resume=True)
    assert sorted(c.runs_table()["run"]) == list(range(6))
    assert len(c.files()) == 2 and c.summary_dict()["runs"] == 6


def test_hostile_manifests_and_sweeps_are_one_typed_error(spec_path, tmp_path):
    out = tmp_path / "o"
    z.campaign(spec_path, out=out, workers=1, runs=4, chunk=2)
    man = out / "runs" / "manifest.json"
    doc = json.loads(man.read_text())
    doc["meta"] = [1, 2]
    man.write_text(json.dumps(doc))
    with pytest.raises(OutputError, match="damaged"):
        z.Campaign.load(out)
    doc.pop("meta")
    man.write_text(json.dumps(doc))
    with pytest.raises(OutputError, match="not a campaign"):
        z.Campaign.load(out)
    with pytest.raises(SpecError, match="list of values") as err:
        z.campaign(spec_path, out=tmp_path / "s", workers=1, sweep={"K": 2})
    assert err.value.field == "campaign.sweep.K"


def test_workers_1_stays_in_process_whatever_the_environment_says(monkeypatch):
    monkeypatch.setenv("ZIHDESIGN_SCHEDULER", "tcp://127.0.0.1:9")  # nothing listens
    assert map_tasks(_square, [2, 3], workers=1) == [4, 9]


def test_too_many_workers_is_refused_before_anything_is_written(spec_path, tmp_path):
    # each local worker is a process of ~300 MB: 100,000 were killed by the kernel; the
    # limit is 4 per core, checked before the output folder or its manifest exist
    from zihdesign.errors import SimulationError
    from zihdesign.workflow._engine import WORKERS_PER_CORE, default_workers

    most = WORKERS_PER_CORE * default_workers()
    out = tmp_path / "c"
    with pytest.raises(SimulationError, match=f"must be <= {most}"):
        z.campaign(spec_path, out=out, workers=most + 1)
    assert not out.exists()
    with pytest.raises(SimulationError, match=f"must be <= {most}"):
        map_tasks(_square, [1, 2], workers=10**5)
