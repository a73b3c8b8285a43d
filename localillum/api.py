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

import contextlib
import io
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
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

    from .variant import SUPPORTED_VARIANTS, set_variant

    current = mi.variant()
    if variant is None and current is not None:
        if current in SUPPORTED_VARIANTS:
            variant = current
        else:  # the user's own mi.set_variant('scalar_rgb'): switch, and say so
            import warnings

            chosen = set_variant(None)
            warnings.warn(
                f"localillum renders in {', '.join(SUPPORTED_VARIANTS)}, not the Mitsuba "
                f"variant {current!r} that was set: switched to {chosen!r} (objects made in "
                f"{current!r} do not mix with it; call li.use_variant({chosen!r}) or "
                f"mi.set_variant({chosen!r}) first to avoid the switch)",
                stacklevel=3,
            )
            return chosen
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

    @classmethod
    def of(cls, output) -> Image:
        """The :class:`Image` of a :class:`~localillum.renderer.RenderOutput`."""
        return cls(
            dict(output.layers),
            dict(output.attributes),
            output.config,
            dict(output.timings),
            output.variance,
        )

    def _repr_png_(self) -> bytes:
        from PIL import Image as PILImage

        buf = io.BytesIO()
        PILImage.fromarray(self.srgb()).save(buf, format="PNG")
        return buf.getvalue()

    def _repr_html_(self) -> str:
        import base64

        w, h = self.resolution
        uri = base64.b64encode(self._repr_png_()).decode()
        return (
            f"<figure style='margin:0'><img src='data:image/png;base64,{uri}' width={w} "
            f"height={h} style='image-rendering:pixelated' alt='beauty'><figcaption>"
            f"<code>{_html_escape(repr(self))}</code></figcaption></figure>"
        )

    def __repr__(self) -> str:
        w, h = self.resolution
        ms = self.timings.get("total_s", float("nan")) * 1e3
        return (
            f"<localillum.Image {w}x{h} {self.config.label()}, {ms:.1f} ms, "
            f"layers {list(self.layers)}>"
        )


def make_config(config=None, *, function: str = "render()", **settings):
    """A :class:`~localillum.renderer.RenderConfig` from ``config`` and/or
    settings named as its fields (:data:`localillum.settings.RENDER_SETTINGS`;
    ``resolution`` also as ``"WxH"``). An unknown name is bad input naming
    ``function`` and listing the valid keywords."""
    from .renderer import RenderConfig
    from .settings import RENDER_SETTINGS, unknown_keyword

    unknown = [k for k in settings if k not in RENDER_SETTINGS]
    if unknown:
        raise unknown_keyword(function, unknown, [*RENDER_SETTINGS, "config", "max_memory"])
    return replace(config or RenderConfig(), **settings)


def render(
    scene: Scene | str | os.PathLike | dict,
    config=None,
    *,
    max_memory: int | None = None,
    **settings,
) -> Image:
    """Render ``scene`` with the local model.

    Parameters
    ----------
    scene
        A :class:`Scene` from :func:`load` (or anything :func:`load` takes).
    config
        A :class:`~localillum.renderer.RenderConfig` to start from (default:
        the defaults of ``localillum render``).
    max_memory
        Memory budget of the frame [bytes] (default: 80 % of what the
        process may use); larger frames render in tiles, bit-identically.
    **settings
        Any render setting (:data:`localillum.settings.RENDER_SETTINGS`, the
        flags of ``localillum render``): ``model`` (``scene`` | ``blinn-phong``
        | ``phong``), ``normalization`` (``energy`` | ``classic``),
        ``shading`` (``phong`` | ``gouraud`` | ``flat``), ``shadows`` (bool),
        ``ao_samples``, ``spp``, ``seed`` (int), ``vertex_normals``
        (``uniform`` | ``area`` | ``angle``), ``resolution`` ((w, h) or
        ``"WxH"``), ``area_samples``, ``exponent`` (float), ``materials``,
        ``environment``, ``env_samples``, ``env_ao_samples``, ``cutouts``,
        ``visibility``, ``layers`` (``"beauty,normal"``, a tuple or ``"all"``;
        default beauty and coverage).
        Integer settings take integers only (2.5, ``"4"`` and ``True`` are
        bad input).

    Returns
    -------
    Image

    Raises
    ------
    BadInputError
        A setting's name, type or value is bad, or the scene is.
    """
    from .renderer import render as render_layers
    from .scene.loader import follow_edits

    s = _scene_of(scene)
    cfg = make_config(config, **settings)
    s.loaded = follow_edits(s.loaded)  # mi.traverse edits of s.mi_scene: read again
    return Image.of(render_layers(s.loaded, cfg, max_memory=max_memory))


