"""A sweep renders like the same jobs one at a time, pixel for pixel.

A batch groups its render jobs by scene (one load) and camera (one traced
G-buffer at 1 spp, shaded N times: :func:`localillum.renderer.render_iter`).
Sharing work must not change a single value: every EXR layer of a sweep's job
is bit-identical to the same job run alone in its own batch.
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import every_delta_light_scene

from localillum import counters
from localillum.batch import jobs as batch_jobs
from localillum.batch import load_manifest, run_batch
from localillum.outputs.exr import read_exr
from localillum.renderer import RenderConfig, render, render_many
from localillum.settings import RENDER_SETTINGS

#: a Gaussian film (no rfilter in the XML: Mitsuba's default), three delta
#: light types, Blinn-Phong; spp 1 and 3; AO; flat / Gouraud / Phong
SWEEP = """
[defaults]
resolution = "40x30"
layers = "all"
[[render]]
scene = "{xml}"
name = "delta"
exponent = [4, 500]
normalization = ["energy", "classic"]
spp = [1, 3]
[[render]]
scene = "builtin:spheres-ambient"
ao_samples = [0, 2]
[[render]]
scene = "builtin:coarse-sphere"
shading = ["flat", "gouraud"]
"""
#: jobs, distinct scenes and distinct cameras (scene, resolution, spp, seed)
JOBS, SCENES, CAMERAS = 8 + 2 + 2, 3, 2 + 1 + 1
#: configurations of the delta scene's 3-spp camera (each traces its own)
OWN_TRACES = 4


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def _stored_default(name: str):
    from localillum.batch.manifest import _stored

    return _stored(RENDER_SETTINGS[name], RENDER_SETTINGS[name].default)


def _job_layers(out, job_id: str) -> dict:
    """A job's layers: its own file's and those it takes from the sweep's G-buffer."""
    from localillum.batch.gbuffer import check_reference

    path = out / f"{job_id}.exr"
    own, attrs = read_exr(path)
    shared = check_reference(path, attrs, own)
    assert shared is not None, job_id
    return {**own, **shared}


def _single_manifest(job) -> str:
    """A manifest with ``job`` alone, every option written out."""
    lines = ["[[render]]", f'scene = "{job.scene}"']
    for k, v in job.options.items():
        if k in RENDER_SETTINGS and v == _stored_default(k):
            continue  # a default (visibility with Phong shading would be refused)
        if v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    xml = every_delta_light_scene(tmp, 40, 30)
    path = tmp / "sweep.toml"
    path.write_text(SWEEP.format(xml=xml.as_posix()))
    manifest = load_manifest(path)
    batch_jobs._SCENES.clear()  # this batch loads its scenes itself
    counters.reset()
    result = run_batch(manifest, tmp / "out")
    return manifest, result, counters.counts(), tmp


def test_the_sweep_runs_every_job(sweep):
    manifest, result, _, _ = sweep
    assert len(manifest.jobs) == JOBS
    assert result.counts["done"] == len(manifest.jobs) and not result.failures


def test_the_sweep_loads_each_scene_once_and_traces_each_camera_once(sweep):
    manifest, _, counts, _ = sweep
    assert counts["load_scene"] == SCENES
    # 1-spp cameras trace once for all their configurations; the 3-spp camera
    # of the delta scene traces once per configuration
    assert counts["trace"] == (CAMERAS - 1) + OWN_TRACES


def test_sweep_outputs_are_bit_identical_to_the_jobs_run_one_by_one(sweep):
    manifest, _, _, tmp = sweep
    for n, job in enumerate(manifest.jobs):
        single = tmp / f"single{n}.toml"
        single.write_text(_single_manifest(job))
        alone = load_manifest(single)
        assert len(alone.jobs) == 1 and alone.jobs[0].options == job.options
        out = tmp / f"single{n}"
        assert run_batch(alone, out).counts["done"] == 1
        want = _job_layers(out, alone.jobs[0].id)
        got = _job_layers(tmp / "out", job.id)
        assert sorted(got) == sorted(want), job.id
        for layer in want:
            assert np.array_equal(got[layer], want[layer]), (job.id, layer)


