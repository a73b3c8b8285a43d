"""Validation helpers shared by the light and material data model."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import BadInputError

__all__ = ["check_scalar", "check_rgb", "check_vec3", "check_direction"]


def _where(owner: str, name: str) -> str:
    return f"{owner}: parameter '{name}'"


def check_scalar(
    owner: str, name: str, value: float, *, minimum: float | None = 0.0, allow_inf: bool = False
) -> float:
    """A finite (or +inf when allowed) float >= ``minimum``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BadInputError(f"{_where(owner, name)} = {value!r} is not a number") from None
    if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
        raise BadInputError(f"{_where(owner, name)} = {x} is not finite")
    if minimum is not None and x < minimum:
        raise BadInputError(f"{_where(owner, name)} = {x} is negative (must be >= {minimum})")
    return x


def check_vec3(owner: str, name: str, value: float | Sequence[float]) -> np.ndarray:
    """Three finite floats (a scalar is broadcast)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BadInputError(f"{_where(owner, name)} = {value!r} is not numeric") from None
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise BadInputError(f"{_where(owner, name)} = {value!r} must have 3 components")
    if not all(map(math.isfinite, a.tolist())):  # (np.all: 4× slower on 3 values)
        raise BadInputError(f"{_where(owner, name)} = {a.tolist()} is not finite")
    return a


def check_rgb(owner: str, name: str, value: float | Sequence[float]) -> np.ndarray:
    """A finite, non-negative RGB triple [linear sRGB]."""
    a = check_vec3(owner, name, value)
    if min(a.tolist()) < 0:
        raise BadInputError(f"{_where(owner, name)} = {a.tolist()} is negative")
    return a


def check_direction(owner: str, name: str, value: Sequence[float]) -> np.ndarray:
    """A finite, non-zero vector, returned normalized."""
    a = check_vec3(owner, name, value)
    norm = float(np.linalg.norm(a))
    if not norm > 0:
        raise BadInputError(f"{_where(owner, name)} = {a.tolist()} is a zero vector")
    return a / norm
