"""Verification campaigns: Monte-Carlo runs of a design and sweeps over DoS level, K, T, eps or beta0, on the parallel engine.

A campaign draws every run from its own random stream, so that run ``i`` of a sweep
point depends only on ``(seed, point, i)`` — never on the chunk size, the number of
workers or the order chunks finish in:

* the DoS pattern of run ``i`` comes from
  ``numpy.random.default_rng(numpy.random.SeedSequence(seed, spawn_key=(i, 0)))``,
* its initial states (a uniform draw from ``[initial] box``; the given states when
  the spec has no box) from ``SeedSequence(seed, spawn_key=(i, 1))``.

The streams do not depend on the sweep point: run ``i`` meets the same random numbers
at every point (common random numbers), so differences between points come from the
swept parameter, not from the draws. Chunks are computed by :func:`run_chunks` and
kept as Parquet files under ``OUT/runs/``.
"""

from __future__ import annotations

import inspect
import itertools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from zihdesign._core.fmt import Summary
from zihdesign._core.io import to_jsonable, write_atomic
from zihdesign._version import __version__
from zihdesign.errors import (
    InfeasibleError,
    OutputError,
    SimulationError,
    SolverError,
    SpecError,
)
from zihdesign.sim import simulate_feng_ishii, simulate_zih_linear
from zihdesign.sim._beyond import not_covered_line
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE
from zihdesign.spec import Spec, dump_spec_toml, load_spec, spec_hash
from zihdesign.spec._schema import SWEEP_AXES, CampaignSection
from zihdesign.workflow._beyond import beyond_point, beyond_rows, check_linear, check_patterns
from zihdesign.workflow._campaign_summary import (
    campaign_summary,
    linear_row,
    plot_summary,
    summary_lines,
)
from zihdesign.workflow._engine import (
    MANIFEST_NAME,
    Chunk,
    ChunkRun,
    chunk_path,
    read_manifest,
    read_stamped,
    run_chunks,
)
from zihdesign.workflow._horizon import auto_steps
from zihdesign.workflow._make import synthesized_design
from zihdesign.workflow._native import spec_or_keywords
from zihdesign.workflow._nonlinear import eso_settings, initial_states
from zihdesign.workflow._nonlinear import simulate_runs as nl_runs
from zihdesign.workflow._problem import Problem, as_problem
from zihdesign.workflow._simulate import baseline_table
from zihdesign.workflow._sweep import dos_level_table, feng_ishii_level_bound

__all__ = ["Campaign", "campaign", "campaign_points", "run_streams", "simulate_run", "simulate_runs"]

#: Runs per chunk when neither the call nor ``[campaign] chunk`` says: about 16 chunks,
#: at most this many runs each (a chunk is the unit a crash can lose).
DEFAULT_MAX_CHUNK = 200
#: A baseline run reaches consensus when its relative error is below this (as in the
#: DoS-level sweep, :func:`~zihdesign.workflow.dos_level_sweep`).
BASELINE_RELATIVE_TOLERANCE = 1e-6
_FORMAT = "zihdesign-campaign"


