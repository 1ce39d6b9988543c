"""The TOML spec, version 1, as pydantic models (unknown keys are errors)."""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, model_validator

from zihdesign._core.budget import EPS_FLOOR, MAX_PARETO_K, RTOL_FLOOR

__all__ = [
    "BaselineSection",
    "BaselineTuneSection",
    "CampaignSection",
    "DesignSection",
    "GraphSection",
    "InitialSection",
    "NetworkSection",
    "SimulateSection",
    "Spec",
    "SpectralBoxSection",
    "TuningSection",
]

Number = StrictInt | StrictFloat
#: Most eps values in a tuning grid (each one is a Monte-Carlo batch).
_MAX_GRID = 64


def _clip(values: list) -> str:
    text = repr(values)
    return text if len(text) <= 80 else text[:77] + "..."

#: Quantizer bounds: 32 bits per link and attempt (K = 2**31 - 1) is far beyond any
#: practical channel and keeps K, 2K + 1 and their logarithms exact in a double.
MAX_BITS = 32
MAX_K = 2**31 - 1


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class SpectralBoxSection(_Section):
    """``[graph] spectral_box``: every graph of N agents with lambda2 >= lambda2_min,
    lambda_N <= lambda_max_max and d* <= max_degree_max (docs/families.md)."""

    N: StrictInt
    lambda2_min: Number
    lambda_max_max: Number
    max_degree_max: Number

    @model_validator(mode="after")
    def _ranges(self):
        if self.N < 2:
            raise ValueError(f"@N must be an integer >= 2 (agents), got {self.N}")
        for key in ("lambda2_min", "lambda_max_max", "max_degree_max"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"@{key} must be a finite number > 0, got {v}")
        if self.lambda2_min > self.lambda_max_max:
            raise ValueError(
                f"@lambda2_min = {self.lambda2_min} exceeds lambda_max_max = "
                f"{self.lambda_max_max} (lambda2 <= lambda_N)"
            )
        return self


class GraphSection(_Section):
    """``[graph]``: exactly one of ``edges``, ``adjacency``, ``family`` or ``spectral_box``."""

    edges: list[list[Number]] | None = None
    adjacency: list[list[Number]] | None = None
    family: str | None = None
    spectral_box: SpectralBoxSection | None = None
    n: StrictInt | list[StrictInt] | None = None
    seed: StrictInt | None = None
    radius: Number | None = None
    #: A switching topology (not covered by Theorems 1-3; checked by the workflow,
    #: docs/beyond.md): ``{graphs = [[edges], ...], mode = "cycle" | "random", seed}``.
    switching: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _one_source(self):
        given = [
            k for k in ("edges", "adjacency", "family", "spectral_box")
            if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of edges, adjacency, family or spectral_box"
                + (f" (got {', '.join(given)})" if given else "")
            )
        if self.spectral_box is not None and self.n is not None:
            raise ValueError("a spectral box gives its N itself; remove n")
        if self.family is None and any(v is not None for v in (self.seed, self.radius)):
            raise ValueError('seed and radius belong to family = "random-geometric"')
        if self.family is None and self.n is not None and self.adjacency is not None:
            raise ValueError("n is implied by the adjacency matrix; remove it")
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"@seed must be an integer >= 0, got {self.seed}")
        return self


