"""The AUV campaign spec the campaign tests share (Section V-B agents on the star, a
Bernoulli attack, a box of initial states), as TOML text."""

from __future__ import annotations

_BASE = """
name = "{name}"
[graph]
edges = [[1, 2], [1, 3], [1, 4], [1, 5]]
[network]
T = 1.0
K = 1
[plant]
type = "linear"
A = [[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]]
B = [0, 0, 1]
[initial]
box = [[0, 100], [0, 100], [0, 100]]
[design]
theorem = "3"
k = [-0.25, 0.0]
[dos]
model = "bernoulli"
p = 0.2
[simulate]
steps = {steps}
"""

#: The paper's Feng-Ishii values for the AUV (Section V-B).
_BASELINE = """
[baseline]
scheme = "feng-ishii"
Kc = [0.0720, -0.4426, 0.4029]
gamma1 = 0.9
gamma2 = 4.8
beta0 = 100
K = 1600
"""


def auv_campaign_spec(name: str, *, steps: int, runs: int, seed: int, chunk: int,
                      baseline: bool = False, sweep: str | None = None) -> str:
    """The spec's TOML text with a ``[campaign]`` table (``sweep`` as inline TOML)."""
    text = _BASE.format(name=name, steps=steps)
    if baseline:
        text += _BASELINE
    text += f"[campaign]\nruns = {runs}\nseed = {seed}\nchunk = {chunk}\n"
    if sweep:
        text += f"sweep = {sweep}\n"
    return text
