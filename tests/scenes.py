"""Scene files for the render tests, written into a temporary folder."""

from __future__ import annotations

from pathlib import Path

import mitsuba as mi
import numpy as np


def uv_sphere(rings: int = 12, segments: int = 24, radius: float = 1.0):
    """A UV sphere: positions, faces (counter-clockwise from outside), normals."""
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    faces = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            if i > 0:
                faces.append((a, c, b))
            if i < rings - 1:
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
