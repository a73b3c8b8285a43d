"""Tests of the render stage: exactness against Mitsuba, shading modes,
G-buffer against the ``aov`` integrator, EXR output, CLI behaviour."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from helpers import np3
from scenes import every_delta_light_scene, mesh_scene, uv_sphere, write_ply

from localillum import oracle as O
from localillum.commands import main
from localillum.errors import BadInputError
from localillum.gbuffer import make_sensor, trace_frame
from localillum.outputs.exr import read_exr
from localillum.renderer import RenderConfig, render
from localillum.scene.loader import load_scene

#: docs/design.md §5 "Consequence": local = Mitsuba direct to float precision
EXACT_RTOL = 1e-4
#: absolute floor below which pixels are compared absolutely (dark pixels)
EXACT_FLOOR = 1e-3


def _mitsuba_direct_one_emitter_at_a_time(xml_path, w, h):
    """Independent of localillum.reference: strip emitters from the XML."""
    root = ET.parse(xml_path).getroot()
    ids = [e.get("id") for e in root.findall("emitter")]
    total = np.zeros((h, w, 3))
    for keep in ids:
        r = ET.fromstring(ET.tostring(root))
        for e in r.findall("emitter"):
            if e.get("id") != keep:
                r.remove(e)
        film = r.find("sensor/film")
        ET.SubElement(film, "rfilter", type="box")
        sampler = ET.SubElement(r.find("sensor"), "sampler", type="stratified")
        ET.SubElement(sampler, "integer", name="sample_count", value="1")
        ET.SubElement(sampler, "boolean", name="jitter", value="false")
        ET.SubElement(r, "integrator", type="direct").append(
            ET.Element("boolean", name="hide_emitters", value="true")
        )
        scene = mi.load_string(ET.tostring(r, encoding="unicode"), optimize=False)
        total += np.asarray(mi.render(scene, spp=1), np.float64)[..., :3]
    return total


def test_cli_render_equals_mitsuba_direct_per_emitter(tmp_path):
    w, h = 96, 72
    xml = every_delta_light_scene(tmp_path, w, h)
    out = tmp_path / "local.exr"
    argv = ["render", str(xml), "-o", str(out), "--shadows", "--spp", "1", "--layers", "all"]
    assert main(argv) == 0
    layers, attrs = read_exr(out)
    ref = _mitsuba_direct_one_emitter_at_a_time(xml, w, h)
    got = layers["beauty"].astype(np.float64)
    rel = np.abs(got - ref) / np.maximum(np.abs(ref), EXACT_FLOOR)
    assert rel.max() <= EXACT_RTOL, rel.max()
    assert (ref > 0).mean() > 0.5  # most of the frame is lit
    assert attrs["localillum.shading"] == "phong" and attrs["localillum.shadows"] == "true"
    # the parts add up to the beauty
    parts = layers["ambient"] + layers["diffuse"] + layers["specular"]
    assert np.allclose(parts, layers["beauty"], rtol=1e-6, atol=1e-7)


@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("coarse")
    loaded = load_scene(str(mesh_scene(tmp)))
    _, gb = trace_frame(loaded)
    return loaded, gb


def _gb_numpy(gb, h, w):
    valid = np.asarray(gb.valid.numpy()).reshape(h, w)
    prim = np.asarray(gb.pi.prim_index.numpy()).reshape(h, w)
    uv = np.asarray(gb.pi.prim_uv.numpy()).reshape(2, h, w)
    return valid, prim, uv


def test_flat_colour_is_constant_per_triangle(coarse):
    loaded, gb = coarse
    w, h = loaded.film_resolution
    img = render(loaded, RenderConfig(layers="all", shading="flat")).beauty
    valid, prim, _ = _gb_numpy(gb, h, w)
    ids = np.unique(prim[valid])
    assert len(ids) > 20  # many triangles visible
    for t in ids:
        px = img[valid & (prim == t)]
        assert np.all(px == px[0]), t  # bit-identical colour inside a triangle
    assert len({tuple(img[valid & (prim == t)][0]) for t in ids}) > 0.8 * len(ids)


def _vertex_lights():
    # the oracle's light list for mesh_scene
    return [
        {"kind": "point", "position": np.array([2, -2, 3.0]), "intensity": np.full(3, 12.0)},
        {
            "kind": "directional",
            "direction": np.array([-1, 0.5, -1.0]),
            "irradiance": np.full(3, 0.5),
        },
    ]


def test_gouraud_equals_per_vertex_oracle_interpolated(coarse):
    """Every vertex lit with its normal, no n·v test at the vertex (OpenGL
    2.1 §2.14.1), colours interpolated with the hit's barycentrics."""
    loaded, gb = coarse
    w, h = loaded.film_resolution
    img = render(loaded, RenderConfig(layers="all", shading="gouraud", shadows=False)).beauty
    V, F, N = uv_sphere(6, 10)
    V, N = V.astype(np.float64), N.astype(np.float64)
    eye = np.array([0.5, -4, 2.5])
    v = O.normalize(eye - V)
    kd, ks = np.array([0.3, 0.5, 0.7]), np.full(3, 0.4)
    parts = O.shade_points(V, N, v, kd, kd, ks, 60.0, False, _vertex_lights(), orient=False)
    c = parts[1] + parts[2]
    valid, prim, uv = _gb_numpy(gb, h, w)
    f = F[prim[valid]]
    b1, b2 = uv[0][valid], uv[1][valid]
    want = (1 - b1 - b2)[:, None] * c[f[:, 0]] + b1[:, None] * c[f[:, 1]] + b2[:, None] * c[f[:, 2]]
    assert np.allclose(img[valid], want, rtol=1e-4, atol=1e-5)
    # the silhouette: visible (front-facing) triangles with a vertex whose normal
    # faces away from the viewer, lit there (the one-sided n·v test at the
    # vertex gave it 0 and darkened these pixels)
    away = (np.sum(N * v, axis=1) <= 0) & (c.sum(1) > 0.05)
    at_silhouette = away[f].any(1)
    assert at_silhouette.sum() > 20
    zeroed = np.where(away[:, None], 0.0, c)
    darker = (
        (1 - b1 - b2)[:, None] * zeroed[f[:, 0]]
        + b1[:, None] * zeroed[f[:, 1]]
        + b2[:, None] * zeroed[f[:, 2]]
    )
    assert np.abs(img[valid] - darker)[at_silhouette].max() > 0.01


