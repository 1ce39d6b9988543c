"""The paper's data, once, for every test (Ran, Feng, Li and Xie, Section V).

Import it as ``from paper_data import ...`` (``tests/`` is on ``sys.path`` through
``tests/conftest.py``). Values are typed in from the paper, never taken from zihdesign.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

# Section V-B: the AUV agents (Table/eq. (137)), sampling period T = 0.5 s
A_AUV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.216, -1.502, 2.286]])
B_AUV = np.array([0.0, 0.0, 1.0])
A_AUV_COEF = np.array([-0.216, 1.502, -2.286])  # last row of A is [-a_1, -a_2, -a_3]
K_AUV_GAINS = np.array([-0.25, 0.0])  # the paper's k of the canonical form

# Section V-A: the star graph of five agents, centre 1 (Fig. 1)
STAR5_EDGES = [(1, 2), (1, 3), (1, 4), (1, 5)]
# Laplacian spectrum of the unweighted star K_{1,4}: 0, 1, 1, 1, 5
STAR5_SPECTRUM = (0.0, 1.0, 1.0, 1.0, 5.0)
