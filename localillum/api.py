"""The Python API: load, render, validate, diff — what notebooks and the CLI call.

.. code-block:: python

    import localillum as li

    scene = li.load("examples/floating_sphere.xml", radius=0.7)   # -D radius=0.7
    img = li.render(scene, shading="gouraud", shadows=True, spp=4)
    img.layers["beauty"].shape        # (H, W, 3) float32, linear Rec. 709 radiance
    img.save("sphere.exr")            # layered EXR, as `localillum render`
    img                               # a Jupyter cell shows the sRGB preview

    rep = li.validate("examples/floating_sphere.xml", quick=True)
    rep.to_dict()["scenes"][0]["results"][0]["metrics"]["delta_e2000_mean"]
    rep.save("report/")               # report.html, report.md, report.json, EXRs

Every ``localillum`` command that renders is a thin layer over these
functions: ``render`` → :func:`load` + :func:`render` + :meth:`Image.save`,
``validate`` → :func:`validate` + :meth:`Report.save`, ``diff`` →
:func:`diff`. The first call picks a Mitsuba variant (``llvm_ad_rgb`` unless
``variant=`` or ``$LOCALILLUM_VARIANT`` says otherwise, or one is already
set) and registers localillum's Mitsuba plugins for it.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import _API
from .errors import BadInputError

__all__ = list(_API)  # one list: localillum exports these lazily by name


# ----------------------------------------------------------------- variant


def use_variant(variant: str | None = None) -> str:
    """Set the Mitsuba variant and register localillum's plugins (``phong``,
    ``blinnphong``, ``attenuated_point``, ``attenuated_spot``) for it.

    ``None`` keeps a variant that is already set, else ``$LOCALILLUM_VARIANT``,
    else ``llvm_ad_rgb``. After this, plain Mitsuba (``mi.load_file``,
    ``mi.render``) renders localillum's plugin scenes too. Returns the variant.
    """
    import mitsuba as mi

    from .variant import set_variant

    if variant is None and mi.variant() is not None:
        variant = mi.variant()
    return set_variant(variant)


# ----------------------------------------------------------------- scenes


@dataclass
class Scene:
    """A scene loaded once (:class:`~localillum.scene.loader.LoadedScene`), for any
    number of :func:`render` calls with different settings."""

    loaded: Any

    @property
    def label(self) -> str:
        """``builtin:NAME``, the XML path, or ``<dict>``."""
        return self.loaded.label

    @property
    def resolution(self) -> tuple[int, int]:
        """The film's (width, height) [pixels]."""
        return tuple(self.loaded.film_resolution)

    @property
    def emitters(self) -> list[str]:
        """Emitter keys (XML ids or positions), in Mitsuba's order."""
        return list(self.loaded.emitter_keys)

    @property
    def mi_scene(self):
        """The ``mi.Scene`` (loaded with ``optimize=False``)."""
        return self.loaded.mi_scene

    def content_hash(self) -> str:
        """Hash of the scene's content (what caches and report.json key on)."""
        return self.loaded.content_hash()

    def render(self, **settings) -> Image:
        """:func:`render` of this scene."""
        return render(self, **settings)

    def __repr__(self) -> str:
        w, h = self.resolution
        kinds = ", ".join(sorted(self.loaded.light_kinds))
        return (
            f"<localillum.Scene {self.label}: {w}x{h}, {len(self.emitters)} emitters "
            f"({kinds}), {len(self.loaded.shapes)} shapes>"
        )


def _define_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def load(spec: str | os.PathLike | dict | Scene, *, variant: str | None = None, **defines) -> Scene:
    """Load a scene once: a Mitsuba XML file, a Mitsuba scene dict or ``builtin:NAME``.

    Parameters
    ----------
    spec
        The scene (a :class:`Scene` is returned as it is).
    variant
        Mitsuba variant (:func:`use_variant`).
    **defines
        Values of ``$key`` parameters of an XML scene, as Mitsuba's ``-D
        key=value`` (numbers and booleans are written as Mitsuba reads them).

    Raises
    ------
    BadInputError
        The scene or a parameter is bad (the message names the file, the
        object and the value).
    """
    from .scene.loader import load_scene

    if isinstance(spec, Scene):
        return spec
    use_variant(variant)
    return Scene(load_scene(spec, {k: _define_value(v) for k, v in defines.items()} or None))


