"""``python -m localillum``: the command line."""

import os
import signal
import sys


def _early_interrupt(signum, frame):  # pragma: no cover - timing dependent
    """SIGINT / SIGTERM / SIGHUP while the command line is not up (starting, or ending
    after the command returned): nothing is being written."""
    os.write(2, f"localillum: interrupted by {signal.Signals(signum).name}\n".encode())
    os._exit(128 + signum)


for _s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
    if signal.getsignal(_s) is not signal.SIG_IGN:
        signal.signal(_s, _early_interrupt)

from localillum.commands import main  # noqa: E402  (after the early handlers)

sys.exit(main())
