"""Light data model: point, spot, directional, ambient, area-sample,
spherical-harmonic environment and Mitsuba-evaluated delta lights.

Units follow Mitsuba: intensity ``I`` [W/sr], irradiance ``E`` [W/m²],
radiance ``L`` [W/(m²·sr)], angles in degrees. Every parameter is checked on
construction; a bad value raises :class:`~localillum.errors.BadInputError`
naming the light, the parameter and the value.

Distance attenuation (the lecture, with ``d`` the *distance*, docs/design.md §5):

.. math:: \\mathrm{att}(d) = \\frac{1}{a + b\\,d + c\\,d^2}

so ``(a, b, c) = (0, 0, 1)`` is the inverse-square law of Mitsuba's ``point``.

Spot falloffs:

- ``"linear"`` (Mitsuba ``spot``): 1 for θ <= beam width, (θ_cut − θ)/(θ_cut −
  θ_beam) between, 0 beyond the cutoff; linear in the angle [rad].
- ``"cosine"`` (the lecture / OpenGL ``GL_SPOT_EXPONENT``): max(cos θ, 0)^e for
  θ <= cutoff, 0 outside; a cutoff of exactly 180° means no cone and a factor
  of 1 (OpenGL's rule, which ignores the exponent then).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ..checks import check_direction, check_rgb, check_scalar, check_vec3
from ..errors import BadInputError

__all__ = [
    "Attenuation",
    "PointLight",
    "SpotLight",
    "DirectionalLight",
    "AreaSampleLight",
    "SphereLight",
    "AmbientLight",
    "SHEnvironmentLight",
    "PrefilteredEnvironmentLight",
    "EmitterLight",
    "SH9_BAND",
    "Light",
]


@dataclass(frozen=True)
class Attenuation:
    """Constant, linear and quadratic distance attenuation ``a, b, c`` (>= 0)."""

    constant: float = 0.0
    linear: float = 0.0
    quadratic: float = 1.0
    owner: str = field(default="light", compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("constant", "linear", "quadratic"):
            attr = f"{name}_attenuation"
            object.__setattr__(self, name, check_scalar(self.owner, attr, getattr(self, name)))
        if self.constant == self.linear == self.quadratic == 0:
            raise BadInputError(
                f"{self.owner}: attenuation (constant, linear, quadratic) = (0, 0, 0) "
                "divides by zero; at least one must be > 0"
            )

    @property
    def is_inverse_square(self) -> bool:
        return (self.constant, self.linear, self.quadratic) == (0.0, 0.0, 1.0)

    def __call__(self, d: np.ndarray | float) -> np.ndarray:
        """1 / (a + b·d + c·d²) [dimensionless, or 1/m² for the inverse square]."""
        d = np.asarray(d, dtype=np.float64)
        return 1.0 / (self.constant + self.linear * d + self.quadratic * d * d)


def _rgb(owner: str, name: str, v) -> np.ndarray:
    return check_rgb(owner, name, v)


@dataclass(frozen=True)
class PointLight:
    """An isotropic point light.

    Parameters
    ----------
    position : world position [m].
    intensity : RGB radiant intensity ``I`` [W/sr].
    attenuation : distance attenuation (default inverse square).
    ambient : per-light ambient RGB (classic normalization only).
    """

    position: np.ndarray
    intensity: np.ndarray
    attenuation: Attenuation = Attenuation()
    ambient: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "point"
    kind: Literal["point"] = field(default="point", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", check_vec3(self.name, "position", self.position))
        object.__setattr__(self, "intensity", _rgb(self.name, "intensity", self.intensity))
        object.__setattr__(self, "ambient", _rgb(self.name, "ambient", self.ambient))
        if not isinstance(self.attenuation, Attenuation):
            a = tuple(self.attenuation)
            object.__setattr__(self, "attenuation", Attenuation(*a, owner=self.name))


@dataclass(frozen=True)
class SpotLight:
    """A spot light at ``position`` pointing along ``direction``.

    Parameters
    ----------
    position : world position [m].
    direction : unit axis of the cone (normalized on construction).
    intensity : RGB intensity on the axis ``I`` [W/sr].
    falloff : ``"linear"`` (Mitsuba ``spot``) or ``"cosine"`` (lecture/OpenGL).
    cutoff_angle : half-angle of the cone [deg]. ``linear``: (0, 180];
        ``cosine``: [0, 90] or exactly 180 (no cone).
    beam_width : full-intensity half-angle [deg] (``linear``; default 0.75·cutoff).
    exponent : cos^e exponent (``cosine``), >= 0.
    to_local : 3×3 world-to-light matrix (rows), default a frame whose +z is
        ``direction``; cos θ = normalize(to_local · ω).z exactly as Mitsuba's
        ``spot`` (which matters in float32 near the cone edge).
    """

    position: np.ndarray
    direction: np.ndarray
    intensity: np.ndarray
    falloff: Literal["linear", "cosine"] = "linear"
    cutoff_angle: float = 20.0
    beam_width: float | None = None
    exponent: float = 0.0
    attenuation: Attenuation = Attenuation()
    ambient: np.ndarray = field(default_factory=lambda: np.zeros(3))
    to_local: np.ndarray | None = None
    name: str = "spot"
    kind: Literal["spot"] = field(default="spot", init=False)

    def __post_init__(self) -> None:
        n = self.name
        object.__setattr__(self, "position", check_vec3(n, "position", self.position))
        object.__setattr__(self, "direction", check_direction(n, "direction", self.direction))
        object.__setattr__(self, "intensity", _rgb(n, "intensity", self.intensity))
        object.__setattr__(self, "ambient", _rgb(n, "ambient", self.ambient))
        if not isinstance(self.attenuation, Attenuation):
            object.__setattr__(self, "attenuation", Attenuation(*tuple(self.attenuation), owner=n))
        if self.falloff not in ("linear", "cosine"):
            raise BadInputError(
                f"{n}: parameter 'falloff' = {self.falloff!r} must be 'linear' or 'cosine'"
            )
        cut = check_scalar(n, "cutoff_angle", self.cutoff_angle)
        if cut > 180.0:
            raise BadInputError(f"{n}: parameter 'cutoff_angle' = {cut} is outside [0°, 180°]")
        if self.falloff == "cosine" and 90.0 < cut < 180.0:
            raise BadInputError(
                f"{n}: parameter 'cutoff_angle' = {cut} must be in [0°, 90°] "
                "or exactly 180° (no cone), as OpenGL"
            )
        if self.falloff == "linear" and cut == 0.0:
            raise BadInputError(f"{n}: parameter 'cutoff_angle' = 0 leaves no cone (must be > 0°)")
        object.__setattr__(self, "cutoff_angle", cut)
        object.__setattr__(self, "exponent", check_scalar(n, "exponent", self.exponent))
        beam = 0.75 * cut if self.beam_width is None else self.beam_width
        beam = check_scalar(n, "beam_width", beam)
        if beam > cut:
            raise BadInputError(
                f"{n}: parameter 'beam_width' = {beam} exceeds cutoff_angle = {cut}"
            )
        object.__setattr__(self, "beam_width", beam)
        if self.to_local is None:
            z = self.direction
            a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
            x = np.cross(a, z)
            x /= np.linalg.norm(x)
            object.__setattr__(self, "to_local", np.stack([x, np.cross(z, x), z]))
        else:
            m = np.asarray(self.to_local, np.float64).reshape(3, 3)
            if not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-12:
                raise BadInputError(f"{n}: parameter 'to_world' is singular or not finite")
            object.__setattr__(self, "to_local", m)

    @property
    def has_cone(self) -> bool:
        """False for a ``cosine`` spot with cutoff 180° (OpenGL: no cone)."""
        return not (self.falloff == "cosine" and self.cutoff_angle == 180.0)


@dataclass(frozen=True)
class DirectionalLight:
    """A distant light; ``direction`` is the direction light *travels*.

    ``irradiance`` E [W/m²] arrives on a surface facing the light, with no
    distance falloff (Mitsuba ``directional``).
    """

    direction: np.ndarray
    irradiance: np.ndarray
    name: str = "directional"
    kind: Literal["directional"] = field(default="directional", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "direction", check_direction(self.name, "direction", self.direction)
        )
        object.__setattr__(self, "irradiance", _rgb(self.name, "irradiance", self.irradiance))


@dataclass(frozen=True)
class AreaSampleLight:
    """One of K point lights standing in for an ``area`` emitter (docs/design.md §4).

    A point on the emitter's surface with unit ``normal`` and a cosine lobe:
    :math:`I(\\omega) = I\\,\\max(\\mathbf n_e\\cdot\\omega, 0)` with ``I = L·A/K``
    [W/sr] (radiance × area / sample count), inverse-square falloff. It emits
    only on its front side, as Mitsuba's ``area``.
    """

    position: np.ndarray
    normal: np.ndarray
    intensity: np.ndarray
    name: str = "area"
    kind: Literal["area"] = field(default="area", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", check_vec3(self.name, "position", self.position))
        object.__setattr__(self, "normal", check_direction(self.name, "normal", self.normal))
        object.__setattr__(self, "intensity", _rgb(self.name, "intensity", self.intensity))


@dataclass(frozen=True)
class SphereLight:
    """An ``area`` emitter on an analytic sphere of uniform radiance (docs/design.md §4).

    Seen from a point ``p`` at distance ``d > r`` from the ``center``, the
    sphere covers a cone of half-angle σ, sin σ = r/d, of solid angle
    Ω = 2π(1 − cos σ); it emits ``radiance`` L [W/(m²·sr)] toward every
    direction in it (only outward: its front side). It is K light directions
    per shading point, one per row of ``samples`` ((K, 2) in [0, 1)², the
    stratified unit square of the emitter), mapped uniformly in solid angle
    onto the point's own cone (Mitsuba's ``warp.square_to_uniform_cone``),
    each with the light term E = L·Ω/K [W/m²]: every direction lands on the
    visible cap (points on the sphere's back add nothing and waste nothing),
    and the sum of the diffuse terms is exactly the sphere's irradiance
    π L sin²σ cos θ when the cap is above the horizon and the samples are
    the cell centres of a grid (cos θ is linear in u₁); jittered strata are
    unbiased. A shadow ray goes to the sphere's surface along each direction.
    """

    center: np.ndarray
    radius: float
    radiance: np.ndarray
    samples: np.ndarray
    name: str = "sphere"
    kind: Literal["sphere"] = field(default="sphere", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", check_vec3(self.name, "center", self.center))
        object.__setattr__(self, "radius", check_scalar(self.name, "radius", self.radius))
        if self.radius <= 0:
            raise BadInputError(f"{self.name}: radius = {self.radius} must be > 0")
        object.__setattr__(self, "radiance", _rgb(self.name, "radiance", self.radiance))
        u = np.asarray(self.samples, np.float64)
        if u.ndim != 2 or u.shape[1] != 2 or len(u) < 1:
            raise BadInputError(f"{self.name}: samples of shape {u.shape} must be (K >= 1, 2)")
        if not np.all((u >= 0) & (u <= 1)):
            raise BadInputError(f"{self.name}: samples must lie in [0, 1]²")
        object.__setattr__(self, "samples", u)


@dataclass(frozen=True)
class AmbientLight:
    """Global ambient radiance ``L_a`` [W/(m²·sr)] (Mitsuba ``constant``)."""

    radiance: np.ndarray
    name: str = "ambient"
    kind: Literal["ambient"] = field(default="ambient", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "radiance", _rgb(self.name, "radiance", self.radiance))


#: band l of each of the 9 real SH coefficients, in the order
#: (0,0), (1,−1), (1,0), (1,1), (2,−2), (2,−1), (2,0), (2,1), (2,2)
SH9_BAND = (0, 1, 1, 1, 2, 2, 2, 2, 2)


@dataclass(frozen=True)
class SHEnvironmentLight:
    """Distant radiance as 9 real spherical-harmonic coefficients (bands 0–2).

    ``coefficients`` is (9, 3): :math:`L_{lm}` [W/(m²·sr)] per RGB channel in
    the order of :data:`SH9_BAND`, of the radiance arriving from world
    direction ω, :math:`L(\\omega) \\approx \\sum_{lm} L_{lm} Y_{lm}(\\omega)`. The
    local model uses only its irradiance (Ramamoorthi & Hanrahan 2001, "An
    efficient representation for irradiance environment maps", eq. 12):

    .. math:: E(\\mathbf n) = \\sum_{l \\le 2} \\hat A_l \\sum_m L_{lm} Y_{lm}(\\mathbf n),
              \\quad \\hat A_0 = \\pi,\\ \\hat A_1 = 2\\pi/3,\\ \\hat A_2 = \\pi/4

    for the diffuse term k_d·E/π. Coefficients may be negative (a band-limited
    fit); they must be finite.
    """

    coefficients: np.ndarray
    name: str = "sh9"
    kind: Literal["sh9"] = field(default="sh9", init=False)

    def __post_init__(self) -> None:
        try:
            c = np.asarray(self.coefficients, dtype=np.float64)
        except (TypeError, ValueError):
            raise BadInputError(f"{self.name}: parameter 'coefficients' is not numeric") from None
        if c.shape != (9, 3):
            raise BadInputError(
                f"{self.name}: parameter 'coefficients' has shape {c.shape}, expected (9, 3)"
            )
        if not np.all(np.isfinite(c)):
            raise BadInputError(f"{self.name}: parameter 'coefficients' is not finite")
        c = c.copy()
        c.setflags(write=False)
        object.__setattr__(self, "coefficients", c)


@dataclass(frozen=True)
class PrefilteredEnvironmentLight:
    r"""The specular reflection of distant radiance through a prefiltered map.

    ``levels`` is a :class:`localillum.renderer.prefilter.Prefiltered` (the
    map convolved with the normalized Phong lobe at a ladder of exponents, in
    the emitter's frame); the local model adds
    :math:`k_s\,W(\alpha, \mathbf n\cdot\mathbf v)\,P(\mathbf r, \alpha)` to the
    specular term (:func:`localillum.shading.model.prefiltered_specular`).
    Its diffuse counterpart is an :class:`SHEnvironmentLight`.
    """

    levels: object
    name: str = "prefiltered"
    kind: Literal["prefiltered"] = field(default="prefiltered", init=False)

    def __post_init__(self) -> None:
        data = getattr(self.levels, "data", None)
        if data is None or not np.all(np.isfinite(np.asarray(data))):
            raise BadInputError(f"{self.name}: parameter 'levels' is not a finite prefiltered map")


@dataclass(frozen=True)
class EmitterLight:
    """A delta-position Mitsuba emitter evaluated by Mitsuba itself.

    ``projector``, a ``spot`` with a texture, a ``point`` whose intensity is a
    spectrum Mitsuba does not reduce to an RGB value: the light term at a
    point is the weight of ``emitter.sample_direction(it, ·)`` (for a delta
    emitter: I(ω)·falloff/d² [W/m²], exactly what Mitsuba's ``direct``
    multiplies the BSDF with), its direction ``ds.d`` and distance
    ``ds.dist``. ``position`` [m] is where shadow rays end (``ds.p``: the
    emitter's ``to_world`` translation).
    """

    emitter: Any = field(repr=False)
    position: np.ndarray
    name: str = "emitter"
    kind: Literal["emitter"] = field(default="emitter", init=False)

    def __post_init__(self) -> None:
        import mitsuba as mi

        if not isinstance(self.emitter, mi.Emitter):
            raise BadInputError(f"{self.name}: parameter 'emitter' is not a Mitsuba emitter")
        if not mi.has_flag(self.emitter.flags(), mi.EmitterFlags.DeltaPosition):
            raise BadInputError(
                f"{self.name}: emitter {self.emitter.class_name()} is not a delta-position "
                "emitter (only those are evaluated by Mitsuba's sample_direction here)"
            )
        object.__setattr__(self, "position", check_vec3(self.name, "position", self.position))


Light = (
    PointLight
    | SpotLight
    | DirectionalLight
    | AreaSampleLight
    | SphereLight
    | AmbientLight
    | SHEnvironmentLight
    | PrefilteredEnvironmentLight
    | EmitterLight
)
