"""The ``localillum`` command line (docs/design.md §7): one module per command.

Each command module has ``add_parser(subparsers)`` and ``run(args) -> int``.
Nothing in the library imports this package.

Exit status and message (one line on stderr, no traceback):

===========================  ======  =============================================
what happened                status  message
===========================  ======  =============================================
success                      0
bad input                    2       ``error:`` the file, object and value
an OS error (disk full, …)   1       ``error:`` the path and the system's reason
SIGINT / SIGTERM / SIGHUP    130/143 ``interrupted by SIGINT`` / ``SIGTERM`` /
                             /129    ``SIGHUP`` (a closed terminal ends it as SIGTERM)
anything else                1       ``internal error:`` (``LOCALILLUM_DEBUG=1``
                                     prints the traceback)
===========================  ======  =============================================

Interrupts. Python runs a signal handler only between bytecodes, and a
Dr.Jit kernel runs inside one call (``dr.eval``, ``.numpy()``, which release
the GIL while they wait for the kernel). So two things listen for SIGINT and
SIGTERM while a command runs (:func:`interruptible`):

1. the main thread's handler raises :class:`~localillum.errors.Interrupted`
   at the next bytecode (between kernel launches); the stack unwinds, every
   :func:`~localillum.outputs.files.atomic_output` removes its temporary file,
   and :func:`main` ends the process;
2. a watchdog thread, woken by the C-level handler through
   :func:`signal.set_wakeup_fd`, ends the process itself when the main thread
   has not done so within :data:`GRACE_S` (it is waiting for a long kernel):
   it removes the open temporary files
   (:func:`~localillum.outputs.files.remove_temporaries`) and calls
   :func:`os._exit`. A second signal ends it at once.

Either way outputs appear only by an atomic rename, so each is complete or
absent. The process ends with :func:`os._exit` (no interpreter shutdown, which
would wait for the kernels still queued) when :func:`main` runs the process
(``argv`` not given); called with ``argv`` (tests), :func:`main` returns the
status instead.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import signal
import sys
import threading
import traceback
from collections.abc import Iterator, Sequence

from ..errors import RECEIVED_SIGNALS
from . import batch, bench, demo, diff, mitsuba, reference, render, scenes, validate
from .arguments import Parser, int_at_least

__all__ = ["main", "build_parser", "interruptible", "COMMANDS", "GRACE_S", "SIGNALS"]

#: command name → its module (``add_parser`` and ``run``), in ``--help`` order
COMMANDS = {
    "render": render,
    "reference": reference,
    "validate": validate,
    "diff": diff,
    "scenes": scenes,
    "batch": batch,
    "bench": bench,
    "demo": demo,
    "mitsuba": mitsuba,
}

#: signals that interrupt a command (exit status 128 + the number)
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: how long the main thread may take to unwind after a signal before the
#: watchdog ends the process [s]
GRACE_S = 0.5

_EXIT_LOCK = threading.Lock()
# Signals received by interruptible's handler (errors.RECEIVED_SIGNALS): an
# Interrupted raised inside a C++ callback (an import, a Dr.Jit loop) can reach
# main re-wrapped as another exception, or be caught on the way, and is still
# an interrupt.
_RECEIVED = RECEIVED_SIGNALS


def build_parser() -> Parser:
    from .. import __version__

    p = Parser(
        prog="localillum", description="Classic local illumination validated against Mitsuba 3."
    )
    p.add_argument("--version", action="version", version=f"localillum {__version__}")
    loud = p.add_mutually_exclusive_group()
    loud.add_argument(
        "-q", "--quiet", action="store_true", help="no progress bars or progress lines [off]"
    )
    loud.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="a traceback with an internal error, as LOCALILLUM_DEBUG=1 [off]",
    )
    p.add_argument(
        "--threads",
        type=int_at_least("--threads", 1),
        default=None,
        metavar="N",
        help="Dr.Jit worker threads (as Mitsuba's -t); results do not depend on it; "
        "at least 2 run on the LLVM backend, whose calling thread computes denormals "
        "differently [all cores]",
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in COMMANDS.values():
        module.add_parser(sub)
    return p


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _interrupted_message(command: str, signum: int) -> str:
    return (
        f"localillum {command}: interrupted by {signal.Signals(signum).name}; "
        "incomplete outputs removed"
    )


def _end_process(command: str, signum: int) -> None:
    """Remove the open temporaries, print one line and end the process now."""
    from ..outputs.files import remove_temporaries

    if not _EXIT_LOCK.acquire(blocking=False):  # the other thread is ending it
        threading.Event().wait()
    remove_temporaries(final=True)
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    with contextlib.suppress(OSError):
        os.write(2, (_interrupted_message(command, signum) + "\n").encode())
    os._exit(128 + signum)


def _importing(frame) -> bool:
    """Whether ``frame`` runs inside an import. An exception raised there
    unwinds through the import of an extension module (Dr.Jit's and
    Mitsuba's C++ create their enums and types through Python while they
    load), which cannot be unwound: the process aborted (exit -6) or crashed
    at exit (-11) for a signal 0.3 s into a command. The process ends at
    once instead (:func:`_end_process`: nothing of an import is an output)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib."):
            return True
        frame = frame.f_back
    return False


def _watch(fd: int, command: str, done: threading.Event) -> None:
    """The watchdog (see the module docs): wake on a signal, give the main
    thread :data:`GRACE_S` to end the process, else end it here."""
    numbers = {int(s) for s in SIGNALS}
    while True:
        try:
            data = os.read(fd, 64)
        except OSError:
            return
        if done.is_set() or not data:
            return
        hits = [b for b in data if b in numbers]
        if not hits:
            continue
        ready, _, _ = select.select([fd], [], [], GRACE_S)  # a second signal: at once
        if done.is_set():
            return
        if ready:
            with contextlib.suppress(OSError):
                more = [b for b in os.read(fd, 64) if b in numbers]
                hits += more
        _end_process(command, hits[-1])


