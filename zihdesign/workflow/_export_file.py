"""``zihdesign export``: a design.json re-checked, then its agent library written."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from zihdesign.codegen import CExport
from zihdesign.workflow._design import Design
from zihdesign.workflow._export import check_target, export_design

__all__ = ["export_design_json"]


def export_design_json(
    path: str | Path,
    directory: str | Path,
    *,
    target: str = "c",
    allow_uncertified: bool = False,
) -> tuple[Any, CExport]:
    """``zihdesign export``: read a design.json, re-check it and export its agent library.

    Parameters
    ----------
    path : str or Path
        A design.json written by ``zihdesign design`` (its recorded spec rebuilds the
        graph and the plant).
    directory : str or Path
        The library's output folder.
    target : {"c"}
        The export target: a C99 library of one agent.
    allow_uncertified : bool
        Export a design whose certificate does not hold, or whose stored certificate
        does not match its parameters.

    Returns
    -------
    (Design, CExport)
        The re-checked design and what was written.

    Raises
    ------
    SpecError
        Unknown target (``export.target``), a design that is not certified
        (``export.status``, naming the status), or one the C library cannot serve.
    OutputError
        The design.json cannot be read, or the folder cannot be written.
    """
    check_target(target)
    design = Design.from_json(path)
    return design, export_design(design, directory, target=target,
                                 allow_uncertified=allow_uncertified)
