r"""Classic Gouraud and flat shading against Mesa's OpenGL 2.1 fixed-function pipeline.

One tessellated, lit scene — a one-sided sphere, a two-sided and a
one-sided open bowl (their insides are back faces), a one-sided ground —
is described once, in the local model's terms, and written twice: as a
Mitsuba scene for ``localillum render --model blinn-phong --normalization
classic --shading gouraud|flat --no-shadows`` and as OpenGL state for
:mod:`gl_fixed_function` (OSMesa / llvmpipe, float framebuffer, clamping
off), then compared per pixel.

How the two lighting equations correspond (docs/design.md §5 classic; OpenGL 2.1
§2.14.1, :math:`\odot` = clamped dot product):

.. math::
    L_o = \sum_i \frac{E_i}{\pi}\Big[k_d\,(\mathbf n\odot\mathbf l_i)
          + k_s\,(\mathbf n\odot\mathbf h_i)^\alpha\,[\mathbf n\cdot\mathbf l_i>0]\Big]
          + k_a L_a + \sum_i k_a\,\mathrm{ambient}_i\,\mathrm{att}_i

    c = e_{cm} + a_{cm}a_{cs} + \sum_i \mathrm{att}_i\,\mathrm{spot}_i\Big[a_{cm}a_{cli}
        + (\mathbf n\odot\overrightarrow{VP}_{pli})\,d_{cm}d_{cli}
        + f_i\,(\mathbf n\odot\hat{\mathbf h}_i)^{s_{rm}} s_{cm}s_{cli}\Big]

with :math:`E_i = I_i\,\mathrm{att}_i\,\mathrm{spot}_i` (``attenuated_point`` /
``attenuated_spot``: :math:`\mathrm{att} = 1/(a+bd+cd^2)`, spot
:math:`\cos^e\theta` inside the cutoff) or the ``directional`` irradiance
(att = spot = 1), term by term:

=====================================  ==========================================
OpenGL                                 localillum (this scene)
=====================================  ==========================================
``GL_DIFFUSE`` = ``GL_SPECULAR`` light  I/π [W/sr] (point, spot), E/π (directional)
``GL_AMBIENT`` light (a_cli)           the emitter's ``ambient`` (registered emitters)
``GL_*_ATTENUATION`` (k_c, k_l, k_q)   ``constant/linear/quadratic_attenuation``
``GL_SPOT_EXPONENT``, ``GL_SPOT_CUTOFF`` ``exponent``, ``cutoff_angle`` [deg]
``GL_LIGHT_MODEL_AMBIENT`` (a_cs)      L_a, the ``constant`` emitter's radiance
``GL_DIFFUSE`` material (d_cm)         k_d (``diffuse_reflectance``)
``GL_AMBIENT`` material (a_cm)         k_a = k_d (no ``ambient_reflectance``)
``GL_SPECULAR`` material, ``GL_SHININESS`` k_s, α (≤ 128, OpenGL's range)
``GL_LIGHT_MODEL_LOCAL_VIEWER`` on     h = (l + v)/|l + v| with v toward the eye
f_i (1 where n·VP > 0)                 [n·l > 0]
``GL_LIGHT_MODEL_TWO_SIDE`` on         ``twosided``: back colour lit with −n;
  + zero ``GL_BACK`` material          one-sided: black from behind (Mitsuba)
=====================================  ==========================================

OpenGL lights in eye coordinates; the modelview is the camera's look-at, a
rigid motion, so every length and angle (and so every term) is the
world-space one. Colours above 1 are kept: the framebuffer is float32 and
``glClampColorARB`` turns the vertex, fragment and read clamping off.

Which pixels are compared: a pixel counts when it and its 8 neighbours see
the same triangle (localillum's G-buffer). The triangle is convex, so then
the square spanned by the neighbours' centres lies inside it and the
pixel's centre is at least one pixel (L∞) from every edge. Pixels nearer an
edge are left out because which triangle owns them depends on each
rasterizer's edge rule and on llvmpipe snapping vertices to 1/256 pixel, not
on the lighting; there the two images may show different triangles.
Silhouettes and the bowls' rims are edges too.

Flat: ``GL_FLAT`` colours a triangle with its *provoking vertex* (the last,
§2.14.7), lit at that vertex; localillum's ``flat`` lights the centroid
(docs/design.md §5). To compare the same quantity, each triangle is drawn as
three around its centroid, the centroid last, every vertex with the face
normal; plain ``GL_FLAT`` on the mesh is also drawn and differs from
localillum's flat (reported: the difference is the model's variation over
a triangle).

``OSMESA_REPORT=path`` writes the measured figures as JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scenes import uv_sphere, write_ply

from localillum.commands import main
from localillum.gbuffer import trace_frame
from localillum.outputs.exr import read_exr
from localillum.scene.loader import load_scene

#: interior pixels: |localillum − OpenGL| (issue 10: ≤ 1e-4)
GL_ATOL = 1e-4
GL_SCRIPT = Path(__file__).with_name("gl_fixed_function.py")
WIDTH, HEIGHT = 192, 128

CAMERA = {
    "origin": [0.0, -6.0, 4.5],
    "target": [0.0, 0.5, -0.5],
    "up": [0.0, 0.0, 1.0],
    "fov_x": 55.0,
    "near": 0.5,
    "far": 40.0,
}
#: light parameters in localillum's terms (docs/design.md §4/§5); OpenGL 2.1 has at
#: least 8 lights, GL_SHININESS and GL_SPOT_EXPONENT in [0, 128]
POINT = {
    "position": [2.5, -3.0, 3.5],
    "intensity": [7.0, 6.0, 5.0],
    "abc": [0.5, 0.3, 0.1],
    "ambient": [0.03, 0.03, 0.025],
}
SPOT = {
    "position": [-1.5, -1.0, 5.0],
    "target": [-0.5, 0.5, -1.0],
    "intensity": [14.0, 14.0, 16.0],
    "abc": [0.2, 0.1, 0.05],
    "cutoff": 20.0,
    "exponent": 5.0,
    "ambient": [0.02, 0.02, 0.02],
}
SUN = {"direction": [-0.5, 0.6, -1.0], "irradiance": [1.0, 0.95, 0.9]}
L_A = [0.06, 0.06, 0.07]
#: (name, k_d, k_s, α, two-sided)
MATERIALS = {
    "sphere": ([0.65, 0.30, 0.20], [0.40, 0.40, 0.40], 40.0, False),
    "bowl2": ([0.20, 0.55, 0.35], [0.30, 0.30, 0.30], 16.0, True),
    "bowl1": ([0.30, 0.30, 0.60], [0.30, 0.30, 0.30], 16.0, False),
    "ground": ([0.50, 0.50, 0.45], [0.15, 0.15, 0.15], 8.0, False),
}


def _grid(x0, x1, y0, y1, z, nx, ny):
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    V = np.stack([X, Y, np.full_like(X, z)], -1).reshape(-1, 3)
    faces = []
    for i in range(nx):
        for j in range(ny):
            a, b = i * (ny + 1) + j, (i + 1) * (ny + 1) + j
            faces += [(a, b, b + 1), (a, b + 1, a + 1)]  # counter-clockwise from +z
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    return V.astype(np.float32), np.array(faces, np.uint32), N.astype(np.float32)


def _meshes():
    V, F, N = uv_sphere(6, 12, 0.9)
    B, FB, NB = uv_sphere(3, 10, 0.8, theta=(np.pi / 2, np.pi))  # a bowl, open at the top
    return {
        "sphere": (V + np.float32([0.0, 0.2, 0.0]), F, N),
        "bowl2": (B + np.float32([1.9, 0.8, -0.2]), FB, NB),
        "bowl1": (B + np.float32([-1.9, 0.8, -0.2]), FB, NB),
        "ground": _grid(-4.0, 4.0, -2.0, 4.0, -1.0, 6, 4),
    }


def _v(x) -> str:
    return ",".join(repr(float(c)) for c in x)


def _mitsuba_xml(tmp: Path, meshes) -> Path:
    shapes = []
    for name, (V, F, N) in meshes.items():
        ply = write_ply(tmp / f"{name}.ply", V, F, N)
        k_d, k_s, exponent, two = MATERIALS[name]
        bsdf = (
            f'<bsdf type="blinnphong"><rgb name="diffuse_reflectance" value="{_v(k_d)}"/>'
            f'<rgb name="specular_reflectance" value="{_v(k_s)}"/>'
            f'<float name="exponent" value="{exponent!r}"/></bsdf>'
        )
        if two:
            bsdf = f'<bsdf type="twosided">{bsdf}</bsdf>'
        shapes.append(
            f'<shape type="ply" id="{name}"><string name="filename" value="{ply}"/>{bsdf}</shape>'
        )
    c = CAMERA
    xml = f"""<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="{c["fov_x"]!r}"/><string name="fov_axis" value="x"/>
    <float name="near_clip" value="{c["near"]!r}"/><float name="far_clip" value="{c["far"]!r}"/>
    <transform name="to_world">
      <lookat origin="{_v(c["origin"])}" target="{_v(c["target"])}" up="{_v(c["up"])}"/>
    </transform>
    <film type="hdrfilm"><integer name="width" value="{WIDTH}"/>
      <integer name="height" value="{HEIGHT}"/></film>
  </sensor>
  <emitter type="attenuated_point" id="key">
    <point name="position" value="{_v(POINT["position"])}"/>
    <rgb name="intensity" value="{_v(POINT["intensity"])}"/>
    <float name="constant_attenuation" value="{POINT["abc"][0]!r}"/>
    <float name="linear_attenuation" value="{POINT["abc"][1]!r}"/>
    <float name="quadratic_attenuation" value="{POINT["abc"][2]!r}"/>
    <rgb name="ambient" value="{_v(POINT["ambient"])}"/>
  </emitter>
  <emitter type="attenuated_spot" id="spot">
    <transform name="to_world">
      <lookat origin="{_v(SPOT["position"])}" target="{_v(SPOT["target"])}" up="0,0,1"/>
    </transform>
    <rgb name="intensity" value="{_v(SPOT["intensity"])}"/>
    <float name="cutoff_angle" value="{SPOT["cutoff"]!r}"/>
    <float name="exponent" value="{SPOT["exponent"]!r}"/>
    <float name="constant_attenuation" value="{SPOT["abc"][0]!r}"/>
    <float name="linear_attenuation" value="{SPOT["abc"][1]!r}"/>
    <float name="quadratic_attenuation" value="{SPOT["abc"][2]!r}"/>
    <rgb name="ambient" value="{_v(SPOT["ambient"])}"/>
  </emitter>
  <emitter type="directional" id="sun">
    <vector name="direction" value="{_v(SUN["direction"])}"/>
    <rgb name="irradiance" value="{_v(SUN["irradiance"])}"/>
  </emitter>
  <emitter type="constant" id="sky"><rgb name="radiance" value="{_v(L_A)}"/></emitter>
  {"".join(shapes)}