@contextlib.contextmanager
def interruptible(command: str, *, own_process: bool) -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`~localillum.errors.Interrupted` in the
    main thread while the block runs; with ``own_process`` a watchdog thread
    also ends the process within :data:`GRACE_S` (see the module docs).

    Signals that were ignored when the command started (``nohup``, a
    background job) stay ignored. Outside the main thread nothing changes.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    from ..errors import Interrupted

    def raise_interrupted(signum, frame):
        _RECEIVED.append(signum)
        if own_process and _importing(frame):
            _end_process(command, signum)
        raise Interrupted(signum)

    # An Interrupted raised inside a weakref callback or a __del__ cannot
    # propagate: Python would print "Exception ignored in ..." for it. It is
    # recorded in _RECEIVED and ends the command (check_interrupt): no noise.
    default_hook = sys.unraisablehook

    def quiet_interrupts(unraisable):
        if not isinstance(unraisable.exc_value, Interrupted):
            default_hook(unraisable)

    sys.unraisablehook = quiet_interrupts

    previous = {}
    for s in SIGNALS:
        handler = signal.getsignal(s)
        if handler is not signal.SIG_IGN:
            previous[s] = handler
            signal.signal(s, raise_interrupted)
    if not own_process or not previous:
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            sys.unraisablehook = default_hook
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    done = threading.Event()
    watchdog = threading.Thread(
        target=_watch, args=(r, command, done), name="localillum-signals", daemon=True
    )
    watchdog.start()
    try:
        yield
    finally:
        done.set()
        signal.set_wakeup_fd(old_fd)
        for s, handler in previous.items():
            signal.signal(s, handler)
        sys.unraisablehook = default_hook
        with contextlib.suppress(OSError):
            os.write(w, b"\0")
        watchdog.join(timeout=1.0)
        os.close(w)
        if not watchdog.is_alive():
            os.close(r)


def _os_error_message(e: OSError) -> str:
    """``PATH: reason (ENAME)``; a second path for a failed rename or link."""
    reason = e.strerror or _one_line(e)
    if e.errno in errno.errorcode:
        reason += f" ({errno.errorcode[e.errno]})"
    paths = [p for p in (e.filename, e.filename2) if p is not None]
    where = " -> ".join(os.fsdecode(p) if isinstance(p, bytes) else str(p) for p in paths)
    if getattr(e, "detail", None):  # outputs.files.DiskSpaceError: the estimate
        reason += f": {e.detail}"
    return f"{where}: {reason}" if where else reason


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status (module docs). ``argv`` None: the
    process's own command line, and an interrupt ends the process."""
    from ..errors import check_interrupt

    own_process = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    command = "".join(argv[:1]) or "?"
    del _RECEIVED[:]
    try:
        with interruptible(command, own_process=own_process):
            args = build_parser().parse_args(argv)
            args.argv = argv  # the command line, for report provenance
            _apply_global_options(args)
            command = args.command
            status = COMMANDS[args.command].run(args)
            check_interrupt()  # an Interrupted that code below caught and went on
            return status
    except SystemExit:
        raise
    except BaseException as e:
        signum = _interrupt_of(e)
        if signum is None:
            return _report(command, e)
        if own_process:
            _end_process(command, signum)
        from ..outputs.files import remove_temporaries

        remove_temporaries()
        print(_interrupted_message(command, signum), file=sys.stderr)
        return 128 + signum
    finally:
        del _RECEIVED[:]  # library code run after this command is not interrupted


def _apply_global_options(args) -> None:
    """``-q`` / ``-v`` and ``--threads`` for this process."""
    from ..progress import set_verbosity

    set_verbosity(-1 if args.quiet else (1 if args.verbose else 0))
    if args.verbose:
        os.environ["LOCALILLUM_DEBUG"] = "1"
    if args.threads is not None:
        import drjit as dr

        from ..variant import MIN_KERNEL_THREADS

        dr.set_thread_count(max(args.threads, MIN_KERNEL_THREADS))


def _interrupt_of(e: BaseException) -> int | None:
    """The signal number when ``e`` is (or was caused by) an interrupt."""
    from ..errors import Interrupted

    if isinstance(e, Interrupted):
        return e.signum
    if _RECEIVED:
        return _RECEIVED[0]
    if isinstance(e, KeyboardInterrupt):
        return int(signal.SIGINT)
    return None


def _report(command: str, e: BaseException) -> int:
    """One line on stderr for an error; its exit status (module docs)."""
    from ..errors import BadInputError, LLVMNotFoundError

    if isinstance(e, (BadInputError, LLVMNotFoundError)):
        print(f"localillum {command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    if os.environ.get("LOCALILLUM_DEBUG"):
        traceback.print_exception(e)
    if isinstance(e, MemoryError):
        print(
            f"localillum {command}: error: out of memory (try a smaller --resolution or --spp)",
            file=sys.stderr,
        )
        return 1
    if isinstance(e, OSError):  # disk full, I/O error, …: the path and the system's reason
        print(f"localillum {command}: error: {_one_line(_os_error_message(e))}", file=sys.stderr)
        return 1
    if not isinstance(e, Exception):
        raise e
    print(
        f"localillum {command}: internal error: {type(e).__name__}: "
        f"{_one_line(e)[:500]} (set LOCALILLUM_DEBUG=1 for a traceback)",
        file=sys.stderr,
    )
    return 1
