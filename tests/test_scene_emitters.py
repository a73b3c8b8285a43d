"""Tests of localillum.scene.emitters: Mitsuba emitters → local lights.

Textured spots and projectors are left to Mitsuba's own ``sample_direction``
(checked per pixel against Mitsuba ``direct`` and, for the spot, against a
NumPy oracle of its documented texture lookup); area lights take their
(textured) radiance at each sample; the stratification is unbiased for any
K; ``directionalarea`` and participating media are what Mitsuba's ``direct``
makes of them, with a note.
"""

from __future__ import annotations

import math
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest
from helpers import np3, vec
from scenes import checker_texture, envmap_scene, textured_delta_light_scene

from localillum import oracle as O
from localillum.errors import BadInputError
from localillum.renderer import RenderConfig, render
from localillum.scene.emitters import SUPPORTED_EMITTERS, stratified_unit_square
from localillum.scene.loader import load_scene
from localillum.shading import model as M
from localillum.shading.lights import EmitterLight, SphereLight
from localillum.validation.direct import render_direct

#: docs/design.md §5: delta lights, plugin BSDFs → local = Mitsuba to float precision
EXACT_RTOL = 1e-4
#: pixels darker than this are compared absolutely
EXACT_FLOOR = 1e-3
#: float32 texture lookups and 1/d² against the float64 oracle
ORACLE_RTOL = 1e-5
#: float32 angle (Mitsuba's acos of the spot's cos θ) [rad]: a few ulp near 0.6 rad
ANGLE_EPS = 1e-6
#: Monte Carlo means: allowed deviation in standard errors
MC_SIGMAS = 5.0


def _xml(tmp: Path, body: str, w: int = 32, h: int = 24) -> Path:
    path = tmp / "scene.xml"
    path.write_text(
        f"""<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-5,4" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/>
    </film></sensor>
  <shape type="rectangle" id="ground"><transform name="to_world"><scale value="3"/></transform>
    <bsdf type="diffuse"/></shape>
  {body}
</scene>"""
    )
    return path


# ----------------------------------------------------------------- stratification


@pytest.mark.parametrize(
    "k, grid",
    [(1, (1, 1)), (2, (2, 1)), (3, None), (7, None), (12, (4, 3)), (64, (8, 8)), (128, (16, 8))],
)
def test_stratified_points_cover_the_square_once(k, grid):
    u = stratified_unit_square(k, seed=5)
    assert u.shape == (k, 2) and np.all((u >= 0) & (u < 1))
    if grid is not None:  # one point per cell of an n × m grid (n·m = K, m ≤ √K)
        n, m = grid
        cells = {(int(a * n), int(b * m)) for a, b in u}
        assert len(cells) == k
    else:  # a prime K: K-rooks, one point per row and per column
        assert len(set((u[:, 0] * k).astype(int))) == k
        assert len(set((u[:, 1] * k).astype(int))) == k
    assert np.array_equal(u, stratified_unit_square(k, seed=5))  # deterministic
    assert k == 1 or not np.array_equal(u, stratified_unit_square(k, seed=6))


@pytest.mark.parametrize("k", [2, 3, 5])
def test_area_samples_are_unbiased_for_any_count(tmp_path, k):
    """Found: K not a square left a g × g grid partly filled, so the samples
    of an area light crowded one side (K = 3: the mean v was 0.42, not 0.5)."""
    xml = _xml(
        tmp_path,
        """<shape type="rectangle" id="lamp">
    <transform name="to_world"><scale x="2" y="1"/><translate value="0,0,2"/></transform>
    <emitter type="area"><rgb name="radiance" value="1"/></emitter></shape>""",
    )
    loaded = load_scene(str(xml))
    (lamp,) = [e for e in loaded.emitters if e.kind == "area"]
    seeds = 400
    P = np.array([[x.position for x in lamp.lights(k, s)] for s in range(seeds)])
    mean = P.reshape(-1, 3).mean(axis=0)
    # a uniform point on [-2, 2] × [-1, 1]: σ = half-width/√3 per sample
    se = np.array([2, 1]) / math.sqrt(3) / math.sqrt(seeds * k)
    assert np.all(np.abs(mean[:2]) < MC_SIGMAS * se), (mean, se)


