"""Scene files for the render tests, written into a temporary folder."""

from __future__ import annotations

from pathlib import Path

import mitsuba as mi
import numpy as np


def uv_sphere(rings: int = 12, segments: int = 24, radius: float = 1.0, theta=(0.0, np.pi)):
    """A UV sphere: positions, faces (counter-clockwise from outside), normals.

    ``theta``: the polar range [rad]; e.g. (π/2, π) is the lower half, a bowl
    open at the top (a ring at a pole has one triangle per segment)."""
    th = np.linspace(theta[0], theta[1], rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    faces = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            if i > 0 or theta[0] > 0:  # the first row is the north pole
                faces.append((a, c, b))
            if i < rings - 1 or theta[1] < np.pi:  # the last row is the south pole
                faces.append((b, c, d))
    return (radius * n).astype(np.float32), np.array(faces, np.uint32), n.astype(np.float32)


def write_ply(path: Path, V, F, N=None) -> Path:
    mesh = mi.Mesh("m", len(V), len(F), has_vertex_normals=N is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ravel(V))
    params["faces"] = mi.UInt32(np.ravel(F))
    if N is not None:
        params["vertex_normals"] = mi.Float(np.ravel(N))
    params.update()
    mesh.write_ply(str(path))
    return path


EVERY_DELTA_LIGHT = """<scene version="3.0.0">
  <sensor type="perspective" id="cam">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-6,3" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/></film>
  </sensor>
  <emitter type="point" id="pl">
    <point name="position" value="1,-2,3"/><rgb name="intensity" value="10,8,6"/>
  </emitter>
  <emitter type="attenuated_point" id="apl">
    <point name="position" value="-2,-1,2"/><rgb name="intensity" value="3,4,5"/>
    <float name="constant_attenuation" value="0.3"/><float name="linear_attenuation" value="0.5"/>
    <float name="quadratic_attenuation" value="0.2"/>
  </emitter>
  <emitter type="attenuated_spot" id="asp">
    <transform name="to_world"><lookat origin="0,-1,5" target="0,0,0" up="0,1,0"/></transform>
    <float name="cutoff_angle" value="30"/><float name="exponent" value="3"/>
    <rgb name="intensity" value="20,20,20"/>
  </emitter>
  <emitter type="spot" id="sp">
    <transform name="to_world"><lookat origin="2,0,5" target="0,0,0" up="0,1,0"/></transform>
    <float name="cutoff_angle" value="30"/><rgb name="intensity" value="25,25,25"/>
  </emitter>
  <emitter type="directional" id="sun">
    <vector name="direction" value="0.3,0.5,-1"/><rgb name="irradiance" value="0.8,0.8,0.8"/>
  </emitter>
  <shape type="rectangle" id="ground">
    <transform name="to_world"><scale value="4"/><translate value="0,0,-1"/></transform>
    <bsdf type="blinnphong" id="floor"><float name="exponent" value="20"/>
      <rgb name="specular_reflectance" value="0.1,0.1,0.1"/></bsdf>
  </shape>
  <shape type="ply" id="ball">
    <string name="filename" value="{ply}"/>
    <bsdf type="phong" id="red"><float name="exponent" value="40"/>
      <rgb name="diffuse_reflectance" value="0.7,0.2,0.2"/></bsdf>
  </shape>
  <shape type="sphere" id="ball2">
    <point name="center" value="2,0,0"/><float name="radius" value="0.7"/>
    <bsdf type="blinnphong" id="shiny"><float name="exponent" value="150"/></bsdf>
  </shape>
</scene>
"""


def every_delta_light_scene(tmp: Path, w: int = 96, h: int = 72) -> Path:
    V, F, N = uv_sphere(16, 32)
    ply = write_ply(tmp / "ball.ply", V, F, N)
    path = tmp / "every_light.xml"
    path.write_text(EVERY_DELTA_LIGHT.format(w=w, h=h, ply=ply))
    return path


MESH_SCENE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0.5,-4,2.5" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/></film>
  </sensor>
  <emitter type="point" id="key"><point name="position" value="2,-2,3"/>
    <rgb name="intensity" value="12,12,12"/></emitter>
  <emitter type="directional" id="fill"><vector name="direction" value="-1,0.5,-1"/>
    <rgb name="irradiance" value="0.5,0.5,0.5"/></emitter>
  <shape type="ply" id="coarse">
    <string name="filename" value="{ply}"/>{face_normals}
    <bsdf type="blinnphong" id="mat"><float name="exponent" value="60"/>
      <rgb name="diffuse_reflectance" value="0.3,0.5,0.7"/>
      <rgb name="specular_reflectance" value="0.4,0.4,0.4"/></bsdf>
  </shape>
</scene>
"""


def mesh_scene(tmp: Path, w: int = 80, h: int = 64, normals: bool = True) -> Path:
    V, F, N = uv_sphere(6, 10)
    ply = write_ply(tmp / f"coarse{int(normals)}.ply", V, F, N if normals else None)
    path = tmp / f"mesh{int(normals)}.xml"
    # Mitsuba computes smooth vertex normals for a PLY without them unless told
    # to keep the faceted geometry (then Gouraud averages the face normals itself)
    fn = "" if normals else '\n    <boolean name="face_normals" value="true"/>'
    path.write_text(MESH_SCENE.format(w=w, h=h, ply=ply, face_normals=fn))
    return path


def envmap_image(path: Path, rows: int = 32, cols: int = 64, sun: float = 40.0) -> Path:
    """A lat-long EXR: a smooth sky brighter at the zenith (Mitsuba's envmap
    frame: +y up) plus a small bright 'sun' blob, written with Mitsuba."""
    y = np.arange(rows) / (rows - 1)  # Mitsuba 3.9: texel rows at θ = π·y/(rows−1)
    x = (np.arange(cols) + 0.5) / cols
    T, P = np.meshgrid(y * np.pi, x * 2 * np.pi, indexing="ij")
    d = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1)
    s = np.array([0.5, 0.7, -0.5]) / np.linalg.norm([0.5, 0.7, -0.5])
    blob = sun * np.exp(-(1 - d @ s) / 0.01)
    sky = 0.3 + 0.2 * np.clip(d[..., 1], -1, 1)
    img = np.stack([sky * 0.8 + blob, sky + blob, sky * 1.3 + 0.9 * blob], -1)
    mi.Bitmap(img.astype(np.float32)).write(str(path))
    return path


ENVMAP_SCENE = """<scene version="3.0.0">
  <sensor type="perspective" id="cam">
    <float name="fov" value="50"/>
    <transform name="to_world"><lookat origin="0,-5,2" target="0,0,0.4" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="envmap" id="sky">
    <string name="filename" value="{exr}"/>
    <float name="scale" value="{scale}"/>
    <transform name="to_world"><rotate x="1" angle="90"/><rotate z="1" angle="30"/></transform>
  </emitter>{extra}
  <shape type="rectangle" id="ground">
    <transform name="to_world"><scale value="3"/></transform>
    <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.5,0.5,0.5"/></bsdf>
  </shape>
  <shape type="sphere" id="ball">
    <point name="center" value="0,0,0.7"/><float name="radius" value="0.7"/>
    <bsdf type="{ball_bsdf}" id="red"><rgb name="{ball_param}" value="0.7,0.25,0.2"/></bsdf>
  </shape>
</scene>
"""

#: a visible rectangular area light with a radiance texture (``{tex}``)
AREA_LAMP = """
  <shape type="rectangle" id="lamp">
    <transform name="to_world"><scale x="0.6" y="0.3"/><rotate x="1" angle="80"/>
      <translate value="1.5,0.5,1.4"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
    <emitter type="area" id="lamp_light"><texture type="bitmap" name="radiance">
      <string name="filename" value="{tex}"/><string name="filter_type" value="nearest"/>
    </texture></emitter>
  </shape>"""


def envmap_scene(
    tmp: Path,
    w: int = 48,
    h: int = 36,
    *,
    scale: float = 1.0,
    ball_bsdf: str = "diffuse",
    lamp: bool = False,
    hide_emitters: bool | None = None,
) -> Path:
    """A diffuse ground and ball under :func:`envmap_image` (rotated by
    ``to_world``, times ``scale``), the sky visible at the top of the frame;
    ``lamp``: plus a visible textured area light; ``hide_emitters``: add a
    ``direct`` integrator with that flag."""
    exr = envmap_image(tmp / "sky.exr")
    extra = ""
    if lamp:
        extra += AREA_LAMP.format(tex=checker_texture(tmp / "lamp.exr", 4, 2, (0.3, 1.0)))
    if hide_emitters is not None:
        flag = "true" if hide_emitters else "false"
        extra += f'\n  <integrator type="direct"><boolean name="hide_emitters" value="{flag}"/>'
        extra += "</integrator>"
    param = "reflectance" if ball_bsdf == "diffuse" else "diffuse_reflectance"
    path = tmp / f"envmap_{int(lamp)}_{hide_emitters}_{ball_bsdf}.xml"
    path.write_text(
        ENVMAP_SCENE.format(
            w=w, h=h, exr=exr, scale=scale, extra=extra, ball_bsdf=ball_bsdf, ball_param=param
        )
    )
    return path


def checker_texture(path: Path, cols: int, rows: int, values=(0.25, 1.0)) -> Path:
    """A ``cols`` × ``rows`` RGB checkerboard EXR (cell (0, 0) = ``values[0]``,
    the others tinted per channel) for nearest-filtered emitter textures."""
    X, Y = np.meshgrid(np.arange(cols), np.arange(rows))
    v = np.where((X + Y) % 2 == 0, values[0], values[1])
    img = np.stack([v, v * (0.5 + 0.5 * X / cols), v * (1 - 0.5 * Y / rows)], -1)
    mi.Bitmap(img.astype(np.float32)).write(str(path))
    return path


TEXTURED_DELTA_LIGHTS = """<scene version="3.0.0">
  <sensor type="perspective" id="cam">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-5,4" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/>
    </film>
  </sensor>
  <emitter type="spot" id="tspot">
    <transform name="to_world"><lookat origin="1,-1,4" target="0,0,0" up="0,1,0"/></transform>
    <float name="cutoff_angle" value="35"/><rgb name="intensity" value="30,30,30"/>
    <texture type="bitmap" name="texture"><string name="filename" value="{tex}"/>
      <string name="filter_type" value="nearest"/></texture>
  </emitter>
  <emitter type="projector" id="proj">
    <transform name="to_world"><lookat origin="-2,-1,4" target="0,0,0" up="0,0,1"/></transform>
    <float name="fov" value="40"/><float name="scale" value="6"/>
    <texture type="bitmap" name="irradiance"><string name="filename" value="{tex}"/></texture>
  </emitter>
  <emitter type="projector" id="plain_proj">
    <transform name="to_world"><lookat origin="2,1,4" target="0,0,0" up="0,0,1"/></transform>
    <float name="fov" value="25"/><float name="scale" value="3"/>
  </emitter>
  <emitter type="point" id="warm">
    <point name="position" value="-1,-2,2"/>
    <spectrum name="intensity" value="400:4, 550:6, 700:9"/>
  </emitter>
  <shape type="rectangle" id="ground">
    <transform name="to_world"><scale value="4"/></transform>
    <bsdf type="blinnphong" id="floor"><float name="exponent" value="20"/>
      <rgb name="specular_reflectance" value="0.1,0.1,0.1"/></bsdf>
  </shape>
  <shape type="sphere" id="ball">
    <point name="center" value="0,0,0.8"/><float name="radius" value="0.8"/>
    <bsdf type="phong" id="red"><float name="exponent" value="40"/>
      <rgb name="diffuse_reflectance" value="0.7,0.2,0.2"/></bsdf>
  </shape>
</scene>
"""


def textured_delta_light_scene(tmp: Path, w: int = 64, h: int = 48) -> Path:
    """A textured spot, a textured and a plain projector and a point light
    with a sampled spectrum (RGB in an RGB variant) over ``phong``/``blinnphong`` surfaces: delta lights that
    Mitsuba evaluates, so local = Mitsuba ``direct`` exactly."""
    tex = checker_texture(tmp / "checker.exr", 8, 6)
    path = tmp / "textured_delta.xml"
    path.write_text(TEXTURED_DELTA_LIGHTS.format(w=w, h=h, tex=tex))
    return path


FLOATING_SPHERE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-8,4.5" target="0,0,0.6" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/></film>
  </sensor>
  <emitter type="directional" id="sun">
    <vector name="direction" value="-0.25,0.35,-1"/><rgb name="irradiance" value="3,3,3"/>
  </emitter>
  <shape type="ply" id="ground">
    <string name="filename" value="{plane}"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.6,0.6,0.6"/></bsdf>
  </shape>
  <shape type="ply" id="ball">
    <string name="filename" value="{ball}"/>
    <transform name="to_world"><scale value="0.45"/><translate value="0,0,1.5"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.7,0.3,0.2"/></bsdf>
  </shape>
</scene>
"""


def floating_sphere_scene(tmp: Path, w: int = 128, h: int = 96) -> Path:
    """A diffuse sphere floating over a plane, one directional light: its shadow
    covers a few per cent of the pixels (a mean error alone trades it away)."""
    V, F, N = uv_sphere(16, 32)
    ball = write_ply(tmp / "floating_ball.ply", V, F, N)
    s = 6.0
    plane_v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], np.float32)
    plane = write_ply(
        tmp / "floating_plane.ply", plane_v, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    )
    path = tmp / "floating_sphere.xml"
    path.write_text(FLOATING_SPHERE.format(w=w, h=h, plane=plane, ball=ball))
    return path