def light_breakdown(scene, entry: dict, **options) -> dict | None:
    """Each light's share of a configuration's error: report.json's
    ``per_light`` (:func:`localillum.validation.per_light.light_breakdown`,
    ``entry`` a report scene entry; ``options``: ``seed``, ``use_cache``,
    ``config``)."""
    from .validation.per_light import light_breakdown as breakdown

    return breakdown(_scene_of(scene), entry, **options)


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
            _check_save_folder(self.directory, out)
            shutil.copytree(
                self.directory, out, dirs_exist_ok=True, ignore=shutil.ignore_patterns(INCOMPLETE)
            )
            _claim(out, "validate")
        paths = write_reports(self.data, out)
        with contextlib.suppress(FileNotFoundError):
            (out / INCOMPLETE).unlink()
        return paths

    def _repr_html_(self) -> str:
        """A notebook cell: per scene the recommendations and the configurations."""
        from .validation.report.page import recommendations_html

        parts = [f"<p><code>{_html_escape(repr(self))}</code></p>"]
        for s in self.scenes:
            rows = "".join(
                f"<tr><td>{i}</td><td><code>{_html_escape(r['label'])}</code></td>"
                f"<td>{_html_escape(r['kind'])}</td><td>{r['time_s'] * 1e3:.3g}</td>"
                f"<td>{r['metrics']['delta_e2000_mean']:.3g}</td>"
                f"<td>{r['metrics']['flip_mean']:.3g}</td><td>{'★' if r.get('pareto') else ''}"
                "</td></tr>"
                for i, r in enumerate(s["results"], 1)
            )
            parts.append(
                f"<h4>{_html_escape(s['scene'])}</h4>"
                + recommendations_html(s, False)
                + "<table><tr><th>#</th><th>configuration</th><th>kind</th><th>time [ms]</th>"
                "<th>ΔE2000 mean</th><th>ꟻLIP mean</th><th>Pareto</th></tr>" + rows + "</table>"
            )
        return "".join(parts)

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
    log: Callable[[str], None] | None = None,
    recommend: Sequence[Mapping[str, float] | str] | None = None,
    **settings,
) -> Report:
    """Validate scenes against Mitsuba: every local configuration of the grid,
    the reference's noise floor, Mitsuba's spp ladder and the per-light
    breakdown (docs/design.md §8).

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
    log
        Called with one line per stage (the CLI prints them).
    recommend
        Tolerances the report recommends a configuration for, each a dict
        ``{metric: bound}`` (all bounds hold) or its text
        ``"delta_e2000_mean=0.5,flip_mean=0.05"``; None: ΔE2000 mean ≤ 1,
        2 and 5 (report.json ``recommendations``).
    **settings
        The validate settings (:data:`localillum.settings.VALIDATE_SETTINGS`,
        the flags of ``localillum validate``): ``quick`` (False),
        ``reference_spp`` (None: 1 for delta lights only, else 1024; 128
        quick), ``runs`` (None: 5, 3 quick), ``seed`` (0), ``resolution``
        ((w, h) or ``"WxH"``: the frame the timings are taken at, framed as
        :func:`render` frames it; None: the film), ``max_side`` (None: that
        frame; 160 quick), ``cache`` (True: use cached references),
        ``per_light`` (True: the per-light breakdown of the most accurate
        configuration).

    Returns
    -------
    Report

    Raises
    ------
    BadInputError
        A scene or a setting is bad (an unknown keyword lists the valid ones).
    """
    from .settings import PYTHON, VALIDATE_SETTINGS, checked, unknown_keyword
    from .validation.report.build import build_report

    unknown = [k for k in settings if k not in VALIDATE_SETTINGS]
    if unknown:
        known = [*VALIDATE_SETTINGS, "out", "defines", "variant", "command", "log", "recommend"]
        raise unknown_keyword("validate()", unknown, known)
    tolerances = _recommend_tolerances(recommend)
    settings = checked(settings, VALIDATE_SETTINGS, PYTHON)
    specs = [scenes] if isinstance(scenes, (str, os.PathLike, Scene)) else list(scenes)
    if not specs:
        raise BadInputError("validate(): name at least one scene")
    chosen = use_variant(variant)
    defs = {k: _define_value(v) for k, v in (defines or {}).items()}
    # every scene is loaded once, up front: bad scenes fail before anything is written
    loaded = [
        s.loaded if isinstance(s, Scene) else load(s, **(defs if _is_xml(s) else {})).loaded
        for s in specs
    ]
    from .scene.loader import refuse_edited

    for one in loaded:
        refuse_edited(one, "validate()")
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="localillum-validate-")
        directory = Path(tmp.name)
    else:
        directory = Path(out)
        if directory.exists() and not directory.is_dir():
            raise BadInputError(f"{out}: exists and is not a folder")
        _check_validate_folder(directory, loaded)
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise BadInputError(f"{out}: cannot create output folder ({e.strerror})") from None
        _start_validate_folder(directory)
    if command is None:
        shown = [repr([s.label if isinstance(s, Scene) else str(s) for s in specs])]
        shown += [f"{k}={v!r}" for k, v in settings.items()]
        command = f"localillum.validate({', '.join(shown)})"
    data = build_report(
        loaded,
        directory,
        settings,
        command=command,
        variant=chosen,
        log=log,
        recommend_for=tolerances,
    )
    return Report(data, directory, tmp)