</scene>
"""
    path = tmp / "gl_scene.xml"
    path.write_text(xml)
    return path


def _gl_lights() -> list[dict]:
    """The scene's lights as OpenGL light state (module docstring's table)."""
    inv_pi = 1.0 / np.pi
    axis = np.subtract(SPOT["target"], SPOT["position"])
    sun = -np.asarray(SUN["direction"], np.float64)
    return [
        {
            "position": [*POINT["position"], 1.0],
            "ambient": POINT["ambient"],
            "diffuse": list(np.multiply(POINT["intensity"], inv_pi)),
            "specular": list(np.multiply(POINT["intensity"], inv_pi)),
            "attenuation": POINT["abc"],
        },
        {
            "position": [*SPOT["position"], 1.0],
            "ambient": SPOT["ambient"],
            "diffuse": list(np.multiply(SPOT["intensity"], inv_pi)),
            "specular": list(np.multiply(SPOT["intensity"], inv_pi)),
            "attenuation": SPOT["abc"],
            "spot_direction": list(axis / np.linalg.norm(axis)),
            "spot_exponent": SPOT["exponent"],
            "spot_cutoff": SPOT["cutoff"],
        },
        {
            "position": [*(sun / np.linalg.norm(sun)), 0.0],  # toward the light
            "ambient": [0.0, 0.0, 0.0],
            "diffuse": list(np.multiply(SUN["irradiance"], inv_pi)),
            "specular": list(np.multiply(SUN["irradiance"], inv_pi)),
        },
    ]


def _gl_material(name: str) -> tuple[dict, dict]:
    k_d, k_s, exponent, two = MATERIALS[name]
    front = {"ambient": k_d, "diffuse": k_d, "specular": k_s, "shininess": exponent}
    black = {"ambient": [0.0] * 3, "diffuse": [0.0] * 3, "specular": [0.0] * 3, "shininess": 0.0}
    return front, (front if two else black)


def _around_centroids(V, F):
    """Each triangle as three around its centroid (the centroid last: the
    provoking vertex), every vertex with the unit face normal."""
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    c = ((p0 + p1 + p2) * np.float32(1.0 / 3.0)).astype(np.float32)
    fn = np.cross(p1.astype(np.float64) - p0, p2.astype(np.float64) - p0)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    tri = np.stack([p0, p1, c, p1, p2, c, p2, p0, c], 1).reshape(-1, 3)
    return tri, np.repeat(fn, 9, axis=0), np.arange(len(tri), dtype=np.uint32).reshape(-1, 3)


def _unshared(V, F):
    """The mesh with a copy of every vertex per face, all three with the face
    normal (for plain GL_FLAT: the last vertex is the provoking one)."""
    p = V[F.reshape(-1)]
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    fn = np.cross(p1.astype(np.float64) - p0, p2.astype(np.float64) - p0)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    return p, np.repeat(fn, 3, axis=0), np.arange(len(p), dtype=np.uint32).reshape(-1, 3)


def _gl_scene(meshes, mode: str) -> dict:
    objects = []
    for name, (V, F, N) in meshes.items():
        if mode == "smooth":
            P, NN, FF = V, N, F
        elif mode == "centroid":
            P, NN, FF = _around_centroids(V, F)
        else:  # "provoking"
            P, NN, FF = _unshared(V, F)
        front, back = _gl_material(name)
        objects.append(
            {
                "positions": np.asarray(P, np.float64).tolist(),
                "normals": np.asarray(NN, np.float64).tolist(),
                "faces": np.asarray(FF).tolist(),
                "shade_model": "smooth" if mode == "smooth" else "flat",
                "front": front,
                "back": back,
            }
        )
    return {
        "width": WIDTH,
        "height": HEIGHT,
        "camera": CAMERA,
        "global_ambient": L_A,
        "lights": _gl_lights(),
        "objects": objects,
    }


def _render_gl(tmp: Path, scenes: dict[str, dict]) -> dict[str, np.ndarray]:
    """Every scene rendered by :mod:`gl_fixed_function` in one process."""
    args = []
    for label, scene in scenes.items():
        spec = tmp / f"gl_{label}.json"
        spec.write_text(json.dumps(scene))
        args += [str(spec), str(tmp / f"gl_{label}.npy")]
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRJIT")}
    r = subprocess.run(
        [sys.executable, str(GL_SCRIPT), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    if r.returncode == 3:  # the script's "unavailable"
        reason = r.stderr.strip().splitlines()[-1]
        if os.environ.get("CI"):
            pytest.fail(f"{reason} (CI installs libosmesa6 and PyOpenGL: tools/bootstrap.sh)")
        pytest.skip(f"{reason} (install libosmesa6 and PyOpenGL: tools/bootstrap.sh)")
    assert r.returncode == 0, r.stderr
    return {label: np.load(tmp / f"gl_{label}.npy") for label in scenes}


def _interior(loaded) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(interior mask, triangle id, hit position) over the image: see the
    module docstring."""
    _, hit = trace_frame(loaded, (WIDTH, HEIGHT))
    p = np.asarray(hit.si.p.numpy(), np.float64).reshape(3, HEIGHT, WIDTH).transpose(1, 2, 0)
    valid = np.asarray(hit.valid.numpy()).reshape(HEIGHT, WIDTH)
    shape = np.asarray(hit.shape_index.numpy(), np.int64).reshape(HEIGHT, WIDTH)
    prim = np.asarray(hit.pi.prim_index.numpy(), np.int64).reshape(HEIGHT, WIDTH)
    tri = np.where(valid, shape * (1 << 32) + prim, -1)
    inner = valid.copy()
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            inner &= tri == np.roll(np.roll(tri, dy, 0), dx, 1)
    return inner, tri, p


