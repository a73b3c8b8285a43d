"""Parameter parsing of the plugins (plain Python, on construction).

Every parameter is validated: a bad value raises
:class:`~localillum.errors.BadInputError` naming the plugin, its id, the
parameter and the value. ``m`` is the variant namespace the plugin classes
were made for (:class:`localillum.scene.plugins.VariantNamespace`).
"""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ...checks import check_rgb, check_scalar
from ...errors import BadInputError


def plugin_owner(plugin: str, props) -> str:
    """``plugin 'id'`` (or just the plugin name) for error messages."""
    ident = props.id()
    return f"{plugin} '{ident}'" if ident else plugin


def get_float(
    props, owner: str, name: str, default: float, *, minimum: float | None = 0.0
) -> float:
    """A finite float parameter >= ``minimum`` (None: no bound)."""
    value = props.get(name, default)
    if isinstance(value, bool):
        raise BadInputError(f"{owner}: parameter '{name}' = {value!r} is not a number")
    return check_scalar(owner, name, value, minimum=minimum)


def flatten3(value) -> np.ndarray:
    """Three floats from a Dr.Jit colour/vector (scalar or width-1 JIT)."""
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def constant_rgb(m, texture) -> np.ndarray:
    """RGB of a texture that does not vary in space (evaluated once)."""
    si = dr.zeros(m.SurfaceInteraction3f)
    si.uv = m.Point2f(0.5, 0.5)
    return flatten3(texture.eval(si))


def get_texture(m, props, owner: str, name: str, default: float, *, emissive: bool = False):
    """A texture parameter (float, rgb, spectrum or nested texture) and its RGB.

    Uniform textures are checked to be finite and non-negative; the RGB is
    ``None`` for spatially varying ones (whose mean is checked finite).
    """
    getter = props.get_emissive_texture if emissive else props.get_texture
    try:
        texture = getter(name, float(default))
    except RuntimeError as e:
        raise BadInputError(
            f"{owner}: parameter '{name}' is not a valid spectrum or texture: {e}"
        ) from None
    if texture.is_spatially_varying():
        mean = to_float(texture.mean())
        if not math.isfinite(mean):
            raise BadInputError(
                f"{owner}: parameter '{name}' (a texture) has a non-finite mean {mean}"
            )
        return texture, None
    rgb = check_rgb(owner, name, constant_rgb(m, texture))
    return texture, rgb


def get_transform(props, owner: str, name: str) -> np.ndarray | None:
    """A finite, invertible 4×4 matrix (float64), or ``None`` when absent."""
    if name not in props:
        return None
    value = props.get(name)
    try:
        matrix = np.array(value.matrix, dtype=np.float64)
    except (AttributeError, TypeError, ValueError):
        raise BadInputError(f"{owner}: parameter '{name}' = {value!r} is not a transform") from None
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise BadInputError(f"{owner}: parameter '{name}' = {matrix.tolist()} is not finite")
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise BadInputError(f"{owner}: parameter '{name}' = {matrix.tolist()} is not invertible")
    return matrix


def get_attenuations(props, owner: str) -> tuple[float, float, float]:
    """``(a, b, c)``: finite, >= 0, not all zero."""
    a = get_float(props, owner, "constant_attenuation", 0.0)
    b = get_float(props, owner, "linear_attenuation", 0.0)
    c = get_float(props, owner, "quadratic_attenuation", 1.0)
    if a == b == c == 0.0:
        raise BadInputError(
            f"{owner}: parameters 'constant_attenuation', 'linear_attenuation', "
            "'quadratic_attenuation' = (0, 0, 0) divide by zero; at least one must be > 0"
        )
    return a, b, c


def zeros_record(cls):
    """A zero-initialized Mitsuba record (``dr.zeros`` fails for some in scalar variants)."""
    try:
        return dr.zeros(cls)
    except RuntimeError:
        return cls()


def to_float(x) -> float:
    """A Python float from a Mitsuba scalar or a width-1 JIT array."""
    return float(x[0]) if hasattr(x, "__len__") else float(x)


def rgb_tuple(x) -> tuple[float, float, float]:
    return tuple(float(c) for c in flatten3(x))
