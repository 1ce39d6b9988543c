"""Warning categories, and the one function that raises the toolbox's warnings.

:func:`warn` attributes a warning to the first frame outside the zihdesign package (the
user's line), whatever depth of the library it is raised from: Python 3.12's
``skip_file_prefixes`` where there is one, else a ``stacklevel`` counted by walking the
stack. A warning raised while zihdesign is called from zihdesign's own CLI points at the
CLI (the user's line is the command line there).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

__all__ = ["ZihWarning", "warn"]

#: Files under this folder are the library; a warning skips their frames.
_PACKAGE = str(Path(__file__).resolve().parent.parent) + "/"


class ZihWarning(UserWarning):
    """Something is legal but probably not what the user wants (e.g. a Schur-stable A)."""


def _outside_level() -> int:
    """The ``stacklevel`` of the first frame outside the package, counted from the caller
    of :func:`warn` (level 1)."""
    frame = sys._getframe(2)  # the caller of warn()
    level = 1
    while frame is not None and _inside(frame.f_code.co_filename):
        frame = frame.f_back
        level += 1
    return level


def _inside(filename: str) -> bool:
    try:
        return str(Path(filename).resolve()).startswith(_PACKAGE)
    except (OSError, ValueError):  # "<string>", "<stdin>" and similar: not a file
        return False


def warn(message: str, category: type[Warning] = ZihWarning) -> None:
    """Raise ``message`` as a ``category`` warning attributed to the user's line.

    Parameters
    ----------
    message : str
        One line.
    category : Warning subclass
        :class:`ZihWarning` unless said otherwise.
    """
    if sys.version_info >= (3, 12):
        warnings.warn(message, category, skip_file_prefixes=(_PACKAGE,))
    else:
        warnings.warn(message, category, stacklevel=_outside_level() + 1)