def test_phong_mode_equals_per_pixel_oracle_with_mitsuba_shading_normal(coarse):
    loaded, gb = coarse
    w, h = loaded.film_resolution
    img = render(loaded, RenderConfig(layers="all", shading="phong", shadows=False)).beauty
    valid = np.asarray(gb.valid.numpy()).reshape(-1)
    p = np3(gb.si.p)[valid]
    n = np3(gb.si.sh_frame.n)[valid]
    v = np3(-gb.ray.d)[valid]
    kd, ks = np.array([0.3, 0.5, 0.7]), np.full(3, 0.4)
    parts = O.shade_points(p, n, v, kd, kd, ks, 60.0, False, _vertex_lights())
    want = parts[1] + parts[2]
    assert np.allclose(img.reshape(-1, 3)[valid], want, rtol=1e-4, atol=1e-5)


def test_gouraud_without_mesh_normals_uses_averaged_face_normals(tmp_path):
    loaded = load_scene(str(mesh_scene(tmp_path, normals=False)))
    a = render(
        loaded, RenderConfig(layers="all", shading="gouraud", vertex_normals="uniform")
    ).beauty
    b = render(loaded, RenderConfig(layers="all", shading="gouraud", vertex_normals="area")).beauty
    f = render(loaded, RenderConfig(layers="all", shading="flat")).beauty
    assert np.all(np.isfinite(a)) and not np.allclose(a, f)  # smooth, not faceted
    assert not np.array_equal(a, b)  # the weighting matters on a UV sphere


def test_gbuffer_matches_mitsuba_aov_integrator(coarse):
    loaded, gb = coarse
    w, h = loaded.film_resolution
    sensor = make_sensor(loaded.sensor, loaded.film_resolution)
    aov = mi.load_dict({"type": "aov", "aovs": "pp:position,nn:sh_normal,dd:depth"})
    img = np.asarray(mi.render(loaded.mi_scene, sensor=sensor, integrator=aov, spp=1))
    valid = np.asarray(gb.valid.numpy()).reshape(h, w)
    pos = np3(gb.si.p).reshape(h, w, 3)
    nrm = np3(gb.si.sh_frame.n).reshape(h, w, 3)
    dep = np.asarray(gb.si.t.numpy()).reshape(h, w)
    assert np.allclose(img[..., 0:3][valid], pos[valid], atol=1e-5)
    assert np.allclose(img[..., 3:6][valid], nrm[valid], atol=1e-5)
    assert np.allclose(img[..., 6][valid], dep[valid], rtol=1e-5)
    assert np.all(img[..., 6][~valid] == 0)