class NetworkSection(_Section):
    """``[network]``: sampling period and quantizer size (one of K, levels, bits)."""

    T: Number
    K: StrictInt | None = None
    levels: StrictInt | None = None
    bits: StrictInt | None = None

    @model_validator(mode="after")
    def _one_size(self):
        given = [k for k in ("K", "levels", "bits") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give at most one of K, levels, bits (got {', '.join(given)})")
        if not self.T > 0:
            raise ValueError(f"@T must be > 0, got {self.T}")
        if not math.isfinite(self.T):
            raise ValueError(f"@T must be finite, got {self.T}")
        if self.K is not None and not 1 <= self.K <= MAX_K:
            raise ValueError(f"@K must lie in 1..{MAX_K} (2**31 - 1), got {self.K}")
        if self.levels is not None and (
            self.levels < 3 or self.levels % 2 == 0 or self.levels > 2 * MAX_K + 1
        ):
            raise ValueError(
                f"@levels = 2K + 1 must be odd and lie in 3..{2 * MAX_K + 1}, got {self.levels}"
            )
        if self.bits is not None and not 2 <= self.bits <= MAX_BITS:
            raise ValueError(
                f"@bits must lie in 2..{MAX_BITS} (the smallest quantizer, 3 levels, needs 2), "
                f"got {self.bits}"
            )
        return self

    @property
    def quantizer_K(self) -> int | None:
        """K from whichever of K, levels or bits was given (bits: the largest K that fits)."""
        if self.K is not None:
            return self.K
        if self.levels is not None:
            return (self.levels - 1) // 2
        if self.bits is not None:
            return (2**self.bits - 1) // 2
        return None


class InitialSection(_Section):
    """``[initial]``: the initial set (``states`` or ``box``) and/or a claimed ``C_h``."""

    states: list[list[Number]] | None = None
    box: list[list[Number]] | None = None
    C_h: Number | None = None
    coordinates: Literal["original", "normal-form"] = "original"
    zero_box: list[list[Number]] | None = None

    @model_validator(mode="after")
    def _one_set(self):
        for key in ("states", "box", "zero_box"):
            rows = getattr(self, key)
            if rows is not None and len({len(row) for row in rows}) > 1:
                raise ValueError(
                    f"@{key} rows must all have the same length, got lengths "
                    f"{_clip([len(row) for row in rows])}"
                )
        if self.states is not None and self.box is not None:
            raise ValueError("give states or box, not both")
        if self.states is None and self.box is None and self.C_h is None:
            raise ValueError("give states, box or C_h")
        if self.C_h is not None and not self.C_h > 0:
            raise ValueError(f"@C_h must be > 0, got {self.C_h}")
        return self


class DesignSection(_Section):
    """``[design]``: every key given is fixed; the rest is synthesized."""

    theorem: Literal["1", "2", "3", "auto"] = "auto"
    k: list[Number] | None = None
    k_method: Literal["place", "optimize"] = "place"
    poles: list[Number] | None = None
    c: Number | None = None
    gamma1: Number | None = None
    one_minus_gamma1: Number | None = None
    beta0: Number | None = None
    eps0: Number | None = None
    eps: Number | None = None
    l: list[Number] | None = None  # noqa: E741 - the paper's name for the ESO gains
    eso_bandwidth: Number = 1.0
    M: list[Number] | None = None
    beta0_margin: Number = 1.01
    margin: Number | None = None
    objective: Literal["rate", "transmissions", "bits"] = "rate"
    precision: Number | None = None
    gamma1_max: Number | None = None
    rtol: Number = 1e-7
    K_max: StrictInt = 16
    tolerate_link_failures: StrictInt = 0
    # link-weight co-design (docs/codesign.md); None means "given"
    weights: Literal["given", "optimize"] | None = None
    max_degree: Number | None = None
    weight_bounds: list[Number] | None = None

    @model_validator(mode="after")
    def _ranges(self):
        self._codesign_keys()
        if self.tolerate_link_failures < 0:
            raise ValueError(
                "@tolerate_link_failures must be an integer >= 0 (edges that may fail), got "
                f"{self.tolerate_link_failures}"
            )
        if self.k is not None and (self.poles is not None or self.k_method != "place"):
            raise ValueError("give k, or poles / k_method to choose it, not both")
        if self.gamma1 is not None and self.one_minus_gamma1 is not None:
            raise ValueError("give gamma1 or one_minus_gamma1, not both")
        for key in ("k", "poles", "l", "M"):
            v = getattr(self, key)
            if v is not None and not all(math.isfinite(x) for x in v):
                raise ValueError(f"@{key} must hold finite numbers, got {_clip(v)}")
        for key in ("c", "beta0"):  # both divide in the certificate's bounds
            v = getattr(self, key)
            if v is not None and not 0 < v < float("inf"):
                raise ValueError(f"@{key} must be a finite number > 0, got {v}")
        if self.eps0 is not None and not 0 < self.eps0 < 1:
            raise ValueError(f"@eps0 must lie in (0, 1), got {self.eps0}")
        if self.eps is not None and not EPS_FLOOR <= self.eps < 1:
            raise ValueError(
                f"@eps must lie in [{EPS_FLOOR:g}, 1) (eps < 1 in (10); smaller eps overflow "
                f"the scaled observer), got {self.eps}"
            )
        if not self.eso_bandwidth > 0:
            raise ValueError(f"@eso_bandwidth must be > 0, got {self.eso_bandwidth}")
        if self.M is not None and not all(m > 0 for m in self.M):
            raise ValueError(f"@M saturation bounds must be > 0, got {self.M}")
        if not self.beta0_margin > 1:
            raise ValueError(f"@beta0_margin must be > 1, got {self.beta0_margin}")
        if self.margin is not None and not 0 <= self.margin <= 0.25:
            raise ValueError(
                f"@margin must lie in [0, 0.25] (relative slack on every strict condition; "
                f"0 asks for the supremum), got {self.margin}"
            )
        if self.precision is not None and not 0 < self.precision < float("inf"):
            raise ValueError(f"@precision must be > 0 and finite, got {self.precision}")
        if self.gamma1_max is not None and not 0 < self.gamma1_max < 1:
            raise ValueError(f"@gamma1_max must lie in (0, 1), got {self.gamma1_max}")
        if self.objective == "bits" and self.gamma1_max is None:
            raise ValueError('@gamma1_max is needed with objective = "bits"')
        if self.objective != "bits" and self.gamma1_max is not None:
            raise ValueError('@gamma1_max goes with objective = "bits"')
        # a bisection "while hi - lo > rtol * lo" ends only if rtol exceeds the spacing
        # of doubles near lo (<= 1 machine epsilon): require 4 epsilons
        if not RTOL_FLOOR <= self.rtol < 1e-2:
            raise ValueError(
                f"@rtol must lie in [{RTOL_FLOOR:.3g} (4 machine epsilons), 0.01), got {self.rtol}"
            )
        if not 1 <= self.K_max <= MAX_PARETO_K:
            raise ValueError(f"@K_max must lie in [1, {MAX_PARETO_K}], got {self.K_max}")
        return self

    def _codesign_keys(self) -> None:
        if self.weights != "optimize":
            extra = [k for k in ("max_degree", "weight_bounds") if getattr(self, k) is not None]
            if extra:
                raise ValueError(
                    f"@{extra[0]} goes with weights = \"optimize\" (the weights are chosen "
                    "within it)"
                )
            return
        if self.max_degree is not None and not 0 < self.max_degree < float("inf"):
            raise ValueError(f"@max_degree must be a finite number > 0, got {self.max_degree}")
        b = self.weight_bounds
        if b is not None and (
            len(b) != 2 or not all(math.isfinite(x) or x == float("inf") for x in b)
            or not 0 <= b[0] <= b[1] or not b[1] > 0
        ):
            raise ValueError(
                f"@weight_bounds must be [lo, hi] with 0 <= lo <= hi and hi > 0 (hi may be "
                f"inf), got {_clip(b)}"
            )

    @property
    def delta(self) -> float | None:
        """1 - gamma1 if gamma1 was given."""
        if self.one_minus_gamma1 is not None:
            return float(self.one_minus_gamma1)
        if self.gamma1 is not None:
            return 1.0 - float(self.gamma1)
        return None


class TuningSection(_Section):
    """``[tuning]``: the eps line search of Remark 3 and the saturation bounds M."""

    eps_grid: list[Number] = Field(
        default_factory=lambda: [0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001]
    )
    runs: StrictInt = 8
    seed: StrictInt = 0
    sigma: Number = 0.05
    transient: Number = 2.0
    horizon: Number = 40.0
    M_margin: Number = 1.2

    @model_validator(mode="after")
    def _ranges(self):
        if not self.eps_grid or not all(EPS_FLOOR <= e < 1 for e in self.eps_grid):
            raise ValueError(
                f"@eps_grid must be a non-empty list in [{EPS_FLOOR:g}, 1), got "
                f"{_clip(self.eps_grid)}"
            )
        if len(self.eps_grid) > _MAX_GRID:
            raise ValueError(
                f"@eps_grid has {len(self.eps_grid)} values > budget {_MAX_GRID} (each is a "
                "Monte-Carlo batch)"
            )
        if self.runs < 1:
            raise ValueError(f"@runs must be >= 1, got {self.runs}")
        if self.seed < 0:
            raise ValueError(f"@seed must be an integer >= 0, got {self.seed}")
        if not self.sigma > 0:
            raise ValueError(f"@sigma must be > 0, got {self.sigma}")
        if not self.transient >= 0:
            raise ValueError(f"@transient must be >= 0, got {self.transient}")
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"@horizon must be finite and > 0, got {self.horizon}")
        if not self.M_margin >= 1:
            raise ValueError(f"@M_margin must be >= 1, got {self.M_margin}")
        return self


