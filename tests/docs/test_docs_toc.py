"""Every page of docs/ is reachable from a toctree of docs/index.md, so a new page (or
notebook) cannot be left out of the rendered site. The site itself is built by .ci/run
(`python -m sphinx -W ...`), not here."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"

# ```{toctree} ... ``` or :::{toctree} ... ::: (MyST); the body holds options and entries
_TOCTREE = re.compile(
    r"^(?P<fence>`{3,}|:{3,})\{toctree\}[^\n]*\n(?P<body>.*?)^(?P=fence)[ \t]*$",
    re.MULTILINE | re.DOTALL,
)


def toctree_entries(text: str) -> list[str]:
    """The documents the toctree directives of a MyST page list, in order."""
    entries = []
    for match in _TOCTREE.finditer(text):
        for line in match.group("body").splitlines():
            line = line.strip()
            if not line or line.startswith(":"):  # blank, or an option such as :maxdepth:
                continue
            explicit = re.fullmatch(r".*<(?P<target>[^<>]+)>", line)  # "Title <target>"
            entries.append(explicit.group("target") if explicit else line)
    return entries


def _entries() -> list[str]:
    return toctree_entries((DOCS / "index.md").read_text(encoding="utf-8"))


def test_the_parser_reads_both_fences_options_and_titles():
    text = (
        "# T\n\n```{toctree}\n:maxdepth: 1\n:caption: A\n\nguide\nThe CLI <cli>\n```\n\n"
        "::::{toctree}\nnotebooks/01_quick_start\n::::\n\n```python\nnot_a_page\n```\n"
    )
    assert toctree_entries(text) == ["guide", "cli", "notebooks/01_quick_start"]


@pytest.mark.parametrize("page", sorted(p.stem for p in DOCS.glob("*.md") if p.stem != "index"))
def test_every_page_is_in_a_toctree_of_the_index(page):
    assert page in _entries(), f"docs/{page}.md is in no toctree of docs/index.md"


def test_every_notebook_is_in_a_toctree_of_the_index():
    notebooks = sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert notebooks, "no notebook found in notebooks/"
    missing = [nb for nb in notebooks if f"notebooks/{nb}" not in _entries()]
    assert missing == [], f"notebooks missing from docs/index.md: {missing}"


def test_every_toctree_entry_is_a_page():
    entries = _entries()
    assert len(entries) == len(set(entries)), "a page is listed twice in docs/index.md"
    for entry in entries:
        assert any((DOCS / f"{entry}{suffix}").is_file() for suffix in (".md", ".rst", ".ipynb")), (
            f"docs/index.md lists {entry!r}, which is no page of docs/"
        )
