"""Normal maps, bump maps, masks, null surfaces and thin-lens sensors.

The local model must equal Mitsuba's ``direct`` integrator per pixel where it
is exact by construction: a ``phong`` / ``blinnphong`` BSDF inside
``normalmap``, ``bumpmap``, ``mask`` and ``twosided`` in every nesting order,
seen from both sides, with delta lights and pixel-centre rays. The kernels of
:mod:`localillum.shading.perturb` are checked against a NumPy oracle.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest
from helpers import flt, np1, np3, unit, vec

from localillum.errors import BadInputError
from localillum.renderer import RenderConfig, render
from localillum.scene.loader import load_scene
from localillum.scene.surfaces import probe_perturbation_flags, surface_of
from localillum.shading import perturb as P
from localillum.validation.direct import render_direct_centres

#: per-pixel relative tolerance of "equals Mitsuba" (float32 rounding of the
#: same formulas evaluated in two frames; cf. EXACT_RTOL of the metrics)
EXACT = 1e-4
#: absolute floor of that comparison [W/(m²·sr)]
ABS_FLOOR = 1e-3
RES = (48, 36)


def _texel_image(seed=1, n=12):
    rng = np.random.default_rng(seed)
    img = rng.uniform(0, 1, (n, n, 3)).astype(np.float32)
    img[..., 2] = 0.5 + 0.5 * img[..., 2]  # mostly facing outward
    return img


def _inner():
    return {
        "type": "blinnphong",
        "diffuse_reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]},
        "specular_reflectance": {"type": "rgb", "value": [0.3, 0.3, 0.3]},
        "exponent": 40.0,
    }


def _normalmap(inner, **flags):
    tex = {"type": "bitmap", "bitmap": mi.Bitmap(_texel_image()), "raw": True}
    return {"type": "normalmap", "normalmap": tex, "bsdf": inner, **flags}


def _bumpmap(inner, scale=0.5):
    h = _texel_image(2)[..., :1].copy()
    return {"type": "bumpmap", "tex": {"type": "bitmap", "bitmap": mi.Bitmap(h), "raw": True},
            "scale": scale, "bsdf": inner}  # fmt: skip


def _mask(inner, opacity=None):
    if opacity is None:
        opacity = {"type": "bitmap", "bitmap": mi.Bitmap(_texel_image(3)[..., :1].copy())}
    return {"type": "mask", "opacity": opacity, "bsdf": inner}


def _two(inner):
    return {"type": "twosided", "bsdf": inner}


def _scene(bsdf, shape="rectangle", below=False, sensor=None):
    """One shape, a point light and a sun, all on the camera's side."""
    z = -1.0 if below else 1.0
    cam = sensor or {
        "type": "perspective",
        "fov": 40,
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[0.3, -2.5, 2.0 * z], target=[0, 0, 0], up=[0, 0, 1]
        ),
        "film": {"type": "hdrfilm", "width": RES[0], "height": RES[1]},
    }
    return {
        "type": "scene",
        "sensor": cam,
        "object": {"type": shape, "bsdf": bsdf},
        "key": {
            "type": "point",
            "position": [1.5, -1.0, 2.0 * z],
            "intensity": {"type": "rgb", "value": [8, 8, 8]},
        },
        "sun": {
            "type": "directional",
            "direction": [-0.3, 0.5, -z],
            "irradiance": {"type": "rgb", "value": [0.5, 0.5, 0.5]},
        },
    }


CASES = {
    "normalmap": lambda: _normalmap(_inner()),
    "normalmap, no flip, no terminator": lambda: _normalmap(
        _inner(), flip_invalid_normals=False, use_shadowing_function=False
    ),
    "bumpmap": lambda: _bumpmap(_inner()),
    "twosided(normalmap)": lambda: _two(_normalmap(_inner())),
    "normalmap(twosided)": lambda: _normalmap(_two(_inner())),
    "twosided(bumpmap)": lambda: _two(_bumpmap(_inner())),
    "mask (textured opacity)": lambda: _mask(_inner()),
    "mask(normalmap)": lambda: _mask(_normalmap(_inner()), 0.4),
    "mask(twosided)": lambda: _mask(_two(_inner())),
}


