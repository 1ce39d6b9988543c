"""Progress bars for long library calls: shown on a terminal only, one display at a time.

Every long loop of the toolbox (the eps line search, Monte-Carlo batches, the Pareto
table, DoS sweeps, margin studies) goes through :func:`bar` or :func:`track` with the
``progress`` flag its caller passed. A bar is drawn only when that flag is set and the
stream it would draw on is a terminal, so scripts, pipes, CI logs and notebooks' captured
output see nothing. rich is imported only when a bar is actually drawn. A bar opened
while another is shown becomes a second line of the same display (rich allows one live
display at a time), and every bar disappears when its loop ends.

The CLI holds file descriptor 2 while compiled libraries run (their prints would
garble the terminal); it hands the real terminal to :func:`terminal` for that time.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TextIO

__all__ = ["bar", "shown", "terminal", "track"]

_STREAMS: list[TextIO] = []
_ACTIVE: list[Any] = []  # the rich Progress being shown, if any


@contextlib.contextmanager
def terminal(stream: TextIO) -> Iterator[None]:
    """Draw bars on ``stream`` (instead of ``sys.stderr``) inside the block."""
    _STREAMS.append(stream)
    try:
        yield
    finally:
        _STREAMS.pop()


def _stream() -> TextIO:
    return _STREAMS[-1] if _STREAMS else sys.stderr


def shown(progress: bool) -> bool:
    """Whether a bar asked for with ``progress`` would be drawn (a terminal is there)."""
    if not progress:
        return False
    try:
        return bool(_stream().isatty())
    except (AttributeError, ValueError, OSError):  # closed or replaced streams
        return False


class _Task:
    """One bar: :meth:`advance` it and optionally change its text."""

    def __init__(self, prog: Any = None, task: Any = None) -> None:
        self._prog, self._task = prog, task

    def advance(self, n: float = 1, description: str | None = None) -> None:
        if self._prog is None:
            return
        kw = {} if description is None else {"description": description}
        self._prog.update(self._task, advance=n, **kw)


@contextlib.contextmanager
def bar(description: str, total: float | None, *, progress: bool) -> Iterator[_Task]:
    """A bar of ``total`` steps (None: unknown) for the block; a no-op unless :func:`shown`.

    Parameters
    ----------
    description : str
        What is being done, e.g. ``"tuning eps"``.
    total : float or None
        Steps of the whole job.
    progress : bool
        The caller's ``progress`` flag.
    """
    if not shown(progress):
        yield _Task()
        return
    if _ACTIVE:  # nested: one more line of the display already shown
        prog = _ACTIVE[-1]
        task = prog.add_task(description, total=total)
        try:
            yield _Task(prog, task)
        finally:
            prog.remove_task(task)
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    prog = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(file=_stream()),
        transient=True,
    )
    with prog:
        _ACTIVE.append(prog)
        try:
            yield _Task(prog, prog.add_task(description, total=total))
        finally:
            _ACTIVE.pop()


def track(items: Iterable[Any], description: str, *, progress: bool) -> Iterator[Any]:
    """Iterate over ``items`` (a sized collection) with a bar (see :func:`bar`)."""
    seq = items if hasattr(items, "__len__") else list(items)
    with bar(description, len(seq), progress=progress) as b:  # type: ignore[arg-type]
        for item in seq:
            yield item
            b.advance()
