"""Initial sets and C_h = sup_i ``|h_i(0)|`` (the bound that keeps the quantizer unsaturated)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zihdesign.errors import SpecError

# the one formula of sup |w . x| over a box (it is C_h of (16) for a box of initial states)
from zihdesign.gains import sup_abs_linear_over_box

__all__ = ["InitialSet", "sup_abs_linear_over_box"]


@dataclass(frozen=True, eq=False)
class InitialSet:
    """Initial states of the agents: explicit ``states`` (N, n) or a ``box`` (n, 2)."""

    states: np.ndarray | None = None
    box: np.ndarray | None = None
    coordinates: str = "original"

    @classmethod
    def from_section(cls, section, *, n_agents: int, n_states: int | None) -> InitialSet:
        """Validate the ``[initial]`` table against the graph size and state dimension."""
        states = box = None
        if section.states is not None:
            states = np.asarray(section.states, dtype=float)
            if states.ndim != 2 or states.shape[0] != n_agents:
                raise SpecError(
                    f"needs one row per agent ({n_agents} rows), got shape {states.shape}",
                    field="initial.states",
                )
            if n_states is not None and states.shape[1] != n_states:
                raise SpecError(
                    f"each row needs {n_states} states, got {states.shape[1]}",
                    field="initial.states",
                )
            if not np.all(np.isfinite(states)):
                raise SpecError("states must be finite", field="initial.states")
        if section.box is not None:
            box = np.asarray(section.box, dtype=float)
            if box.ndim != 2 or box.shape[1] != 2:
                raise SpecError(
                    f"box is a list of [lo, hi] per state, got shape {box.shape}",
                    field="initial.box",
                )
            if n_states is not None and box.shape[0] != n_states:
                raise SpecError(
                    f"box needs {n_states} rows (one per state), got {box.shape[0]}",
                    field="initial.box",
                )
            if not np.all(np.isfinite(box)) or np.any(box[:, 0] > box[:, 1]):
                bad = (
                    int(np.flatnonzero(~(box[:, 0] <= box[:, 1]))[0])
                    if np.any(box[:, 0] > box[:, 1])
                    else 0
                )
                raise SpecError(
                    f"each row must be finite with lo <= hi (row {bad})",
                    field=f"initial.box[{bad}]",
                )
        if states is None and box is None:
            return cls(None, None, section.coordinates)
        return cls(states, box, section.coordinates)

    @property
    def empty(self) -> bool:
        """True when only a C_h was given."""
        return self.states is None and self.box is None

    @property
    def dimension(self) -> int | None:
        """Number of states per agent, if known."""
        if self.states is not None:
            return int(self.states.shape[1])
        if self.box is not None:
            return int(self.box.shape[0])
        return None

    def sup_abs_linear(self, w: np.ndarray) -> tuple[float, str]:
        """sup ``|w @ x(0)|`` over the set, with a description of the set."""
        if self.states is not None:
            return float(np.max(np.abs(self.states @ w))), "the initial states"
        if self.box is not None:
            return sup_abs_linear_over_box(np.asarray(w, float), self.box), "the initial box"
        raise SpecError("no initial states or box to bound |h_i(0)|", field="initial")

    def draw(self, n_agents: int, runs: int, rng: np.random.Generator) -> np.ndarray:
        """The initial states of ``runs`` simulation runs, shape (runs, N, n).

        Uniform draws from the box when there is one and more than one run (or no
        explicit states); the explicit states otherwise, repeated for every run (only
        the DoS pattern then changes between runs). ``rng`` is used only for draws.

        Raises
        ------
        SpecError
            Neither states nor a box (only a C_h) was given.
        """
        if self.empty:
            raise SpecError("simulation needs [initial] states or box", field="initial")
        if self.box is not None and (runs > 1 or self.states is None):
            lo, hi = self.box[:, 0], self.box[:, 1]
            return lo + (hi - lo) * rng.random((runs, n_agents, self.box.shape[0]))
        return np.broadcast_to(self.states, (runs, *self.states.shape)).copy()