def _compare(loaded):
    ref = render_direct_centres(loaded, 1).image.astype(np.float64)
    got = render(loaded, RenderConfig()).beauty.astype(np.float64)
    rel = np.abs(got - ref) / np.maximum(np.abs(ref), ABS_FLOOR)
    return got, ref, rel


@pytest.mark.parametrize("below", [False, True], ids=["front", "back"])
@pytest.mark.parametrize("shape", ["rectangle", "sphere"])
@pytest.mark.parametrize("case", list(CASES))
def test_adapters_equal_mitsuba_direct(case, shape, below):
    loaded = load_scene(_scene(CASES[case](), shape, below))
    got, ref, rel = _compare(loaded)
    assert rel.max() <= EXACT, (case, rel.max())
    sided = "twosided" in case or shape == "sphere" or not below
    if sided:  # the lit side is seen: the test compares real values
        assert (ref.sum(-1) > 0).mean() > 0.3, case


def test_normal_map_changes_the_image():
    """The comparison above could pass with the normal map ignored if Mitsuba
    ignored it too: make sure both differ from the unperturbed surface."""
    flat = load_scene(_scene(_inner()))
    bumpy = load_scene(_scene(_normalmap(_inner())))
    a = render(flat, RenderConfig()).beauty
    b = render(bumpy, RenderConfig()).beauty
    assert np.abs(a - b).max() > 0.05


def test_mask_opacity_weights_the_surface_and_keeps_shadows_opaque():
    """Mitsuba's direct: opacity × the nested BSDF, the primary ray does not
    continue, shadow rays are blocked (tested against Mitsuba above); here: the
    weight is the opacity itself."""
    full = render(load_scene(_scene(_inner())), RenderConfig()).beauty
    half = render(load_scene(_scene(_mask(_inner(), 0.25))), RenderConfig()).beauty
    lit = full.sum(-1) > 0
    assert np.allclose(half[lit], 0.25 * full[lit], rtol=1e-5, atol=1e-7)


def test_null_surfaces_reflect_nothing_as_in_direct():
    loaded = load_scene(_scene({"type": "null"}))
    got, ref, _ = _compare(loaded)
    assert np.all(ref == 0) and np.all(got == 0)
    assert "null" in loaded.materials[0].mapped_from


def test_adapters_are_recorded_for_reports():
    loaded = load_scene(_scene(_mask(_two(_normalmap(_inner())), 0.5)))
    m = loaded.materials[0]
    assert m.surface.adapters == ["mask", "twosided", "normalmap"]
    assert m.mapped_from.startswith("mask(twosided(normalmap(blinnphong)))")


@pytest.mark.parametrize("kind", ["normalmap", "bumpmap"])
@pytest.mark.parametrize("flip", [True, False])
@pytest.mark.parametrize("shadow", [True, False])
def test_perturbation_flags_are_recovered_by_probing(kind, flip, shadow):
    flags = {"flip_invalid_normals": flip, "use_shadowing_function": shadow}
    d = _normalmap(_inner(), **flags) if kind == "normalmap" else {**_bumpmap(_inner()), **flags}
    s = surface_of(mi.load_dict(d), "probe")
    assert (s.perturbation.flip_invalid_normals, s.perturbation.use_shadowing_function) == (
        flip,
        shadow,
    )
    assert probe_perturbation_flags(mi.load_dict(d), s.perturbation) == (flip, shadow)


def test_gouraud_and_flat_weight_by_the_fragment_opacity(tmp_path):
    from scenes import uv_sphere

    V, F, N = uv_sphere(8, 16)
    mesh = mi.Mesh("ball", len(V), len(F), has_vertex_normals=True)
    p = mi.traverse(mesh)
    p["vertex_positions"], p["faces"] = mi.Float(V.ravel()), mi.UInt32(F.ravel())
    p["vertex_normals"] = mi.Float(N.ravel())
    p.update()
    mesh.write_ply(str(tmp_path / "ball.ply"))
    scene = _scene(_mask(_inner(), 0.5))
    scene["object"] = {
        "type": "ply",
        "filename": str(tmp_path / "ball.ply"),
        "bsdf": _mask(_inner(), 0.5),
    }
    plain = _scene(_inner())
    plain["object"] = {"type": "ply", "filename": str(tmp_path / "ball.ply"), "bsdf": _inner()}
    for mode in ("gouraud", "flat"):
        a = render(load_scene(scene), RenderConfig(shading=mode)).beauty
        b = render(load_scene(plain), RenderConfig(shading=mode)).beauty
        assert np.allclose(a, 0.5 * b, rtol=1e-5, atol=1e-7), mode


