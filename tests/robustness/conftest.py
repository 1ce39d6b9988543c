"""The report's Graph.plot / ParetoTable.plot stand-ins of tests/unit/report/conftest.py,
for the in-process report cases here (installs nothing once helper H3's plot methods
are merged; then this file can be deleted)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "_report_plot_standins", Path(__file__).parents[1] / "unit" / "report" / "conftest.py"
)
_standins = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_standins)
_plot_methods = _standins._plot_methods