def test_render_many_equals_render_with_a_shared_gbuffer(tmp_path):
    """The API path: configurations sharing a 1-spp camera trace once and
    give render()'s values, bit for bit (variance included)."""
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres-ambient")
    cfgs = [
        RenderConfig(layers="all", resolution=(32, 24), ao_samples=ao, normalization=norm)
        for ao in (0, 3)
        for norm in ("energy", "classic")
    ]
    counters.reset()
    many = render_many(loaded, cfgs)
    assert counters.counts()["trace"] == 1
    for cfg, got in zip(cfgs, many):
        want = render(loaded, cfg)
        for k in want.layers:
            assert np.array_equal(got.layers[k], want.layers[k]), (cfg.label(), k)
        assert (got.variance is None) == (want.variance is None)
        if want.variance is not None:
            assert np.array_equal(got.variance, want.variance)


def test_a_shared_gbuffer_that_does_not_fit_is_not_shared():
    """With room for one frame's layers but not for a traced G-buffer of the
    whole frame, each configuration traces its own tiles: same values."""
    from localillum.gbuffer import make_frame
    from localillum.renderer import _hit_lane_bytes, plan_render
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres")
    cfgs = [RenderConfig(layers="all", resolution=(96, 64), exponent=e) for e in (8.0, 64.0)]
    plan = plan_render(loaded, cfgs[0], max_memory=1 << 40)
    hit_bytes = _hit_lane_bytes(loaded, make_frame(loaded, (96, 64)))
    assert hit_bytes > 100  # ray, surface interaction, preliminary hit per lane
    budget = plan.output_bytes + 96 * 64 * plan.lane_bytes + hit_bytes * 96 * 64 // 2
    counters.reset()
    tight = render_many(loaded, cfgs, max_memory=budget)
    assert counters.counts()["trace"] == len(cfgs)
    counters.reset()
    roomy = render_many(loaded, cfgs)
    assert counters.counts()["trace"] == 1
    for a, b in zip(tight, roomy):
        for k in a.layers:
            assert np.array_equal(a.layers[k], b.layers[k]), k


def test_a_sweep_traces_its_shadow_rays_once_with_the_same_values():
    """Configurations on one shared G-buffer with the same lights and shadows
    on read one shadow table (the rays do not depend on the material); each
    is bit-identical to render() alone, which traces its own shadow rays.
    A configuration without shadows, or with Gouraud shading (its shadow
    rays are per fragment of its own elements), does not use the table."""
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres")  # point, attenuated point, spot, sun, ...
    cfgs = [RenderConfig(layers="all", resolution=(48, 32), exponent=e) for e in (2.0, 30.0, 900.0)]
    cfgs += [
        RenderConfig(layers="all", resolution=(48, 32), shadows=False),
        RenderConfig(layers="all", resolution=(48, 32), normalization="classic"),
    ]
    counters.reset()
    many = render_many(loaded, cfgs)
    assert counters.counts()["trace"] == 1 and counters.counts()["shadow_table"] == 1
    for cfg, got in zip(cfgs, many):
        want = render(loaded, cfg)
        for k in want.layers:
            assert np.array_equal(got.layers[k], want.layers[k]), (cfg.label(), k)
    # the scene has shadows: the shared answers are not all "visible"
    unshadowed = render(
        loaded, RenderConfig(layers="all", resolution=(48, 32), exponent=2.0, shadows=False)
    )
    assert not np.array_equal(many[0].beauty, unshadowed.beauty)


def test_one_configuration_makes_no_shadow_table():
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres")
    counters.reset()
    render_many(
        loaded,
        [RenderConfig(resolution=(16, 12)), RenderConfig(resolution=(16, 12), shadows=False)],
    )
    assert counters.counts().get("shadow_table", 0) == 0