# ----------------------------------------------------------------- area lights


def _nearest(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-texel lookup of an (rows, cols, 3) image at uv in [0, 1)²
    (Mitsuba's bitmap: u along the columns, v along the rows from the top)."""
    rows, cols = img.shape[:2]
    x = np.clip(np.floor(uv[:, 0] * cols).astype(int), 0, cols - 1)
    y = np.clip(np.floor(uv[:, 1] * rows).astype(int), 0, rows - 1)
    return img[y, x]


def test_textured_area_light_samples_carry_the_radiance_at_their_point(tmp_path):
    tex = checker_texture(tmp_path / "lamp.exr", 4, 2, (0.3, 1.0))
    img = np.asarray(mi.Bitmap(str(tex)), np.float64)[..., :3]
    xml = _xml(
        tmp_path,
        f"""<shape type="rectangle" id="lamp">
    <transform name="to_world"><scale x="2" y="1"/><translate value="0,0,2"/></transform>
    <emitter type="area"><texture type="bitmap" name="radiance">
      <string name="filename" value="{tex}"/><string name="filter_type" value="nearest"/>
    </texture></emitter></shape>""",
    )
    loaded = load_scene(str(xml))  # used to be "a textured 'radiance' is not supported"
    (lamp,) = [e for e in loaded.emitters if e.kind == "area"]
    k, area = 64, 8.0
    lights = lamp.lights(k, seed=1)
    P = np.array([x.position for x in lights])
    # the rectangle's uv: (x, y) ∈ [-2, 2] × [-1, 1] → ((x + 2)/4, (y + 1)/2)
    uv = np.stack([(P[:, 0] + 2) / 4, (P[:, 1] + 1) / 2], axis=1)
    want = _nearest(img, uv) * area / k
    got = np.array([x.intensity for x in lights])
    on_edge = np.any(np.abs(uv * [4, 2] - np.round(uv * [4, 2])) < 1e-4, axis=1)
    assert np.allclose(got[~on_edge], want[~on_edge], rtol=ORACLE_RTOL)
    # the K samples' power estimates the texture's mean × area
    many = np.array([x.intensity for x in lamp.lights(1024, seed=2)]).sum(axis=0)
    assert np.allclose(many, img.reshape(-1, 3).mean(axis=0) * area, rtol=0.02)


# ----------------------------------------------------------------- delta emitters


def test_textured_spot_and_projectors_equal_mitsuba_direct(tmp_path):
    """Projectors and a textured spot (both refused before) through Mitsuba's
    own sample_direction: the local model equals Mitsuba per pixel."""
    loaded = load_scene(str(textured_delta_light_scene(tmp_path)))
    kinds = {e.key: e.kind for e in loaded.emitters}
    assert kinds == {"tspot": "spot", "proj": "projector", "plain_proj": "projector",
                     "warm": "point"}  # fmt: skip
    assert loaded.delta_only and not loaded.notes
    for key in ("tspot", "proj", "plain_proj"):
        (light,) = next(e for e in loaded.emitters if e.key == key).lights()
        assert isinstance(light, EmitterLight)
    got = render(loaded, RenderConfig(shadows=True)).beauty.astype(np.float64)
    ref = render_direct(loaded).image.astype(np.float64)
    rel = np.abs(got - ref) / np.maximum(np.abs(ref), EXACT_FLOOR)
    assert rel.max() <= EXACT_RTOL, rel.max()
    # every emitter lights part of the frame
    for key in kinds:
        assert render_direct(loaded, emitters=[key]).image.max() > 0.01, key


def test_textured_spot_light_term_matches_numpy_oracle(tmp_path, rng):
    """E = I · texture(uv) · falloff(θ) / d², with Mitsuba's spot uv
    (0.5 + 0.5·x/(z·tan θ_cut), same for y) in the light's frame."""
    tex = checker_texture(tmp_path / "t.exr", 8, 6)
    img = np.asarray(mi.Bitmap(str(tex)), np.float64)[..., :3]
    cutoff, beam, I = 35.0, 20.0, 30.0
    origin = np.array([1.0, -1.0, 4.0])
    to_world = mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])
    emitter = mi.load_dict(
        {
            "type": "spot",
            "to_world": to_world,
            "cutoff_angle": cutoff,
            "beam_width": beam,
            "intensity": {"type": "rgb", "value": [I, I, I]},
            "texture": {"type": "bitmap", "filename": str(tex), "filter_type": "nearest"},
        }
    )
    packed = M.pack_lights([EmitterLight(emitter, origin)])
    p = np.c_[rng.uniform(-2, 2, (4000, 2)), np.zeros(4000)]
    l, d, E, _ = M.light_sample(packed, "emitter", 0, vec(p, mi.Point3f))
    # oracle: the point in the light's frame
    Minv = np.asarray(to_world.inverse().matrix, np.float64).reshape(4, 4)
    q = (np.c_[p, np.ones(len(p))] @ Minv.T)[:, :3]
    dist = np.linalg.norm(q, axis=1)
    w = q / dist[:, None]
    theta = np.arccos(np.clip(w[:, 2], -1, 1))
    c_cut, c_beam = math.radians(cutoff), math.radians(beam)
    falloff = np.where(theta <= c_beam, 1.0, (c_cut - theta) / (c_cut - c_beam))
    falloff = np.where(w[:, 2] > math.cos(c_cut), falloff, 0.0)
    t = math.tan(c_cut)
    uv = 0.5 + 0.5 * np.stack([w[:, 0], w[:, 1]], axis=1) / (w[:, 2:3] * t)
    inside = falloff > 0
    want = np.zeros((len(p), 3))
    want[inside] = I * _nearest(img, uv[inside]) * falloff[inside, None] / dist[inside, None] ** 2
    on_edge = np.any(np.abs(uv * [8, 6] - np.round(uv * [8, 6])) < 1e-3, axis=1)
    on_edge |= np.abs(theta - c_cut) < 1e-4
    got = np3(E)
    # in the linear ramp, float32 θ error δθ shifts the falloff by δθ/(θ_cut − θ_beam)
    ramp_atol = np.zeros((len(p), 1))
    ramp_atol[inside] = (want[inside] / falloff[inside, None]).max(1, keepdims=True)
    ramp_atol *= np.where(theta > c_beam, ANGLE_EPS / (c_cut - c_beam), 0.0)[:, None]
    err = np.abs(got - want) - ORACLE_RTOL * np.abs(want) - ramp_atol
    assert np.all(err[~on_edge] <= 1e-7), err[~on_edge].max()
    assert inside.mean() > 0.2 and np.ptp(want[inside & ~on_edge, 0]) > 0.1  # textured
    assert np.allclose(np3(l), -(p - origin) / dist[:, None], atol=1e-5)  # toward the light
    assert np.allclose(np.asarray(d.numpy()), dist, rtol=1e-5)