class SimulateSection(_Section):
    """``[simulate]``: verification settings."""

    steps: StrictInt | None = None
    seed: StrictInt = 0
    runs: StrictInt = 1
    tolerance: Number | None = None
    horizon: Number | None = None
    eps: Number | None = None

    @model_validator(mode="after")
    def _ranges(self):
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"@steps must be >= 1, got {self.steps}")
        if self.runs < 1:
            raise ValueError(f"@runs must be >= 1, got {self.runs}")
        if self.seed < 0:
            raise ValueError(f"@seed must be >= 0, got {self.seed}")
        if self.tolerance is not None and not self.tolerance > 0:
            raise ValueError(f"@tolerance must be > 0, got {self.tolerance}")
        if self.horizon is not None and not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"@horizon must be finite and > 0, got {self.horizon}")
        if self.eps is not None and not EPS_FLOOR <= self.eps < 1:
            raise ValueError(f"@eps must lie in [{EPS_FLOOR:g}, 1), got {self.eps}")
        return self


#: Most points of a ``[baseline.tune]`` grid (gamma2 x K x Kc; each is a batch of runs).
MAX_TUNE_POINTS = 1024
#: Most runs per point of a ``[baseline.tune]`` grid.
MAX_TUNE_RUNS = 1000
#: The default gamma2 axis, in multiples of ``max(1, rho(A))``: just above the rate the
#: agents' dynamics need, up to three times it (the paper's 4.8 is 4.4 rho(A) for AUVs).
TUNE_GAMMA2_FACTORS = (1.02, 1.05, 1.1, 1.2, 1.35, 1.6, 2.0, 3.0)
#: The default K axis of the tuning grid.
TUNE_K = (25, 50, 100, 200, 400, 800, 1600)


