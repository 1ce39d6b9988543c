"""The PDF version of a report: report.html itself, printed by WeasyPrint.

The PDF is the HTML document (the same string that is written to report.html) laid
out on A4 pages by its print stylesheet (``@media print`` and ``@page`` in
``_templates/report.css``): the same section, figure and equation numbers, the same
tables and the same images. Only ``data:`` URLs are fetched (the document has no
other), so rendering reads no file and opens no connection.
"""

from __future__ import annotations

import logging
from typing import Any

from zihdesign.errors import OutputError

__all__ = ["render_pdf"]

#: What to install when WeasyPrint cannot load its system libraries.
PANGO_HINT = ("WeasyPrint needs the Pango library (Debian/Ubuntu: apt-get install "
              "libpango-1.0-0 libpangoft2-1.0-0; macOS: brew install pango)")


def pdf_available() -> str | None:
    """None when WeasyPrint can be loaded, else why not (one line)."""
    try:
        import weasyprint  # noqa: F401
    except (ImportError, OSError) as exc:  # OSError: cffi cannot dlopen Pango
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    return None


def render_pdf(rep: Any) -> bytes:
    """The PDF of a :class:`~zihdesign.report.Report`: ``rep.html`` printed on A4.

    Raises
    ------
    OutputError
        WeasyPrint (or the Pango library it loads) is not installed.
    """
    why = pdf_available()
    if why is not None:
        raise OutputError(f"cannot write report.pdf: {PANGO_HINT} ({why})",
                          field="report.formats")
    import weasyprint
    from weasyprint.urls import URLFetcher

    # WeasyPrint logs each CSS property it does not support (screen-only rules such as
    # overflow-x) at WARNING: not the user's business, so it is quietened while printing
    logger = logging.getLogger("weasyprint")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        doc = weasyprint.HTML(string=rep.html, base_url=None,
                              url_fetcher=URLFetcher(allowed_protocols=("data",)))
        return doc.write_pdf()
    finally:
        logger.setLevel(level)
