"""Render a triangle-mesh scene with OpenGL 2.1's fixed-function lighting.

Mesa's off-screen OpenGL (OSMesa, llvmpipe) through PyOpenGL, into a float32
RGBA framebuffer with colour clamping off (``ARB_color_buffer_float``), so
the pixels are the lighting equation of OpenGL 2.1 §2.14.1 evaluated per
vertex and interpolated by the rasterizer (§3.5.1), unclamped and
unquantized. The scene is given in OpenGL's own terms (light colours,
attenuation, spot exponent and cutoff, materials); the test that calls this
script owns the correspondence with localillum's model.

Run as a separate process (``python gl_fixed_function.py SCENE.json OUT.npy
[SCENE.json OUT.npy ...]``) so that Mesa's LLVM and ``PYOPENGL_PLATFORM``
never meet Dr.Jit's. Exit status 0: each OUT.npy holds (H, W, 4) float32,
row 0 at the top (as Mitsuba's film), alpha 1 where a triangle was drawn.
Exit status 3: OSMesa or PyOpenGL is unavailable; stderr says why in one
line.

SCENE.json::

    {"width": W, "height": H,
     "camera": {"origin": [x, y, z], "target": [...], "up": [...],
                "fov_x": degrees, "near": n, "far": f},
     "global_ambient": [r, g, b],                 # GL_LIGHT_MODEL_AMBIENT
     "lights": [{"position": [x, y, z, w],        # w = 0: directional
                 "ambient": rgb, "diffuse": rgb, "specular": rgb,
                 "attenuation": [k_c, k_l, k_q],
                 "spot_direction": [x, y, z], "spot_exponent": e,
                 "spot_cutoff": degrees (180: no cone)}],
     "objects": [{"positions": [[x, y, z], ...], "normals": [[...], ...],
                  "faces": [[i, j, k], ...], "shade_model": "smooth" | "flat",
                  "front": {"ambient": rgb, "diffuse": rgb, "specular": rgb,
                            "shininess": s},
                  "back": {...}}]}

World coordinates throughout: the modelview matrix is the camera's
look-at (a rigid motion, so lengths and angles are those of world space) and
lights are specified after it is loaded, as OpenGL requires.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

UNAVAILABLE = 3


def _unavailable(why: str):
    print(f"OSMesa unavailable: {why}", file=sys.stderr)
    sys.exit(UNAVAILABLE)


def look_at(origin, target, up) -> np.ndarray:
    """gluLookAt's matrix (world → eye: the eye at 0 looking along −z, y up)."""
    o, t, u = (np.asarray(x, np.float64) for x in (origin, target, up))
    f = (t - o) / np.linalg.norm(t - o)
    s = np.cross(f, u)
    s /= np.linalg.norm(s)
    u2 = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u2, -f
    m[:3, 3] = -m[:3, :3] @ o
    return m


