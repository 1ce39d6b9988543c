"""Per-point figures of a campaign's rows: runs, consensus and saturation rates."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["campaign_summary"]


def campaign_summary(rows: Any, points: Sequence[Mapping[str, Any]]) -> dict:
    """Consensus and saturation rate of every sweep point.

    Parameters
    ----------
    rows : pandas.DataFrame
        The campaign's rows (:meth:`Campaign.runs_table <zihdesign.Campaign.runs_table>`).
    points : sequence of dict
        The sweep points, each with ``point_id``, its values and ``certified``.

    Returns
    -------
    dict
        ``{"runs": total rows, "points": [{point_id, values, certified, runs,
        consensus_rate, saturation_rate}, ...]}``; rates are None for a point without
        rows (not certified, or not computed yet).
    """
    out = []
    for p in points:
        pid = int(p["point_id"])
        sel = rows[rows["point_id"] == pid] if len(rows) else rows
        n = len(sel)
        out.append({
            "point_id": pid,
            "values": dict(p.get("values", {})),
            "certified": bool(p.get("certified", True)),
            "runs": n,
            "consensus_rate": float(sel["consensus_reached"].mean()) if n else None,
            "saturation_rate": float((sel["saturations"] > 0).mean()) if n else None,
        })
    return {"runs": len(rows), "points": out}