# ----------------------------------------------------------------------------- sensors


def _thinlens(aperture=0.4, w=40, h=30, rfilter="gaussian"):
    return {
        "type": "thinlens",
        "fov": 40,
        "aperture_radius": aperture,
        "focus_distance": 6.0,
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[0.3, -2.5, 2.0], target=[0, 0, 0], up=[0, 0, 1]
        ),
        "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": rfilter}},
        "sampler": {"type": "independent", "sample_count": 4},
    }


def _lens_scene(sensor):
    s = _scene({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}},
               "sphere", sensor=sensor)  # fmt: skip
    s["floor"] = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().translate([0, 0, -1.0]).scale(4.0),
        "bsdf": {"type": "diffuse"},
    }
    return s


def test_thin_lens_depth_of_field_converges_to_mitsuba():
    """At spp > 1 the aperture is sampled: the local render of a diffuse,
    delta-light scene converges to Mitsuba's own render of it (its thinlens
    sensor and Gaussian film), within Monte Carlo noise."""
    loaded = load_scene(_lens_scene(_thinlens()))
    integ = mi.load_dict({"type": "direct", "hide_emitters": True})
    mits = [
        np.asarray(mi.render(loaded.mi_scene, integrator=integ, spp=512, seed=s))[..., :3]
        for s in (1, 2)
    ]
    local = render(loaded, RenderConfig(spp=256, seed=3)).beauty
    noise = np.sqrt(np.mean((mits[0] - mits[1]) ** 2))
    err = np.sqrt(np.mean((local - mits[0]) ** 2))
    assert err < 2.0 * noise, (err, noise)
    pinhole = render(
        load_scene(_lens_scene(_thinlens(aperture=1e-4))), RenderConfig(spp=256)
    ).beauty
    assert np.sqrt(np.mean((pinhole - mits[0]) ** 2)) > 3 * noise  # the blur is real


def test_thin_lens_at_one_spp_is_the_pinhole_through_the_pixel_centre():
    lens = render(
        load_scene(_lens_scene(_thinlens(w=24, h=18, rfilter="box"))), RenderConfig()
    ).beauty
    pin = _lens_scene(_thinlens(w=24, h=18, rfilter="box"))
    pin["sensor"] = {
        k: v for k, v in pin["sensor"].items() if k not in ("aperture_radius", "focus_distance")
    }
    pin["sensor"]["type"] = "perspective"
    assert np.allclose(lens, render(load_scene(pin), RenderConfig()).beauty, atol=1e-6)


def test_other_sensors_render_at_their_film_size_and_refuse_another():
    s = _lens_scene(None)
    s["sensor"] = {
        "type": "radiancemeter",
        "origin": [0.3, -2.5, 2.0],
        "direction": [-0.3, 2.5, -2.0],
        "film": {"type": "hdrfilm", "width": 1, "height": 1},
    }
    loaded = load_scene(s)
    out = render(loaded, RenderConfig())
    assert out.beauty.shape == (1, 1, 3) and out.beauty.sum() > 0
    with pytest.raises(
        BadInputError, match=r"radiancemeter.*perspective, orthographic or thinlens"
    ):
        render(loaded, RenderConfig(resolution=(4, 4)))


# ----------------------------------------------------------------------------- kernels


def _oracle_normalmap(rgb):
    return 2.0 * rgb - 1.0


def _oracle_flip(n, wi):
    out = n.copy()
    flip = wi[:, 2] * np.sum(wi * n, 1) <= 0
    out[flip, 0] *= -1
    out[flip, 1] *= -1
    return out


def _oracle_tan2(c):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.maximum(1 - c * c, 0) / (c * c)


def _oracle_terminator(n, cos_o):
    a2 = np.minimum(0.125 * _oracle_tan2(n[:, 2]), 1.0)
    with np.errstate(invalid="ignore"):
        g = 2.0 / (1.0 + np.sqrt(1.0 + a2 * _oracle_tan2(cos_o)))
    return np.where(np.isfinite(g), g, np.where(a2 == 0, 1.0, 0.0))


