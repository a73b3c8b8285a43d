"""A synthetic G-buffer: an analytic unit sphere on a ground plane seen by a
pinhole camera, computed in NumPy (no ray tracer), for kernel benchmarks and
the demo's kernel table."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..shading.lights import DirectionalLight, PointLight, SpotLight

__all__ = ["SyntheticGBuffer", "synthetic_gbuffer", "synthetic_lights", "shading_points"]


@dataclass
class SyntheticGBuffer:
    """(H·W, 3) float32 arrays; ``valid`` marks pixels that hit geometry."""

    width: int
    height: int
    p: np.ndarray
    n: np.ndarray
    v: np.ndarray
    k_d: np.ndarray
    k_s: np.ndarray
    exponent: np.ndarray
    is_phong: np.ndarray
    valid: np.ndarray


def synthetic_gbuffer(width: int = 1024, height: int = 1024, seed: int = 0) -> SyntheticGBuffer:
    """Sphere (radius 1 at the origin) over the plane z = −1, camera at (0, −4, 1.5)."""
    rng = np.random.default_rng(seed)
    eye = np.array([0.0, -4.0, 1.5])
    fwd = -eye / np.linalg.norm(eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    tan = np.tan(np.radians(35) / 2)
    y, x = np.mgrid[0:height, 0:width]
    sx = (2 * (x + 0.5) / width - 1) * tan * width / height
    sy = (1 - 2 * (y + 0.5) / height) * tan
    d = fwd + sx[..., None] * right + sy[..., None] * up
    d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
    b = d @ eye
    disc = b * b - (eye @ eye - 1)
    t_s = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_p = np.where(d[:, 2] < 0, (-1 - eye[2]) / np.where(d[:, 2] < 0, d[:, 2], -1), np.inf)
    t = np.minimum(t_s, t_p)
    valid = np.isfinite(t)
    t = np.where(valid, t, 0)
    p = eye + t[:, None] * d
    sphere = t_s <= t_p
    n = np.where(sphere[:, None], p, [0, 0, 1.0])
    N = p.shape[0]
    k_d = np.where(sphere[:, None], [0.8, 0.3, 0.2], [0.6, 0.6, 0.6]) * rng.uniform(0.9, 1, (N, 1))
    k_s = np.where(sphere[:, None], [0.4, 0.4, 0.4], [0.05, 0.05, 0.05])
    exponent = np.where(sphere, 60.0, 8.0)
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    return SyntheticGBuffer(
        width, height, f32(p), f32(n), f32(-d), f32(k_d), f32(k_s), f32(exponent), sphere, valid
    )


def synthetic_lights(count: int = 8, seed: int = 1) -> list:
    """``count`` lights cycling point, spot (both falloffs) and directional."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        pos = np.array([rng.uniform(-3, 3), rng.uniform(-3, 1), rng.uniform(1.5, 4)])
        col = rng.uniform(0.5, 1.5, 3) * 8 / max(count, 1) ** 0.5
        k = i % 4
        if k == 0:
            out.append(PointLight(pos, col * 4, name=f"point{i}"))
        elif k == 1:
            out.append(SpotLight(pos, -pos, col * 6, cutoff_angle=35, name=f"spot{i}"))
        elif k == 2:
            out.append(
                SpotLight(
                    pos,
                    -pos,
                    col * 6,
                    falloff="cosine",
                    cutoff_angle=45,
                    exponent=8,
                    attenuation=(0.2, 0.1, 0.5),
                    name=f"lspot{i}",
                )
            )
        else:
            out.append(DirectionalLight(-pos, col * 0.3, name=f"sun{i}"))
    return out


def shading_points(g: SyntheticGBuffer, column=None, *, static_lobe: bool = False):
    """The :class:`~localillum.shading.model.ShadingPoints` of ``g`` (k_a = k_d);
    ``column(a)`` turns each NumPy column into the array Dr.Jit gets (default:
    as it is; the bench aligns them); ``static_lobe``: one Python-bool lobe
    (Blinn-Phong) instead of the per-point ``is_phong``."""
    import mitsuba as mi

    from ..shading.model import ShadingPoints

    column = column or (lambda a: a)

    def v3(a, cls=mi.Vector3f):
        return cls(*(column(a[:, k]) for k in range(3)))

    return ShadingPoints(
        p=v3(g.p, mi.Point3f),
        n=v3(g.n),
        v=v3(g.v),
        k_a=v3(g.k_d, mi.Color3f),
        k_d=v3(g.k_d, mi.Color3f),
        k_s=v3(g.k_s, mi.Color3f),
        exponent=mi.Float(column(g.exponent)),
        is_phong=False if static_lobe else mi.Bool(column(g.is_phong)),
        valid=mi.Bool(column(g.valid)),
    )
