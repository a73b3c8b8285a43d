"""Every render and validate setting, once: type, default, bounds, unit,
where it applies, CLI flag and help (docs/design.md §7).

The CLI parser (:func:`add_arguments`), batch manifests
(:mod:`localillum.batch.manifest`) and the Python API
(:class:`localillum.renderer.RenderConfig`, :func:`localillum.api.validate`)
are generated from :data:`RENDER_SETTINGS` and :data:`VALIDATE_SETTINGS`, so a
default or a bound exists in one place. Values are checked with exact types:
an integer setting given ``2.5``, ``"4"`` or ``True`` is bad input from Python
as from a manifest (the shell gives text, which is parsed as the type says).

Errors are worded for the caller (:class:`Caller`): ``spp=0`` from Python,
``--spp 0`` from the shell, ``spp = 0`` at a manifest's line.

A setting that cannot apply in the chosen mode is refused, not ignored
(:func:`check_applicable`): ``visibility`` with Phong shading, ``tolerance``
/ ``explain`` / ``best_effort`` without ``model = "auto"``. A setting that
does nothing on *this scene* (``area_samples`` without area lights,
``env_samples`` without an environment sampled as directional lights) gets a
warning line (:func:`scene_warnings`).

References
----------
- pbrt-v4 ``ParameterDictionary::ReportUnused()``: a parameter nothing read
  is an error, the cure for silently ignored options.
- colour-science ``validate_method``: choices checked once, the valid names
  in the message.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from .errors import BadInputError

__all__ = [
    "Setting",
    "Caller",
    "PYTHON",
    "CLI",
    "RENDER_SETTINGS",
    "VALIDATE_SETTINGS",
    "AUTO_SETTINGS",
    "CHOICES",
    "MAX_SPP",
    "MAX_SAMPLES",
    "MAX_SIDE",
    "MAX_SEED",
    "LAYER_NAMES",
    "DEFAULT_LAYERS",
    "parse_layers",
    "check_applicable",
    "scene_warnings",
    "parse_resolution",
    "add_arguments",
    "cli_type",
    "given_settings",
    "manifest_caller",
    "unknown_keyword",
]

#: samples per pixel are counted in UInt32 (launches are tiles of pixels, so
#: pixels × spp is not bounded; render time is)
MAX_SPP = (1 << 32) - 1
#: per-sample ray counts and light samples (AO rays, area points, envmap
#: lights): each multiplies kernel size or memory, a typo must not allocate
#: the machine
MAX_SAMPLES = 1 << 16
#: the longest film side [pixels] (a 65536² float32 frame alone is 17 GB per
#: channel; larger is a typo)
MAX_SIDE = 1 << 16
#: seeds are UInt32
MAX_SEED = (1 << 32) - 1

Kind = Literal["choice", "bool", "int", "float", "resolution", "layers"]

#: every layer a local render can write, in EXR order (docs/design.md §6;
#: ``beauty`` is the top-level R, G, B and ``coverage`` the top-level A)
LAYER_NAMES: tuple[str, ...] = (
    "beauty",
    "ambient",
    "diffuse",
    "specular",
    "emission",
    "position",
    "normal",
    "albedo",
    "depth",
    "coverage",
)
#: the layers written when none are chosen: the beauty with alpha (R, G, B, A),
#: what Mitsuba's film and Blender's default EXR output hold; what a batch
#: job's metrics and ``validate`` read (README, "Layers": size and write time
#: per layer set, measured by ``localillum bench``)
DEFAULT_LAYERS: tuple[str, ...] = ("beauty", "coverage")


@dataclass(frozen=True)
class Setting:
    """One setting: what it is, its domain and how each caller spells it.

    ``name`` is the Python keyword and manifest key; ``flag`` the CLI option
    (``--no-<flag>`` too for booleans). ``minimum`` / ``maximum`` bound
    integers and reals (inclusive). ``optional``: ``None`` is a value (the
    scene's or the command's own choice). ``applies`` names the mode it needs
    (checked by :func:`check_applicable`).
    """

    name: str
    kind: Kind
    default: Any
    help: str
    flag: str
    unit: str = ""
    choices: tuple[str, ...] = ()
    minimum: float | None = None
    maximum: float | None = None
    optional: bool = False
    metavar: str | None = None
    applies: str = ""
    #: booleans: the CLI also has ``--no-<flag>``
    negatable: bool = True

    # ------------------------------------------------------------------ checks

    def check(self, value: Any, caller: Caller) -> Any:
        """``value`` checked and normalized (resolution → ``(w, h)``, a real →
        ``float``); bad input raises :class:`BadInputError` worded for ``caller``."""
        if value is None and self.optional:
            return None
        kind = self.kind
        if kind == "choice":
            if not isinstance(value, str) or value not in self.choices:
                raise caller.bad(self, value, f"choose one of {', '.join(self.choices)}")
            return value
        if kind == "bool":
            if not isinstance(value, bool):
                raise caller.bad(self, value, "must be true or false")
            return value
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise caller.bad(self, value, f"must be an integer{self._range_text()}")
            self._check_range(value, caller, value)
            return int(value)
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise caller.bad(self, value, f"must be a number{self._range_text()}")
            x = float(value)
            if not math.isfinite(x):
                raise caller.bad(self, value, "must be finite")
            self._check_range(x, caller, value)
            return x
        if kind == "resolution":
            return self._check_resolution(value, caller)
        if kind == "layers":
            return parse_layers(value, lambda problem: caller.bad(self, value, problem))
        raise AssertionError(kind)  # pragma: no cover

    def _range_text(self) -> str:
        lo, hi = self.minimum, self.maximum
        if lo is not None and hi is not None:
            return f" in {_num(lo)}..{_num(hi)}"
        if lo is not None:
            return f" >= {_num(lo)}"
        return "" if hi is None else f" <= {_num(hi)}"

    def _check_range(self, x: float, caller: Caller, shown: Any) -> None:
        if (self.minimum is not None and x < self.minimum) or (
            self.maximum is not None and x > self.maximum
        ):
            raise caller.bad(self, shown, f"must be{self._range_text()}")

    def _check_resolution(self, value: Any, caller: Caller) -> tuple[int, int]:
        if isinstance(value, str):
            m = re.fullmatch(r"\s*(\d{1,9})\s*[xX×]\s*(\d{1,9})\s*", value)
            if not m:
                raise caller.bad(self, value, 'must be "WIDTHxHEIGHT", e.g. "640x480"')
            w, h = int(m.group(1)), int(m.group(2))
        elif isinstance(value, (tuple, list)) and len(value) == 2:
            if any(isinstance(v, bool) or not isinstance(v, int) for v in value):
                raise caller.bad(self, value, "must be two integers (width, height)")
            w, h = int(value[0]), int(value[1])
        else:
            raise caller.bad(self, value, 'must be (width, height) or "WIDTHxHEIGHT"')
        if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE):
            raise caller.bad(self, f"{w}x{h}", f"needs a width and height in 1..{MAX_SIDE}")
        return (w, h)

    # ------------------------------------------------------------------ CLI

    def parse_text(self, text: str, caller: Caller) -> Any:
        """A command-line word as the setting's type (then :meth:`check`)."""
        if self.kind == "int":
            try:
                value: Any = int(text, 10)
            except ValueError:
                raise caller.bad(self, text, f"must be an integer{self._range_text()}") from None
        elif self.kind == "float":
            try:
                value = float(text)
            except ValueError:
                raise caller.bad(self, text, f"must be a number{self._range_text()}") from None
        else:
            value = text
        return self.check(value, caller)