def test_emitter_light_of_a_plain_spot_equals_the_native_formula(rng):
    """Mitsuba's sample_direction and the local spot formula agree."""
    from localillum.shading.lights import SpotLight

    origin = np.array([0.5, -0.5, 3.0])
    to_world = mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])
    emitter = mi.load_dict(
        {"type": "spot", "to_world": to_world, "cutoff_angle": 30.0,
         "intensity": {"type": "rgb", "value": [4.0, 5.0, 6.0]}}
    )  # fmt: skip
    M4 = np.asarray(to_world.matrix, np.float64).reshape(4, 4)
    native = SpotLight(
        origin, M4[:3, 2], [4, 5, 6], cutoff_angle=30.0,
        to_local=np.asarray(to_world.inverse().matrix, np.float64).reshape(4, 4)[:3, :3],
    )  # fmt: skip
    p = vec(np.c_[rng.uniform(-2, 2, (5000, 2)), np.zeros(5000)], mi.Point3f)
    _, _, E_mi, _ = M.light_sample(M.pack_lights([EmitterLight(emitter, origin)]), "emitter", 0, p)
    _, _, E_local, _ = M.light_sample(M.pack_lights([native]), "spot", mi.UInt32(0), p)
    assert np.allclose(np3(E_mi), np3(E_local), rtol=1e-5, atol=1e-7)
    assert np.mean(np3(E_local)[:, 0] > 0) > 0.3