# ============================================================================ streams
def run_streams(seed: int, run: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The random generators of run ``run``: (DoS pattern, initial states).

    ``default_rng(SeedSequence(seed, spawn_key=(run, 0)))`` and ``(run, 1)``: a
    function of the seed and the run index only.
    """
    return (
        np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 0))),
        np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 1))),
    )


def _initial_set(problem: Problem):
    initial = problem.initial
    if initial.box is not None and initial.states is not None:
        # Monte-Carlo over the box even for one run (draw() keeps given states then)
        initial = replace(initial, states=None)
    return initial


def default_tolerance(problem: Problem) -> float:
    """A linear campaign's consensus tolerance when none is given: the engine's default
    ``1e-6 max(1, max |x0|)`` with ``max |x0|`` over the whole initial set (the box's
    corners, or the given states), the same for every run and chunk."""
    init = _initial_set(problem)
    if init.box is not None:
        scale = float(np.max(np.abs(np.asarray(init.box, dtype=float))))
    else:
        scale = float(np.max(np.abs(init.draw(problem.graph.n, 1, np.random.default_rng(0)))))
    return CONSENSUS_TOLERANCE_SCALE * max(1.0, scale)


def _initial_state(problem: Problem, rng: np.random.Generator) -> np.ndarray:
    """One run's initial states (1, N, n): from the box when there is one."""
    return _initial_set(problem).draw(problem.graph.n, 1, rng)


# ============================================================================ points
def campaign_points(sweep: Mapping[str, list]) -> list[dict]:
    """The sweep points of a ``[campaign] sweep`` table, numbered from 0.

    The grid is the Cartesian product of the axes in the order ``dos_level, K, T, eps,
    beta0`` (the last axis varies fastest); no sweep is one point with no values.
    """
    axes = [a for a in SWEEP_AXES if a in sweep]
    grid = itertools.product(*(list(sweep[a]) for a in axes))
    return [{"point_id": i, "values": dict(zip(axes, combo, strict=True))}
            for i, combo in enumerate(grid)]


def _point_spec(base: dict, values: Mapping[str, Any]) -> Spec:
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    d.pop("campaign", None)
    net = dict(d["network"])
    design = dict(d.get("design", {}))
    for axis, v in values.items():
        if axis == "K":
            for key in ("K", "levels", "bits"):
                net.pop(key, None)
            net["K"] = int(v)
        elif axis == "T":
            net["T"] = v
        elif axis == "beta0":
            design["beta0"] = v
        elif axis == "eps":
            design["eps"] = v
        elif axis == "dos_level":
            # a per-link spec stays per-link: the level is then each link's loss rate
            per_link = (base.get("dos") or {}).get("per_link")
            d["dos"] = dos_level_table(v) | ({"per_link": per_link} if per_link else {})
    d["network"] = net
    d["design"] = design
    return load_spec(d)


# ============================================================================ one run
def _backend_kw(engine) -> dict:
    # the compiled kernel (issue 12, item 1): "auto" lets the engine use it when numba
    # is importable (bit-identical to the numpy loop, docs/kernel.md)
    if "backend" in inspect.signature(engine).parameters:
        return {"backend": "auto"}
    return {}


def simulate_run(problem: Problem, params, *, seed: int, run: int, steps: int,
                 baseline=None, tolerance: float | None = None,
                 eso: Mapping[str, Any] | None = None) -> dict:
    """One campaign run: its row (see docs/campaign.md for the columns).

    Parameters
    ----------
    problem : Problem
        A linear or strict-feedback problem (its DoS model and initial set are used).
    params : ProtocolParameters
        The design's parameters.
    seed, run : int
        The campaign's seed and the run index (:func:`run_streams`).
    steps : int
        Transmission attempts.
    baseline : BaselineSection, optional
        Also run the Feng-Ishii baseline on the same attack and initial states (linear
        agents).
    tolerance : float, optional
        Consensus tolerance (default: the simulator's; ``[tuning] sigma`` for
        strict-feedback agents).
    eso : dict, optional
        ``{"eps", "l", "M"}`` of the design's observer: required for strict-feedback
        agents.
    """
    return simulate_runs(problem, params, seed=seed, runs=[run], steps=steps,
                         baseline=baseline, tolerance=tolerance, eso=eso)[0]


def _consensus_attempt(y: np.ndarray, k: np.ndarray, sigma: float, reached: bool) -> int:
    """The attempt from which ``max |y_i - y_j|`` stays within sigma (-1: not at the end)."""
    if not reached:
        return -1
    above = np.flatnonzero(y.max(axis=1) - y.min(axis=1) > sigma)
    return int(k[above[-1]] + 1) if above.size else 0


def _nonlinear_rows(problem: Problem, params, eso: Mapping[str, Any], *, seed: int,
                    idx: list[int], steps: int, tolerance: float | None) -> list[dict]:
    """The rows of strict-feedback runs: each from its own streams, one batch per call."""
    patterns, xs, zs = [], [], []
    init = _initial_set(problem)
    for i in idx:
        dos_rng, x_rng = run_streams(seed, i)
        patterns.append(problem.dos.sample_run(steps + 1, T=problem.T, rng=dos_rng))
        x0, z0 = initial_states(problem, 1, x_rng, initial=init)
        xs.append(x0[0])
        zs.append(z0[0])
    tun = problem.spec.tuning
    sigma = float(tolerance) if tolerance is not None else float(tun.sigma)
    t0 = time.perf_counter()
    results = nl_runs(problem, params, eps=float(eso["eps"]), l=list(eso["l"]),
                      M=list(eso["M"]), x0=np.stack(xs), z0=np.stack(zs),
                      success=np.stack(patterns), sigma=sigma,
                      tau0=min(float(tun.transient), steps * float(params.T)), record=(),
                      decimate=1, batch_size=1)
    # one compiled call per run: the simulator refines an interval's substeps for a whole
    # batch when one of its runs needs it, so a batched run would depend on its batch
    wall = (time.perf_counter() - t0) / len(idx)
    rows = []
    for run, res in zip(idx, results, strict=True):
        d = res._summary_data()
        row: dict[str, Any] = {
            "index": run, "seed": int(seed), "steps": int(steps),
            "success_fraction": 1.0 - float(d["dos_fraction"]),
            "longest_loss_run": int(d["max_consecutive_losses"]),
            "saturations": int(d["quantizer_saturations"]),
            "max_quantizer_argument": float(d["max_quantizer_argument"]),
            "final_consensus_error": float(d["final_consensus_error"]),
        }
        for m, v in enumerate(d["final_mean_state"]):
            row[f"final_mean_state_{m}"] = float(v)
        row["diverged"] = d["diverged_at"] is not None
        row["consensus_reached"] = bool(d["consensus_reached"])
        att = _consensus_attempt(np.asarray(res.y), np.asarray(res.k), sigma,
                                 row["consensus_reached"])
        row["attempts_to_consensus"] = att
        row["time_to_consensus"] = att * float(params.T) if att >= 0 else math.nan
        row["eso_saturations_after_transient"] = int(d["eso_saturation_count_after_transient"])
        row["eso_error_after_transient"] = float(d["eso_error_after_transient"])
        row["wall_time"] = wall
        rows.append(row)
    return rows


def simulate_runs(problem: Problem, params, *, seed: int, runs, steps: int,
                  baseline=None, tolerance: float | None = None,
                  eso: Mapping[str, Any] | None = None) -> list[dict]:
    """The rows of the campaign runs ``runs`` (indices at one sweep point), simulated as
    one batch.

    Each run's DoS pattern and initial states come from its own streams
    (:func:`run_streams`) and each run of a batch evolves independently of the others
    (the engines' batch axis; tested for both backends), so a row does not depend on
    which runs share its batch. ``wall_time`` is the batch's simulation time divided
    by its runs. Strict-feedback runs (``eso`` required, as in :func:`simulate_run`)
    are one compiled call each.
    """
    idx = [int(i) for i in runs]
    if problem.plant_type == "strict-feedback":
        if eso is None:
            raise SimulationError("strict-feedback runs need the design's ESO settings "
                                  "(eps, l, M)", field="eso")
        return _nonlinear_rows(problem, params, eso, seed=seed, idx=idx, steps=steps,
                               tolerance=tolerance)
    if problem.beyond is not None:  # per-link DoS / switching (docs/beyond.md)
        return beyond_rows(problem, params, seed=seed, idx=idx, steps=steps,
                           tolerance=tolerance, streams=_beyond_stream,
                           initial_state=_initial_state)
    patterns, states = [], []
    for i in idx:
        dos_rng, x_rng = run_streams(seed, i)
        patterns.append(problem.dos.sample_run(steps + 1, T=problem.T, rng=dos_rng))
        states.append(_initial_state(problem, x_rng)[0])
    success = np.stack(patterns)
    x0 = np.stack(states)
    p = params
    t0 = time.perf_counter()
    res = simulate_zih_linear(
        problem.canonical, p.k, problem.graph.laplacian, x0_user=x0, success=success,
        T=p.T, c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1, beta0=p.beta0,
        K=p.K, record="summary", consensus_tolerance=tolerance, track_consensus=True,
        **_backend_kw(simulate_zih_linear),
    )
    wall = (time.perf_counter() - t0) / len(idx)
    b = None
    if baseline is not None:
        t0 = time.perf_counter()
        b = simulate_feng_ishii(
            problem.plant.A, problem.plant.B, problem.graph.laplacian, Kc=baseline.Kc,
            gamma1=baseline.gamma1, gamma2=baseline.gamma2, beta0=baseline.beta0,
            K=baseline.K, success=success, x0=x0, record="summary",
            consensus_tolerance=tolerance, **_backend_kw(simulate_feng_ishii),
        )
        b_wall = (time.perf_counter() - t0) / len(idx)
    rows = []
    for j, run in enumerate(idx):
        row = linear_row(res, j, run=run, seed=seed, steps=steps, T=p.T, wall=wall)
        if b is not None:
            scale = max(float(np.max(np.abs(b.final_state[j]))), 1.0)
            rel = float(b.final_consensus_error[j]) / scale
            row["baseline_saturations"] = int(b.quantizer_saturations[j])
            row["baseline_final_consensus_error"] = float(b.final_consensus_error[j])
            row["baseline_relative_error"] = rel
            row["baseline_consensus_reached"] = bool(
                b.quantizer_saturations[j] == 0 and rel < BASELINE_RELATIVE_TOLERANCE
                and b.diverged_at[j] < 0
            )
            row["baseline_wall_time"] = b_wall
        rows.append(row)
    return rows


def _beyond_stream(seed: int, run: int, key) -> np.random.Generator:
    """Run ``run``'s stream ``key`` of an extension: ``SeedSequence(seed, spawn_key=(run,
    *key))`` (key 0 and 1 are :func:`run_streams`' DoS and initial-state streams)."""
    key = (key,) if isinstance(key, int) else tuple(key)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, *key)))