def _render_local(xml: Path, tmp: Path, shading: str) -> np.ndarray:
    out = tmp / f"local_{shading}.exr"
    args = ["render", str(xml), "-o", str(out), "--model", "blinn-phong"]
    args += ["--normalization", "classic", "--shading", shading, "--no-shadows"]
    assert main(args) == 0
    layers, attrs = read_exr(out)
    assert attrs["localillum.shading"] == shading
    return layers["beauty"].astype(np.float64)


@pytest.fixture(scope="module")
def gl_case(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("opengl")
    meshes = _meshes()
    xml = _mitsuba_xml(tmp, meshes)
    inner, tri, p = _interior(load_scene(str(xml)))
    # the spot's cone edge is in view: its exponent and cutoff are compared
    axis = np.subtract(SPOT["target"], SPOT["position"])
    to_p = p[inner] - SPOT["position"]
    cos = to_p @ axis / np.linalg.norm(to_p, axis=1) / np.linalg.norm(axis)
    inside = cos >= np.cos(np.radians(SPOT["cutoff"]))
    assert 0.1 < inside.mean() < 0.9, inside.mean()
    gl = _render_gl(tmp, {m: _gl_scene(meshes, m) for m in ("smooth", "centroid", "provoking")})
    return tmp, meshes, xml, inner, tri, gl


def _figures(label, got, want, inner) -> dict:
    """The comparison's figures on interior pixels (relative: to max(|GL|, 1e-3));
    ``all_pixels_max_abs`` includes edges, silhouettes and background (not asserted)."""
    diff = np.abs(got - want)
    d = diff[inner]
    rel = d / np.maximum(np.abs(want[inner]), 1e-3)
    return {
        "case": label,
        "interior_pixels": int(inner.sum()),
        "max_abs": float(d.max()),
        "max_rel": float(rel.max()),
        "mean_abs": float(d.mean()),
        "max_value": float(want[inner].max()),
        "all_pixels": int(inner.size),
        "all_pixels_max_abs": float(diff.max()),
    }


def _report(fig: dict):
    path = os.environ.get("OSMESA_REPORT")
    if path:
        rows = json.loads(Path(path).read_text()) if Path(path).exists() else []
        Path(path).write_text(json.dumps([*rows, fig], indent=1))
    print(fig)


def test_gouraud_equals_opengl_fixed_function(gl_case):
    tmp, meshes, xml, inner, tri, gl = gl_case
    gl = gl["smooth"]
    local = _render_local(xml, tmp, "gouraud")
    # coverage agrees away from edges, and the comparison sees every kind of surface
    assert np.all(np.abs(gl[..., 3][inner] - 1) < 1e-6)  # GL exponent = d_cm's exponent, 1
    shapes = np.unique(tri[inner] >> 32)
    assert len(shapes) == len(meshes), shapes
    want = gl[..., :3].astype(np.float64)
    fig = _figures("gouraud", local, want, inner)
    _report(fig)
    assert fig["interior_pixels"] > 0.3 * (tri >= 0).sum()
    # back faces: the inside of the one-sided bowl is black in both, the two-sided one lit
    assert np.any(inner & (want.sum(-1) == 0)) and fig["max_value"] > 1.0
    assert fig["max_abs"] <= GL_ATOL, fig


def test_flat_equals_opengl_flat_lit_at_the_centroid(gl_case):
    tmp, meshes, xml, inner, tri, gl = gl_case
    local = _render_local(xml, tmp, "flat")
    centroid = gl["centroid"][..., :3]
    fig = _figures("flat (GL_FLAT, centroid provoking)", local, centroid, inner)
    _report(fig)
    assert fig["max_abs"] <= GL_ATOL, fig
    # plain GL_FLAT lights the last vertex instead: a different image
    provoking = gl["provoking"][..., :3]
    fig_p = _figures("flat vs plain GL_FLAT (last vertex provoking)", local, provoking, inner)
    _report(fig_p)
    assert fig_p["max_abs"] > 100 * GL_ATOL, fig_p
