r"""Per-point fits of BSDFs with textured scalar parameters (docs/design.md §5).

A ``principled`` whose ``metallic`` is a checkerboard, a ``roughconductor``
whose ``alpha_u`` / ``alpha_v`` are textures, a ``blendbsdf`` whose
``weight`` is a bitmap or a ``mesh_attribute``: one fit per material
(:func:`localillum.scene.fit.fit_bsdf` over a uv grid) averages the
texture away. Here the fit is a **table over the textured parameters**:

- the *axes* are the BSDF's spatially varying scalar parameters
  (:data:`SCALAR_PARAMETERS`, at most :data:`MAX_AXES`); every other
  parameter is fixed (an RGB texture such as ``base_color`` stays a texture:
  the diffuse basis of the fit, or averaged over uv by each node's fit);
- the *nodes* of an axis are the values the texture takes where it takes at
  most :data:`DISCRETE_MAX` distinct values on a dense uv grid (a
  checkerboard: its two colours, so every cell is fitted exactly as a
  uniform material of that value), else :data:`NODES_PER_AXIS` points
  uniform over the sampled range (bitmaps), or over [0, 1] where the
  texture cannot be sampled off the mesh (``mesh_attribute``);
- each node is the same BSDF type rebuilt with the axes set to the node's
  constants and every other parameter the scene's (:func:`rebuild`,
  checked against the scene's BSDF, :func:`check_rebuild`), fitted by
  :func:`~localillum.scene.fit.fit_bsdf` and cached on disk by its own
  parameters (so a table is built once per BSDF type and fixed
  parameters);
- per shading point the renderer evaluates the axis textures
  (``texture.eval_1(si)``, as the BSDF itself does) and interpolates the
  nodes multilinearly: k_d (the scale of the diffuse basis, or a constant),
  k_s, :math:`\log(1 + \alpha)` and each lobe's residual; the lobe of the
  point is the one with the smaller interpolated residual
  (:func:`localillum.renderer.point_materials.interpolate_table`).

Materials without textured scalar parameters keep their one fit (and render
bit-identically).
"""

from __future__ import annotations

import dataclasses
import itertools
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import fit as _fit
from .bsdf_tree import children, printed, spatially_varying, varies_per_point

__all__ = [
    "SCALAR_PARAMETERS",
    "Axis",
    "PointFit",
    "textured_axes",
    "rebuild",
    "check_rebuild",
    "build_point_fit",
]

#: the scalar (``eval_1``) parameters of each fitted BSDF type that may be textured
SCALAR_PARAMETERS = {
    "principled": (
        "metallic", "roughness", "anisotropic", "spec_tint", "sheen", "sheen_tint",
        "clearcoat", "clearcoat_gloss", "spec_trans", "flatness",
    ),
    "principledthin": (
        "roughness", "anisotropic", "spec_tint", "sheen", "sheen_tint", "spec_trans",
        "diff_trans", "flatness",
    ),
    "roughconductor": ("alpha", "alpha_u", "alpha_v"),
    "roughdielectric": ("alpha", "alpha_u", "alpha_v"),
    "blendbsdf": ("weight",),
}  # fmt: skip
#: the most textured parameters one table spans (nodes grow as n^axes)
MAX_AXES = 3
#: nodes of an axis of a continuous texture, by the number of axes
NODES_PER_AXIS = {1: 9, 2: 5, 3: 3}
#: a texture with at most this many distinct values has them as its nodes
DISCRETE_MAX = 8
#: side of the uv grid on which an axis texture's values are sampled
RANGE_SIDE = 256
#: the most texel centres a side at which a bitmap's values are sampled
MAX_TEXELS = 1024
#: what each type prints but does not traverse, passed on to the rebuilt BSDF
_PRINTED = {
    "roughconductor": ("distribution", "sample_visible"),
    "roughdielectric": ("distribution", "sample_visible"),
}
#: traversed parameters the plugin's constructor takes under other names
_RENAMED = {"roughdielectric": {"eta": ("int_ior", {"ext_ior": 1.0})}}
#: largest relative difference of the rebuilt BSDF's eval from the scene's
REBUILD_TOLERANCE = 1e-5


@dataclass(frozen=True)
class Axis:
    """One textured parameter: its name, the texture, the table's nodes and why those."""

    name: str
    texture: Any = field(repr=False)
    nodes: tuple[float, ...]
    source: str  # "texture values" | "sampled range" | "[0, 1]"