def _check_save_folder(source: Path, out: Path) -> None:
    """Bad input when copying ``source`` into ``out`` would replace a file
    localillum did not make (``out`` without the ownership marker)."""
    from .outputs.safety import is_owned

    if is_owned(out):
        return
    names = [*_REPORT_NAMES]
    names += [
        os.path.relpath(os.path.join(r, f), source) for r, _, fs in os.walk(source) for f in fs
    ]
    for name in names:
        if os.path.lexists(out / name) and name != INCOMPLETE:
            raise BadInputError(
                f"{out / name}: exists and was not written by localillum (the folder has no "
                ".localillum-owned); it is left as it is: save into another folder"
            )


#: the reports :meth:`Report.save` writes
_REPORT_NAMES = ("report.json", "report.md", "report.html")
#: the sign, in a validate output folder, that the run has not (yet) written
#: its reports: removed by :meth:`Report.save`; left by an interrupted run
INCOMPLETE = "INCOMPLETE"


def _check_validate_folder(directory: Path, loaded: Sequence) -> None:
    """Bad input, before any work, when writing the validate outputs into
    ``directory`` would replace a file localillum did not make or an input:
    the reports in a folder without the ownership marker, a scene's EXR
    folder that exists without it, or a scene file inside one."""
    from .outputs.safety import check_claimable, check_not_inside, is_owned
    from .validation.runner import _safe_name

    if not directory.is_dir():
        return
    if not is_owned(directory):
        for name in (*_REPORT_NAMES, INCOMPLETE):
            if os.path.lexists(directory / name):
                raise BadInputError(
                    f"{directory / name}: exists and was not written by localillum (the folder "
                    "has no .localillum-owned); it is left as it is: choose another output"
                )
    deps = [d for ls in loaded for d in ls.dependencies]
    for ls in loaded:
        scene_dir = directory / _safe_name(ls.label)
        check_claimable(scene_dir, "the scene's output folder")
        check_not_inside(scene_dir, deps, "the scene's output folder")


def _claim(folder: Path, owner: str) -> None:
    from .outputs.safety import claim

    claim(folder, owner)


def _start_validate_folder(directory: Path) -> None:
    """Claim ``directory``, drop an earlier run's reports (ours) and leave
    :data:`INCOMPLETE` until :meth:`Report.save` writes the new ones."""
    from .outputs.exr import atomic_write

    _claim(directory, "validate")
    for name in _REPORT_NAMES:
        with contextlib.suppress(FileNotFoundError):
            (directory / name).unlink()
    atomic_write(
        directory / INCOMPLETE,
        "localillum validate has not finished writing this folder: its EXRs may be from "
        "an interrupted run and there is no report\n",
    )