def test_an_emitter_the_rgb_variant_cannot_evaluate_is_named(tmp_path):
    xml = _xml(
        tmp_path,
        """<emitter type="point" id="warm"><point name="position" value="0,0,2"/>
    <spectrum type="blackbody" name="intensity"><float name="temperature" value="3000"/>
    </spectrum></emitter>""",
    )
    with pytest.raises(BadInputError, match=r"emitter 'warm'.*cannot evaluate"):
        load_scene(str(xml))


def test_emitter_light_rejects_what_it_cannot_evaluate():
    area = mi.load_dict({"type": "rectangle", "emitter": {"type": "area"}}).emitter()
    with pytest.raises(BadInputError, match="not a delta-position"):
        EmitterLight(area, [0, 0, 0], name="lamp")
    with pytest.raises(BadInputError, match="not a Mitsuba emitter"):
        EmitterLight("spot", [0, 0, 0])
    spot = mi.load_dict({"type": "spot"})
    with pytest.raises(BadInputError, match="position"):
        EmitterLight(spot, [0, math.nan, 0])


# ----------------------------------------------------------------- what direct makes of the rest


def test_directionalarea_adds_nothing_as_in_mitsuba_direct(tmp_path):
    xml = _xml(
        tmp_path,
        """<shape type="rectangle" id="panel">
    <transform name="to_world"><rotate x="1" angle="180"/><translate value="0,0,2"/></transform>
    <emitter type="directionalarea" id="beam"><rgb name="radiance" value="5"/></emitter></shape>
  <emitter type="point" id="key"><point name="position" value="1,-1,3"/>
    <rgb name="intensity" value="5"/></emitter>""",
    )
    loaded = load_scene(str(xml))
    beam = next(e for e in loaded.emitters if e.kind == "directionalarea")
    assert beam.lights() == [] and beam.is_delta and loaded.delta_only
    assert any("directionalarea" in n and "never samples it" in n for n in loaded.notes)
    assert render_direct(loaded, emitters=[beam.key]).image.max() == 0  # Mitsuba: black
    got = render(loaded, RenderConfig()).beauty
    ref = render_direct(loaded).image
    assert np.allclose(got, ref, rtol=EXACT_RTOL, atol=1e-6)


def test_participating_media_are_ignored_with_a_note(tmp_path):
    xml = _xml(
        tmp_path,
        """<medium type="homogeneous" id="fog"><float name="sigma_t" value="2"/></medium>
  <shape type="sphere" id="cloud"><point name="center" value="0,0,1"/>
    <bsdf type="diffuse"/><ref id="fog" name="interior"/></shape>
  <emitter type="point"><point name="position" value="1,-1,3"/><rgb name="intensity" value="5"/>
  </emitter>""",
    )
    loaded = load_scene(str(xml))
    (note,) = loaded.notes
    assert "participating media" in note and "cloud" in note and "ignore" in note
    got = render(loaded, RenderConfig()).beauty
    ref = render_direct(loaded).image  # direct ignores the medium too
    assert np.allclose(got, ref, rtol=EXACT_RTOL, atol=1e-6)


def test_envmap_is_an_environment_emitter_with_a_note(tmp_path):
    assert {"envmap", "projector", "directionalarea"} <= set(SUPPORTED_EMITTERS)
    loaded = load_scene(str(envmap_scene(tmp_path)))
    (sky,) = loaded.emitters
    assert sky.kind == "environment" and not sky.is_delta and not loaded.delta_only
    assert sky.lights() == []  # its lights are a render setting (render.environment)
    assert any("envmap" in n and "sh9" in n for n in loaded.notes)
    assert not loaded.hide_emitters  # Mitsuba's default


