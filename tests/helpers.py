"""Small conversions between NumPy and the active variant's arrays."""

from __future__ import annotations

import mitsuba as mi
import numpy as np


def vec(a, cls=None):
    """(N, 3) NumPy → mi.Vector3f (or ``cls``)."""
    a = np.asarray(a, np.float32).reshape(-1, 3)
    return (cls or mi.Vector3f)(a[:, 0], a[:, 1], a[:, 2])


def col(a):
    return vec(a, mi.Color3f)


def flt(a):
    return mi.Float(np.asarray(a, np.float32).reshape(-1))


def np3(x) -> np.ndarray:
    """Dr.Jit 3-vector → (N, 3) float64."""
    return np.asarray(x.numpy() if hasattr(x, "numpy") else x, np.float64).reshape(3, -1).T


def np1(x) -> np.ndarray:
    return np.asarray(x.numpy(), np.float64).reshape(-1)


def unit(rng, n, hemisphere=False):
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    if hemisphere:
        x[:, 2] = np.abs(x[:, 2])
    return x