def _oracle_bump(grad, s, t, nrm, dpdu, dpdv, ng):
    du = dpdu + nrm * (grad[:, :1] - np.sum(nrm * dpdu, 1, keepdims=True))
    dv = dpdv + nrm * (grad[:, 1:] - np.sum(nrm * dpdv, 1, keepdims=True))
    nw = np.cross(du, dv)
    nw /= np.linalg.norm(nw, axis=1, keepdims=True)
    nw[np.sum(ng * nw, 1) < 0] *= -1
    return np.stack([np.sum(nw * s, 1), np.sum(nw * t, 1), np.sum(nw * nrm, 1)], 1)


#: float32 evaluation of the same formulas
KERNEL_RTOL = 2e-5


def test_perturb_kernels_match_the_oracle(rng):
    n = 20000
    rgb = rng.uniform(0, 1, (n, 3))
    assert np.allclose(
        np3(P.normalmap_normal(vec(rgb, mi.Color3f))), _oracle_normalmap(rgb), atol=1e-6
    )
    nn = unit(rng, n)
    wi = unit(rng, n)
    assert np.allclose(np3(P.flip_invalid(vec(nn), vec(wi))), _oracle_flip(nn, wi), atol=1e-6)
    nl = unit(rng, n, hemisphere=True)
    co = rng.uniform(-1, 1, n)
    got = np1(P.terminator(vec(nl), flt(co)))
    assert np.allclose(got, _oracle_terminator(nl, co), rtol=KERNEL_RTOL, atol=1e-6)
    # a random orthonormal frame with tangents of random length
    nrm = unit(rng, n)
    s = np.cross(nrm, unit(rng, n))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    t = np.cross(nrm, s)
    dpdu = s * rng.uniform(0.5, 2, (n, 1))
    dpdv = t * rng.uniform(0.5, 2, (n, 1))
    grad = rng.normal(0, 0.5, (n, 2))
    ng = nrm + 0.1 * unit(rng, n)
    frame = mi.Frame3f(vec(s), vec(t), vec(nrm, mi.Normal3f))
    got = np3(
        P.bumpmap_normal(
            mi.Vector2f(*grad.T.astype(np.float32)), frame, vec(dpdu), vec(dpdv), vec(ng)
        )
    )
    assert np.allclose(got, _oracle_bump(grad, s, t, nrm, dpdu, dpdv, ng), atol=2e-4)


def test_perturb_kernels_spot_values_and_edges():
    # a normal-map texel (0.5, 0.5, 1) is the unperturbed normal
    assert np.allclose(np3(P.normalmap_normal(mi.Color3f(0.5, 0.5, 1.0))), [[0, 0, 1]])
    # terminator: an unperturbed normal (α = 0) never shadows, even at grazing light
    assert np1(P.terminator(mi.Vector3f(0, 0, 1), mi.Float(1e-4)))[0] == 1.0
    # 45° perturbation (tan² = 1, α² = 1/8), light at 60° (tan² = 3): 2 / (1 + sqrt(1 + 3/8))
    r = float(np.sqrt(0.5))
    n45 = mi.Vector3f(r, 0, r)
    g = np1(P.terminator(n45, mi.Float(0.5)))[0]
    assert g == pytest.approx(2 / (1 + np.sqrt(1 + 3 / 8)), rel=1e-6)
    # light exactly at the horizon: shadowed completely (tan² = ∞)
    assert np1(P.terminator(n45, mi.Float(0.0)))[0] == 0.0
    # a zero or NaN normal becomes the unperturbed one
    out = np3(P.normalize_or_up(mi.Vector3f([0.0, float("nan")], [0.0, 0.0], [0.0, 1.0])))
    assert np.array_equal(out, [[0, 0, 1], [0, 0, 1]])
    # flip: a normal tilted away from ω_i is mirrored in (x, y)
    f = np3(P.flip_invalid(mi.Vector3f(0.9, 0, 0.1), mi.Vector3f(-0.9, 0, 0.2)))
    assert np.allclose(f, [[-0.9, 0, 0.1]])