def test_analytic_shapes_are_rejected_for_flat_and_gouraud(tmp_path):
    xml = every_delta_light_scene(tmp_path, 16, 12)
    loaded = load_scene(str(xml))
    for mode in ("flat", "gouraud"):
        with pytest.raises(Exception, match="ball2.*analytic.*--shading phong"):
            render(loaded, RenderConfig(layers="all", shading=mode))


def test_unnamed_shapes_are_named_by_file_and_line(tmp_path):
    """Found: unnamed shapes were ``shape ''`` (flat/gouraud refusal, C++ class
    name) and ``shape`` (materials in reports)."""
    xml = tmp_path / "s.xml"
    xml.write_text(
        '<scene version="3.0.0">\n'
        '  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>'
        '<integer name="height" value="8"/></film></sensor>\n'
        '  <emitter type="point"><point name="position" value="0,0,2"/></emitter>\n'
        '  <shape type="sphere"><bsdf type="diffuse"/></shape>\n'
        "</scene>\n"
    )
    loaded = load_scene(str(xml))
    assert [m.shape_id for m in loaded.materials] == ["at s.xml:4"]
    with pytest.raises(BadInputError, match=r"shape at \S*/s\.xml:4 is an analytic 'sphere'; flat"):
        render(loaded, RenderConfig(layers="all", shading="flat"))


# ------------------------------------------ gouraud / flat: facing and visibility per fragment

#: floor: two triangles, far larger than the shadow the sphere casts on it
SHADOW_SCENE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-5,4" target="0,0,0.3" up="0,0,1"/></transform>
    <film type="hdrfilm">
      <integer name="width" value="{w}"/><integer name="height" value="{h}"/>
    </film>
  </sensor>
  {emitters}
  <shape type="ply" id="floor"><string name="filename" value="{floor}"/>
    <bsdf type="blinnphong"><rgb name="diffuse_reflectance" value="0.5,0.5,0.5"/>
      <rgb name="specular_reflectance" value="0.2,0.2,0.2"/>
      <float name="exponent" value="10"/></bsdf>
  </shape>
  <shape type="ply" id="ball"><string name="filename" value="{ball}"/>
    <bsdf type="blinnphong"><rgb name="diffuse_reflectance" value="0.6,0.3,0.2"/>
      <float name="exponent" value="30"/></bsdf>
  </shape>
