"""Material data model: k_a, k_d, k_s, α and the lobe (design.md §4–§5).

Reflectances are RGB in [0, ∞) (values above 1 are allowed but not energy
conserving); the exponent ``alpha`` is >= 0 and finite. ``lobe`` is
``"phong"`` (max(r·v, 0)^α) or ``"blinn-phong"`` (max(n·h, 0)^α).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import BadInputError
from ._check import check_rgb, check_scalar

__all__ = ["Material", "LOBES"]

LOBES = ("phong", "blinn-phong")


@dataclass(frozen=True)
class Material:
    """A local-model material.

    Parameters
    ----------
    k_d : diffuse reflectance (albedo of the Lambert term).
    k_s : specular reflectance.
    alpha : shininess exponent α [dimensionless], >= 0.
    k_a : ambient reflectance (default: ``k_d``, as the ``phong`` plugin).
    lobe : ``"phong"`` or ``"blinn-phong"``.
    two_sided : shade back faces with the flipped normal (Mitsuba ``twosided``).
    """

    k_d: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    k_s: np.ndarray = field(default_factory=lambda: np.full(3, 0.2))
    alpha: float = 30.0
    k_a: np.ndarray | None = None
    lobe: Literal["phong", "blinn-phong"] = "blinn-phong"
    two_sided: bool = False
    name: str = "material"

    def __post_init__(self) -> None:
        n = self.name
        object.__setattr__(self, "k_d", check_rgb(n, "diffuse_reflectance", self.k_d))
        object.__setattr__(self, "k_s", check_rgb(n, "specular_reflectance", self.k_s))
        k_a = self.k_d if self.k_a is None else self.k_a
        object.__setattr__(self, "k_a", check_rgb(n, "ambient_reflectance", k_a))
        a = check_scalar(n, "exponent", self.alpha)
        object.__setattr__(self, "alpha", a)
        if self.lobe not in LOBES:
            raise BadInputError(f"{n}: lobe = {self.lobe!r} must be one of {', '.join(LOBES)}")
        object.__setattr__(self, "two_sided", bool(self.two_sided))

    @property
    def has_specular(self) -> bool:
        return bool(np.any(self.k_s > 0))