def parse_layers(value: Any, bad=None) -> tuple[str, ...]:
    """Layer names (``"beauty,normal"``, ``"all"``, or a sequence of names) →
    a tuple in :data:`LAYER_NAMES` order, each once; ``bad(problem)`` makes
    the error (default: a plain :class:`BadInputError`).

    >>> parse_layers("normal, beauty")
    ('beauty', 'normal')
    >>> parse_layers("all") == LAYER_NAMES
    True
    """
    import difflib

    def fail(problem: str) -> BadInputError:
        return bad(problem) if bad is not None else BadInputError(f"layers={value!r}: {problem}")

    valid = f"valid: {', '.join(LAYER_NAMES)} or all"
    if isinstance(value, str):
        names = [w.strip() for w in value.split(",")]
    elif isinstance(value, (tuple, list)) and all(isinstance(w, str) for w in value):
        names = [w.strip() for w in value]
    else:
        raise fail(f'must be comma-separated layer names, e.g. "beauty,normal" ({valid})')
    if names == ["all"]:
        return LAYER_NAMES
    if not names or any(not w for w in names):
        raise fail(f"needs at least one layer name and no empty name ({valid})")
    for w in names:
        if w == "all":
            raise fail(f"'all' stands alone (it is every layer); {valid}")
        if w not in LAYER_NAMES:
            close = difflib.get_close_matches(w, [*LAYER_NAMES, "all"], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise fail(f"unknown layer {w!r}{hint}; {valid}")
    return tuple(n for n in LAYER_NAMES if n in names)


def _num(x: float) -> str:
    if float(x).is_integer():
        x = int(x)
        if x == MAX_SPP:
            return "4294967295 (2^32 - 1)"
        if x > 1024 and (x & (x - 1)) == 0:
            return f"{x} (2^{x.bit_length() - 1})"
    return f"{x}"


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# --------------------------------------------------------------------------- callers


@dataclass(frozen=True)
class Caller:
    """How one caller spells a setting in messages.

    ``style``: ``"python"`` (``spp=0``), ``"cli"`` (``--spp 0``) or
    ``"manifest"`` (``spp = 0``); ``where`` is put before the message (the
    function, or the manifest file, table and line)."""

    style: Literal["python", "cli", "manifest"]
    where: str = ""

    def spell(self, setting: Setting, value: Any) -> str:
        if self.style == "cli":
            if setting.kind == "bool":
                return f"--{setting.flag}" if value else f"--no-{setting.flag}"
            return f"--{setting.flag} {value}"
        if self.style == "manifest":
            return f"{setting.name} = {_toml(value)}"
        return f"{setting.name}={_show(value)}"

    def bad(self, setting: Setting, value: Any, problem: str) -> BadInputError:
        prefix = f"{self.where}: " if self.where else ""
        return BadInputError(f"{prefix}{self.spell(setting, value)}: {problem}")


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return _show(value).replace("'", '"') if '"' not in value else _show(value)
    return _show(value)


PYTHON = Caller("python")
CLI = Caller("cli")


def manifest_caller(path: str, table: str, line: int | None) -> Caller:
    """The caller of a manifest table's keys: ``PATH:LINE: [[render]] #1``."""
    at = f"{path}:{line}" if line else path
    return Caller("manifest", f"{at}: {table}")


# --------------------------------------------------------------------------- the schema


#: the choice sets of the choice settings (the renderer dispatches on them)
CHOICES: dict[str, tuple[str, ...]] = {
    "model": ("scene", "blinn-phong", "phong"),
    "normalization": ("energy", "classic"),
    "shading": ("phong", "gouraud", "flat"),
    # ``ambient`` (mean radiance × k_a), ``sh9`` (9 spherical-harmonic
    # irradiance coefficients), ``prefiltered`` (sh9 + the specular reflection of the
    # map prefiltered with the lobe), ``directional`` (env_samples lights from the map)
    "environment": ("ambient", "sh9", "prefiltered", "directional"),
    # at mask / null: ``direct`` stops (Mitsuba's direct), ``continue`` goes on once
    "cutouts": ("direct", "continue"),
    # gouraud / flat: shadow and AO rays per ``fragment`` or per ``vertex``
    "visibility": ("fragment", "vertex"),
    "materials": ("auto", "mapped", "fitted"),
    "vertex_normals": ("uniform", "area", "angle"),
}


def _render_settings() -> dict[str, Setting]:
    S = Setting
    c = CHOICES
    items = [
        S("model", "choice", "scene", choices=c["model"], flag="model",
          help="scene: each material's own lobe; phong / blinn-phong: one lobe on every "
          "material"),
        S("normalization", "choice", "energy", choices=c["normalization"], flag="normalization",
          help="energy: normalized BRDF × cosine (physical); classic: the lecture's formula"),
        S("shading", "choice", "phong", choices=c["shading"], flag="shading",
          help="phong: per fragment; gouraud: per vertex, interpolated; flat: per triangle"),
        S("shadows", "bool", True, flag="shadows", help="shadow rays toward every light"),
        S("ao_samples", "int", 0, minimum=0, maximum=MAX_SAMPLES, flag="ao", metavar="SAMPLES",
          unit="rays per sample",
          help="ambient-occlusion rays per sample for the ambient and SH terms; 0 = off"),
        S("spp", "int", 1, minimum=1, maximum=MAX_SPP, flag="spp", metavar="N",
          unit="samples per pixel", help="samples per pixel (the film's filter at N > 1)"),
        S("seed", "int", 0, minimum=0, maximum=MAX_SEED, flag="seed", metavar="S",
          help="random seed (samples, area-light points, AO, envmap lights)"),
        S("vertex_normals", "choice", "uniform", choices=c["vertex_normals"],
          flag="vertex-normals",
          help="weights of face normals averaged into vertex normals (meshes without normals)"),
        S("resolution", "resolution", None, optional=True, flag="resolution", metavar="WxH",
          unit="pixels", help="film size (the camera framed as Mitsuba frames a film of that "
          "size) [the scene's film]"),
        S("area_samples", "int", 16, minimum=1, maximum=MAX_SAMPLES, flag="area-samples",
          metavar="K", unit="points per emitter",
          help="point lights per area emitter (on an analytic sphere lamp: directions on its "
          "cone per shading point)"),
        S("exponent", "float", None, optional=True, minimum=0.0, maximum=1e6, flag="exponent",
          metavar="ALPHA", unit="dimensionless",
          help="Phong exponent of every phong / blinnphong BSDF [the scene's]"),
        S("materials", "choice", "auto", choices=c["materials"], flag="materials",
          help="standard BSDFs: mapped (hand rules), fitted (least squares to Mitsuba's "
          "bsdf.eval) or auto (per material, the smaller fit residual)"),
        S("environment", "choice", "sh9", choices=c["environment"], flag="environment",
          help="how an envmap lights the scene: its mean radiance × k_a, 9 SH irradiance "
          "coefficients (diffuse), SH9 plus the map prefiltered with each specular lobe "
          "(prefiltered), or --env-samples shadowed directional lights"),
        S("env_samples", "int", 16, minimum=1, maximum=MAX_SAMPLES, flag="env-samples",
          metavar="K", unit="lights", help="directional lights drawn from an envmap "
          "(--environment directional)"),
        S("env_ao_samples", "int", 16, minimum=0, maximum=MAX_SAMPLES, flag="env-ao",
          metavar="SAMPLES", applies="environment=sh9|prefiltered",
          help="ambient-occlusion rays of an envmap's SH9 / prefiltered light when --ao is 0 "
          "(unoccluded SH9 is 38 % too bright on the documentation scenes); 0 = unoccluded"),
        S("cutouts", "choice", "direct", choices=c["cutouts"], flag="cutouts",
          help="at mask/null cut-outs: stop as Mitsuba's direct integrator, or continue once "
          "through them and blend by opacity"),
        S("visibility", "choice", "fragment", choices=c["visibility"], flag="visibility",
          applies="shading=gouraud|flat",
          help="gouraud/flat: shadow and AO rays per pixel (fragment, as multipass shadow "
          "mapping) or per vertex/face (vertex)"),
        S("layers", "layers", DEFAULT_LAYERS, flag="layers", metavar="NAME,...",
          help="EXR layers to compute and write: comma-separated names of "
          f"{', '.join(LAYER_NAMES)}, or all [beauty,coverage: R,G,B,A]"),
    ]  # fmt: skip
    return {s.name: s for s in items}


#: the settings of one local render (:class:`~localillum.renderer.RenderConfig`'s fields)
RENDER_SETTINGS: dict[str, Setting] = _render_settings()

#: settings of ``--model auto`` (the planner), CLI only
AUTO_SETTINGS: dict[str, Setting] = {
    "explain": Setting("explain", "bool", False, flag="explain", applies="model=auto",
                       negatable=False, help="--model auto: print the candidates"),
    "best_effort": Setting("best_effort", "bool", False, flag="best-effort",
                           applies="model=auto", negatable=False,
                           help="--model auto: render the closest configuration when none "
                           "meets the tolerance (exit 0)"),
}  # fmt: skip

#: the settings of one validation (``validate``, :func:`localillum.api.validate`,
#: ``[[validate]]`` jobs)
VALIDATE_SETTINGS: dict[str, Setting] = {
    s.name: s
    for s in [
        Setting("quick", "bool", False, flag="quick", negatable=False,
                help="small resolution and grid (< 1 min)"),
        Setting("reference_spp", "int", None, optional=True, minimum=1, maximum=MAX_SPP,
                flag="reference-spp", metavar="N", unit="samples per pixel",
                help="samples per pixel of the Mitsuba reference [1 for delta lights only, "
                "else 1024; 128 with --quick]"),
        Setting("runs", "int", None, optional=True, minimum=1, maximum=100, flag="runs",
                metavar="N", help="exactly N warm timing runs per configuration [at least 3 "
                "with --quick, else 5, more until each median is resolved to 5 %]"),
        Setting("seed", "int", 0, minimum=0, maximum=MAX_SEED, flag="seed", metavar="S",
                help="random seed"),
        Setting("resolution", "resolution", None, optional=True, flag="resolution",
                metavar="WxH", unit="pixels",
                help="the frame size the configurations and Mitsuba's ladder are timed at, "
                "as a render at --resolution frames it (errors at --max-side of it) [the "
                "film's size]"),
        Setting("max_side", "int", None, optional=True, minimum=1, maximum=MAX_SIDE,
                flag="max-side", metavar="PIXELS", unit="pixels",
                help="compute errors at most this many pixels on the long side [the film's "
                "size; 160 with --quick]"),
        Setting("cache", "bool", True, flag="cache",
                help="use cached references (--no-cache re-renders them)"),
        Setting("per_light", "bool", True, flag="per-light",
                help="add each light's share of the error of the most accurate configuration"),
    ]
}  # fmt: skip


def unknown_keyword(function: str, names: Iterable[str], known: Iterable[str]) -> BadInputError:
    """``function: unknown keyword 'quik' (did you mean 'quick'?; valid: …)``."""
    import difflib

    names, known = sorted(names), sorted(known)
    hints = []
    for n in names:
        close = difflib.get_close_matches(n, known, n=1)
        hints.append(f"{n!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    word = "keyword" if len(names) == 1 else "keywords"
    return BadInputError(
        f"{function}: unknown {word} {', '.join(hints)}; valid: {', '.join(known)}"
    )


# --------------------------------------------------------------------------- applicability


def _holds(rule: str, values: Mapping[str, Any]) -> bool:
    name, _, allowed = rule.partition("=")
    return values.get(name) in allowed.split("|")


def check_applicable(
    given: Iterable[str], values: Mapping[str, Any], caller: Caller, settings=None
) -> None:
    """Refuse a setting that was given but cannot apply in the chosen mode
    (its :attr:`Setting.applies` does not hold for ``values``)."""
    table = settings or {**RENDER_SETTINGS, **AUTO_SETTINGS}
    for name in given:
        s = table.get(name)
        if s is None or not s.applies or _holds(s.applies, values):
            continue
        need_name, _, need = s.applies.partition("=")
        need_setting = table.get(need_name)
        options = need.split("|")
        if caller.style == "cli" and need_setting is not None:
            want = " or ".join(f"--{need_setting.flag} {o}" for o in options)
        else:
            want = " or ".join(f"{need_name}={o!r}" for o in options)
        shown = values.get(name, s.default) if name in values else True
        prefix = f"{caller.where}: " if caller.where else ""
        raise BadInputError(
            f"{prefix}{caller.spell(s, shown)} applies only with {want} (it would be ignored here)"
        )


def scene_warnings(loaded, given: Iterable[str], values: Mapping[str, Any]) -> list[str]:
    """One line per setting that was given but does nothing on this scene."""
    kinds = set(getattr(loaded, "light_kinds", ()))
    out = []
    given = set(given)
    if "area_samples" in given and "area" not in kinds:
        out.append(f"{loaded.label}: area_samples has no effect: the scene has no area emitter")
    if "env_samples" in given:
        if "environment" not in kinds:
            out.append(f"{loaded.label}: env_samples has no effect: the scene has no envmap")
        elif values.get("environment", "sh9") != "directional":
            out.append(
                f"{loaded.label}: env_samples has no effect with environment="
                f"{values.get('environment', 'sh9')!r} (only 'directional' samples the map)"
            )
    if "environment" in given and "environment" not in kinds:
        out.append(f"{loaded.label}: environment has no effect: the scene has no envmap")
    return out


# --------------------------------------------------------------------------- parsing helpers


def parse_resolution(value: Any, caller: Caller = PYTHON) -> tuple[int, int] | None:
    """``"WxH"`` or ``(w, h)`` → ``(w, h)``; ``None`` stays ``None``."""
    return RENDER_SETTINGS["resolution"].check(value, caller)


# --------------------------------------------------------------------------- argparse


class _Given(argparse.Action):
    """Stores the parsed value and remembers that the option was given."""

    def __init__(self, option_strings, dest, setting: Setting, **kw):
        self.setting = setting
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            value = self.setting.parse_text(values, CLI)
        except BadInputError as e:
            parser.error(str(e))
        setattr(namespace, self.dest, value)
        _mark(parser, namespace, self.dest, option_string)


class _GivenBool(argparse.Action):
    """``--flag`` / ``--no-flag``; both on one command line is an error."""

    def __init__(self, option_strings, dest, setting: Setting, **kw):
        self.setting = setting
        kw.pop("nargs", None)
        super().__init__(option_strings, dest, nargs=0, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, not option_string.startswith("--no-"))
        _mark(parser, namespace, self.dest, option_string)

    def format_usage(self):
        return " | ".join(self.option_strings)


def _mark(parser, namespace, dest: str, option_string: str) -> None:
    seen = getattr(namespace, "_given", None)
    if seen is None:
        seen = {}
        namespace._given = seen
    earlier = seen.get(dest)
    if earlier is not None and earlier != option_string:
        parser.error(f"{earlier} and {option_string} contradict each other: give one")
    seen[dest] = option_string


def cli_type(setting: Setting):
    """An argparse ``type=`` that parses a word as ``setting`` (its bounds and
    wording), for commands whose option shares a setting's domain but not its
    default or help (``reference --spp``)."""

    def parse(text: str):
        try:
            return setting.parse_text(text, CLI)
        except BadInputError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = setting.name  # argparse names the type in its messages
    return parse


def _default_text(s: Setting) -> str:
    if s.kind == "bool":
        return "on" if s.default else "off"
    return "none" if s.default is None else str(s.default)


def add_arguments(
    parser: argparse.ArgumentParser,
    settings: Mapping[str, Setting],
    *,
    extra_choices: Mapping[str, tuple[str, ...]] | None = None,
    skip: Iterable[str] = (),
) -> None:
    """One option per setting, its flag, type, choices and help from the
    schema; defaults stay unset on the namespace (``None``) so that
    :func:`given_settings` knows what the user gave."""
    extra_choices = extra_choices or {}
    skip = set(skip)
    for s in settings.values():
        if s.name in skip:
            continue
        default_shown = "" if s.help.rstrip().endswith("]") else f" [{_default_text(s)}]"
        helptext = (s.help + default_shown).replace("%", "%%")
        if s.kind == "bool":
            flags = [f"--{s.flag}"] + ([f"--no-{s.flag}"] if s.negatable else [])
            parser.add_argument(
                *flags, dest=s.name, action=_GivenBool, setting=s, default=None, help=helptext
            )
            continue
        choices = s.choices + tuple(extra_choices.get(s.name, ()))
        setting = s
        if extra_choices.get(s.name):
            setting = Setting(**{**s.__dict__, "choices": choices})
        parser.add_argument(
            f"--{s.flag}",
            dest=s.name,
            action=_Given,
            setting=setting,
            default=None,
            metavar=s.metavar or ("{" + ",".join(choices) + "}" if choices else None),
            help=helptext,
        )


def given_settings(args: argparse.Namespace, settings: Mapping[str, Setting]) -> dict[str, Any]:
    """The settings the command line gave (checked values), by name."""
    seen = getattr(args, "_given", {}) or {}
    return {name: getattr(args, name) for name in settings if name in seen}


def checked(
    values: Mapping[str, Any], settings: Mapping[str, Setting], caller: Caller
) -> dict[str, Any]:
    """Every value of ``values`` checked; the names are the caller's to check
    first (:func:`unknown_keyword`, with the keywords its function takes)."""
    return {k: settings[k].check(v, caller) for k, v in values.items()}
