"""Layer 3: the only layer that sees a Spec.

A :class:`Problem` is built once from a spec (:func:`build_problem`); :func:`design`,
:func:`check`, :func:`normal_form`, :func:`pareto`, :func:`simulate` and the studies
take either a spec or that problem and work on it.
"""

from zihdesign.workflow._api import Problem, build_problem, check, design, normal_form, pareto
from zihdesign.workflow._baseline_tune import (
    BaselinePoint,
    BaselineTuning,
    equal_bits_K,
    place_baseline_gain,
    tune_baseline,
)
from zihdesign.workflow._blocks import (
    ChBound,
    EsoBlock,
    GainsBlock,
    Provenance,
    SolverInfo,
    VerificationRecord,
)
from zihdesign.workflow._campaign import Campaign, campaign, campaign_points, run_streams
from zihdesign.workflow._campaign_summary import campaign_summary
from zihdesign.workflow._codesign import Codesign, codesign
from zihdesign.workflow._design import Design
from zihdesign.workflow._engine import Chunk, ChunkRun, map_tasks, run_chunks
from zihdesign.workflow._export_file import export_design_json
from zihdesign.workflow._horizon import Horizon
from zihdesign.workflow._loopback import LoopbackResult, loopback
from zihdesign.workflow._margins import MarginStudy, empirical_margins
from zihdesign.workflow._report_file import report_design_json
from zihdesign.workflow._reporting import report_inputs
from zihdesign.workflow._simulate import simulate
from zihdesign.workflow._sweep import DosSweep, dos_level_sweep, feng_ishii_level_bound
from zihdesign.workflow._verify import Verification

__all__ = [
    "BaselinePoint",
    "BaselineTuning",
    "Campaign",
    "ChBound",
    "Chunk",
    "ChunkRun",
    "Codesign",
    "Design",
    "DosSweep",
    "EsoBlock",
    "GainsBlock",
    "Horizon",
    "LoopbackResult",
    "MarginStudy",
    "Problem",
    "Provenance",
    "SolverInfo",
    "Verification",
    "VerificationRecord",
    "build_problem",
    "campaign",
    "campaign_points",
    "campaign_summary",
    "check",
    "codesign",
    "design",
    "dos_level_sweep",
    "empirical_margins",
    "equal_bits_K",
    "export_design_json",
    "feng_ishii_level_bound",
    "loopback",
    "map_tasks",
    "normal_form",
    "pareto",
    "place_baseline_gain",
    "report_design_json",
    "report_inputs",
    "run_chunks",
    "run_streams",
    "simulate",
    "tune_baseline",
]
