"""Built-in scenes (localillum.scene.builtin): every scene loads, renders, names its
objects, and its generated meshes carry the lecture's vertex normals (G for
transformed geometry)."""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from localillum import oracle
from localillum.errors import BadInputError
from localillum.scene import builtin
from localillum.scene.builtin import (
    BUILTIN_SCENES,
    builtin_scene_dict,
    get_builtin,
)
from localillum.shading import normals as jit_normals

#: Small render size: every builtin at 32×32 keeps the file well under 30 s.
TEST_RES = (32, 32)
#: Stored normals are float32; recomputing them in float64 from the float32
#: positions agrees to a few float32 ulps.
NORMAL_ATOL = 2e-5
#: Dr.Jit (float32) vertex-normal averaging against the stored normals.
JIT_NORMAL_ATOL = 1e-4
#: |G n · M t| for unit n, t: zero up to float32 rounding of the stored normal.
PERPENDICULAR_ATOL = 1e-5
#: The wrong (M) normals must be clearly off: cos of the angle to the surface
#: tangent is at least this large somewhere (≈ 17°).
WRONG_NORMAL_MIN_COS = 0.3

#: The names the brief and docs/design.md §8 ask for.
EXPECTED_NAMES = {
    "three-spheres",
    "spheres",
    "spheres-ambient",
    "shadowed-sphere",
    "diffuse-sun",
    "coarse-sphere",
    "large-triangle-highlight",
    "cornell-box",
    "physically-based",
    "diffuse-only-pb",
    "grazing",
    "near-light",
    "normal-matrix",
    "normal-matrix-wrong",
    "alpha-extremes",
    "half-vector",
    "back-faces",
    "degenerate-triangles",
}

#: docs/design.md §8 failure cases that a scene can exhibit (NaN/Inf parameters are
#: rejected input, not scenes).
FAILURE_CASES = {
    "highlight inside a large triangle (Gouraud misses it)",
    "flat shading on a coarse sphere",
    "grazing light/view",
    "light 1e-3 from a surface",
    "non-uniform scale/shear (normal matrix)",
    "α = 0 and α = 10⁴",
    "l = −v (|l+v| = 0)",
    "back faces",
    "degenerate and zero-area triangles",
}

NAMES = list(BUILTIN_SCENES)
#: Scenes whose meshes are transformed by a non-similarity (normals ≠ world average).
SHEARED = {"normal-matrix", "normal-matrix-wrong"}


@pytest.fixture(scope="module")
def scenes():
    """name → (scene dict, loaded mi.Scene) at TEST_RES, built once per module."""
    out = {}
    for name in NAMES:
        d = builtin_scene_dict(name, TEST_RES)
        out[name] = (d, mi.load_dict(d, optimize=False))
    return out


def mesh_arrays(shape):
    """(positions (V,3), faces (F,3), normals (V,3)) of a loaded mi.Mesh, float64."""
    p = mi.traverse(shape)
    P = np.asarray(p["vertex_positions"], np.float64).reshape(-1, 3)
    F = np.asarray(p["faces"], np.int64).reshape(-1, 3)
    N = np.asarray(p["vertex_normals"], np.float64).reshape(-1, 3)
    return P, F, N


def meshes(scene):
    return [s for s in scene.shapes() if s.is_mesh() and "vertex_normals" in mi.traverse(s)]


# --------------------------------------------------------------------------- registry


def test_registry_has_every_scene():
    assert set(BUILTIN_SCENES) == EXPECTED_NAMES
    for name, s in BUILTIN_SCENES.items():
        assert s.name == name
        assert s.description and "\n" not in s.description
        assert len(s.resolution) == 2 and all(int(x) > 0 for x in s.resolution)
        assert set(s.tags) <= {"implementation", "ambient", "model", "failure"}


def test_failure_scenes_name_case_and_expectation():
    covered = set()
    for s in BUILTIN_SCENES.values():
        if s.failure_case is None:
            assert "failure" not in s.tags, s.name
            continue
        assert s.failure_case in FAILURE_CASES, s.name
        assert s.expectation, s.name
        assert "failure" in s.tags, s.name
        covered.add(s.failure_case)
    assert covered == FAILURE_CASES


