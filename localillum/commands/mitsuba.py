"""``localillum mitsuba``: Mitsuba's own renderer with localillum's plugins.

Mitsuba's ``mitsuba`` executable is C++: it cannot see plugins defined in
Python, so ``mitsuba scene.xml`` fails on a scene that uses ``phong``,
``blinnphong``, ``attenuated_point`` or ``attenuated_spot`` (``Plugin "phong"
not found``). This command does what that executable does — parse the XML
with Mitsuba's parser (``mi.load_file``, ``-D`` as ``$key`` values), render it
with the scene's own integrator, sampler and film (``mi.render``), write the
film with Mitsuba's bitmap writer — in a Python process where the plugins are
registered. Nothing of the local model is involved.
"""

from __future__ import annotations

import argparse
import os
import re
import secrets
import time
from pathlib import Path

from ..errors import BadInputError
from ..settings import RENDER_SETTINGS, cli_type
from .arguments import add_define_arg, add_variant_arg, defines_of, nonneg_int

__all__ = ["add_parser", "run", "render_with_mitsuba"]


def add_parser(sub):
    m = sub.add_parser(
        "mitsuba",
        help="render XML scenes with Mitsuba's own integrators, localillum's plugins registered",
        description="Mitsuba 3's renderer (the scene's integrator, sampler and film) with the "
        "phong, blinnphong, attenuated_point and attenuated_spot plugins registered: what "
        "`mitsuba SCENE.xml` does, for scenes that use them.",
    )
    m.add_argument("scenes", nargs="+", metavar="SCENE.xml", help="Mitsuba XML scene files")
    m.add_argument(
        "-o",
        "--output",
        metavar="OUT",
        default=None,
        help="output file, .exr (the film as Mitsuba writes it) or .png (sRGB); only with "
        "one scene [SCENE.exr beside each scene, as Mitsuba]",
    )
    m.add_argument(
        "--spp",
        type=cli_type(RENDER_SETTINGS["spp"]),
        default=None,
        metavar="N",
        help="samples per pixel [the scene's sampler]",
    )
    m.add_argument(
        "--seed",
        type=cli_type(RENDER_SETTINGS["seed"]),
        default=0,
        metavar="S",
        help="sampler seed [0]",
    )
    m.add_argument(
        "--integrator",
        metavar="TYPE",
        default=None,
        help="render with this Mitsuba integrator (direct, path, ...) instead of the "
        "scene's [the scene's <integrator>]",
    )
    m.add_argument(
        "--sensor",
        type=nonneg_int("--sensor"),
        default=0,
        metavar="INDEX",
        help="which sensor of the scene renders [0]",
    )
    m.add_argument(
        "-a",
        dest="paths",
        action="append",
        default=[],
        metavar="PATH",
        help="add a folder to Mitsuba's file search path (repeatable) [the scene's folder]",
    )
    m.add_argument(
        "--half",
        action="store_true",
        help="write the EXR in float16 whatever the film's component_format says "
        "[off: as Mitsuba writes the film, float16 unless the scene asks for float32]",
    )
    add_define_arg(m)
    add_variant_arg(m)
    return m


def _output_path(scene: Path, output: str | None) -> Path:
    out = Path(output) if output else scene.with_suffix(".exr")
    if out.suffix.lower() not in (".exr", ".png"):
        raise BadInputError(f"{out}: output must end in .exr or .png")
    if not out.parent.is_dir():
        raise BadInputError(f"{out}: output folder {str(out.parent)!r} does not exist")
    return out


