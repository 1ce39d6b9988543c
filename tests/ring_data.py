"""A non-canonical test network the C export and loopback tests share: a 4th-order
unstable plant in coordinates x = T x_c (so P != I) on a 12-agent ring, designed through
the native-input API (python-control and networkx)."""

from __future__ import annotations

import numpy as np

import zihdesign as z


def fourth_order_ring():
    """``(design, x0)``: the certified design (T = 1, K = 3) and its initial states."""
    import control
    import networkx as nx

    rng = np.random.default_rng(3)
    A = np.zeros((4, 4))
    A[:3, 1:] = np.eye(3)
    A[3] = -np.poly([1.02, 0.98, 0.9, 0.7])[:0:-1]
    B = np.array([[0.0], [0.0], [0.0], [1.0]])
    Tm = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    plant = control.ss(np.linalg.solve(Tm, A @ Tm), np.linalg.solve(Tm, B), np.eye(4),
                       np.zeros((4, 1)), dt=1.0)
    x0 = rng.uniform(-5.0, 5.0, (12, 4))
    return z.design(graph=nx.cycle_graph(12), plant=plant, network={"T": 1.0, "K": 3},
                    initial={"states": x0}), x0