MIRROR_SPHERE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-4,1.2" target="0,0,0.6" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/>
      <rfilter type="box"/></film>
  </sensor>{emitter}
  <shape type="rectangle" id="ground">
    <transform name="to_world"><scale value="3"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>
  </shape>
  <shape type="sphere" id="ball">
    <point name="center" value="0,0,0.7"/><float name="radius" value="0.7"/>
    {bsdf}
  </shape>
</scene>
"""

#: the emitters of :func:`mirror_sphere_scene`
MIRROR_EMITTERS = {
    "constant": '\n  <emitter type="constant" id="sky"><rgb name="radiance" value="0.8,1.0,1.2"/></emitter>',
    "envmap": '\n  <emitter type="envmap" id="sky"><string name="filename" value="{exr}"/>\n'
    '    <transform name="to_world"><rotate x="1" angle="90"/><rotate z="1" angle="30"/>'
    "</transform></emitter>",
    "point": '\n  <emitter type="point" id="key"><point name="position" x="-1" y="-2" z="3"/>\n'
    '    <rgb name="intensity" value="8"/></emitter>',
}

#: a smooth gold conductor (Mitsuba's tabulated ``Au``)
GOLD = '<bsdf type="conductor" id="gold"><string name="material" value="Au"/></bsdf>'


def mirror_sphere_scene(
    tmp: Path, bsdf: str = GOLD, emitters=("constant",), w: int = 40, h: int = 30
) -> Path:
    """A sphere of ``bsdf`` (XML) on a diffuse ground, lit by ``emitters``
    (keys of :data:`MIRROR_EMITTERS`; ``envmap`` is :func:`envmap_image`)."""
    exr = envmap_image(tmp / "sky.exr") if "envmap" in emitters else ""
    em = "".join(MIRROR_EMITTERS[e].format(exr=exr) for e in emitters)
    path = tmp / f"mirror_{'_'.join(emitters)}_{abs(hash(bsdf)) % 10**8}.xml"
    path.write_text(MIRROR_SPHERE.format(w=w, h=h, emitter=em, bsdf=bsdf))
    return path
