"""Error types.

:class:`BadInputError` is the one error type for bad user input (a scene,
parameter, manifest or output path). Its message is a single sentence that
names the file, the object and the offending value; the command line prints
it on one line and exits with status 2.
"""

from __future__ import annotations

__all__ = ["BadInputError", "LLVMNotFoundError"]


class BadInputError(ValueError):
    """Bad user input: one readable sentence naming file, object and value."""


class LLVMNotFoundError(RuntimeError):
    """No usable libLLVM (>= 16) for Dr.Jit's LLVM backend was found."""