class BaselineTuneSection(_Section):
    """``[baseline.tune]``: the grid :func:`~zihdesign.tune_baseline` searches.

    Every key is optional: ``gamma2`` defaults to multiples of ``max(1, rho(A))`` just
    above it, ``K`` to 25..1600, ``Kc_poles`` to none (the table's ``Kc`` only), ``runs``
    to 1 for a deterministic attack (8 for a random one), ``min_rate`` to 1 (a point
    counts only when every run reaches consensus without saturating).
    """

    gamma2: list[Number] | None = None
    K: list[StrictInt] | None = None
    Kc_poles: list[list[Number]] | None = None
    runs: StrictInt | None = None
    min_rate: Number = 1.0
    steps: StrictInt | None = None

    @model_validator(mode="after")
    def _ranges(self):
        if self.gamma2 is not None:
            if not self.gamma2:
                raise ValueError("@gamma2 must be a non-empty list")
            bad = [g for g in self.gamma2 if not (math.isfinite(g) and g > 1)]
            if bad:
                raise ValueError(f"@gamma2 must hold zoom-out rates > 1, got {_clip(bad)}")
        if self.K is not None:
            if not self.K:
                raise ValueError("@K must be a non-empty list")
            bad = [k for k in self.K if not 1 <= k <= MAX_K]
            if bad:
                raise ValueError(f"@K must hold integers in 1..{MAX_K}, got {_clip(bad)}")
        if self.Kc_poles is not None:
            for j, poles in enumerate(self.Kc_poles):
                if not poles or any(not (math.isfinite(v) and abs(v) < 1) for v in poles):
                    raise ValueError(
                        f"@Kc_poles[{j}] must be a non-empty list of real poles with "
                        f"|p| < 1, got {_clip(poles)}"
                    )
                if len(set(poles)) != len(poles):
                    raise ValueError(
                        f"@Kc_poles[{j}] must hold distinct poles (one input), got {_clip(poles)}"
                    )
        if self.runs is not None and not 1 <= self.runs <= MAX_TUNE_RUNS:
            raise ValueError(f"@runs must lie in 1..{MAX_TUNE_RUNS}, got {self.runs}")
        if not 0 < self.min_rate <= 1:
            raise ValueError(f"@min_rate must lie in (0, 1], got {self.min_rate}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"@steps must be >= 1, got {self.steps}")
        points = (len(self.gamma2 or TUNE_GAMMA2_FACTORS) * len(self.K or TUNE_K)
                  * (1 + len(self.Kc_poles or [])))
        if points > MAX_TUNE_POINTS:
            raise ValueError(
                f"@gamma2 x K x Kc has {points:,} points > budget {MAX_TUNE_POINTS:,} "
                "(each is a batch of runs)"
            )
        return self


class BaselineSection(_Section):
    """``[baseline]``: the Feng-Ishii zooming-in/zooming-out scheme (124), (125), (130)."""

    scheme: Literal["feng-ishii"] = "feng-ishii"
    Kc: list[Number]
    gamma1: Number
    gamma2: Number
    beta0: Number
    K: StrictInt
    tune: BaselineTuneSection | None = None

    @model_validator(mode="after")
    def _ranges(self):
        if not 0 < self.gamma1 < 1:
            raise ValueError(f"@gamma1 must lie in (0, 1), got {self.gamma1}")
        if not self.gamma2 > 1:
            raise ValueError(f"@gamma2 must be > 1 (zooming out), got {self.gamma2}")
        if not self.beta0 > 0:
            raise ValueError(f"@beta0 must be > 0, got {self.beta0}")
        if self.K < 1:
            raise ValueError(f"@K must be >= 1, got {self.K}")
        return self


#: The parameters a ``[campaign] sweep`` may vary, in the order sweep points are numbered.
SWEEP_AXES = ("dos_level", "K", "T", "eps", "beta0")
#: Most sweep points (the product of the axes' lengths): each is a design and a batch.
MAX_SWEEP_POINTS = 4096
#: Most simulated runs of one campaign (runs x sweep points): one Parquet row each.
MAX_CAMPAIGN_RUNS = 10_000_000


def _check_axis(name: str, values: list) -> None:
    if not values:
        raise ValueError(f"@sweep.{name} must be a non-empty list")
    if len(set(values)) != len(values):
        raise ValueError(f"@sweep.{name} has repeated values: {_clip(values)}")
    bad: list = []
    if name == "dos_level":
        bad = [v for v in values if not 0 <= v < 1]
        valid = "loss probabilities in [0, 1)"
    elif name == "K":
        bad = [v for v in values if isinstance(v, float) or not 1 <= v <= MAX_K]
        valid = f"integers in 1..{MAX_K}"
    elif name == "T":
        bad = [v for v in values if not (math.isfinite(v) and v > 0)]
        valid = "finite sampling periods > 0"
    elif name == "eps":
        bad = [v for v in values if not EPS_FLOOR <= v < 1]
        valid = f"values in [{EPS_FLOOR:g}, 1)"
    else:  # beta0
        bad = [v for v in values if not (math.isfinite(v) and v > 0)]
        valid = "finite values > 0"
    if bad:
        raise ValueError(f"@sweep.{name} must hold {valid}, got {_clip(bad)}")


class CampaignSection(_Section):
    """``[campaign]``: a Monte-Carlo campaign and its sweep (``zihdesign campaign``)."""

    runs: StrictInt = 100
    seed: StrictInt = 0
    chunk: StrictInt | None = None
    sweep: dict[str, list[Number]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _ranges(self):
        if not 1 <= self.runs <= MAX_CAMPAIGN_RUNS:
            raise ValueError(f"@runs must lie in 1..{MAX_CAMPAIGN_RUNS:,}, got {self.runs}")
        if self.seed < 0:
            raise ValueError(f"@seed must be an integer >= 0, got {self.seed}")
        if self.chunk is not None and not 1 <= self.chunk <= self.runs:
            raise ValueError(f"@chunk must lie in 1..runs ({self.runs}), got {self.chunk}")
        unknown = sorted(set(self.sweep) - set(SWEEP_AXES))
        if unknown:
            raise ValueError(
                f"@sweep has unknown keys {', '.join(unknown)}; valid: {', '.join(SWEEP_AXES)}"
            )
        points = 1
        for name, values in self.sweep.items():
            _check_axis(name, values)
            points *= len(values)
        if points > MAX_SWEEP_POINTS:
            raise ValueError(
                f"@sweep has {points:,} points > budget {MAX_SWEEP_POINTS:,} (each is a "
                "design and a batch of runs)"
            )
        if self.runs * points > MAX_CAMPAIGN_RUNS:
            raise ValueError(
                f"@runs x sweep points = {self.runs * points:,} > budget "
                f"{MAX_CAMPAIGN_RUNS:,} (one row each)"
            )
        return self


class Spec(_Section):
    """A whole spec file (version 1)."""

    version: Literal[1] = 1
    name: str | None = None
    graph: GraphSection
    network: NetworkSection
    plant: dict[str, Any] | None = None
    initial: InitialSection | None = None
    design: DesignSection = Field(default_factory=DesignSection)
    dos: dict[str, Any] | None = None
    simulate: SimulateSection = Field(default_factory=SimulateSection)
    baseline: BaselineSection | None = None
    tuning: TuningSection = Field(default_factory=TuningSection)
    campaign: CampaignSection | None = None