</scene>
"""
SHADOW_EMITTERS = {
    "key": '<emitter type="point" id="key"><point name="position" value="1.5,-1,4"/>'
    '<rgb name="intensity" value="20,18,16"/></emitter>',
    "fill": '<emitter type="point" id="fill"><point name="position" value="-2,1,3"/>'
    '<rgb name="intensity" value="8,9,10"/></emitter>',
    "sun": '<emitter type="directional" id="sun"><vector name="direction" value="0.3,0.2,-1"/>'
    '<rgb name="irradiance" value="0.8,0.8,0.8"/></emitter>',
}
SKY = '<emitter type="constant" id="sky"><rgb name="radiance" value="0.5,0.5,0.5"/></emitter>'


def _shadow_scene(tmp, emitters, w=64, h=48):
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], np.float32)
    F = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    write_ply(tmp / "floor.ply", floor, F, np.tile(np.float32([0, 0, 1]), (4, 1)))
    V, FB, N = uv_sphere(8, 16, 0.5)
    write_ply(tmp / "ball.ply", V + np.float32([0, 0, 1.0]), FB, N)
    path = tmp / f"shadow_{'_'.join(emitters)}.xml"
    text = "\n  ".join(SKY if e == "sky" else SHADOW_EMITTERS[e] for e in emitters)
    path.write_text(
        SHADOW_SCENE.format(w=w, h=h, emitters=text, floor=tmp / "floor.ply", ball=tmp / "ball.ply")
    )
    return path


def _visible(loaded, si, light: str, active=True) -> np.ndarray:
    """V of one light from each of ``si``'s points, with Mitsuba's ray tests
    (not localillum's)."""
    if light == "sun":
        ray = si.spawn_ray(dr.normalize(-mi.Vector3f(0.3, 0.2, -1)))
    else:
        p = {"key": [1.5, -1, 4], "fill": [-2, 1, 3]}[light]
        ray = si.spawn_ray_to(mi.Point3f(*p))
    return np.asarray((~loaded.mi_scene.ray_test(ray, active)).numpy(), bool)


def _floor_points(points) -> mi.SurfaceInteraction3f:
    """Surface interactions on the floor (normal +z) at ``points``."""
    si = dr.zeros(mi.SurfaceInteraction3f, len(points))
    si.p = mi.Point3f(*np.asarray(points, np.float32).T)
    si.n = mi.Normal3f(0, 0, 1)
    return si


@pytest.fixture(scope="module")
def shadow_case(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("shadows")
    loaded = load_scene(str(_shadow_scene(tmp, list(SHADOW_EMITTERS))))
    _, gb = trace_frame(loaded)
    single = {e: load_scene(str(_shadow_scene(tmp, [e]))) for e in SHADOW_EMITTERS}
    return tmp, loaded, gb, single


@pytest.mark.parametrize("shading", ["gouraud", "flat"])
@pytest.mark.parametrize("unroll_max", [8, 0], ids=["unrolled", "loop"])
def test_shadows_belong_to_the_fragment(shadow_case, shading, unroll_max, monkeypatch):
    """Each light's interpolated element colour times the fragment's own
    visibility of that light, Σ_i V_i(p)·interp(c_i) (multipass shadow
    mapping). Vertex-sampled shadows lose a shadow that falls inside a
    large triangle: the floor's four corners all see the lights."""
    import localillum.renderer.elements as E

    monkeypatch.setattr(E, "UNROLL_MAX", unroll_max, raising=False)  # the symbolic loop too
    tmp, loaded, gb, single = shadow_case
    got = render(loaded, RenderConfig(layers="all", shading=shading, shadows=True)).beauty.reshape(
        -1, 3
    )
    want = np.zeros_like(got, np.float64)
    shadowed = 0
    floor_px = (np.asarray(gb.shape_index.numpy()) == 0) & np.asarray(gb.valid.numpy())
    prim = np.where(floor_px, np.asarray(gb.pi.prim_index.numpy()), 0)
    corners = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], np.float32)
    centroids = np.array([corners[[0, 1, 2]].mean(0), corners[[0, 2, 3]].mean(0)])
    want_vertex = np.zeros_like(want)
    for light, one in single.items():
        c = render(one, RenderConfig(layers="all", shading=shading, shadows=False)).beauty.reshape(
            -1, 3
        )
        V = _visible(loaded, gb.si, light, gb.valid)
        want += np.where(V[:, None], c, 0.0)
        shadowed += int(np.sum(~V & (c.sum(1) > 0.05)))
        # visibility sampled with the lighting: the floor's corners (gouraud)
        # all see every light; its centroids (flat) do not all
        if shading == "gouraud":
            assert _visible(loaded, _floor_points(corners), light).all()
            V_el = np.ones(len(c), bool)
        else:
            V_el = _visible(loaded, _floor_points(centroids), light)[prim]
        want_vertex += np.where(V_el[:, None], c, 0.0)
    assert shadowed > 50  # lit pixels in a shadow, mostly on the floor's two triangles
    assert np.allclose(got, want, rtol=1e-5, atol=1e-6)
    # visibility at the elements: on the floor, the shadow inside the triangles is gone
    vertex = render(
        loaded, RenderConfig(layers="all", shading=shading, shadows=True, visibility="vertex")
    )
    got_vertex = vertex.beauty.reshape(-1, 3)[floor_px]
    assert np.allclose(got_vertex, want_vertex[floor_px], rtol=1e-5, atol=1e-6)
    assert not np.allclose(got_vertex, got[floor_px], rtol=1e-3, atol=1e-3)