# one Problem per worker process and point spec: the chunk payload carries TOML text,
# never a Problem (sparse Laplacians, cached properties), and a worker builds it once
_PROBLEMS: dict[str, Problem] = {}


def _problem_of(digest: str, toml_text: str) -> Problem:
    problem = _PROBLEMS.get(digest)
    if problem is None:
        if len(_PROBLEMS) > 64:  # a long-lived worker of many campaigns
            _PROBLEMS.clear()
        problem = as_problem(toml_text)
        _PROBLEMS[digest] = problem
    return problem


def _run_chunk(payload: Mapping[str, Any], chunk: Chunk):
    """The chunk function of a campaign: one row per run of the chunk's point."""
    import pandas as pd

    pt = payload["points"][chunk.info["point"]]
    problem = _problem_of(pt["hash"], pt["toml"])
    bl = problem.spec.baseline if payload["baseline"] else None
    offset = chunk.info["offset"]
    rows = simulate_runs(problem, pt["params"], seed=payload["seed"],
                         runs=[run_id - offset for run_id in chunk.runs], steps=pt["steps"],
                         baseline=bl, tolerance=payload["tolerance"], eso=pt.get("eso"))
    rows = [{"run": int(run_id), "point_id": int(chunk.info["point"]),
             **dict(pt["values"]), **row} for run_id, row in zip(chunk.runs, rows, strict=True)]
    return pd.DataFrame(rows)