# ----------------------------------------------------------------- area lights on meshes (issue 18)

_RECEIVER_SCENE = """<scene version="3.0.0">
 <sensor type="perspective">
  <transform name="to_world"><lookat origin="0,0,5" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
 </sensor>
 {shape}<emitter type="area" id="lamp"><rgb name="radiance" value="1"/></emitter></shape>
 <shape type="rectangle"><bsdf type="diffuse"/></shape>
</scene>"""


def _irradiance_at_origin(lights) -> float:
    """E at the origin, normal +y, of a set of area-sample point lights or a
    sphere lamp's directions (NumPy oracle)."""
    e = 0.0
    for x in lights:
        if isinstance(x, SphereLight):
            l, _, omega = O.sphere_light_direction(np.zeros(3), x.center, x.radius, x.samples)
            e += float(np.sum(x.radiance[0] * omega / len(x.samples) * np.maximum(l[:, 1], 0)))
            continue
        d = np.asarray(x.position, np.float64)
        r = np.linalg.norm(d)
        w = d / r
        e += x.intensity[0] * max(np.dot(x.normal, -w), 0.0) * max(w[1], 0.0) / r**2
    return e


def _spread(tmp_path, name, shape, k=16, seeds=20):
    from scenes import uv_sphere, write_ply

    V, F, _ = uv_sphere(24, 48, radius=0.5)
    write_ply(tmp_path / "sphere.ply", V, F)
    path = tmp_path / f"{name}.xml"
    path.write_text(_RECEIVER_SCENE.format(shape=shape.format(ply=tmp_path / "sphere.ply")))
    loaded = load_scene(str(path))  # kept: the emitter's shape lives in its scene
    lamp = loaded.emitters[0]
    return np.array([_irradiance_at_origin(lamp.lights(k, s)) for s in range(seeds)])


def test_mesh_area_light_is_stratified_in_space_and_unbiased(tmp_path):
    """A sphere-mesh lamp (radius 0.5, 2 above the receiver): the relative
    spread of the receiver's irradiance over seeds 0-19, with the k-d strata
    (measured 0.22 / 0.045 / 0.017 at K = 16 / 64 / 256), against the Morton
    order of centroids they replace (0.23 / 0.100 / 0.030) and Mitsuba's
    analytic ``sphere`` on a stratified grid (0.23 / 0.066 / 0.021); the
    mean is the analytic E = π L (r/D)² (the mesh's facets are 0.3 % smaller).

    The rectangle of the same area facing the receiver spreads 0.018 at
    K = 16: the sphere's 12× is its shape (a stratum of 1/16 of the sphere
    spans head-on to edge-on views of the receiver; the number of points that
    face the receiver, 6.0 ± 1.2 of 16, explains a quarter of the variance),
    so K = 16 is bounded by the analytic sphere's spread, and K = 64, 256,
    where compact strata pay, by bounds the Morton order fails."""
    mesh = '<shape type="ply"><string name="filename" value="{ply}"/>'
    mesh += '<transform name="to_world"><translate y="2"/></transform>'
    analytic = '<shape type="sphere"><float name="radius" value="0.5"/>'
    analytic += '<point name="center" x="0" y="2" z="0"/>'
    side = math.sqrt(math.pi)  # the same area, facing the receiver
    rect = f'<shape type="rectangle"><transform name="to_world"><scale value="{side / 2}"/>'
    rect += '<rotate x="1" angle="90"/><translate y="2"/></transform>'
    exact = math.pi * (0.5 / 2.0) ** 2
    m16 = _spread(tmp_path, "mesh", mesh)
    a16 = _spread(tmp_path, "analytic", analytic)
    r16 = _spread(tmp_path, "rect", rect)
    rel = {n: v.std() / v.mean() for n, v in (("mesh", m16), ("analytic", a16), ("rect", r16))}
    assert rel["mesh"] < 0.3, rel
    assert rel["rect"] < 0.03, rel
    # the analytic sphere is K directions on its cone (SphereLight), not K points:
    # on its axis every direction faces the receiver; measured 0.0005 at K = 16
    assert rel["analytic"] < 0.005 and abs(a16.mean() / (math.pi * 0.25**2) - 1) < 0.002, rel
    m64 = _spread(tmp_path, "mesh", mesh, k=64)
    m256 = _spread(tmp_path, "mesh", mesh, k=256)
    #: spread bounds between the k-d strata's and the Morton order's (above)
    assert m64.std() / m64.mean() < 0.075, m64.std() / m64.mean()
    assert m256.std() / m256.mean() < 0.024, m256.std() / m256.mean()
    # unbiased: the 20-seed means within 3 standard errors (+ the facets' 0.3 %)
    for v in (m16, m64, m256):
        assert abs(v.mean() / exact - 1) < 3 * v.std() / v.mean() / math.sqrt(20) + 0.005


