"""The progress helper: bars on a terminal only, nested bars in one display, rich lazily."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

from zihdesign._core.progress import bar, shown, terminal, track

ROOT = Path(__file__).resolve().parents[2]


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_no_bar_without_a_terminal_or_without_the_flag():
    pipe = io.StringIO()
    with terminal(pipe):
        assert not shown(True)
        assert list(track(range(5), "work", progress=True)) == [0, 1, 2, 3, 4]
    assert pipe.getvalue() == ""
    tty = _Tty()
    with terminal(tty):
        assert not shown(False)
        assert list(track(range(5), "work", progress=False)) == [0, 1, 2, 3, 4]
    assert tty.getvalue() == ""


def test_a_bar_on_a_terminal_and_a_nested_one_in_the_same_display():
    tty = _Tty()
    seen = []
    with terminal(tty):
        assert shown(True)
        with bar("outer job", 2, progress=True) as outer:
            for i in range(2):
                seen += list(track(range(3), f"inner {i}", progress=True))
                outer.advance()
    assert seen == [0, 1, 2, 0, 1, 2]
    text = tty.getvalue()
    assert "outer job" in text


def test_rich_is_imported_only_when_a_bar_is_drawn():
    code = (
        "import sys, io\n"
        "from zihdesign._core.progress import track\n"
        "list(track(range(3), 'x', progress=True))\n"  # stderr is a pipe here
        "print('rich' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
                         check=True)
    assert out.stdout.strip() == "False"