@dataclass
class PointFit:
    """A table of fits over the textured parameters (module docs).

    ``fits`` are in C order over ``axes`` (the last axis fastest);
    ``lobe``: a lobe forced by ``--model`` (None: per point, the smaller
    interpolated residual)."""

    axes: list[Axis]
    fits: list[Any]  # MaterialFit per node
    diffuse_basis: str
    lobe: str | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.nodes) for a in self.axes)

    def table(self, lobe: str) -> np.ndarray:
        """(n_nodes, 8): k_d (3), k_s (3), log(1 + α), residual of ``lobe`` per node."""
        rows = []
        for f in self.fits:
            lf = f.lobes[lobe]
            rows.append([*lf.k_d, *lf.k_s, np.log1p(lf.exponent), lf.residual])
        return np.asarray(rows, np.float64)

    @property
    def lobes(self) -> tuple[str, ...]:
        return (self.lobe,) if self.lobe else _fit.LOBES

    @property
    def mean_residual(self) -> float:
        """The nodes' mean residual of the better lobe (``auto`` compares it
        with the hand rule's residual over the texture)."""
        res = np.stack([self.table(lb)[:, 7] for lb in self.lobes])
        return float(np.mean(np.min(res, 0)))

    @property
    def has_specular(self) -> bool:
        return any(np.any(self.table(lb)[:, 3:6] > 0) for lb in self.lobes)

    def with_lobe(self, lobe: str) -> PointFit:
        return dataclasses.replace(self, lobe=lobe)

    def report_dict(self) -> dict:
        return {
            "axes": [
                {"parameter": a.name, "nodes": list(a.nodes), "nodes_from": a.source}
                for a in self.axes
            ],
            "lobe": self.lobe or "per point (smaller interpolated residual)",
            "diffuse_basis": self.diffuse_basis,
            "node_residuals": {lb: [float(r) for r in self.table(lb)[:, 7]] for lb in self.lobes},
            "time_s": float(sum(f.time_s for f in self.fits)),
            "cached": all(f.cached for f in self.fits),
        }

    def describe(self) -> str:
        names = ", ".join(a.name for a in self.axes)
        axes = ", ".join(f"{a.name}: {len(a.nodes)} nodes ({a.source})" for a in self.axes)
        return (
            f"textured {names}: fitted per point, a table of {len(self.fits)} fits ({axes}) "
            "interpolated at each shading point"
        )


def textured_axes(bsdf, kind: str) -> tuple[list[tuple[str, Any]], list[str]]:
    """The spatially varying scalar parameters of ``bsdf`` (``(name, texture)``)
    and notes on those beyond :data:`MAX_AXES` (which each node's fit averages)."""
    import mitsuba as mi

    names = SCALAR_PARAMETERS.get(kind, ())
    found = [
        (k, v)
        for k, v in children(bsdf).items()
        if k in names and isinstance(v, mi.Texture) and varies_per_point(v)
    ]
    notes = []
    if len(found) > MAX_AXES:
        rest = ", ".join(k for k, _ in found[MAX_AXES:])
        notes.append(
            f"more than {MAX_AXES} textured parameters: {rest} averaged by each node's fit"
        )
    return found[:MAX_AXES], notes