def _scene_of(scene) -> Scene:
    from .scene.loader import LoadedScene

    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, LoadedScene):
        return Scene(scene)
    return load(scene)


# ----------------------------------------------------------------- render


@dataclass
class Image:
    """The layers of one render and what produced them.

    ``layers`` maps a layer name to a float32 NumPy array, row 0 at the top:
    ``beauty`` (H, W, 3) = ``ambient`` + ``diffuse`` + ``specular`` radiance
    [W/(m²·sr)] in linear Rec. 709, ``position`` / ``normal`` (H, W, 3) in
    world space, ``albedo`` (H, W, 3), ``depth`` (H, W) [scene units] and
    ``coverage`` (H, W) in [0, 1].
    """

    layers: dict[str, np.ndarray]
    attributes: dict[str, object]
    config: Any
    timings: dict[str, float] = field(default_factory=dict)
    variance: np.ndarray | None = None

    @property
    def beauty(self) -> np.ndarray:
        """(H, W, 3) linear radiance."""
        return self.layers["beauty"]

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height) [pixels]."""
        h, w = self.beauty.shape[:2]
        return w, h

    def srgb(self, exposure: float = 0.0) -> np.ndarray:
        """(H, W, 3) uint8 sRGB preview of ``beauty`` (×2^exposure, clipped)."""
        from .outputs.png import srgb_oetf

        v = srgb_oetf(np.clip(self.beauty.astype(np.float64) * 2.0**exposure, 0.0, None))
        return np.rint(np.clip(v, 0.0, 1.0) * 255.0).astype(np.uint8)

    def save(self, path: str | os.PathLike, *, exposure: float = 0.0) -> Path:
        """Write ``path``: ``.exr`` every layer with the render's typed header
        attributes (as ``localillum render``), ``.png`` an 8-bit sRGB preview.
        The file appears atomically (no partial file on failure)."""
        from .outputs.exr import write_exr
        from .outputs.png import write_png_preview

        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".exr":
            return write_exr(path, self.layers, self.attributes)
        if suffix == ".png":
            return write_png_preview(path, self.beauty, exposure)
        raise BadInputError(f"{path}: save as .exr (every layer) or .png (a preview)")

    def _repr_png_(self) -> bytes:
        from PIL import Image as PILImage

        buf = io.BytesIO()
        PILImage.fromarray(self.srgb()).save(buf, format="PNG")
        return buf.getvalue()

    def __repr__(self) -> str:
        w, h = self.resolution
        ms = self.timings.get("total_s", float("nan")) * 1e3
        return (
            f"<localillum.Image {w}x{h} {self.config.label()}, {ms:.1f} ms, "
            f"layers {list(self.layers)}>"
        )


def _config_fields() -> tuple[str, ...]:
    from .render import RenderConfig

    return tuple(f.name for f in fields(RenderConfig))


def make_config(config=None, **settings):
    """A :class:`~localillum.render.RenderConfig` from ``config`` and/or settings
    named as its fields (``resolution`` also as ``"WxH"``). Unknown names are
    bad input."""
    from .render import RenderConfig
    from .scene.source import parse_resolution

    known = _config_fields()
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise BadInputError(
            f"render: unknown setting(s) {', '.join(unknown)} (known: {', '.join(known)})"
        )
    if isinstance(settings.get("resolution"), str):
        settings["resolution"] = parse_resolution(settings["resolution"])
    return replace(config or RenderConfig(), **settings)


def render(scene, config=None, *, max_memory: int | None = None, **settings) -> Image:
    """Render ``scene`` with the local model.

    Parameters
    ----------
    scene
        A :class:`Scene` from :func:`load` (or anything :func:`load` takes).
    config
        A :class:`~localillum.render.RenderConfig` to start from (default:
        the defaults of ``localillum render``).
    **settings
        Any :class:`~localillum.render.RenderConfig` field: ``model``
        (``scene`` | ``blinn-phong`` | ``phong``), ``normalization`` (``energy``
        | ``classic``), ``shading`` (``phong`` | ``gouraud`` | ``flat``),
        ``shadows`` (bool), ``ao_samples``, ``spp``, ``seed``,
        ``vertex_normals`` (``uniform`` | ``area`` | ``angle``), ``resolution``
        ((w, h) or ``"WxH"``), ``area_samples``, ``exponent``, ``materials``,
        ``environment``, ``env_samples``, ``cutouts``, ``visibility``.
    max_memory
        Memory budget of the frame [bytes] (default: 80 % of what the
        process may use); larger frames render in tiles, bit-identically.

    Returns
    -------
    Image
    """
    from .render import render as render_layers

    s = _scene_of(scene)
    cfg = make_config(config, **settings)
    if cfg.model == "auto":  # pragma: no cover - RenderConfig rejects it today
        raise BadInputError("render: model='auto' is the command line's `--model auto`")
    out = render_layers(s.loaded, cfg, max_memory=max_memory)
    return Image(
        dict(out.layers), dict(out.attributes), out.config, dict(out.timings), out.variance
    )


# ----------------------------------------------------------------- validate


@dataclass
class Report:
    """The result of :func:`validate`: report.json's content and its EXRs.

    ``directory`` holds the EXRs the run compared (a temporary folder unless
    :func:`validate` was given ``out``); :meth:`save` writes the three reports
    (and copies the EXRs) into a folder of your choice.
    """

    data: dict
    directory: Path
    _tmp: Any = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """report.json as a dict (docs/design.md §7 schema and its extra keys)."""
        return self.data

    @property
    def scenes(self) -> list[dict]:
        return self.data["scenes"]

    @property
    def passed(self) -> bool:
        """Every implementation check passed (what ``validate`` exits 1 on)."""
        return not self.failed_checks()

    def failed_checks(self) -> list[tuple[str, str]]:
        """(scene, configuration) of every failed implementation check."""
        return [
            (s["scene"], r["label"])
            for s in self.scenes
            for r in s["results"]
            if r.get("kind") == "implementation" and not r.get("passed")
        ]

    def save(self, directory: str | os.PathLike) -> dict[str, Path]:
        """Write report.json, report.md and report.html (and the EXRs) into
        ``directory`` (created); returns the report paths by suffix."""
        from .validation.report import write_reports

        out = Path(directory)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise BadInputError(f"{directory}: cannot create folder ({e.strerror})") from None
        if out.resolve() != self.directory.resolve():
            shutil.copytree(self.directory, out, dirs_exist_ok=True)
        return write_reports(self.data, out)

    def __repr__(self) -> str:
        n = sum(len(s["results"]) for s in self.scenes)
        bad = len(self.failed_checks())
        return (
            f"<localillum.Report {len(self.scenes)} scene(s), {n} configurations, "
            f"implementation checks {'all passed' if not bad else f'{bad} FAILED'}>"
        )


def validate(
    scenes: str | os.PathLike | Scene | Sequence[str | os.PathLike | Scene],
    *,
    out: str | os.PathLike | None = None,
    defines: Mapping[str, object] | None = None,
    variant: str | None = None,
    command: str | None = None,
    breakdown: bool = True,
    **options,
) -> Report:
    """Validate scenes against Mitsuba: every local configuration of the grid,
    the reference's noise floor and Mitsuba's spp ladder (docs/design.md §8).

    Parameters
    ----------
    scenes
        One scene or several (paths, ``builtin:NAME``, or :class:`Scene` objects
        already loaded, which are not loaded again).
    out
        Folder for the EXRs compared (default: a temporary folder kept with
        the :class:`Report`; :meth:`Report.save` copies them).
    defines
        ``$key`` values for the XML scenes (``-D``).
    variant
        Mitsuba variant (:func:`use_variant`).
    command
        What report.json's ``provenance.command`` records (the CLI passes its
        command line; default: this call).
    breakdown
        Add the per-light error breakdown (``per_light``) of the most accurate
        configuration of each scene with several emitters.
    **options
        Passed to :func:`localillum.validation.runner.validate_scene`:
        ``quick`` (False), ``reference_spp``, ``runs``, ``seed`` (0),
        ``use_cache`` (True), ``max_side``, ``log``.

    Returns
    -------
    Report
    """
    from .validation.report import provenance, scene_provenance
    from .validation.runner import validate_scene

    specs = [scenes] if isinstance(scenes, (str, os.PathLike, Scene)) else list(scenes)
    if not specs:
        raise BadInputError("validate: name at least one scene")
    chosen = use_variant(variant)
    defs = {k: _define_value(v) for k, v in (defines or {}).items()}
    # every scene is loaded once, up front: bad scenes fail before anything is written
    loaded = [
        s.loaded if isinstance(s, Scene) else load(s, **(defs if _is_xml(s) else {})).loaded
        for s in specs
    ]
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="localillum-validate-")
        directory = Path(tmp.name)
    else:
        directory = Path(out)
        if directory.exists() and not directory.is_dir():
            raise BadInputError(f"{out}: exists and is not a folder")
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise BadInputError(f"{out}: cannot create output folder ({e.strerror})") from None
    seed = int(options.get("seed", 0))
    entries = []
    for scene in loaded:
        entry = validate_scene(scene, directory, **options)
        entry.update(scene_provenance(scene, seed))
        if breakdown:
            entry["per_light"] = light_breakdown(
                scene, entry, seed=seed, use_cache=options.get("use_cache", True)
            )
        entries.append(entry)
    if command is None:
        shown = [repr([s.label if isinstance(s, Scene) else str(s) for s in specs])]
        shown += [f"{k}={v!r}" for k, v in options.items() if k != "log"]
        command = f"localillum.validate({', '.join(shown)})"
    import mitsuba as mi

    from . import __version__

    data = {
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "variant": chosen,
        "quick": bool(options.get("quick", False)),
        "provenance": provenance(command, chosen),
        "scenes": entries,
    }
    return Report(data, directory, tmp)


def _is_xml(spec) -> bool:
    return not str(spec).startswith("builtin:")


def _single_emitter(loaded, index: int):
    """A copy of ``loaded`` whose local lights are emitter ``index``'s alone,
    sampled exactly as in the full scene (area emitter ``j`` uses ``seed + j``)."""
    emitter = loaded.emitters[index]
    one = replace(loaded, emitters=[emitter], caches={})
    one.lights = lambda area_samples=16, seed=0: emitter.lights(area_samples, seed + index)
    return one


#: the per-light local renders must add up to the full render (light
#: transport is linear) within float32 rounding of a sum of a few terms
BREAKDOWN_SUM_RTOL = 1e-4


def light_breakdown(
    scene, entry: dict, *, seed: int = 0, use_cache: bool = True, config: dict | None = None
) -> dict | None:
    """Each light's share of the error of one configuration (report.json
    ``per_light``).

    The reference is rendered one emitter at a time (docs/design.md §8), so for
    each emitter j there is a reference image R_j (Mitsuba ``direct`` with
    emitter j alone, the same seeds as the reference, so Σ_j R_j is the
    reference) and a local image L_j (the configuration with light j alone).
    Per light: ``radiance_share`` = Σ Y(R_j) / Σ Y(R) (Y the Rec. 709
    luminance), ``bias`` = Σ Y(L_j) / Σ Y(R_j) − 1 (the local model's over-
    (+) or under-estimate of that light), ``rmse`` of L_j against R_j, and
    ``error_share`` = SSE_j / Σ_k SSE_k with SSE_j = Σ (L_j − R_j)². A light
    with a large ``error_share`` is where the model's error comes from.

    ``config``: the report ``config`` to break down (default: the most
    accurate result by mean ΔE2000). Returns None for a scene with no results.
    """
    from .render import RenderConfig
    from .render import render as render_layers
    from .validation.metrics import LUMINANCE_WEIGHTS, rmse

    loaded = _scene_of(scene).loaded
    results = entry.get("results") or []
    if config is None:
        if not results:
            return None
        best = min(results, key=lambda r: r["metrics"]["delta_e2000_mean"])
        config, label = best["config"], best.get("label", "")
    else:
        label = ""
    known = set(_config_fields())
    res = tuple(entry["resolution"])
    cfg = RenderConfig(**{k: v for k, v in config.items() if k in known}, resolution=res, seed=seed)
    spp = int(entry["reference"]["spp"])
    refs = _per_emitter_reference(loaded, spp, seed, res, use_cache)
    full = render_layers(loaded, cfg).beauty.astype(np.float64)
    Y = np.asarray(LUMINANCE_WEIGHTS, np.float64)
    lights, total = [], np.zeros_like(full)
    for j, key in enumerate(loaded.emitter_keys):
        local = render_layers(_single_emitter(loaded, j), cfg).beauty.astype(np.float64)
        total += local
        ref = refs[j].astype(np.float64)
        lights.append(
            {
                "emitter": key,
                "kind": loaded.emitters[j].kind,
                "reference_luminance": float((ref @ Y).sum()),
                "local_luminance": float((local @ Y).sum()),
                "sse": float(((local - ref) ** 2).sum()),
                "rmse": rmse(local, ref),
            }
        )
    ref_lum = sum(x["reference_luminance"] for x in lights)
    sse = sum(x["sse"] for x in lights)
    for x in lights:
        x["radiance_share"] = x["reference_luminance"] / ref_lum if ref_lum > 0 else 0.0
        x["error_share"] = x["sse"] / sse if sse > 0 else 0.0
        x["bias"] = (
            x["local_luminance"] / x["reference_luminance"] - 1.0
            if x["reference_luminance"] > 0
            else 0.0
        )
    residual = float(np.abs(total - full).max() / max(np.abs(full).max(), 1e-30))
    return {
        "label": label or cfg.label(),
        "config": dict(config),
        "reference_spp": spp,
        "sum_residual": residual,
        "additive": residual <= BREAKDOWN_SUM_RTOL,
        "lights": lights,
    }


def _per_emitter_reference(loaded, spp: int, seed: int, res, use_cache: bool) -> list[np.ndarray]:
    """R_j of every emitter: the reference's own per-emitter images (same seeds),
    kept by :func:`~localillum.validation.references.get_reference` in this
    process and in the cache; rendered only when neither has them."""
    from .validation.direct import render_direct_centres
    from .validation.references import (
        PER_EMITTER_CACHE,
        get_reference,
        read_per_emitter,
        write_per_emitter,
    )

    n = len(loaded.emitter_keys)
    if n == 1:  # the reference itself (cached by validate)
        return [get_reference(loaded, spp, seed, resolution=res, use_cache=use_cache).image]
    memo = loaded.caches.get(PER_EMITTER_CACHE, {}).get((spp, seed, tuple(res)))
    if memo is not None:
        return memo
    cached = read_per_emitter(loaded, spp, seed, res) if use_cache else None
    if cached is not None:
        return cached
    d = render_direct_centres(loaded, spp, seed, resolution=res, per_emitter=True)
    images = [d.per_emitter[k] for k in loaded.emitter_keys]
    if use_cache:
        write_per_emitter(loaded, spp, seed, res, images)
    return images


# ----------------------------------------------------------------- li.render


class _RenderPackage(types.ModuleType):
    """``localillum.render`` is the render stage's package *and*, called, the
    API's :func:`render`: ``import localillum as li; li.render(scene, …)``
    works whether or not the package was imported first (Python sets a
    package attribute to its submodule on import, which would shadow a
    function of the same name)."""

    def __call__(self, scene, config=None, **settings) -> Image:
        return render(scene, config, **settings)


def _make_render_callable() -> None:
    import importlib

    module = importlib.import_module(".render", __package__)
    if not isinstance(module, _RenderPackage):
        module.__class__ = _RenderPackage


_make_render_callable()


# ----------------------------------------------------------------- diff


@dataclass
class DiffResult:
    """:func:`diff`'s metrics, error maps and tolerance verdicts."""

    metrics: dict[str, float]
    maps: dict[str, np.ndarray]
    #: metric → (value, tolerance, passed) for every tolerance given
    checks: dict[str, tuple[float, float, bool]]
    layer: str
    resolution: tuple[int, int]

    @property
    def passed(self) -> bool:
        return all(ok for _, _, ok in self.checks.values())


