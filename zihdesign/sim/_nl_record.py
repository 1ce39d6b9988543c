"""Per-run accumulation of the nonlinear simulator's records and statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from zihdesign.sim._nonlinear_result import NonlinearSimulationResult


class _RecOffsets:
    """Row offsets of the record matrix ``vertcat(rho, rho_hat, e, h, h_bar, arg, sat)``."""

    def __init__(self, r: int):
        n = r + 1
        self.rho = slice(0, r)
        self.rho_hat = slice(r, r + n)
        self.e = slice(r + n, r + 2 * n)
        self.h = r + 2 * n
        self.h_bar = r + 2 * n + 1
        self.arg = r + 2 * n + 2
        self.sat = slice(r + 2 * n + 3, r + 3 * n + 3)


class _RunAccumulator:
    """Collects decimated records and full-resolution statistics of one run."""

    def __init__(self, N, r, n_x, n_z, K, tau0, decimate, rec_names, steps):
        self.N, self.r, self.n_x, self.n_z, self.K = N, r, n_x, n_z, K
        self.tau0, self.decimate, self.rec_names = tau0, decimate, rec_names
        self.names = ["k", "t", "y", "beta", "dos", *sorted(rec_names)]
        self.capacity = steps // decimate + 2  # kept instants + the last one
        self.cols: dict[str, np.ndarray] = {}
        self.n_kept = 0
        self.last: dict[str, Any] | None = None
        self.last_k = 0
        self.kept_last = True
        self.death_k: int | None = None
        n = r + 1
        self.q_max = 0.0
        self.q_sat = 0
        self.q_sat_all = 0
        self.q_max_all = 0.0
        self.eso_sat_count = 0
        self.eso_sat_count_by_j = np.zeros(n, dtype=int)
        self.eso_err_max = np.zeros(n)
        self.eso_err_max_all = np.zeros(n)

    def _rows(self, ks, T, S, chi, beta, rec, success, o):
        """Dict of arrays, first axis = instants, from chunk slices (agents last)."""
        n_x, n_z = self.n_x, self.n_z
        d = {"k": ks, "t": ks * T, "y": S[0], "beta": beta, "dos": ~success[ks]}
        # S: (n_s, n, N); rec: (n_rec, n, N)
        d["x"] = np.moveaxis(S[:n_x], 0, -1)
        d["z"] = np.moveaxis(S[n_x : n_x + n_z], 0, -1)
        d["rho"] = np.moveaxis(rec[o.rho], 0, -1)
        d["rho_hat"] = np.moveaxis(rec[o.rho_hat], 0, -1)
        d["eso_error"] = np.moveaxis(rec[o.e], 0, -1)
        d["h"] = rec[o.h]
        d["h_bar"] = rec[o.h_bar]
        d["chi"] = chi
        d["q_arg"] = rec[o.arg]
        d["eso_saturated"] = np.moveaxis(rec[o.sat], 0, -1) > 0.5
        return d

    def _keep(self, d, mask):
        """Copy the masked instants into the preallocated record arrays."""
        m = int(np.count_nonzero(mask))
        a, b = self.n_kept, self.n_kept + m
        for nm in self.names:
            src = np.asarray(d[nm])[mask]
            if nm not in self.cols:
                self.cols[nm] = np.empty((self.capacity, *src.shape[1:]), dtype=src.dtype)
            self.cols[nm][a:b] = src
        self.n_kept = b

    def add_initial(self, rec0, S0, o, beta0):
        S = S0[:, None, :]
        rec = rec0[:, None, :]
        d = self._rows(
            np.array([0]),
            0.0,
            S,
            np.zeros((1, self.N)),
            np.array([beta0]),
            rec,
            np.array([True]),
            o,
        )
        d["t"] = np.array([0.0])
        self._keep(d, np.array([True]))
        self.last = {kk: v[-1:] for kk, v in d.items()}
        self.last_k = 0
        self.kept_last = True

    def add_chunk(self, k0, n_valid, T, S, chi, beta, dead, rec, success, o):
        ks = k0 + 1 + np.arange(n_valid)
        died = np.flatnonzero(dead > 0)
        if died.size:
            j = int(died[0])
            self.death_k = int(ks[j])
            n_ok = j  # instants before the death step are valid
        else:
            n_ok = n_valid
        if n_ok == 0:
            return
        ks = ks[:n_ok]
        S, chi, beta, rec = S[:, :n_ok], chi[:n_ok], beta[:n_ok], rec[:, :n_ok]
        # statistics at full resolution
        arg = rec[o.arg]  # (n, N)
        succ = success[ks]
        a_abs = np.abs(arg)
        if succ.any():
            self.q_max = max(self.q_max, float(a_abs[succ].max()))
            self.q_sat += int(np.count_nonzero(a_abs[succ] > self.K + 0.5))
        self.q_max_all = max(self.q_max_all, float(a_abs.max()))
        self.q_sat_all += int(np.count_nonzero(a_abs > self.K + 0.5))
        after = ks * T >= self.tau0 - 1e-12
        e_abs = np.abs(rec[o.e])  # (n_j, n, N)
        self.eso_err_max_all = np.maximum(self.eso_err_max_all, e_abs.max(axis=(1, 2)))
        if after.any():
            sat = rec[o.sat][:, after] > 0.5
            self.eso_sat_count_by_j += sat.sum(axis=(1, 2))
            self.eso_sat_count = int(self.eso_sat_count_by_j.sum())
            self.eso_err_max = np.maximum(self.eso_err_max, e_abs[:, after].max(axis=(1, 2)))
        d = self._rows(ks, T, S, chi, beta, rec, success, o)
        mask = ks % self.decimate == 0
        if mask.any():
            self._keep(d, mask)
        self.last = {kk: v[-1:] for kk, v in d.items()}
        self.last_k = int(ks[-1])
        self.kept_last = bool(mask[-1])

    def finish(self, success, params, metadata, T):
        if not self.kept_last and self.last is not None:
            self._keep(self.last, np.ones(1, bool))
        arrays = {nm: v[: self.n_kept] for nm, v in self.cols.items()}
        status = "ok" if self.death_k is None else "diverged"
        diverged_at = None if self.death_k is None else float(self.death_k * T)
        stats = {
            "quantizer_saturations": self.q_sat,
            "quantizer_saturations_all_attempts": self.q_sat_all,
            "max_quantizer_argument": self.q_max,
            "max_quantizer_argument_all_attempts": self.q_max_all,
            "eso_saturation_count_after_transient": self.eso_sat_count,
            "eso_saturation_count_after_transient_by_state": self.eso_sat_count_by_j.tolist(),
            "eso_error_after_transient_by_state": self.eso_err_max.tolist(),
            "eso_error_max_by_state": self.eso_err_max_all.tolist(),
            "last_valid_step": self.last_k,
            "final": {
                kk: np.asarray(v[0]).tolist()
                for kk, v in self.last.items()
                if kk in ("y", "x", "z", "rho", "rho_hat", "chi", "h", "h_bar")
            },
        }
        return NonlinearSimulationResult.from_arrays(
            arrays=arrays,
            success=np.asarray(success, dtype=bool),
            stats=stats,
            params=params,
            status=status,
            diverged_at=diverged_at,
            metadata=metadata,
        )