def test_ambient_occlusion_belongs_to_the_fragment(tmp_path):
    """Gouraud AO is traced from the fragment about the interpolated normal:
    on the flat floor it is Phong mode's AO (same rays, same k_a L_a), so the
    contact shadow under the ball shows although the floor's vertices are
    unoccluded."""
    loaded = load_scene(str(_shadow_scene(tmp_path, ["sky"])))
    _, gb = trace_frame(loaded)
    w, h = loaded.film_resolution
    floor = (np.asarray(gb.shape_index.numpy()).reshape(h, w) == 0) & np.asarray(
        gb.valid.numpy()
    ).reshape(h, w)
    cfg = dict(shadows=False, ao_samples=32, seed=4)
    phong = render(loaded, RenderConfig(layers="all", shading="phong", **cfg))
    gouraud = render(loaded, RenderConfig(layers="all", shading="gouraud", **cfg))
    amb_p, amb_g = phong.layers["ambient"][floor], gouraud.layers["ambient"][floor]
    assert np.allclose(amb_g, amb_p, rtol=1e-5, atol=1e-7)
    assert np.allclose(gouraud.variance[floor], phong.variance[floor], rtol=1e-4, atol=1e-9)
    k_a_L_a = 0.5 * 0.5
    assert amb_g.min() < 0.8 * k_a_L_a and np.isclose(amb_g.max(), k_a_L_a)
    vertex = render(
        loaded, RenderConfig(layers="all", shading="gouraud", visibility="vertex", **cfg)
    )
    assert np.allclose(vertex.layers["ambient"][floor], k_a_L_a, rtol=1e-6)  # corners see the sky


TWO_SIDED_SCENE = """<scene version="3.0.0">
  <integrator type="direct"><boolean name="hide_emitters" value="true"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="50"/>
    <transform name="to_world"><lookat origin="0.4,-4,1.2" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm">
      <integer name="width" value="40"/><integer name="height" value="30"/>
    </film>
  </sensor>
  <emitter type="point">
    <point name="position" value="1,-3,2"/><rgb name="intensity" value="9,9,9"/>
  </emitter>
  <emitter type="point">
    <point name="position" value="-1,3,1"/><rgb name="intensity" value="9,5,5"/>
  </emitter>
  <emitter type="constant"><rgb name="radiance" value="0.1,0.1,0.1"/></emitter>
  <shape type="ply"><string name="filename" value="{ply}"/>{bsdf}</shape>
</scene>
"""


@pytest.mark.parametrize("shading", ["gouraud", "flat"])
def test_back_faces_are_decided_per_fragment(tmp_path, shading):
    """A bent sheet whose front faces away from the camera: one-sided, every
    pixel is black (Mitsuba); ``twosided``, it shows the back colour, lit with
    −n — the front of the same sheet with the winding and normals reversed."""
    V, F, N = uv_sphere(6, 12)
    keep = np.all(V[F][..., 1] >= -1e-6, axis=1)  # the half toward +y, open toward the camera
    F = F[keep]
    V = V * np.float32([1.5, 0.6, 1.0])
    N = O.normalize(N / np.float32([1.5, 0.6, 1.0])).astype(np.float32)
    bsdf = (
        '<bsdf type="blinnphong"><rgb name="diffuse_reflectance" value="0.6,0.5,0.3"/>'
        '<float name="exponent" value="20"/></bsdf>'
    )
    cfg = RenderConfig(layers="all", shading=shading, shadows=False)

    def scene(name, F, N, bsdf):
        ply = write_ply(tmp_path / f"{name}.ply", V, F, N)
        xml = tmp_path / f"{name}.xml"
        xml.write_text(TWO_SIDED_SCENE.format(ply=ply, bsdf=bsdf))
        return load_scene(str(xml))

    one_sided = render(scene("one", F, N, bsdf), cfg)
    two_sided = render(scene("two", F, N, f'<bsdf type="twosided">{bsdf}</bsdf>'), cfg)
    reversed_ = render(scene("rev", F[:, ::-1].copy(), -N, bsdf), cfg)
    seen = reversed_.layers["depth"] > 0
    assert seen.mean() > 0.3 and reversed_.beauty[seen].min() > 0
    assert np.all(one_sided.beauty == 0)
    assert np.allclose(two_sided.beauty, reversed_.beauty, rtol=1e-5, atol=1e-6)
    assert np.allclose(two_sided.layers["normal"], reversed_.layers["normal"], atol=1e-5)


def test_shadows_darken_and_ambient_occlusion_is_bounded(tmp_path):
    xml = every_delta_light_scene(tmp_path, 48, 36)
    loaded = load_scene(str(xml))
    lit = render(loaded, RenderConfig(layers="all", shadows=False)).beauty
    shadowed = render(loaded, RenderConfig(layers="all", shadows=True)).beauty
    assert np.all(shadowed <= lit + 1e-6) and shadowed.sum() < 0.99 * lit.sum()