# ============================================================================ result
@dataclass(frozen=True)
class Campaign:
    """The outcome of :func:`campaign`: where its rows are and what they are.

    Attributes
    ----------
    out : Path
        The campaign's folder (rows in ``out/runs/chunk-*.parquet``).
    spec_hash : str
        SHA-256 of the spec without its ``[campaign]`` table.
    seed, runs, chunk : int
        The stream seed, runs per sweep point, runs per chunk.
    sweep : dict
        The sweep axes and their values.
    points : tuple of dict
        Every sweep point: ``point_id``, ``values``, ``certified`` (and ``reason`` when
        not), ``steps`` and, when certified, the design's ``parameters``.
    baseline : str or None
        ``"feng-ishii"`` when the baseline ran beside every run.
    chunks : ChunkRun or None
        What this call computed (None for :meth:`load`).
    baseline_bound : float or None
        Remark 8's tolerable DoS level of the ``[baseline]`` (marked on a ``dos_level``
        figure), when the baseline ran.
    """

    out: Path
    spec_hash: str
    seed: int
    runs: int
    chunk: int
    sweep: dict
    points: tuple[dict, ...]
    baseline: str | None = None
    chunks: ChunkRun | None = field(default=None, compare=False)
    baseline_bound: float | None = None

    @property
    def runs_dir(self) -> Path:
        """``out/runs``."""
        return Path(self.out) / "runs"

    def _manifest(self) -> dict:
        doc = read_manifest(self.runs_dir)
        if doc is None:
            raise OutputError(f"no campaign in {self.out} (no runs/manifest.json)", field="out")
        if not isinstance(doc.get("chunks"), int) or not isinstance(doc.get("meta_sha256"), str):
            raise OutputError(f"{self.runs_dir / 'manifest.json'} is damaged (no chunk count "
                              "or stamp)", field="out")
        return doc

    def files(self) -> list[Path]:
        """The campaign's chunk files present under ``out/runs`` (the manifest's chunk ids
        only), in chunk order."""
        doc = self._manifest()
        paths = (chunk_path(self.runs_dir, i) for i in range(doc["chunks"]))
        return [p for p in paths if p.exists()]

    def runs_table(self):
        """Every row of the campaign as a pandas DataFrame, sorted by run id.

        Only the manifest's chunks are read, each re-checked against its stamp (this
        campaign's and its chunk id); a file that fails is left out with a warning, and
        a run id found twice is an :class:`~zihdesign.errors.OutputError`.
        """
        import pandas as pd

        doc = self._manifest()
        tables = []
        for i in range(doc["chunks"]):
            t = read_stamped(chunk_path(self.runs_dir, i), doc["meta_sha256"], i)
            if t is not None:
                tables.append(t.to_pandas())
        if not tables:
            return pd.DataFrame({"run": pd.Series([], dtype="int64"),
                                 "point_id": pd.Series([], dtype="int64")})
        rows = pd.concat(tables, ignore_index=True)
        twice = rows["run"][rows["run"].duplicated()]
        if len(twice):
            raise OutputError(f"{self.runs_dir} holds run ids more than once (e.g. "
                              f"{int(twice.iloc[0])}); run the campaign again into a new "
                              "folder", field="out")
        return rows.sort_values("run", kind="stable").reset_index(drop=True)

    def summary_dict(self) -> dict:
        """Per sweep point: runs, consensus rate with its Wilson 95 % interval, saturation
        rate, final-error quantiles, for zihdesign and the baseline
        (:func:`~zihdesign.workflow._campaign_summary.campaign_summary`), JSON-ready."""
        return campaign_summary(self.runs_table(), self.points)

    def summary(self) -> Summary:
        """The printable :class:`~zihdesign._core.fmt.Summary` of :meth:`summary_dict`
        (a mapping with the same keys: ``s["points"][i]["consensus_rate"]``)."""
        s = summary_lines(self.summary_dict(), title=repr(self))
        off = [p for p in self.points if p.get("covered_by_theorems") is False]
        if off:  # per-link DoS / switching: say it before any rate
            s = Summary(s.to_dict(), [not_covered_line(off[0]), *s.lines], title=repr(self))
        return s

    def write_summary(self, summary: Mapping[str, Any] | None = None) -> Path:
        """Write ``out/campaign.json`` atomically: :meth:`to_dict` (the manifest's
        metadata) and ``"summary"`` (:meth:`summary_dict`, or the one given).

        Returns
        -------
        Path
        """
        import json

        doc = self.to_dict()
        doc["summary"] = to_jsonable(dict(summary) if summary is not None
                                     else self.summary_dict())
        return write_atomic(Path(self.out) / "campaign.json",
                            json.dumps(doc, indent=1, allow_nan=False) + "\n")

    def to_dict(self) -> dict:
        """JSON-ready dict (no rows; see :meth:`runs_table`)."""
        return to_jsonable({
            "format": _FORMAT,
            "out": str(self.out),
            "spec_sha256": self.spec_hash,
            "seed": self.seed,
            "runs": self.runs,
            "chunk": self.chunk,
            "sweep": self.sweep,
            "baseline": self.baseline,
            "baseline_bound": self.baseline_bound,
            "points": list(self.points),
        })

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> Campaign:
        """The inverse of :meth:`to_dict`."""
        return cls(Path(doc["out"]), doc["spec_sha256"], int(doc["seed"]), int(doc["runs"]),
                   int(doc["chunk"]), dict(doc["sweep"]), tuple(doc["points"]),
                   doc.get("baseline"), baseline_bound=doc.get("baseline_bound"))

    @classmethod
    def load(cls, out: str | Path) -> Campaign:
        """The campaign recorded in ``out/runs/manifest.json``."""
        doc = read_manifest(Path(out) / "runs")
        if doc is None:
            raise SimulationError(f"no campaign in {out} (no runs/manifest.json)", field="out")
        meta = dict(doc.get("meta") or {})
        if meta.get("format") != _FORMAT:
            raise OutputError(f"{Path(out) / 'runs' / MANIFEST_NAME} is not a campaign's "
                              "manifest", field="out")
        meta["out"] = str(out)
        try:
            return cls.from_dict(meta)
        except (KeyError, TypeError, ValueError) as exc:
            raise OutputError(f"{Path(out) / 'runs' / MANIFEST_NAME} is damaged ({exc!r} "
                              "missing or malformed)", field="out") from None

    def plot(self, ax=None):
        """Consensus rate with its Wilson 95 % interval against the swept parameter.

        A curve for a Monte-Carlo or a 1-D sweep, one heat map per scheme for a 2-D one;
        zihdesign and the baseline side by side; on a ``dos_level`` sweep the paper's
        ~0.07 breakdown of the baseline and Remark 8's bound are marked
        (:func:`~zihdesign.workflow._campaign_summary.plot_summary`).

        Parameters
        ----------
        ax : matplotlib Axes or array of them, optional
            Draw there; a new pyplot figure otherwise.

        Returns
        -------
        ResultPlot
        """
        return plot_summary(self.summary_dict(), ax=ax, baseline_bound=self.baseline_bound)

    def __repr__(self) -> str:
        return (f"Campaign({self.out}: {self.runs} runs x {len(self.points)} points, "
                f"seed {self.seed}, chunk {self.chunk})")