#: the metrics `diff` computes on colour layers; others get the pixel metrics only
DIFF_COLOUR_METRICS = ("delta_e2000_mean", "delta_e2000_p95", "flip_mean")
DIFF_PIXEL_METRICS = ("rmse", "relmse", "smape")


def diff(
    a: str | os.PathLike | Image | np.ndarray,
    b: str | os.PathLike | Image | np.ndarray,
    *,
    layer: str = "beauty",
    tolerances: Mapping[str, float] | None = None,
    log: Callable[[str], None] | None = None,
) -> DiffResult:
    """Compare image ``a`` with reference ``b`` (EXR paths, :class:`Image` or arrays).

    RMSE, relMSE, SMAPE always; ΔE2000 mean / p95 and ꟻLIP mean for colour
    layers (beauty, ambient, diffuse, specular, albedo and other R,G,B layers);
    the z-test pass fraction when ``b`` has a ``variance`` layer (the
    variance of its per-pixel mean, as references store it; ``a``'s own
    ``variance`` is added when present). ``tolerances`` maps a metric to its
    bound: an upper bound, except for ``ztest_pass_fraction`` (a lower bound).

    Raises
    ------
    BadInputError
        A file is missing or not an EXR, the layer is absent, the images
        differ in size, a tolerance names an unknown metric, or a value is
        not finite.
    """
    from .validation.metrics import (
        LOWER_IS_BETTER,
        delta_e2000_map,
        flip_map,
        relmse,
        rmse,
        smape,
        ztest_map,
    )

    la, name_a = _diff_layers(a, "A")
    lb, name_b = _diff_layers(b, "B")
    for layers, name in ((la, name_a), (lb, name_b)):
        if layer not in layers:
            raise BadInputError(f"{name}: no layer {layer!r} (layers: {', '.join(sorted(layers))})")
    x, y = la[layer].astype(np.float64), lb[layer].astype(np.float64)
    if x.shape[:2] != y.shape[:2]:
        raise BadInputError(
            f"{name_a} is {x.shape[1]}x{x.shape[0]} but {name_b} is {y.shape[1]}x{y.shape[0]}"
        )
    if x.shape != y.shape:
        raise BadInputError(
            f"{name_a} layer {layer!r} has {_nch(x)} channels but {name_b}'s has {_nch(y)}"
        )
    for arr, name in ((x, name_a), (y, name_b)):
        if not np.isfinite(arr).all():
            raise BadInputError(f"{name}: layer {layer!r} has NaN or infinite values")
    colour = x.ndim == 3 and _is_colour_layer(layer)
    x3 = x if x.ndim == 3 else np.repeat(x[..., None], 3, axis=-1)
    y3 = y if y.ndim == 3 else np.repeat(y[..., None], 3, axis=-1)
    if x3.shape[-1] != 3:
        raise BadInputError(f"{name_a}: layer {layer!r} must have 1 or 3 channels")
    metrics = {"rmse": rmse(x3, y3), "relmse": relmse(x3, y3), "smape": smape(x3, y3)}
    maps: dict[str, np.ndarray] = {"abs_diff": np.abs(x - y).astype(np.float32)}
    if colour:
        de = delta_e2000_map(x3, y3)
        fl = flip_map(x3, y3)
        metrics["delta_e2000_mean"] = float(de.mean())
        metrics["delta_e2000_p95"] = float(np.percentile(de, 95.0))
        metrics["flip_mean"] = float(fl.mean())
        maps["delta_e"], maps["flip"] = de.astype(np.float32), fl.astype(np.float32)
    var = lb.get("variance")
    if var is not None and var.shape == x3.shape and layer == "beauty":
        var = var.astype(np.float64) + la.get("variance", np.zeros_like(var)).astype(np.float64)
        passed = ztest_map(x3, y3, var, 1, variance_of_mean=True)
        metrics["ztest_pass_fraction"] = float(passed.mean())
        maps["ztest_pass"] = passed.astype(np.float32)
    checks = {}
    for metric, bound in (tolerances or {}).items():
        if metric not in LOWER_IS_BETTER:
            raise BadInputError(
                f"--tolerance {metric}: unknown metric (known: {', '.join(LOWER_IS_BETTER)})"
            )
        if metric not in metrics:
            raise BadInputError(
                f"--tolerance {metric}: not computed for layer {layer!r}"
                + (" (B has no variance layer)" if metric == "ztest_pass_fraction" else "")
            )
        v = metrics[metric]
        ok = v <= bound if LOWER_IS_BETTER[metric] else v >= bound
        checks[metric] = (v, float(bound), bool(ok))
    return DiffResult(metrics, maps, checks, layer, (x.shape[1], x.shape[0]))


def _nch(a: np.ndarray) -> int:
    return 1 if a.ndim == 2 else a.shape[-1]


def _is_colour_layer(layer: str) -> bool:
    from .outputs.exr import LAYER_CHANNELS

    return LAYER_CHANNELS.get(layer, ("R", "G", "B")) == ("R", "G", "B")


def _diff_layers(x, role: str) -> tuple[dict[str, np.ndarray], str]:
    from .outputs.exr import read_exr

    if isinstance(x, Image):
        return dict(x.layers), f"{role} (image)"
    if isinstance(x, np.ndarray):
        return {"beauty": x}, f"{role} (array)"
    path = Path(x)
    if path.suffix.lower() != ".exr":
        raise BadInputError(f"{x}: not an OpenEXR file (.exr)")
    layers, _ = read_exr(path)
    return layers, str(x)