def test_unknown_name_is_bad_input_listing_names():
    with pytest.raises(BadInputError) as e:
        get_builtin("nope")
    msg = str(e.value)
    assert "'nope'" in msg
    for name in BUILTIN_SCENES:
        assert name in msg


def test_builtin_prefix_is_accepted():
    assert get_builtin("builtin:spheres") is BUILTIN_SCENES["spheres"]


@pytest.mark.parametrize("bad", [(0, 32), (32, -1), (32.5, 32), "32x32", (32,), (True, 8)])
def test_bad_resolution_is_bad_input(bad):
    with pytest.raises(BadInputError):
        builtin_scene_dict("coarse-sphere", bad)


def test_resolution_override_and_default(scenes):
    d, scene = scenes["spheres"]
    assert (d["sensor"]["film"]["width"], d["sensor"]["film"]["height"]) == TEST_RES
    assert tuple(scene.sensors()[0].film().crop_size()) == TEST_RES
    default = builtin_scene_dict("spheres")["sensor"]["film"]
    assert (
        (default["width"], default["height"])
        == BUILTIN_SCENES["spheres"].resolution
        == (
            384,
            256,
        )
    )
    wide = builtin_scene_dict("spheres", (40, 24))["sensor"]["film"]
    assert (wide["width"], wide["height"]) == (40, 24)


@pytest.mark.parametrize("name", NAMES)
def test_common_sensor_and_integrator(scenes, name):
    d, _ = scenes[name]
    assert d["integrator"] == {"type": "direct", "hide_emitters": True}
    sensor = d["sensor"]
    assert sensor["type"] == "perspective"
    film = sensor["film"]
    assert film["type"] == "hdrfilm"
    assert film["rfilter"] == {"type": "box"}
    assert film["pixel_format"] == "rgb"
    assert sensor["sampler"] == {"type": "stratified", "sample_count": 1, "jitter": False}


# --------------------------------------------------------------------------- load + render


@pytest.mark.parametrize("name", NAMES)
def test_loads_and_renders_finite_non_black(scenes, name):
    _, scene = scenes[name]
    img = np.asarray(mi.render(scene, spp=1))
    assert img.shape == (TEST_RES[1], TEST_RES[0], 3)
    assert np.all(np.isfinite(img))
    assert np.all(img >= 0)
    assert img.max() > 0, f"{name} renders black"


#: The camera is placed so that objects fill a good part of the frame.
MIN_COVERAGE = 0.3


