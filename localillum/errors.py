"""Error types.

:class:`BadInputError` is the one error type for bad user input (a scene,
parameter, manifest or output path). Its message is a single sentence that
names the file, the object and the offending value; the command line prints
it on one line and exits with status 2.

:class:`Interrupted` is what SIGINT and SIGTERM raise in the command line
(:mod:`localillum.commands`): exit status 128 + the signal number (130 for
Ctrl-C, 143 for SIGTERM), after every temporary file has been removed.
"""

from __future__ import annotations

import signal

__all__ = [
    "BadInputError",
    "LLVMNotFoundError",
    "Interrupted",
    "RECEIVED_SIGNALS",
    "check_interrupt",
]


class BadInputError(ValueError):
    """Bad user input: one readable sentence naming file, object and value."""


class LLVMNotFoundError(RuntimeError):
    """No usable libLLVM (>= 16) for Dr.Jit's LLVM backend was found."""


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP arrived: the command stops, leaving no partial output.

    A :class:`KeyboardInterrupt`, so that ``except Exception`` (per-job error
    handling in batch, for example) never swallows it.
    """

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)


#: SIGINT / SIGTERM received while a command runs (recorded by the command
#: line's handler, :func:`localillum.commands.interruptible`)
RECEIVED_SIGNALS: list[int] = []


def check_interrupt() -> None:
    """Raise :class:`Interrupted` when a signal arrived during the command.

    For code that catches ``Exception`` per item and goes on (a batch's
    jobs): an Interrupted raised inside a C++ callback (a Dr.Jit loop body)
    reaches it re-wrapped as another exception, and must still end the run.
    """
    if RECEIVED_SIGNALS:
        raise Interrupted(RECEIVED_SIGNALS[0])
