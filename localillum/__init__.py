"""localillum: classic local illumination validated against Mitsuba 3.

Importing the package points Dr.Jit at a working libLLVM (see
:mod:`localillum._llvm`) and does nothing else: no variant is chosen and
nothing is rendered. The Python API (:mod:`localillum.api`) is imported on
first use::

    import localillum as li
    scene = li.load("builtin:spheres")
    img = li.render(scene, shading="gouraud", spp=4)

Its first call chooses a Mitsuba variant (``llvm_ad_rgb`` unless told
otherwise: :func:`localillum.api.use_variant`).
"""

from __future__ import annotations

from ._llvm import configure_libllvm as _configure_libllvm
from .errors import BadInputError, Interrupted, LLVMNotFoundError
from .variant import on_variant_set as _on_variant_set

__version__ = "0.1.0"

#: names of :mod:`localillum.api` available as ``localillum.<name>``
_API = (
    "Scene",
    "Image",
    "Report",
    "DiffResult",
    "use_variant",
    "load",
    "render",
    "validate",
    "diff",
    "light_breakdown",
)

# the public error types are importable without Mitsuba (to catch them)
__all__ = [
    "__version__",
    "LIBLLVM_PATH",
    "BadInputError",
    "LLVMNotFoundError",
    "Interrupted",
    *_API,
]

#: The libLLVM Dr.Jit uses (None when only CUDA variants can run).
LIBLLVM_PATH = _configure_libllvm()


def _register_plugins(variant: str) -> None:
    """Register the scene layer's Mitsuba plugins for the variant just set."""
    from .scene import plugins

    plugins.register()


# the façade wires the floors: variant selection calls the scene layer back
_on_variant_set(_register_plugins)


def __getattr__(name: str):
    # PEP 562: the API (and with it Mitsuba and Dr.Jit) loads on first use only
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'localillum' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