def render_with_mitsuba(
    scene: str | os.PathLike,
    output: str | os.PathLike,
    *,
    defines: dict[str, str] | None = None,
    spp: int | None = None,
    seed: int = 0,
    sensor: int = 0,
    paths: list[str] | None = None,
    integrator: str | None = None,
    half: bool = False,
    stage=None,
) -> float:
    """Render ``scene`` with Mitsuba (``mi.load_file`` + ``mi.render``) and write the
    film to ``output`` atomically; returns the render time [s]. The variant must
    be set (:func:`localillum.api.use_variant`).

    An EXR is written as Mitsuba writes it (``film.write``: the film's
    ``component_format``, float16 unless the scene says otherwise);
    ``half`` converts to float16 whatever the film says. ``stage(name)`` is
    called as loading, rendering and writing start (the progress bar)."""
    stage = stage or (lambda name: None)
    stage("load")
    import mitsuba as mi

    from ..scene.plugins import unwrap_plugin_error

    path = Path(scene)
    if not path.is_file():
        raise BadInputError(f"{scene}: scene file not found")
    resolver = mi.file_resolver()
    for p in [str(path.resolve().parent), *(paths or [])]:
        resolver.prepend(p)
    try:
        mi_scene = mi.load_file(str(path), **(defines or {}))
    except Exception as e:  # Mitsuba's parser: one line naming the file:line, what and the fix
        from ..scene.source import mitsuba_message

        inner = unwrap_plugin_error(e)
        msg = str(inner) if inner is not None else mitsuba_message(e)[:400]
        raise BadInputError(msg if msg.startswith(f"{scene}:") else f"{scene}: {msg}") from None
    sensors = mi_scene.sensors()
    if sensor >= len(sensors):
        raise BadInputError(f"{scene}: --sensor {sensor}: the scene has {len(sensors)} sensor(s)")
    if integrator is not None:
        try:
            chosen = mi.load_dict({"type": integrator})
        except Exception:
            raise BadInputError(f"--integrator {integrator!r}: not a Mitsuba integrator") from None
    elif mi_scene.integrator() is None:
        raise BadInputError(
            f"{scene}: the scene has no <integrator>; add one or pass --integrator direct"
        )
    else:
        chosen = mi_scene.integrator()
    t0 = time.perf_counter()
    stage("render")
    try:
        mi.render(mi_scene, sensor=sensor, spp=spp or 0, seed=seed, integrator=chosen)
    except RuntimeError as e:  # a plugin method this integrator needs is missing
        missing = re.search(r"get_trampoline\('([^']+)'\): tried to call a pure virtual", _chain(e))
        if missing is None:
            raise
        raise BadInputError(
            f"{scene}: integrator {chosen.class_name()} needs {missing.group(1)}, which "
            "localillum's plugin does not implement (use direct or path)"
        ) from None
    film = sensors[sensor].film()
    bitmap = film.bitmap()
    elapsed = time.perf_counter() - t0
    stage("write")
    out = Path(output)
    png = out.suffix.lower() == ".png"
    if png:
        bitmap = bitmap.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    elif half:
        bitmap = bitmap.convert(component_format=mi.Struct.Type.Float16)
    # atomic: a hidden temporary name with the same suffix (Mitsuba picks the format by it)
    tmp = out.parent / f".{out.stem}.{secrets.token_hex(6)}.tmp{out.suffix}"
    try:
        if png or half:
            bitmap.write(str(tmp))
        else:  # as Mitsuba's own renderer writes its film (component_format)
            film.write(str(tmp))
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return elapsed


def _chain(e: BaseException) -> str:
    """The messages of an exception and its causes (Mitsuba wraps the plugin's)."""
    parts = []
    while e is not None:
        parts.append(str(e))
        e = e.__cause__ or e.__context__
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    from ..api import use_variant

    if args.output and len(args.scenes) > 1:
        raise BadInputError("-o names one output: give one scene, or leave -o out")
    outs = [_output_path(Path(s), args.output) for s in args.scenes]
    from ..outputs.safety import check_not_input

    for out in outs:  # -o a.xml.exr is fine; -o naming a scene given is not
        check_not_input(out, args.scenes)
    from ..progress import stages, write

    variant = use_variant(args.variant)
    defines = defines_of(args)
    for scene, out in zip(args.scenes, outs):
        with stages(["load", "render", "write"], desc=f"mitsuba {Path(scene).name}") as stage:
            t = render_with_mitsuba(
                scene,
                out,
                defines=defines,
                spp=args.spp,
                seed=args.seed,
                sensor=args.sensor,
                paths=args.paths,
                integrator=args.integrator,
                half=args.half,
                stage=stage,
            )
        write(f"{out}: Mitsuba {variant}, {t:.2f} s")
    return 0