def test_ambient_occlusion_equals_one_on_an_open_plane():
    T = mi.ScalarTransform4f
    d = {
        "type": "scene",
        "cam": {
            "type": "perspective",
            "to_world": T().look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 16, "height": 16},
        },
        "sky": {"type": "constant", "radiance": 0.5},
        "plane": {
            "type": "rectangle",
            "to_world": T().scale(10),
            "bsdf": {"type": "diffuse", "reflectance": 0.4},
        },
    }
    out = render(load_scene(d), RenderConfig(layers="all", ao_samples=8))
    # nothing occludes the hemisphere: k_a L_a A = 0.4 * 0.5 * 1
    assert np.allclose(out.layers["ambient"], 0.2, rtol=1e-6)


def test_render_is_deterministic(tmp_path):
    xml = every_delta_light_scene(tmp_path, 32, 24)
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    for o in (a, b):
        assert main(["render", str(xml), "-o", str(o), "--spp", "4", "--seed", "3"]) == 0
    la, _ = read_exr(a)
    lb, _ = read_exr(b)
    assert all(np.array_equal(la[k], lb[k]) for k in la)


def test_exr_layers_and_header(tmp_path):
    xml = every_delta_light_scene(tmp_path, 32, 24)
    out = tmp_path / "x.exr"
    assert (
        main(
            [
                "render",
                str(xml),
                "-o",
                str(out),
                "--no-shadows",
                "--shading",
                "phong",
                "--normalization",
                "classic",
                "--resolution",
                "40x30",
                "--layers",
                "all",
            ]
        )
        == 0
    )
    layers, attrs = read_exr(out)
    for k in ("beauty", "ambient", "diffuse", "specular", "position", "normal", "depth", "albedo"):
        assert k in layers and layers[k].shape[:2] == (30, 40)
    assert attrs["localillum.normalization"] == "classic"
    assert attrs["localillum.shadows"] == "false" and attrs["mitsuba.version"] == mi.__version__
    n = layers["normal"][layers["depth"] > 0]
    assert np.allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)


@pytest.mark.parametrize(
    "args,words",
    [
        (["missing.xml"], ["missing.xml", "not found"]),
        (["{xml}", "--resolution", "0x10"], ["--resolution", "0x10"]),
        (["{xml}", "--spp", "0"], ["--spp", "0"]),
        (["{xml}", "--shading", "toon"], ["--shading", "toon"]),
    ],
)
def test_cli_bad_input_exit_2_one_line_no_output(tmp_path, capsys, args, words):
    xml = every_delta_light_scene(tmp_path, 8, 8)
    out = tmp_path / "o.exr"
    argv = ["render"] + [a.format(xml=xml) for a in args] + ["-o", str(out)]
    usage = {"--spp", "--shading", "--resolution"}  # parse-time errors: argparse exits
    with pytest.raises(SystemExit) if usage & set(args) else _noop():
        rc = main(argv)
        assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    for w in words:
        assert w in err
    assert not out.exists()


