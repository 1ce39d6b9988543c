"""The ``zihdesign`` command-line interface."""

from zihdesign.cli._app import app, main

__all__ = ["app", "main"]