def _texture_values(tex) -> np.ndarray | None:
    """``eval_1`` of ``tex`` at its texel centres (a bitmap, up to
    :data:`MAX_TEXELS` a side, where its filtered values reach its extremes),
    else on a :data:`RANGE_SIDE`² uv grid; None for a ``mesh_attribute``,
    which has no value off its mesh."""
    import drjit as dr
    import mitsuba as mi

    if tex.class_name() == "MeshAttribute":
        return None
    params = mi.traverse(tex)
    if "data" in params.keys():
        h, w = np.asarray(params["data"]).shape[:2]
        u = (np.arange(0, w, max(1, w // MAX_TEXELS)) + 0.5) / w
        v = (np.arange(0, h, max(1, h // MAX_TEXELS)) + 0.5) / h
        uu, vv = np.meshgrid(u, v, indexing="ij")
        uv = np.stack([uu.reshape(-1), vv.reshape(-1)], 1).astype(np.float32)
    else:
        uv = _fit.uv_grid(RANGE_SIDE).astype(np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, len(uv))
    si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
    v = np.asarray(tex.eval_1(si), np.float64).reshape(-1)
    return v[np.isfinite(v)]


def axis_nodes(tex, n_axes: int) -> tuple[tuple[float, ...], str]:
    """The nodes of one axis and where they come from (module docs)."""
    v = _texture_values(tex)
    if v is None or not len(v):
        return tuple(np.linspace(0.0, 1.0, NODES_PER_AXIS[n_axes]).tolist()), "[0, 1]"
    distinct = np.unique(v.astype(np.float32)).astype(np.float64)
    if len(distinct) <= DISCRETE_MAX:
        return tuple(distinct.tolist()), "texture values"
    lo, hi = float(v.min()), float(v.max())
    return tuple(np.linspace(lo, hi, NODES_PER_AXIS[n_axes]).tolist()), "sampled range"


def _props(bsdf, kind: str, values: dict[str, Any]) -> dict:
    """The ``mi.load_dict`` of ``bsdf``'s type with its children and scalar
    parameters, the entries of ``values`` replacing children of those names."""
    import mitsuba as mi

    props: dict[str, Any] = {"type": kind}
    params = mi.traverse(bsdf)
    kids = children(bsdf)
    for key in params.keys():
        if "." in key or key in kids:
            continue
        if key.endswith("_sampling_rate"):
            continue  # importance sampling only: not part of eval
        value = float(np.asarray(params[key]).reshape(-1)[0])
        name, extra = _RENAMED.get(kind, {}).get(key, (key, {}))
        props.update({name: value, **extra})
    for name in _PRINTED.get(kind, ()):
        s = printed(bsdf, name, "")
        if s:
            props[name] = (s in ("1", "true")) if name != "distribution" else s
    for name, child in kids.items():
        props[name] = values.get(name, child)
    return props


def rebuild(bsdf, kind: str, values: dict[str, float]):
    """``bsdf``'s type with the parameters in ``values`` set to those constants."""
    import mitsuba as mi

    return mi.load_dict(_props(bsdf, kind, {k: float(v) for k, v in values.items()}))


def check_rebuild(bsdf, kind: str) -> float:
    """Largest relative difference between ``bsdf.eval`` and the eval of its
    rebuild with its own textures (:func:`rebuild` with nothing replaced), on
    a small grid of uvs and direction pairs: what :func:`rebuild` does not
    carry over shows here."""
    import mitsuba as mi

    twin = mi.load_dict(_props(bsdf, kind, {}))
    pairs = _fit.direction_pairs((12, 4, 6, 6))
    uv = _fit.uv_grid(4)
    y0, t0 = _fit.sample_bsdf(bsdf, pairs, uv)
    y1, t1 = _fit.sample_bsdf(twin, pairs, uv)
    scale = max(float(np.max(y0, initial=0.0)), 1e-12)
    return float(max(np.max(np.abs(y1 - y0)) / scale, np.max(np.abs(t1 - t0), initial=0.0)))


def build_point_fit(
    bsdf, kind: str, *, diffuse_basis: str, anisotropic: bool, use_cache: bool = True
):
    """The :class:`PointFit` of ``bsdf`` and notes, or ``(None, notes)`` when
    it has no textured scalar parameter or cannot be rebuilt exactly."""
    found, notes = textured_axes(bsdf, kind)
    if not found:
        return None, notes
    err = check_rebuild(bsdf, kind)
    if not err <= REBUILD_TOLERANCE:
        return None, notes + [
            f"textured {', '.join(k for k, _ in found)}: one fit per material (rebuilding "
            f"{kind} with constant parameters changed its eval by {err:.2g})"
        ]
    axes = []
    for name, tex in found:
        nodes, source = axis_nodes(tex, len(found))
        axes.append(Axis(name, tex, nodes, source))
    fits = []
    for combo in itertools.product(*(a.nodes for a in axes)):
        node = rebuild(bsdf, kind, {a.name: v for a, v in zip(axes, combo)})
        fits.append(
            _fit.fit_bsdf(
                node,
                diffuse_basis=diffuse_basis,
                spatially_varying=spatially_varying(node),
                anisotropic=anisotropic,
                use_cache=use_cache,
            )
        )
    for a in axes:
        if a.source == "[0, 1]":
            notes.append(
                f"{a.name} is a mesh_attribute, which has no values off its mesh: its "
                "table spans [0, 1], and a value outside is clamped to it"
            )
    return PointFit(axes, fits, diffuse_basis), notes


def attribute_names(axes: list[Axis]) -> list[str]:
    """The ``mesh_attribute`` names among ``axes`` (for notes)."""
    out = []
    for a in axes:
        if a.texture.class_name() == "MeshAttribute":
            m = re.search(r'\bname = "([^"]*)"', str(a.texture))
            out.append(m.group(1) if m else a.name)
    return out
