"""Per-point fits of textured BSDFs (localillum.scene.point_fit, issue 20 item 2,
issue 18 item 3): the fit table over the textured parameters, its Dr.Jit
interpolation against SciPy, and the checkerboard test of the issue."""

from __future__ import annotations

import dataclasses

import mitsuba as mi
import numpy as np
import pytest

from localillum.scene import fit as F
from localillum.scene import materials as M
from localillum.scene import point_fit as P

#: small fit grids (fast; the defaults are ~10× denser)
SMALL = (16, 1, 8, 8)
SMALL_ANISO = (12, 4, 6, 6)
#: ΔE2000 by which a checker cell may fit worse than a uniform material of its value
#: (the interpolation is exact at the nodes: measured 0.000 on both cells)
CELL_MARGIN = 0.02


@pytest.fixture
def small_fits(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(F, "ISOTROPIC_GRID", SMALL)
    monkeypatch.setattr(F, "ANISOTROPIC_GRID", SMALL_ANISO)
    monkeypatch.setattr(F, "TEXTURED_ISOTROPIC_GRID", SMALL)
    monkeypatch.setattr(F, "TEXTURED_ANISOTROPIC_GRID", SMALL_ANISO)


# ----------------------------------------------------------------- the interpolation kernel


@pytest.mark.parametrize("shape", [(2,), (9,), (5, 3), (3, 1, 4)])
def test_interpolation_kernel_equals_scipy(shape, rng):
    # NumPy/SciPy oracle of the Dr.Jit kernel: multilinear, clamped to the node range
    from scipy.interpolate import RegularGridInterpolator

    from localillum.renderer.point_materials import interpolate_table

    nodes = [np.sort(rng.uniform(-1, 2, n)) if n > 1 else np.array([0.3]) for n in shape]
    for n in nodes:
        if len(n) > 1:
            n[:] = np.unique(np.round(n, 3))[: len(n)] if len(np.unique(n)) == len(n) else n
    table = rng.uniform(0, 5, (int(np.prod(shape)), 4))
    pts = rng.uniform(-1.5, 2.5, (500, len(shape)))
    pts[:20] = [[n[min(i, len(n) - 1)] for n in nodes] for i in range(20)]  # on the nodes
    got = interpolate_table(nodes, table, [mi.Float(pts[:, a]) for a in range(len(shape))])
    got = np.stack([np.asarray(g, np.float64) for g in got], 1)
    live = [a for a, n in enumerate(nodes) if len(n) > 1]
    clamped = np.stack([np.clip(pts[:, a], nodes[a][0], nodes[a][-1]) for a in live], 1)
    grid = table.reshape(*shape, 4).squeeze(tuple(a for a, n in enumerate(shape) if n == 1))
    oracle = RegularGridInterpolator([nodes[a] for a in live], grid)(clamped)
    np.testing.assert_allclose(got, oracle, rtol=2e-5, atol=2e-5)


# ----------------------------------------------------------------- the table


def _principled(metallic, **kw) -> dict:
    return {"type": "principled", "base_color": {"type": "rgb", "value": [0.8, 0.3, 0.1]},
            "roughness": 0.25, "metallic": metallic, **kw}  # fmt: skip


CHECKER = {"type": "checkerboard", "color0": 0.0, "color1": 1.0}


@pytest.mark.parametrize(
    "spec, kind",
    [
        (_principled(CHECKER), "principled"),
        ({"type": "roughconductor", "distribution": "ggx", "material": "Cu",
          "alpha_u": {"type": "checkerboard", "color0": 0.05, "color1": 0.3},
          "alpha_v": {"type": "checkerboard", "color0": 0.3, "color1": 0.05}}, "roughconductor"),
        ({"type": "roughdielectric", "distribution": "beckmann", "int_ior": 1.7,
          "alpha": {"type": "checkerboard", "color0": 0.1, "color1": 0.4}}, "roughdielectric"),
        ({"type": "blendbsdf", "weight": {"type": "checkerboard", "color0": 0.2, "color1": 0.7},
          "a": {"type": "roughplastic", "alpha": 0.2}, "b": {"type": "conductor"}}, "blendbsdf"),
    ],
)  # fmt: skip
def test_a_rebuilt_bsdf_is_the_scenes_bsdf(spec, kind):
    # what rebuild() does not carry over (a printed-only string, a renamed
    # parameter) would make every node a different material: it must be exact
    b = mi.load_dict(spec)
    assert P.check_rebuild(b, kind) == 0.0
    (name, tex), *_ = P.textured_axes(b, kind)[0]
    nodes, source = P.axis_nodes(tex, 1)
    assert source == "texture values" and len(nodes) == 2
    # a node is the BSDF with that constant: its eval equals a uniform material's
    const = dict(spec, **{name: float(nodes[1])})
    pairs = F.direction_pairs(SMALL)
    y_node, _ = F.sample_bsdf(P.rebuild(b, kind, {name: nodes[1]}), pairs, F.uv_grid(1))
    y_const, _ = F.sample_bsdf(mi.load_dict(const), pairs, F.uv_grid(1))
    np.testing.assert_array_equal(y_node, y_const)


def test_bitmap_axis_nodes_span_the_texture(tmp_path):
    img = np.linspace(0.1, 0.6, 64, dtype=np.float32).reshape(8, 8, 1)
    mi.Bitmap(img).write(str(tmp_path / "w.exr"))
    b = mi.load_dict(_principled({"type": "bitmap", "filename": str(tmp_path / "w.exr")}))
    (_, tex), = P.textured_axes(b, "principled")[0]  # fmt: skip
    nodes, source = P.axis_nodes(tex, 1)
    assert source == "sampled range" and len(nodes) == P.NODES_PER_AXIS[1]
    assert nodes[0] == pytest.approx(0.1, abs=1e-3) and nodes[-1] == pytest.approx(0.6, abs=1e-3)


# ----------------------------------------------------------------- the test


def _plane_scene(path, metallic_xml: str):
    path.write_text(f"""<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="40"/>
  <transform name="to_world"><lookat origin="0,-2.2,2.2" target="0,0,0" up="0,0,1"/></transform>
  <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="48"/>
  </film></sensor>
 <emitter type="point"><point name="position" x="0.4" y="0.6" z="1.2"/>
  <rgb name="intensity" value="3"/></emitter>
 <emitter type="directional"><vector name="direction" x="0.3" y="0.2" z="-1"/>
  <rgb name="irradiance" value="0.6"/></emitter>
 <shape type="rectangle"><transform name="to_world"><scale value="1.4"/></transform>
  <bsdf type="principled"><rgb name="base_color" value="0.8,0.3,0.1"/>
   <float name="roughness" value="0.25"/>{metallic_xml}</bsdf>
 </shape>
</scene>""")
    return str(path)


_CHECKER_XML = (
    '<texture type="checkerboard" name="metallic"><float name="color0" value="0"/>'
    '<float name="color1" value="1"/><transform name="to_uv"><scale x="4" y="4"/></transform>'
    "</texture>"
)


def test_checkerboard_metallic_fits_each_cell_as_well_as_a_uniform_material(tmp_path, small_fits):
    """Issue 20 item 2: a ``principled`` with a checkerboard ``metallic``
    fits each checker cell as well as a uniform material of that cell's
    value does (ΔE2000 vs Mitsuba direct per cell, within CELL_MARGIN).
    Before: one fit per material, the cells' ΔE 3–6× the uniform ones."""
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.direct import render_direct_centres
    from localillum.validation.metrics.colour import delta_e2000_map

    cfg = RenderConfig(shadows=True, materials="fitted")
    checker = load_scene(_plane_scene(tmp_path / "checker.xml", _CHECKER_XML))
    ref = render_direct_centres(checker, 1, 0).image
    white = float(ref.max())
    de_checker = delta_e2000_map(render(checker, cfg).beauty, ref, white=white)
    (m,) = M.scene_materials(checker, "fitted")
    assert m.point_fit is not None and [a.name for a in m.point_fit.axes] == ["metallic"]
    cells = 0
    for value in (0.0, 1.0):
        xml = f'<float name="metallic" value="{value}"/>'
        uniform = load_scene(_plane_scene(tmp_path / f"u{value}.xml", xml))
        assert M.scene_materials(uniform, "fitted")[0].point_fit is None
        ref_u = render_direct_centres(uniform, 1, 0).image
        # the cell: the pixels where the checker scene's reference is this material's
        cell = np.all(np.abs(ref - ref_u) <= 1e-5 * white, -1) & (ref_u.sum(-1) > 1e-3 * white)
        assert cell.sum() > 100, value
        de_u = delta_e2000_map(render(uniform, cfg).beauty, ref_u, white=white)
        got, want = float(de_checker[cell].mean()), float(de_u[cell].mean())
        print(f"metallic {value}: cell ΔE {got:.4f}, uniform ΔE {want:.4f}")
        assert got <= want + CELL_MARGIN, (value, got, want)
        cells += 1
    assert cells == 2


def test_untextured_materials_take_the_per_material_path(small_fits, monkeypatch):
    # no textured scalar parameter: no point fit and the per-point code never
    # runs, so the image is main's bit for bit (checked once against main's
    # code: identical bytes on builtin:physically-based, fitted and auto)
    import importlib

    from localillum.renderer import RenderConfig, render
    from localillum.renderer.point_materials import material_table
    from localillum.scene.loader import load_scene

    def never(*a, **k):
        raise AssertionError("per-point fit evaluated for an untextured material")

    # the module (the package's ``point_materials`` is the function of that name)
    module = importlib.import_module("localillum.renderer.point_materials")
    monkeypatch.setattr(module, "_point_fit", never)
    loaded = load_scene("builtin:physically-based")
    for mode in ("fitted", "auto"):
        assert all(m.point_fit is None for m in M.scene_materials(loaded, mode))
        table = material_table(loaded, "scene", materials=mode)
        assert table.point_fits == []
        render(loaded, RenderConfig(resolution=(24, 12), materials=mode))


def _face_weight_sphere(tmp_path):
    from scenes import uv_sphere

    V, F_, N = uv_sphere(12, 24)
    mesh = mi.Mesh("m", len(V), len(F_), has_vertex_normals=True)
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(V.ravel())
    p["faces"] = mi.UInt32(F_.ravel())
    p["vertex_normals"] = mi.Float(N.ravel())
    p.update()
    w = np.random.default_rng(3).choice([0.0, 1.0], len(F_)).astype(np.float32)
    mesh.add_attribute("face_weight", 1, mi.Float(w))
    path = tmp_path / "w.ply"
    mesh.write_ply(str(path))
    return path


@pytest.mark.slow  # 9 fits and 3 renders: ~20 s on a shared 2-core machine
def test_a_mesh_attribute_blend_of_glossy_bsdfs_is_fitted_per_face(tmp_path, small_fits):
    """Issue 18 item 3 for fitted BSDFs: a ``blendbsdf`` of a red roughplastic
    and a roughconductor weighted by a face ``mesh_attribute`` (0 or 1 per
    face). One fit per material fitted it off the mesh, where the attribute
    reads 0 (the plastic everywhere: measured ΔE 4.5 vs Mitsuba direct); per
    point each face takes its own lobe (measured ΔE 0.32)."""
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.direct import render_direct_centres
    from localillum.validation.metrics.colour import delta_e2000_mean

    ply = _face_weight_sphere(tmp_path)
    path = tmp_path / "blend.xml"
    path.write_text(f"""<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="40"/>
  <transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="40"/></film>
 </sensor>
 <emitter type="point"><point name="position" x="2" y="2" z="3"/><rgb name="intensity" value="20"/>
 </emitter>
 <shape type="ply"><string name="filename" value="{ply}"/>
  <bsdf type="blendbsdf"><texture type="mesh_attribute" name="weight">
   <string name="name" value="face_weight"/></texture>
   <bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.8,0.1,0.1"/>
    <float name="alpha" value="0.2"/></bsdf>
   <bsdf type="roughconductor"><string name="material" value="Au"/>
    <float name="alpha" value="0.15"/></bsdf>
  </bsdf>
 </shape>
</scene>""")
    loaded = load_scene(str(path))
    (m,) = M.scene_materials(loaded, "fitted")
    assert m.point_fit is not None
    assert m.point_fit.report_dict()["axes"][0]["nodes_from"] == "[0, 1]"
    assert P.attribute_names(m.point_fit.axes) == ["face_weight"]
    assert not any("read per point only through" in n for n in m.approximations)
    assert any("table spans [0, 1]" in n for n in m.approximations)
    cfg = RenderConfig(shadows=True, materials="fitted")
    ref = render_direct_centres(loaded, 1, 0).image
    per_point = delta_e2000_mean(render(loaded, cfg).beauty, ref)
    loaded.caches["materials"]["fitted", True] = [dataclasses.replace(m, point_fit=None)]
    loaded.caches.pop("material_table", None)
    per_material = delta_e2000_mean(render(loaded, cfg).beauty, ref)
    print(f"ΔE per point {per_point:.3f}, per material {per_material:.3f}")
    assert per_point <= 1.0 and per_material >= 3.0


def test_point_fit_in_reports_forced_lobes_and_vertex_shading(tmp_path, small_fits):
    # report.json's materials carry the table (and the schema checks it); a
    # forced lobe (--model phong) takes that lobe's fits at every point; Gouraud
    # shading evaluates the textures at the vertices through the same code
    import jsonschema

    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.report.schema import schema

    loaded = load_scene(_plane_scene(tmp_path / "checker.xml", _CHECKER_XML))
    (m,) = M.scene_materials(loaded, "fitted")
    d = m.report_dict()["point_fit"]
    assert d["axes"] == [
        {"parameter": "metallic", "nodes": [0.0, 1.0], "nodes_from": "texture values"}
    ]
    item = schema()["$defs"]["scene"]["properties"]["materials"]["items"]
    jsonschema.validate(m.report_dict(), item)
    bad = dict(m.report_dict(), point_fit=dict(d, axes=[dict(d["axes"][0], nodes_from="guess")]))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, item)
    forced = m.with_lobe("phong")
    assert forced.point_fit.lobes == ("phong",) and m.point_fit.lobes == F.LOBES
    for model in ("phong", "blinn-phong"):
        img = render(loaded, RenderConfig(model=model, materials="fitted")).beauty
        assert np.all(np.isfinite(img)) and img.max() > 0
    # the plane's 4 vertices all lie on checker corners of one value: per vertex,
    # the checker material is the uniform material of that value, exactly
    gouraud = RenderConfig(materials="fitted", shading="gouraud")
    img = render(loaded, gouraud).beauty
    uniform = [
        render(load_scene(_plane_scene(tmp_path / f"g{v}.xml", f'<float name="metallic" '
                                      f'value="{v}"/>')), gouraud).beauty
        for v in (0.0, 1.0)
    ]  # fmt: skip
    assert sum(np.allclose(img, u, rtol=1e-5, atol=1e-7) for u in uniform) == 1


def test_validate_reports_name_the_per_point_fit(tmp_path, small_fits):
    # report.json's materials carry the table where a configuration fitted one
    # (before: only the placeholder mapping "principled: no hand rule (fitted)")
    import jsonschema

    from localillum.scene.loader import load_scene
    from localillum.validation.report.schema import schema
    from localillum.validation.runner import materials_report

    loaded = load_scene(_plane_scene(tmp_path / "checker.xml", _CHECKER_XML))
    assert "point_fit" not in materials_report(loaded)[0]  # nothing fitted yet
    M.scene_materials(loaded, "auto")
    (entry,) = materials_report(loaded)
    assert entry["point_fit"]["axes"][0]["parameter"] == "metallic"
    jsonschema.validate(entry, schema()["$defs"]["scene"]["properties"]["materials"]["items"])