# ============================================================================ campaign
def _settings(spec: Spec, runs, seed, chunk, sweep) -> CampaignSection:
    table = spec.campaign.model_dump() if spec.campaign is not None else {}
    for key, v in (("runs", runs), ("seed", seed), ("chunk", chunk)):
        if v is not None:
            table[key] = v
    if sweep is not None:
        if not isinstance(sweep, Mapping):
            raise SpecError(f"must be a table of axis = [values], got {sweep!r}",
                            field="campaign.sweep")
        for k, v in sweep.items():
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                raise SpecError(f"must be a list of values, got {v!r}",
                                field=f"campaign.sweep.{k}")
        table["sweep"] = {k: list(v) for k, v in dict(sweep).items()}
    runs_ = table.get("runs", CampaignSection().runs)
    if table.get("chunk") is None and isinstance(runs_, int) and runs_ >= 1:
        table["chunk"] = max(1, min(DEFAULT_MAX_CHUNK, math.ceil(runs_ / 16)))
    if chunk is None and isinstance(table.get("chunk"), int) and isinstance(runs_, int):
        # a [campaign] chunk larger than a --runs override shrinks with it
        table["chunk"] = min(table["chunk"], max(runs_, 1))
    base = tomllib.loads(dump_spec_toml(spec))
    base["campaign"] = table
    return load_spec(base).campaign  # the schema's checks and messages (campaign.*)