def _recommend_tolerances(recommend) -> list[dict[str, float]] | None:
    from .validation.report.recommend import parse_recommend

    if recommend is None:
        return None
    if isinstance(recommend, (str, Mapping)):
        recommend = [recommend]
    texts = [
        r if isinstance(r, str) else ",".join(f"{k}={v}" for k, v in dict(r).items())
        for r in recommend
    ]
    return parse_recommend(texts) or None


def _html_escape(text: str) -> str:
    import html

    return html.escape(str(text))


def _is_xml(spec) -> bool:
    return not str(spec).startswith("builtin:")


# ----------------------------------------------------------------- diff


@dataclass
class DiffResult:
    """:func:`diff`'s metrics, error maps, statistics and tolerance verdicts."""

    metrics: dict[str, float]
    maps: dict[str, np.ndarray]
    #: metric → (value, tolerance, passed) for every tolerance given
    checks: dict[str, tuple[float, float, bool]]
    layer: str
    resolution: tuple[int, int]
    #: ``mean_a``, ``mean_b`` (over every pixel and channel compared) and
    #: ``mean_ratio`` = mean_a / mean_b (None when B's mean is 0): the bias
    stats: dict[str, float | None] = field(default_factory=dict)
    #: ꟻLIP's pooled statistics as NVIDIA's ꟻLIP tool prints them (mean,
    #: weighted median and quartiles, min, max, plain median and quartiles)
    #: and its 100-bin histogram over [0, 1]; empty for non-colour layers
    flip: dict[str, Any] = field(default_factory=dict)
    #: (x, y, width, height) compared, or None for the whole image
    crop: tuple[int, int, int, int] | None = None
    #: exposure [stops] of ΔE2000's white (0: the reference's p99 luminance)
    exposure: float = 0.0

    @property
    def passed(self) -> bool:
        return all(ok for _, _, ok in self.checks.values())

    def to_dict(self) -> dict[str, Any]:
        """What ``localillum diff --json`` writes (no arrays)."""
        return {
            "layer": self.layer,
            "resolution": list(self.resolution),
            "crop": list(self.crop) if self.crop else None,
            "exposure": self.exposure,
            "metrics": dict(self.metrics),
            "stats": dict(self.stats),
            "flip": dict(self.flip),
            "tolerances": {
                m: {"value": v, "bound": b, "passed": ok} for m, (v, b, ok) in self.checks.items()
            },
            "passed": self.passed,
            "maps": sorted(self.maps),
        }

    def __repr__(self) -> str:
        w, h = self.resolution
        shown = ", ".join(
            f"{k}={self.metrics[k]:.4g}"
            for k in ("delta_e2000_mean", "flip_mean", "rmse")
            if k in self.metrics
        )
        verdict = "" if not self.checks else (" passed" if self.passed else " FAILED")
        return f"<localillum.DiffResult {self.layer!r} {w}x{h}: {shown}{verdict}>"


#: the error maps ``diff -o`` can put in the EXR's top-level R, G, B
DIFF_MAPS = ("flip", "delta_e", "abs_diff")


