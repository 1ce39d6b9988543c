"""``python -m zihdesign``: the same as the ``zihdesign`` console script."""

import signal
import sys


def _terminated_early(signum, frame):
    # SIGTERM before the CLI has installed its own handling: nothing is written yet
    print("error: terminated (SIGTERM); no partial output was left", file=sys.stderr)
    raise SystemExit(143)


signal.signal(signal.SIGTERM, _terminated_early)
def _interrupted(exc: BaseException) -> bool:
    # an import can wrap the KeyboardInterrupt (e.g. in RuntimeError from __set_name__)
    while exc is not None:
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


try:
    from zihdesign.cli import main
except BaseException as exc:  # Ctrl-C while the CLI itself is still being imported
    if isinstance(exc, SystemExit) or not _interrupted(exc):
        raise
    print("error: interrupted (SIGINT); no partial output was left", file=sys.stderr)
    try:  # see zihdesign.cli._app._forget_interrupt: keep the status 130
        import ctypes

        ctypes.pythonapi.PyRun_SimpleString(b"pass")
    except (ImportError, AttributeError, OSError):  # pragma: no cover - not CPython
        pass
    sys.exit(130)

main()