@pytest.mark.parametrize("name", NAMES)
def test_objects_fill_the_frame(name):
    """At the scene's own aspect ratio (default resolution / 8), by pixel-centre rays."""
    w, h = (max(8, x // 8) for x in BUILTIN_SCENES[name].resolution)
    scene = mi.load_dict(builtin_scene_dict(name, (w, h)), optimize=False)
    jj, ii = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    uv = mi.Point2f(((ii + 0.5) / w).ravel(), ((jj + 0.5) / h).ravel())
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.0, uv, mi.Point2f(0.5, 0.5))
    covered = float(np.mean(np.asarray(scene.ray_intersect(ray).is_valid())))
    assert covered > MIN_COVERAGE, f"{name}: geometry covers only {covered:.0%} of the frame"


@pytest.mark.parametrize("name", NAMES)
def test_objects_are_named_by_their_dict_keys(scenes, name):
    d, scene = scenes[name]
    shape_ids = [s.id() for s in scene.shapes()]
    assert all(shape_ids) and len(set(shape_ids)) == len(shape_ids)
    assert set(shape_ids) <= set(d)
    for s in scene.shapes():
        bid = s.bsdf().id()
        assert bid and bid not in ("bsdf", ""), f"{name}: shape {s.id()} BSDF id {bid!r}"
    emitter_ids = [e.id() for e in scene.emitters()]
    assert emitter_ids and all(emitter_ids)
    for eid in emitter_ids:
        top = eid.split(".")[0]
        assert top in d, f"{name}: emitter {eid!r} is not a dict key"


def test_spheres_lights_and_materials(scenes):
    d, scene = scenes["spheres"]
    kinds = sorted(v["type"] for v in d.values() if isinstance(v, dict) and "type" in v)
    for kind in ("point", "attenuated_point", "spot", "attenuated_spot", "directional"):
        assert kind in kinds
    assert "constant" not in kinds
    ap = d["attenuated_point_fill"]
    assert ap["constant_attenuation"] > 0 and ap["linear_attenuation"] > 0
    assert ap["quadratic_attenuation"] > 0
    at = d["attenuated_spot_back"]
    assert at["cutoff_angle"] == 40.0 and at["exponent"] == 4.0
    bsdfs = {s.id(): s.bsdf() for s in scene.shapes()}
    assert {type(b).__name__ for b in bsdfs.values()} >= {"PhongBSDF", "BlinnPhongBSDF"}
    assert {b.exponent for b in bsdfs.values()} >= {40.0, 120.0}
    assert "implementation" in BUILTIN_SCENES["spheres"].tags


def test_spheres_ambient_is_specular_free(scenes):
    d, scene = scenes["spheres-ambient"]
    assert d["ambient"]["type"] == "constant"
    assert sum(1 for v in d.values() if isinstance(v, dict) and v.get("type") == "point") == 1
    for s in scene.shapes():
        params = mi.traverse(s.bsdf())
        assert float(np.max(np.asarray(params["specular_reflectance.value"]))) == 0.0


def test_back_faces_one_and_two_sided(scenes):
    _, scene = scenes["back-faces"]
    kinds = {s.id(): s.bsdf().class_name() for s in scene.shapes()}
    assert kinds["bowl_two_sided"] == "TwoSidedBRDF"
    one_sided = next(s for s in scene.shapes() if s.id() == "bowl_one_sided")
    assert type(one_sided.bsdf()).__name__ == "BlinnPhongBSDF"


def test_physically_based_materials(scenes):
    _, scene = scenes["physically-based"]
    names = sorted(s.bsdf().class_name() for s in scene.shapes())
    assert names.count("RoughPlastic") == 2 and "RoughConductor" in names
    assert "SmoothDiffuse" in names
    _, only = scenes["diffuse-only-pb"]
    assert {s.bsdf().class_name() for s in only.shapes()} == {"SmoothDiffuse"}


def test_cornell_box_matches_mitsubas(scenes):
    """Same geometry as mi.cornell_box(): per-shape bounding boxes agree."""
    _, scene = scenes["cornell-box"]
    ref = mi.load_dict(mi.cornell_box(), optimize=False)
    ours = {s.id(): s.bbox() for s in scene.shapes()}
    for s in ref.shapes():
        a, b = ours[s.id()], s.bbox()
        assert np.allclose(np.asarray(a.min), np.asarray(b.min), atol=1e-5), s.id()
        assert np.allclose(np.asarray(a.max), np.asarray(b.max), atol=1e-5), s.id()
    assert [e.class_name() for e in scene.emitters()] == ["AreaLight"]


# --------------------------------------------------------------------------- normals


@pytest.mark.parametrize("name", [n for n in NAMES if n not in SHEARED])
def test_vertex_normals_are_face_normal_averages(scenes, name):
    """Stored normals = the lecture's average of adjacent unit face normals of the
    world-space mesh (rigid / uniform-scale transforms commute with it, and G maps
    a flat face's normal to the transformed face's)."""
    _, scene = scenes[name]
    found = meshes(scene)
    if name != "cornell-box":
        assert len(found) == len(scene.shapes())
    for shape in found:
        P, F, N = mesh_arrays(shape)
        expected = oracle.vertex_normals(P, F, "uniform")
        np.testing.assert_allclose(N, expected, atol=NORMAL_ATOL, err_msg=f"{name}/{shape.id()}")
        jit = jit_normals.vertex_normals(
            mi.Point3f(*P.T.astype(np.float32)), mi.Vector3u(*F.T.astype(np.uint32))
        )
        np.testing.assert_allclose(
            np.asarray(jit, np.float64).reshape(3, -1).T, N, atol=JIT_NORMAL_ATOL
        )


def test_closed_meshes_face_outward():
    """Winding: face normals point away from the centre; vertex normals agree."""
    for mesh in (builtin.uv_sphere(8, 16), builtin.uv_sphere(64, 128), builtin.box()):
        fn = oracle.face_normals(mesh.positions, mesh.faces.astype(np.int64))
        centroid = mesh.positions[mesh.faces].mean(axis=1)
        assert np.all(np.sum(fn * centroid, -1) > 0)
        assert np.all(np.linalg.norm(mesh.normals, axis=-1) > 0.999)
        assert np.all(np.sum(mesh.normals * mesh.positions, -1) > 0)
    bowl = builtin.hemisphere(8, 16)
    fn = oracle.face_normals(bowl.positions, bowl.faces.astype(np.int64))
    assert np.all(np.sum(fn * bowl.positions[bowl.faces].mean(axis=1), -1) > 0)


def test_uv_sphere_vertex_normals_are_nearly_radial():
    mesh = builtin.uv_sphere(64, 128)
    cos = np.sum(mesh.normals * oracle.normalize(mesh.positions), -1)
    assert np.min(cos) > math.cos(math.radians(0.5))


def _tangents(n):
    """Two unit tangents perpendicular to each unit normal n (V, 3)."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = oracle.normalize(np.cross(n, helper))
    return t1, np.cross(n, t1)


@pytest.mark.parametrize("which", ["G", "M"])
def test_normal_matrix_keeps_normals_perpendicular(scenes, which):
    """G-normals ⟂ transformed tangents M·t exactly; M-normals are not."""
    name = "normal-matrix" if which == "G" else "normal-matrix-wrong"
    _, scene = scenes[name]
    (shape,) = scene.shapes()
    P, F, N = mesh_arrays(shape)
    M = builtin.NORMAL_MATRIX_TRANSFORM
    obj = builtin.uv_sphere(*builtin.NORMAL_MATRIX_SEGMENTS)
    np.testing.assert_allclose(P, obj.positions @ M[:3, :3].T + M[:3, 3], atol=1e-5)
    if which == "G":
        G = oracle.normal_matrix(M)
        np.testing.assert_allclose(N, oracle.normalize(obj.normals @ G.T), atol=NORMAL_ATOL)
    cos_max = 0.0
    for t in _tangents(obj.normals):
        world_t = oracle.normalize(t @ M[:3, :3].T)
        cos = np.abs(np.sum(N * world_t, -1))
        cos_max = max(cos_max, float(cos.max()))
    if which == "G":
        assert cos_max < PERPENDICULAR_ATOL
    else:
        assert cos_max > WRONG_NORMAL_MIN_COS
    # Against the sheared mesh's own faces: G-normals agree with the averaged face
    # normals of the world mesh to within a degree, M-normals are far off.
    world_avg = oracle.vertex_normals(P, F)
    angle = np.degrees(np.arccos(np.clip(np.sum(N * world_avg, -1), -1, 1)))
    if which == "G":
        assert angle.max() < 1.0
    else:
        assert angle.max() > 15.0


def test_normal_matrix_normals_keyword():
    g = builtin.build_normal_matrix(TEST_RES)
    m = builtin.build_normal_matrix(TEST_RES, normals="M")
    assert "ellipsoid_G" in g and "ellipsoid_M" in m
    with pytest.raises(BadInputError):
        builtin.build_normal_matrix(TEST_RES, normals="X")


def test_transform_mesh_mirror_keeps_front_side():
    mesh = builtin.quad()
    flipped = builtin.transform_mesh(mesh, builtin.scale((1.0, -1.0, 1.0)))
    fn = oracle.face_normals(flipped.positions, flipped.faces.astype(np.int64))
    assert np.all(np.sum(oracle.normalize(fn) * flipped.normals[flipped.faces[:, 0]], -1) > 0.999)
    with pytest.raises(BadInputError):
        builtin.transform_mesh(mesh, builtin.scale((1.0, 0.0, 1.0)))


# --------------------------------------------------------------------------- scene geometry


def test_degenerate_triangles_present(scenes):
    _, scene = scenes["degenerate-triangles"]
    (shape,) = scene.shapes()
    P, F, N = mesh_arrays(shape)
    area2 = np.linalg.norm(oracle.face_normals(P, F), axis=-1)
    zero = area2 == 0.0  # exactly, also in float32
    assert zero.sum() >= 5 and (~zero).sum() > 100
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    assert repeated.any() and (zero & ~repeated).any()  # collinear / coincident ones too
    lonely = np.linalg.norm(N, axis=-1) == 0.0
    assert lonely.any()  # vertices only degenerate faces use have no normal


def test_diffuse_sun_cannot_shadow(scenes):
    d, scene = scenes["diffuse-sun"]
    (shape,) = scene.shapes()
    P, F, _ = mesh_arrays(shape)
    l = -oracle.normalize(np.asarray(d["sun"]["direction"], np.float64))
    fn = oracle.normalize(oracle.face_normals(P, F))
    # every face sees the sun, and no face is steeper than the sun is high
    assert np.min(fn @ l) > 0.5
    slope = np.sqrt(fn[:, 0] ** 2 + fn[:, 2] ** 2) / fn[:, 1]
    assert slope.max() < math.tan(math.asin(l[1]))
    bsdf = shape.bsdf()
    assert float(np.max(np.asarray(mi.traverse(bsdf)["specular_reflectance.value"]))) == 0.0


def test_large_triangle_highlight_is_inside_one_triangle(scenes):
    d, scene = scenes["large-triangle-highlight"]
    (shape,) = scene.shapes()
    P, F, _ = mesh_arrays(shape)
    assert F.shape == (2, 3)
    light = np.asarray(d["point_close"]["position"], np.float64)
    camera = builtin._LTH_CAMERA
    # Mirror of the light in the plane y = 0; the highlight is where the eye ray to it
    # crosses the plane.
    mirror = light * [1, -1, 1]
    t = camera[1] / (camera[1] - mirror[1])
    spot = camera + t * (mirror - camera)
    np.testing.assert_allclose(spot, P[F[0]].mean(axis=0), atol=1e-5)
    assert np.min(np.linalg.norm(P - spot, axis=-1)) > 1.0
    assert light[1] < 0.5


def test_near_light_is_1e3_above_the_plane(scenes):
    d, _ = scenes["near-light"]
    assert d["point_near"]["position"][1] == pytest.approx(1e-3)


def test_coarse_sphere_is_coarse(scenes):
    _, scene = scenes["coarse-sphere"]
    (shape,) = scene.shapes()
    assert shape.face_count() == 2 * 16 * 7
    assert shape.bsdf().exponent == 200.0


@pytest.mark.parametrize("resolution", [None, (32, 32), (33, 20)])
def test_half_vector_pixel_sees_l_equal_minus_v(resolution):
    """Mitsuba's pixel-centre ray of half_vector_pixel hits the quad where l = −v."""
    d = builtin_scene_dict("half-vector", resolution)
    res = resolution or BUILTIN_SCENES["half-vector"].resolution
    scene = mi.load_dict(d, optimize=False)
    (i, j), p = builtin.half_vector_pixel(res)
    sensor = scene.sensors()[0]
    ray, _ = sensor.sample_ray(
        0.0, 0.0, mi.Point2f((i + 0.5) / res[0], (j + 0.5) / res[1]), mi.Point2f(0.5, 0.5)
    )
    si = scene.ray_intersect(ray)
    assert bool(dr.all(si.is_valid()))
    hit = np.asarray(si.p, np.float64).reshape(3)
    np.testing.assert_allclose(hit, p, atol=1e-5)
    light = np.asarray(d["point_behind"]["position"], np.float64)
    camera = np.asarray(ray.o, np.float64).reshape(3)
    v = oracle.normalize(camera - hit)
    l = oracle.normalize(light - hit)
    assert np.linalg.norm(l + v) < 1e-5


# --------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("name", ["spheres", "degenerate-triangles", "normal-matrix-wrong"])
def test_build_is_deterministic(name):
    a = mi.load_dict(builtin_scene_dict(name, TEST_RES), optimize=False)
    b = mi.load_dict(builtin_scene_dict(name, TEST_RES), optimize=False)
    for sa, sb in zip(meshes(a), meshes(b)):
        assert sa.id() == sb.id()
        for x, y in zip(mesh_arrays(sa), mesh_arrays(sb)):
            assert np.array_equal(x, y)


def test_dict_can_be_loaded_twice(scenes):
    """The dict holds mesh objects; loading it again (one emitter at a time) works."""
    d, _ = scenes["spheres"]
    again = mi.load_dict(d, optimize=False)
    assert [s.id() for s in again.shapes()] == [s.id() for s in scenes["spheres"][1].shapes()]