def diff(
    a: str | os.PathLike | Image | np.ndarray,
    b: str | os.PathLike | Image | np.ndarray,
    *,
    layer: str = "beauty",
    tolerances: Mapping[str, float] | None = None,
    crop: Sequence[int] | None = None,
    exposure: float = 0.0,
    log: Callable[[str], None] | None = None,
) -> DiffResult:
    """Compare image ``a`` with reference ``b``: OpenEXR, PNG, Radiance HDR
    (``.hdr``/``.rgbe``) or PFM paths, :class:`Image` objects or arrays.

    RMSE, relMSE, SMAPE always; ΔE2000 mean / p95 / p99 / worst 2×2 and ꟻLIP
    mean / p99 for colour layers (beauty, ambient, diffuse, specular, albedo
    and other R,G,B layers); the z-test pass fraction when ``b`` has a
    ``variance`` layer (the variance of its per-pixel mean, as references
    store it; ``a``'s own ``variance`` is added when present). ``tolerances``
    maps a metric (:data:`localillum.validation.metrics.ALL_METRICS`) to its
    bound: an upper bound, except for ``ztest_pass_fraction`` (a lower bound).

    Non-EXR files are read with Mitsuba's ``Bitmap`` as linear RGB: 8- and
    16-bit sRGB PNGs are decoded with the sRGB EOTF, alpha is dropped, grey
    images are repeated to R, G, B; they have the ``beauty`` layer only.

    ``crop`` = (x, y, width, height) [pixels] compares that rectangle only
    (row 0 at the top). ``exposure`` [stops] views the pair 2^exposure times
    brighter for ΔE2000: its white (L* = 100) is the reference's p99
    luminance ÷ 2^exposure. ꟻLIP (HDR) chooses its own exposure range and
    the pixel metrics do not depend on it.

    Raises
    ------
    BadInputError
        A file is missing or unreadable, the layer is absent, the images
        differ in size, the crop leaves the image, a tolerance names an
        unknown metric, or a value is not finite.
    """
    from .validation.metrics import (
        ALL_METRICS,
        BIAS_METRIC,
        LOWER_IS_BETTER,
        delta_e2000_map,
        exposure_scale,
        flip_map,
        relmse,
        rmse,
        smape,
        tail_metrics,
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
    window = _crop_window(crop, x.shape[1], x.shape[0])
    if window is not None:
        cx, cy, cw, ch = window
        x, y = x[cy : cy + ch, cx : cx + cw], y[cy : cy + ch, cx : cx + cw]
        la = {k: v[cy : cy + ch, cx : cx + cw] for k, v in la.items() if v.ndim >= 2}
        lb = {k: v[cy : cy + ch, cx : cx + cw] for k, v in lb.items() if v.ndim >= 2}
    exposure = float(exposure)
    if not math.isfinite(exposure) or abs(exposure) > 64:
        raise BadInputError(f"exposure {exposure!r}: must be a finite number of stops in [-64, 64]")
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
    flip_stats: dict[str, Any] = {}
    if colour:
        white = exposure_scale(x3, y3) / 2.0**exposure if exposure else None
        de = delta_e2000_map(x3, y3, white=white)
        fl = flip_map(x3, y3)
        metrics["delta_e2000_mean"] = float(de.mean())
        metrics["delta_e2000_p95"] = float(np.percentile(de, 95.0))
        metrics["flip_mean"] = float(fl.mean())
        maps["delta_e"], maps["flip"] = de.astype(np.float32), fl.astype(np.float32)
        flip_stats = flip_statistics(fl)
    var = lb.get("variance")
    if var is not None and var.shape == x3.shape and layer == "beauty":
        var = var.astype(np.float64) + la.get("variance", np.zeros_like(var)).astype(np.float64)
        passed = ztest_map(x3, y3, var, 1, variance_of_mean=True)
        metrics["ztest_pass_fraction"] = float(passed.mean())
        maps["ztest_pass"] = passed.astype(np.float32)
    if colour:  # the tails: significant pixels by the z-test where it ran, else any difference
        tail_maps = {"delta_e": de, "flip": fl}
        if "ztest_pass" in maps:
            tail_maps["ztest_pass"] = maps["ztest_pass"] > 0.5
        metrics.update(tail_metrics(tail_maps))
    mean_a, mean_b = float(x.mean()), float(y.mean())
    stats = {
        "mean_a": mean_a,
        "mean_b": mean_b,
        "mean_ratio": mean_a / mean_b if mean_b != 0 else None,
    }
    metrics[BIAS_METRIC] = stats["mean_ratio"]
    checks = {}
    for metric, bound in (tolerances or {}).items():
        if metric not in ALL_METRICS:
            raise BadInputError(
                f"--tolerance {metric}: unknown metric (known: {', '.join(ALL_METRICS)})"
            )
        if metric not in metrics:
            raise BadInputError(
                f"--tolerance {metric}: not computed for layer {layer!r}"
                + (" (B has no variance layer)" if metric == "ztest_pass_fraction" else "")
            )
        v = metrics[metric]
        if metric == BIAS_METRIC:  # the bias: its distance to 1
            ok = v is not None and abs(v - 1.0) <= bound
        else:
            ok = v <= bound if LOWER_IS_BETTER[metric] else v >= bound
        checks[metric] = (v, float(bound), bool(ok))
    return DiffResult(
        metrics,
        maps,
        checks,
        layer,
        (x.shape[1], x.shape[0]),
        stats=stats,
        flip=flip_stats,
        crop=window,
        exposure=exposure,
    )


def flip_statistics(values: np.ndarray, bins: int = 100) -> dict[str, Any]:
    """ꟻLIP's pooled statistics of an error map, as NVIDIA's ꟻLIP tool reports them.

    ``weighted_median``, ``weighted_q1``, ``weighted_q3``: percentiles of the
    error weighted by the error itself (the value below which the given share
    of the *total* error lies: the ꟻLIP tool's "weighted median" and
    "weighted quartiles"); ``median``, ``q1``, ``q3``: plain percentiles of the
    pixels; ``histogram``: ``bins`` equal bins over [0, 1] (``edges``,
    ``counts``).
    """
    v = np.sort(np.asarray(values, np.float64).ravel())
    total = float(v.sum())
    out: dict[str, Any] = {
        "mean": float(v.mean()),
        "min": float(v[0]),
        "max": float(v[-1]),
        "median": float(np.percentile(v, 50.0)),
        "q1": float(np.percentile(v, 25.0)),
        "q3": float(np.percentile(v, 75.0)),
    }
    cum = np.cumsum(v) / total if total > 0 else None
    for key, p in (("weighted_q1", 0.25), ("weighted_median", 0.5), ("weighted_q3", 0.75)):
        out[key] = 0.0 if cum is None else float(v[min(np.searchsorted(cum, p), v.size - 1)])
    counts, edges = np.histogram(np.clip(v, 0.0, 1.0), bins=bins, range=(0.0, 1.0))
    out["histogram"] = {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}
    return out


def _crop_window(crop, width: int, height: int) -> tuple[int, int, int, int] | None:
    if crop is None:
        return None
    try:
        cx, cy, cw, ch = (int(v) for v in crop)
    except (TypeError, ValueError):
        raise BadInputError(f"crop {crop!r}: expected X,Y,WIDTH,HEIGHT in pixels") from None
    if cx < 0 or cy < 0 or cw < 1 or ch < 1 or cx + cw > width or cy + ch > height:
        raise BadInputError(
            f"crop {cx},{cy},{cw},{ch}: must lie inside the {width}x{height} image "
            "(X,Y >= 0, WIDTH,HEIGHT >= 1)"
        )
    return cx, cy, cw, ch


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
    suffix = path.suffix.lower()
    if suffix == ".exr":
        layers, _ = read_exr(path)
        return layers, str(x)
    if suffix not in DIFF_IMAGE_SUFFIXES:
        raise BadInputError(
            f"{x}: not an image localillum reads (OpenEXR, PNG, Radiance HDR, PFM, JPEG: "
            f"{', '.join(('.exr', *DIFF_IMAGE_SUFFIXES))})"
        )
    return {"beauty": read_linear_rgb(path)}, str(x)


#: suffixes :func:`read_linear_rgb` reads (besides .exr)
DIFF_IMAGE_SUFFIXES = (".png", ".hdr", ".rgbe", ".pfm", ".jpg", ".jpeg")


def read_linear_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) float32 linear RGB of a PNG, Radiance HDR, PFM or JPEG file
    (Mitsuba's ``Bitmap``: sRGB-encoded 8/16-bit data decoded with the sRGB
    EOTF, alpha dropped, grey repeated to R, G, B)."""
    import mitsuba as mi

    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"{path}: no such file")
    try:
        bmp = mi.Bitmap(str(path))
        rgb = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
    except Exception as e:  # Mitsuba raises RuntimeError with its own text
        first = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise BadInputError(f"{path}: cannot read the image ({first})") from None
    return np.array(rgb, dtype=np.float32).reshape(bmp.height(), bmp.width(), 3)