def test_an_exponent_sweep_traces_its_layer_types_once():
    """The layer types (read from a one-lane trace of the shading graph) do
    not depend on the exponent, seed or resolution: an exponent sweep traces
    them once, not once a job (1.7 ms a job of an 8x8 batch); other layers, or
    AO (its variance), are traced on their own, and every render's layers have
    the types of a fresh trace."""
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres")
    cfgs = [
        RenderConfig(resolution=(16, 12), exponent=e, seed=s) for e in (2.0, 50.0) for s in (0, 3)
    ]
    cfgs += [RenderConfig(resolution=(8, 6)), RenderConfig(resolution=(16, 12), layers="all")]
    cfgs += [RenderConfig(resolution=(16, 12), layers="all", ao_samples=2)]
    outs = render_many(loaded, cfgs)
    # the four swept jobs; the scene's own exponents; all layers; all layers with AO
    assert len(loaded.caches["layer_types"]) == 4
    fresh = load_scene("builtin:spheres")
    for cfg, got in zip(cfgs, outs):
        alone = render(fresh, cfg)
        fresh.caches.pop("layer_types")
        assert sorted(got.layers) == sorted(alone.layers)
        for k in alone.layers:
            assert got.layers[k].dtype == alone.layers[k].dtype, k
            assert got.layers[k].shape == alone.layers[k].shape, k
        assert (got.variance is None) == (alone.variance is None)


def _sweep_cfgs(n: int = 4):
    return [RenderConfig(resolution=(24, 16), exponent=float(2 + 40 * k)) for k in range(n)]


def test_the_next_kernel_starts_before_a_frame_is_handed_on(monkeypatch):
    """On a shared G-buffer, frame k+1 is launched right after frame k is
    read back, before k is yielded: the caller's work (a batch's writes)
    overlaps the next kernel. Yields stay in configuration order."""
    import localillum.renderer as R
    from localillum.scene.loader import load_scene

    events: list[tuple[str, int]] = []
    real_launch = R._Ahead.launch
    launched = [0]

    def traced_launch(self):
        events.append(("launch", launched[0]))
        launched[0] += 1
        return real_launch(self)

    monkeypatch.setattr(R._Ahead, "launch", traced_launch)
    loaded = load_scene("builtin:spheres")
    for i, _ in R.render_iter(loaded, _sweep_cfgs()):
        events.append(("yield", i))
    assert events == [
        ("launch", 0),
        ("launch", 1),
        ("yield", 0),
        ("launch", 2),
        ("yield", 1),
        ("launch", 3),
        ("yield", 2),
        ("yield", 3),
    ]


def test_a_frame_s_time_is_its_own_not_the_caller_s():
    """``timings['total_s']`` (a batch's ``render_s``) counts the frame's graph
    and its kernel from its launch, not the caller's work between yields,
    which the next kernel overlaps."""
    import time as clock

    import localillum.renderer as R
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres")
    list(R.render_iter(loaded, _sweep_cfgs()))  # compiled
    times = []
    for _, out in R.render_iter(loaded, _sweep_cfgs()):
        times.append(out.timings["total_s"])
        clock.sleep(0.4)  # the caller writes its file
    assert max(times) < 0.4, times


def test_a_failing_frame_between_launched_ones_fails_alone_and_in_order(monkeypatch):
    """A frame whose graph cannot be built, one whose launch fails and one
    whose read-back fails are each reported in order between the others,
    which stay bit-identical to render()."""
    import localillum.renderer as R
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres")
    cfgs = _sweep_cfgs(6)
    want = [render(loaded, c).beauty for c in cfgs]
    real_build, real_frame, real_launch = R._build_ahead, R._render_frame, R._Ahead.launch

    def build(loaded_, prep, *a, **k):
        if prep.cfg == cfgs[1]:
            raise RuntimeError("graph of 1")
        ahead = real_build(loaded_, prep, *a, **k)
        ahead.test_cfg = prep.cfg
        return ahead

    def launch(self):
        if self.test_cfg == cfgs[4]:
            raise RuntimeError("launch of 4")
        return real_launch(self)

    def frame_(loaded_, prep, *a, **k):
        out = real_frame(loaded_, prep, *a, **k)
        if prep.cfg == cfgs[3]:
            raise RuntimeError("read-back of 3")
        return out

    monkeypatch.setattr(R, "_build_ahead", build)
    monkeypatch.setattr(R._Ahead, "launch", launch)
    monkeypatch.setattr(R, "_render_frame", frame_)
    order: list = []
    for i, out in R.render_iter(loaded, cfgs, on_error=lambda i, e: order.append((i, str(e)))):
        order.append(i)
        assert np.array_equal(out.beauty, want[i])
    assert order == [0, (1, "graph of 1"), 2, (3, "read-back of 3"), (4, "launch of 4"), 5]