def _cutout_scene(opacity):
    """A mask quad in front of a lit floor: one light above the quad (its front
    is lit, the floor under it in its shadow), one between quad and floor."""
    T = mi.ScalarTransform4f
    d = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.3, 0.2]}}

    def point(p, i):
        return {"type": "point", "position": p, "intensity": {"type": "rgb", "value": [i] * 3}}

    return {
        "type": "scene",
        "sensor": {
            "type": "perspective",
            "fov": 50,
            "to_world": T().look_at(origin=[0, -1.0, 5], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 32, "height": 32},
        },
        "quad": {
            "type": "rectangle",
            "to_world": T().translate([0, 0, 1.0]),
            "bsdf": _mask(d, opacity),
        },
        "floor": {"type": "rectangle", "to_world": T().scale(3.0), "bsdf": {"type": "diffuse"}},
        "between": point([0.3, 0.2, 0.5], 2.0),
        "above": point([-0.5, 0.5, 3.0], 6.0),
    }


def test_cutouts_continue_blends_the_surface_behind_as_mitsuba_path():
    from localillum.validation.direct import pixel_centre_rays, sample_direct

    loaded = load_scene(_cutout_scene(0.4))
    got = render(loaded, RenderConfig(cutouts="continue")).beauty.reshape(-1, 3)
    path = mi.load_dict({"type": "path", "max_depth": 3, "hide_emitters": True})
    rays = pixel_centre_rays(loaded, loaded.film_resolution)
    mean, var = sample_direct(loaded.mi_scene, rays, 1024, 5, integrator=path)
    z = np.abs(got - mean) / np.sqrt(np.maximum(var, 1e-10))
    assert np.mean(z < 5) > 0.999, np.sort(z.ravel())[-5:]
    behind = got[:, 0] > 0
    # the quad's own colour is red; the floor seen through it is grey: both present
    direct = render(loaded, RenderConfig()).beauty.reshape(-1, 3)
    assert np.abs(got - direct).max() > 0.01 and behind.mean() > 0.3


def test_cutouts_direct_is_mitsuba_direct_and_continue_changes_only_cutouts():
    loaded = load_scene(_cutout_scene(1.0))  # opaque: continuing changes nothing
    a = render(loaded, RenderConfig(cutouts="continue")).beauty
    b = render(loaded, RenderConfig()).beauty
    assert np.array_equal(a, b)
    with pytest.raises(BadInputError, match="cutouts"):
        RenderConfig(cutouts="through")


def _instanced_scene():
    """The one-shape scene plus two instances of a group of a blinnphong ball
    and a diffuse cube (one rotated), over the lit rectangle."""
    T = mi.ScalarTransform4f
    d = _scene({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}})
    green = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.1, 0.7, 0.2]}}
    d["group"] = {
        "type": "shapegroup",
        "ball": {"type": "sphere", "radius": 0.25, "bsdf": _inner()},
        "cube": {"type": "cube", "to_world": T().translate([0.5, 0, 0]).scale(0.12), "bsdf": green},
    }
    d["copy"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                 "to_world": T().translate([-0.4, 0, 0.3])}  # fmt: skip
    d["turned"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                   "to_world": T().translate([0.3, 0.4, 0.35]).rotate([0, 0, 1], 50)}  # fmt: skip
    return d


def test_instanced_geometry_equals_mitsuba_direct():
    """Hits on an instance report the group's shapes, which the scene does not
    list (round 1 read their materials from the wrong shape: exit 0, errors of
    0.3; then refused): the loaded scene lists them after the scene's shapes,
    each with its own material, and the render equals Mitsuba's direct."""
    loaded = load_scene(_instanced_scene())
    assert [(m.shape_id, m.bsdf_type) for m in loaded.materials] == [
        ("object", "diffuse"), ("copy", "instance"), ("turned", "instance"),
        ("ball", "blinnphong"), ("cube", "diffuse"),
    ]  # fmt: skip
    got, ref, rel = _compare(loaded)
    assert rel.max() <= EXACT, rel.max()
    colours = got.reshape(-1, 3)
    assert np.any((colours[:, 1] > 2 * colours[:, 0]) & (colours[:, 1] > 0.05))  # the green cube
    assert np.any((colours[:, 0] > 1.2 * colours[:, 2]) & (colours[:, 0] > 0.05))  # the ball


@pytest.mark.parametrize("shading", ["gouraud", "flat"])
def test_instanced_geometry_needs_phong_shading(shading):
    with pytest.raises(BadInputError, match=r"shape 'copy' is an 'instance' of a 'shapegroup'"):
        render(load_scene(_instanced_scene()), RenderConfig(shading=shading))
