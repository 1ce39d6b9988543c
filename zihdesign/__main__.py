"""``python -m zihdesign``: the same as the ``zihdesign`` console script."""

import signal
import sys


def _terminated_early(signum, frame):
    # SIGTERM before the CLI has installed its own handling: nothing is written yet
    print("error: terminated (SIGTERM); no partial output was left", file=sys.stderr)
    raise SystemExit(143)


signal.signal(signal.SIGTERM, _terminated_early)
try:
    from .cli import main
except KeyboardInterrupt:  # Ctrl-C while the CLI itself is still being imported
    print("error: interrupted (SIGINT); no partial output was left", file=sys.stderr)
    sys.exit(130)

main()