def frustum(fov_x: float, width: int, height: int, near: float, far: float) -> np.ndarray:
    """glFrustum's matrix for a horizontal field of view ``fov_x`` [deg]
    (Mitsuba's ``fov_axis="x"``): tan(fov_y/2) = tan(fov_x/2)·H/W."""
    r = near * np.tan(np.radians(fov_x) / 2)
    t = r * height / width
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = near / r, near / t
    m[2, 2], m[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
    m[3, 2] = -1
    return m


def render(scene: dict) -> np.ndarray:
    os.environ["PYOPENGL_PLATFORM"] = "osmesa"
    try:
        from OpenGL import GL, arrays, osmesa
        from OpenGL.GL.ARB import color_buffer_float as cbf
    except Exception as e:  # ImportError, or PyOpenGL's own error when libOSMesa is missing
        _unavailable(f"{type(e).__name__}: {e}")
    w, h = int(scene["width"]), int(scene["height"])
    try:
        ctx = osmesa.OSMesaCreateContextExt(osmesa.OSMESA_RGBA, 24, 0, 0, None)
    except Exception as e:
        _unavailable(f"OSMesaCreateContextExt: {e}")
    if not ctx:
        _unavailable("OSMesaCreateContextExt returned no context")
    buf = arrays.GLfloatArray.zeros((h, w, 4))
    if not osmesa.OSMesaMakeCurrent(ctx, buf, GL.GL_FLOAT, w, h):
        _unavailable("OSMesaMakeCurrent with a GL_FLOAT buffer failed")
    if b"GL_ARB_color_buffer_float" not in GL.glGetString(GL.GL_EXTENSIONS):
        _unavailable("no GL_ARB_color_buffer_float (colours would be clamped to [0, 1])")
    for target in (
        cbf.GL_CLAMP_VERTEX_COLOR_ARB,
        cbf.GL_CLAMP_FRAGMENT_COLOR_ARB,
        cbf.GL_CLAMP_READ_COLOR_ARB,
    ):
        cbf.glClampColorARB(target, GL.GL_FALSE)

    cam = scene["camera"]
    GL.glViewport(0, 0, w, h)
    GL.glMatrixMode(GL.GL_PROJECTION)
    proj = frustum(cam["fov_x"], w, h, cam["near"], cam["far"])
    GL.glLoadMatrixd(proj.T.ravel())  # OpenGL reads column-major
    GL.glMatrixMode(GL.GL_MODELVIEW)
    GL.glLoadMatrixd(look_at(cam["origin"], cam["target"], cam["up"]).T.ravel())

    GL.glClearColor(0, 0, 0, 0)
    GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
    GL.glEnable(GL.GL_DEPTH_TEST)
    GL.glDepthFunc(GL.GL_LESS)
    GL.glDisable(GL.GL_CULL_FACE)
    GL.glDisable(GL.GL_DITHER)
    GL.glFrontFace(GL.GL_CCW)
    GL.glProvokingVertex(GL.GL_LAST_VERTEX_CONVENTION)
    GL.glEnable(GL.GL_LIGHTING)
    GL.glEnable(GL.GL_NORMALIZE)
    GL.glLightModeli(GL.GL_LIGHT_MODEL_LOCAL_VIEWER, GL.GL_TRUE)
    GL.glLightModeli(GL.GL_LIGHT_MODEL_TWO_SIDE, GL.GL_TRUE)
    GL.glLightModeli(GL.GL_LIGHT_MODEL_COLOR_CONTROL, GL.GL_SINGLE_COLOR)
    GL.glLightModelfv(GL.GL_LIGHT_MODEL_AMBIENT, [*scene["global_ambient"], 1.0])

    lights, max_lights = scene["lights"], int(GL.glGetIntegerv(GL.GL_MAX_LIGHTS))
    if len(lights) > max_lights:
        raise ValueError(f"{len(lights)} lights: this OpenGL has {max_lights}")
    for k, light in enumerate(lights):
        L = GL.GL_LIGHT0 + k
        GL.glEnable(L)
        GL.glLightfv(L, GL.GL_POSITION, light["position"])  # transformed by the modelview
        for name, key in ((GL.GL_AMBIENT, "ambient"), (GL.GL_DIFFUSE, "diffuse")):
            GL.glLightfv(L, name, [*light[key], 1.0])
        GL.glLightfv(L, GL.GL_SPECULAR, [*light["specular"], 1.0])
        c, lin, q = light.get("attenuation", (1.0, 0.0, 0.0))
        GL.glLightf(L, GL.GL_CONSTANT_ATTENUATION, c)
        GL.glLightf(L, GL.GL_LINEAR_ATTENUATION, lin)
        GL.glLightf(L, GL.GL_QUADRATIC_ATTENUATION, q)
        GL.glLightfv(L, GL.GL_SPOT_DIRECTION, light.get("spot_direction", (0.0, 0.0, -1.0)))
        GL.glLightf(L, GL.GL_SPOT_EXPONENT, light.get("spot_exponent", 0.0))
        GL.glLightf(L, GL.GL_SPOT_CUTOFF, light.get("spot_cutoff", 180.0))

    GL.glEnableClientState(GL.GL_VERTEX_ARRAY)
    GL.glEnableClientState(GL.GL_NORMAL_ARRAY)
    for obj in scene["objects"]:
        GL.glShadeModel(GL.GL_FLAT if obj.get("shade_model") == "flat" else GL.GL_SMOOTH)
        for face, key in ((GL.GL_FRONT, "front"), (GL.GL_BACK, "back")):
            m = obj[key]
            GL.glMaterialfv(face, GL.GL_AMBIENT, [*m["ambient"], 1.0])
            GL.glMaterialfv(face, GL.GL_DIFFUSE, [*m["diffuse"], 1.0])
            GL.glMaterialfv(face, GL.GL_SPECULAR, [*m["specular"], 1.0])
            GL.glMaterialfv(face, GL.GL_EMISSION, [0.0, 0.0, 0.0, 1.0])
            GL.glMaterialf(face, GL.GL_SHININESS, m["shininess"])
        P = np.ascontiguousarray(obj["positions"], np.float32)
        N = np.ascontiguousarray(obj["normals"], np.float32)
        F = np.ascontiguousarray(obj["faces"], np.uint32)
        GL.glVertexPointer(3, GL.GL_FLOAT, 0, P)
        GL.glNormalPointer(GL.GL_FLOAT, 0, N)
        GL.glDrawElements(GL.GL_TRIANGLES, F.size, GL.GL_UNSIGNED_INT, F)
    GL.glFinish()
    err = GL.glGetError()
    if err != GL.GL_NO_ERROR:
        raise RuntimeError(f"OpenGL error {err:#x}")
    img = np.array(buf, np.float32).reshape(h, w, 4)[::-1].copy()  # OSMesa: row 0 at the bottom
    osmesa.OSMesaDestroyContext(ctx)
    return img


def main(argv: list[str]) -> int:
    if not argv or len(argv) % 2:
        print(
            "usage: gl_fixed_function.py SCENE.json OUT.npy [SCENE.json OUT.npy ...]",
            file=sys.stderr,
        )
        return 2
    for spec, out in zip(argv[::2], argv[1::2]):
        with open(spec) as f:
            scene = json.load(f)
        np.save(out, render(scene))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