def campaign(
    spec=None,
    *,
    out: str | Path,
    runs: int | None = None,
    seed: int | None = None,
    chunk: int | None = None,
    sweep: Mapping[str, list] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = False,
    baseline: str | None = None,
    steps: int | str | None = None,
    tolerance: float | None = None,
    name: str | None = None,
    graph: Any = None,
    network: Mapping | None = None,
    T: float | None = None,
    K: int | None = None,
    levels: int | None = None,
    bits: int | None = None,
    plant: Any = None,
    initial: Any = None,
    design: Mapping | None = None,
    dos: Mapping | None = None,
    simulate: Mapping | None = None,
) -> Campaign:
    """Run a verification campaign: many seeded runs of the design, per sweep point.

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict, optional
        A linear or strict-feedback spec; its ``[campaign]`` table gives the defaults
        below. Leave it out to give the spec as keywords (below).
    out : path
        The campaign's folder: rows go to ``out/runs/chunk-NNNNN.parquet``, with
        ``out/runs/manifest.json``.
    runs : int, optional
        Runs per sweep point (default ``[campaign] runs``, 100).
    seed : int, optional
        Seed of every run's streams (default ``[campaign] seed``, 0; see
        :func:`run_streams`).
    chunk : int, optional
        Runs per chunk file (default ``[campaign] chunk``, else ``ceil(runs / 16)``
        capped at 200). The rows do not depend on it.
    sweep : dict, optional
        ``{"dos_level": [...], "K": [...], "T": [...], "eps": [...], "beta0": [...]}``
        (default ``[campaign] sweep``): every combination is a sweep point with its own
        design. A ``dos_level`` replaces the spec's ``[dos]`` by Bernoulli losses of
        that probability; K, T, eps and beta0 replace the spec's value before the
        design is synthesized and certified. A point that cannot be certified is
        recorded (``certified: false``) and not simulated.
    workers : int, optional
        ``1``: in this process; default one Dask worker process per core.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask cluster (default
        ``ZIHDESIGN_SCHEDULER``).
    resume : bool
        Keep the chunk files of an interrupted run of the same campaign (same spec,
        seed, runs, chunk, sweep, steps, baseline) and compute the rest.
    progress : bool
        A bar with runs/s on a terminal.
    baseline : {"feng-ishii"} or dict, optional
        Also run the Feng-Ishii baseline of ``[baseline]`` on every run's attack. In the
        keyword form a dict is the ``[baseline]`` table itself, and it is run.
    steps : int or "auto", optional
        Attempts per run (default ``[simulate] steps``); ``"auto"``: each point's
        predicted horizon (:meth:`Design.horizon <zihdesign.Design.horizon>`).
    tolerance : float, optional
        Consensus tolerance (default ``[simulate] tolerance`` or the simulator's).
    name, graph, network, T, K, levels, bits, plant, initial, design, dos, simulate : optional
        The spec in keyword form, as in :func:`~zihdesign.design` (docs/api.md, "Native
        inputs"); giving both ``spec`` and keywords is a :class:`SpecError`.

    Returns
    -------
    Campaign

    Raises
    ------
    SpecError
        ``[campaign]`` values (or their overrides) out of range, runs x points over
        the budget, a spec without a linear or strict-feedback plant, an ``eps`` sweep
        of linear agents, or the baseline with strict-feedback agents.
    OutputError
        ``out/runs`` holds another campaign, or this one without ``resume``.
    """
    baseline_table_ = baseline if isinstance(baseline, Mapping) else None
    if baseline_table_ is not None:
        baseline = baseline_table_.get("scheme", "feng-ishii")
    spec = spec_or_keywords(
        spec, "campaign", name=name, graph=graph, network=network, T=T, K=K, levels=levels,
        bits=bits, plant=plant, initial=initial, design=design, dos=dos, simulate=simulate,
        baseline=baseline_table_,
    )
    problem = as_problem(spec)
    sp = problem.spec
    nonlinear = problem.plant_type == "strict-feedback"
    if not nonlinear and (problem.plant_type != "linear" or problem.canonical is None):
        raise SpecError("campaigns simulate linear or strict-feedback agents ([plant] type "
                        "= 'linear' or 'strict-feedback')", field="plant")
    if nonlinear and baseline is not None:
        raise SpecError("the Feng-Ishii baseline is for known linear agents", field="baseline")
    settings = _settings(sp, runs, seed, chunk, sweep)
    if baseline not in (None, "feng-ishii"):
        raise SpecError(f"unknown baseline {baseline!r}; valid: feng-ishii", field="baseline")
    bound = None
    if baseline is not None:
        baseline_table(problem, problem.states_per_agent)
        bound = feng_ishii_level_bound(float(sp.baseline.gamma1), float(sp.baseline.gamma2))
    if isinstance(steps, str) and steps.strip().lower() != "auto":
        raise SimulationError(f"must be a positive integer or 'auto', got {steps!r}",
                              field="simulate.steps")
    if isinstance(steps, int) and (isinstance(steps, bool) or steps < 1):
        raise SimulationError(f"must be >= 1, got {steps}", field="simulate.steps")
    if "eps" in settings.sweep and not nonlinear:
        raise SpecError("eps is the ESO gain of strict-feedback agents; this spec's agents "
                        "are linear", field="campaign.sweep.eps")
    tol = tolerance if tolerance is not None else sp.simulate.tolerance
    if tol is None and not nonlinear:
        # the engine's default scales with the batch's largest initial state: a chunk's
        # would depend on which runs share it, so one value for the whole campaign
        tol = default_tolerance(problem)
    base = tomllib.loads(dump_spec_toml(sp))
    points, payload_points = [], {}
    for pt in campaign_points(settings.sweep):
        pspec = _point_spec(base, pt["values"]) if pt["values"] else sp.model_copy(
            update={"campaign": None})
        pproblem = problem if not pt["values"] else as_problem(pspec)
        record = dict(pt)
        try:
            d = synthesized_design(pproblem)
        except (InfeasibleError, SolverError) as exc:
            record.update(certified=False, reason=str(exc))
            points.append(record)
            continue
        n = auto_steps(pproblem, d, tolerance=tol) if isinstance(steps, str) \
            else pproblem.steps(steps)
        # a worker holds one chunk at a time: its patterns and states, summaries only (and
        # strict-feedback runs' outputs at every attempt, for their time to consensus)
        pproblem.budget.simulation(steps=int(n), runs=settings.chunk, agents=pproblem.graph.n,
                                   states=pproblem.states_per_agent,
                                   recorded_instants=int(n) + 1 if nonlinear else 2,
                                   recorded_runs=settings.chunk, field="simulate.steps")
        record.update(certified=True, steps=int(n), parameters=d.parameters.to_dict()
                      if hasattr(d.parameters, "to_dict") else None)
        if pproblem.beyond is not None:  # the certificate does not cover these runs
            check_linear(pproblem, baseline)
            check_patterns(pproblem, runs=settings.chunk, steps=int(n))
            record.update(beyond_point(pproblem))
        points.append(record)
        text = dump_spec_toml(pspec)
        payload_points[pt["point_id"]] = {
            "toml": text, "hash": spec_hash(pspec), "params": d.parameters,
            "steps": int(n), "values": pt["values"],
        }
        if nonlinear:  # frozen here, as the simulation of a design freezes them
            eso = eso_settings(pproblem, d)
            payload_points[pt["point_id"]]["eso"] = {"eps": float(eso.eps),
                                                     "l": list(eso.l), "M": list(eso.M)}
            record["eso"] = payload_points[pt["point_id"]]["eso"]
    r, c = settings.runs, settings.chunk
    chunks, cid = [], 0
    for pid in sorted(payload_points):
        for a in range(0, r, c):
            offset = pid * r  # run id = point_id x runs + i: unique over the sweep
            chunks.append(Chunk(cid, tuple(range(offset + a, offset + min(a + c, r))),
                                {"point": pid, "offset": offset}))
            cid += 1
    shash = spec_hash(sp.model_copy(update={"campaign": None}))
    meta = {
        "format": _FORMAT,
        "spec_sha256": shash,
        "seed": settings.seed,
        "runs": r,
        "chunk": c,
        "sweep": settings.sweep,
        "baseline": baseline,
        "baseline_bound": bound,
        "tolerance": tol,
        "points": points,
        "streams": "SeedSequence(seed, spawn_key=(i, 0)) DoS, (i, 1) initial states",
        # rows of two code versions must not mix under --resume
        "zihdesign": __version__,
    }
    payload = {"seed": settings.seed, "baseline": baseline is not None, "tolerance": tol,
               "points": payload_points}
    out = Path(out)
    cr = run_chunks(_run_chunk, payload, chunks, out / "runs", workers=workers,
                    scheduler=scheduler, resume=resume, progress=progress, meta=meta,
                    desc="campaign")
    result = Campaign(out, shash, settings.seed, r, c, dict(settings.sweep), tuple(points),
                      baseline, cr, baseline_bound=bound)
    result.write_summary()  # OUT/campaign.json, atomically, once every chunk is in
    return result

