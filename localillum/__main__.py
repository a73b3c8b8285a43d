"""``python -m localillum``: the command line.

With ``LOCALILLUM_COUNTS_FILE`` set, the process writes its event counters
(:mod:`localillum.counters`: scene loads, traces) and the command's own time
to that file as JSON when the command ends: ``localillum bench`` runs
commands as child processes and reads them there.
"""

import json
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


def _main_counted(path: str) -> int:
    """:func:`main`, then its counters and time written to ``path``."""
    import time

    from localillum import counters

    t0 = time.perf_counter()
    try:
        return main()
    finally:
        data = {"counts": counters.counts(), "time_s": time.perf_counter() - t0}
        with open(path, "w") as f:
            json.dump(data, f)


def _finished(status: int) -> int:
    """The command has returned and its outputs are final: from now on SIGINT,
    SIGTERM and SIGHUP are ignored. Python's finalization resets every signal
    with a Python handler to the default action, so a SIGTERM in the shutdown
    that follows (Dr.Jit's and Mitsuba's teardown) ended a complete run as
    killed (exit -15, no line); an ignored signal is not reset."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    return status


_COUNTS_FILE = os.environ.get("LOCALILLUM_COUNTS_FILE")
sys.exit(_finished(_main_counted(_COUNTS_FILE) if _COUNTS_FILE else main()))