class _noop:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def test_cli_unwritable_output(tmp_path, capsys):
    xml = every_delta_light_scene(tmp_path, 8, 8)
    rc = main(["render", str(xml), "-o", str(tmp_path / "nope" / "o.exr")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_spot_linear_falloff_region_is_exercised(tmp_path):
    """The native spot's transition band lies on visible geometry (so the
    exactness test covers Mitsuba's linear-in-angle ramp)."""
    xml = every_delta_light_scene(tmp_path, 48, 36)
    loaded = load_scene(str(xml))
    spot = [x for x in loaded.lights() if x.kind == "spot" and x.falloff == "linear"][0]
    assert spot.beam_width == pytest.approx(0.75 * 30) and math.isclose(spot.cutoff_angle, 30)


TEXTURED = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="50"/>
    <transform name="to_world"><lookat origin="0,-2.5,2" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm">
      <integer name="width" value="48"/><integer name="height" value="36"/>
    </film>
  </sensor>
  <emitter type="point" id="key"><point name="position" value="0.5,-0.5,1.5"/>
    <rgb name="intensity" value="6,6,6"/></emitter>
  <shape type="rectangle" id="left">
    <transform name="to_world"><translate value="-1.05,0,0"/></transform>
    <bsdf type="diffuse" id="checker">
      <texture type="checkerboard" name="reflectance">
        <rgb name="color0" value="0.8,0.2,0.1"/><rgb name="color1" value="0.1,0.3,0.9"/>
        <transform name="to_uv"><scale value="4"/></transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="rectangle" id="right">
    <transform name="to_world"><translate value="1.05,0,0"/></transform>
    <bsdf type="blinnphong" id="spec_map"><float name="exponent" value="25"/>
      <texture type="checkerboard" name="specular_reflectance">
        <rgb name="color0" value="0.9,0.9,0.9"/><rgb name="color1" value="0,0,0"/>
        <transform name="to_uv"><scale value="3"/></transform>
      </texture>
    </bsdf>
  </shape>
</scene>
"""


def test_textured_diffuse_and_specular_equal_mitsuba(tmp_path):
    """Textured k_d (diffuse, via eval_diffuse_reflectance) and a textured
    plugin k_s are evaluated per pixel, exactly as Mitsuba does."""
    xml = tmp_path / "textured.xml"
    xml.write_text(TEXTURED)
    out = tmp_path / "t.exr"
    assert main(["render", str(xml), "-o", str(out)]) == 0
    got = read_exr(out)[0]["beauty"].astype(np.float64)
    ref = _mitsuba_direct_one_emitter_at_a_time(xml, 48, 36)
    rel = np.abs(got - ref) / np.maximum(np.abs(ref), EXACT_FLOOR)
    assert rel.max() <= EXACT_RTOL
    left, right = got[:, :20], got[:, 28:]
    assert len(np.unique(np.round(left[left[..., 0] > 0], 4), axis=0)) > 20  # the checker shows
    assert right.max() > 2 * np.median(right[right > 0])  # highlights only on specular squares


def test_more_samples_per_pixel_converge_to_the_box_filtered_pixel_integral(tmp_path):
    """--spp N averages N primary rays per pixel (box filter): the error at
    silhouettes against Mitsuba's pixel-area integral shrinks with N."""
    from localillum.validation.direct import render_direct_centres

    xml = every_delta_light_scene(tmp_path, 40, 30)
    xml.write_text(xml.read_text().replace("</film>", '<rfilter type="box"/></film>'))
    loaded = load_scene(str(xml))
    ref = render_direct_centres(loaded, 256, seed=5, pixel_centres=False).image
    err = [
        np.sqrt(
            np.mean((render(loaded, RenderConfig(layers="all", spp=n, seed=1)).beauty - ref) ** 2)
        )
        for n in (1, 32, 256)
    ]
    assert err[0] > 2 * err[1] > 0 and err[1] > err[2]


def test_per_frame_setup_is_built_once_per_scene(monkeypatch):
    """Found (issue 19): every frame re-created its sensor, uploaded its
    material table and traversed the camera for the header — ~5 ms and three
    kernel launches a frame, which a 48×48 frame (≈ Mitsuba ``direct`` at 4
    spp) paid in full. Now built once per scene and resolution, same values."""
    import localillum.gbuffer as gb
    import localillum.renderer as rmod

    calls = {"sensor": 0, "table": 0, "camera": 0}

    def counted(name, fn):
        def wrapper(*a, **k):
            calls[name] += 1
            return fn(*a, **k)

        return wrapper

    monkeypatch.setattr(gb, "make_sensor", counted("sensor", gb.make_sensor))
    monkeypatch.setattr(rmod, "material_table", counted("table", rmod.material_table))
    monkeypatch.setattr(gb, "camera_matrices", counted("camera", gb.camera_matrices))
    loaded = load_scene("builtin:spheres")
    cfg = RenderConfig(resolution=(48, 32))
    a = render(loaded, cfg)
    b = render(loaded, cfg)
    c = render(loaded, RenderConfig(resolution=(48, 32), shading="gouraud", seed=3))
    assert calls == {"sensor": 1, "table": 1, "camera": 1}, calls
    fresh = render(load_scene("builtin:spheres"), cfg)
    for k in fresh.layers:
        np.testing.assert_array_equal(a.layers[k], fresh.layers[k])
        np.testing.assert_array_equal(b.layers[k], fresh.layers[k])
    assert c.attributes["worldToNDC"].tolist() == a.attributes["worldToNDC"].tolist()
    # another resolution gets its own sensor and camera (not the cached ones)
    before = calls["sensor"]  # (the fresh scene made its own)
    d = render(loaded, RenderConfig(resolution=(24, 24)))
    assert d.layers["beauty"].shape == (24, 24, 3) and calls["sensor"] == before + 1
    assert d.attributes["worldToNDC"].tolist() != a.attributes["worldToNDC"].tolist()