def test_mesh_strata_partition_the_area_equally(rng):
    """The k-d strata (NumPy, no Mitsuba): for random triangle soups and
    counts, every stratum has area A/K (to float64 rounding) and together
    they cover each triangle's remainder range [0, 1) exactly once."""
    from localillum.scene.emitters import _kd_strata

    for n, k in ((1, 1), (1, 7), (5, 16), (300, 16), (300, 13), (1000, 256)):
        centroid = rng.normal(size=(n, 3))
        area = rng.uniform(0.0, 1.0, n) ** 3  # small and large triangles
        strata = _kd_strata(centroid, area, k)
        assert len(strata) == k
        got = [float((area[f] * (hi - lo)).sum()) for f, lo, hi in strata]
        np.testing.assert_allclose(got, area.sum() / k, rtol=1e-9)
        covered = np.zeros(n)
        for f, lo, hi in strata:
            assert np.all(hi >= lo) and np.all(lo >= 0) and np.all(hi <= 1)
            np.add.at(covered, f, hi - lo)
        np.testing.assert_allclose(covered, 1.0, rtol=1e-9)


@pytest.mark.parametrize(
    "winding,normals,lit",
    [("outward", False, True), ("inward", False, False), ("inward", True, True)],
)
def test_mesh_area_lamp_emits_on_its_front_side_as_mitsuba(tmp_path, winding, normals, lit):
    """Mitsuba's ``area`` is one-sided: a sphere-mesh lamp whose triangles face
    inward leaves the floor dark, unless outward vertex normals make the
    outside its front (Mitsuba's ``sample_position`` normal). The local floor
    follows Mitsuba ``direct`` either way."""
    from scenes import uv_sphere, write_ply

    V, F, N = uv_sphere(12, 24, radius=0.3)
    faces = F if winding == "outward" else F[:, ::-1].copy()
    ply = write_ply(tmp_path / "lamp.ply", V, faces, N if normals else None)
    path = tmp_path / "lamp.xml"
    path.write_text(f"""<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="50"/>
  <transform name="to_world"><lookat origin="0,3,3" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="24"/></film>
 </sensor>
 <integrator type="direct"><boolean name="hide_emitters" value="true"/></integrator>
 <shape type="ply"><string name="filename" value="{ply}"/>
  <transform name="to_world"><translate y="1"/></transform>
  <emitter type="area"><rgb name="radiance" value="10"/></emitter></shape>
 <shape type="rectangle"><transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/>
  </transform><bsdf type="diffuse"/></shape>
</scene>""")
    loaded = load_scene(str(path))
    local = render(loaded, RenderConfig(area_samples=256, shadows=True)).beauty.mean()
    ref = render_direct(loaded, 64).image.mean()
    if lit:
        assert ref > 0.05 and local == pytest.approx(ref, rel=0.05)
    else:
        assert ref < 1e-3 and local < 1e-3
