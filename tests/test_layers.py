"""Chosen EXR layers (``--layers``, manifest ``layers``, ``li.render(layers=)``),
the sweep's shared G-buffer file and the batch's overlapped writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

import localillum as li
from localillum import commands as cli
from localillum.batch import job_complete, load_manifest
from localillum.batch.gbuffer import ATTR_HASH, ATTR_LAYERS, ATTR_PATH
from localillum.errors import BadInputError, Interrupted
from localillum.outputs.exr import TEMPORARY_NAME, is_complete_exr, read_exr, write_exr
from localillum.settings import DEFAULT_LAYERS, LAYER_NAMES, parse_layers

RES = (40, 30)


@pytest.fixture(scope="module")
def scene():
    return li.load("builtin:spheres")


def channels_of(path: Path) -> list[str]:
    with OpenEXR.File(str(path), separate_channels=True) as f:
        return sorted(f.channels())


# ----------------------------------------------------------------- the setting


def test_layer_names_parse_to_one_canonical_tuple():
    assert DEFAULT_LAYERS == ("beauty", "coverage")
    assert (
        parse_layers("normal, beauty") == ("beauty", "normal") == parse_layers(["normal", "beauty"])
    )
    assert parse_layers("all") == LAYER_NAMES
    assert parse_layers("depth,depth") == ("depth",)
    for bad, words in [
        ("beuty", ["'beuty'", "did you mean 'beauty'"]),
        ("", ["at least one"]),
        ("beauty,,depth", ["no empty name"]),
        ("all,normal", ["'all' stands alone"]),
        (3, ["comma-separated"]),
    ]:
        with pytest.raises(BadInputError) as info:
            parse_layers(bad)
        for w in words:
            assert w in str(info.value)


def test_cli_bad_layer_is_exit_2_and_no_file(tmp_path, capsys):
    out = tmp_path / "x.exr"
    with pytest.raises(SystemExit) as info:
        cli.main(["render", "builtin:spheres", "-o", str(out), "--layers", "beauty,normals"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--layers beauty,normals" in err and "did you mean 'normal'" in err
    assert not out.exists()


# ----------------------------------------------------------------- round trips


def test_default_layers_are_rgba_and_round_trip(scene, tmp_path):
    img = li.render(scene, resolution=RES)
    assert list(img.layers) == ["beauty", "coverage"]
    path = img.save(tmp_path / "d.exr")
    assert channels_of(path) == ["A", "B", "G", "R"]
    back, attrs = read_exr(path)
    assert sorted(back) == sorted(img.layers)
    for k, a in img.layers.items():
        assert back[k].tobytes() == np.asarray(a, np.float32).tobytes(), k
    assert attrs["localillum.layers"] == "beauty,coverage"
    assert attrs["software"].startswith("localillum ") and attrs["localillum.render_s"] > 0


@pytest.mark.parametrize("spp", [1, 4])
def test_layers_all_round_trip_and_equal_any_subset(scene, tmp_path, spp):
    every = li.render(scene, resolution=RES, spp=spp, layers="all")
    assert list(every.layers) == list(LAYER_NAMES)
    path = every.save(tmp_path / "all.exr")
    back, _ = read_exr(path)
    assert sorted(back) == sorted(LAYER_NAMES)
    for k, a in every.layers.items():  # every layer read back equals the in-memory one
        assert back[k].tobytes() == np.asarray(a, np.float32).tobytes(), k
    # choosing fewer layers computes fewer, never different values
    for subset in ("beauty", "beauty,coverage", "normal,depth", "specular,albedo"):
        img = li.render(scene, resolution=RES, spp=spp, layers=subset)
        assert list(img.layers) == list(parse_layers(subset))
        for k, a in img.layers.items():
            assert a.tobytes() == every.layers[k].tobytes(), (subset, k)


def test_cli_layers_flag_writes_those_layers(tmp_path):
    out = tmp_path / "n.exr"
    res = f"{RES[0]}x{RES[1]}"
    argv = ["render", "builtin:spheres", "-o", str(out), "--resolution", res]
    assert cli.main([*argv, "--layers", "normal,beauty"]) == 0
    assert channels_of(out) == ["B", "G", "R", "normal.X", "normal.Y", "normal.Z"]
    assert cli.main([*argv, "--layers", "all"]) == 0
    assert len(channels_of(out)) == 26


# ----------------------------------------------------------------- batch: shared G-buffer

SWEEP = """
[[render]]
scene = "builtin:spheres"
resolution = "40x30"
layers = "all"
exponent = [8.0, 64.0]
shading = ["phong", "flat"]
"""


def _batch(tmp_path: Path, text: str = SWEEP) -> tuple[Path, list]:
    manifest = tmp_path / "m.toml"
    manifest.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["batch", str(manifest), "-o", str(out)]) == 0
    return out, load_manifest(manifest).jobs


def test_sweep_writes_shared_layers_once_and_refers_to_them(scene, tmp_path):
    out, jobs = _batch(tmp_path)
    files = sorted((out / "gbuffer").glob("*.exr"))
    assert len(files) == 1  # one scene, one camera
    gb, _ = read_exr(files[0])
    assert "position" in gb and "depth" in gb
    for job in jobs:
        o = job.options
        mem = li.render(
            scene, resolution=RES, layers="all", exponent=o["exponent"], shading=o["shading"]
        )
        own, attrs = read_exr(out / f"{job.id}.exr")
        shared = [n for n in attrs.get(ATTR_LAYERS, "").split(",") if n]
        assert "position" in shared and "position" not in own
        assert (out / attrs[ATTR_PATH]).resolve() == files[0].resolve()
        assert not set(shared) & set(own)
        assert sorted([*own, *shared]) == sorted(LAYER_NAMES)
        for k in LAYER_NAMES:  # each layer, where the file puts it, is the job's own render
            got = own[k] if k in own else gb[k]
            assert got.tobytes() == mem.layers[k].tobytes(), (job.id, k)
        assert "coverage" in own and "beauty" in own  # each job file is an RGBA image
        assert job_complete(job, out) is not None
    # flat shading's normals differ from phong's: they are never taken from phong's G-buffer
    flat = [j for j in jobs if j.options["shading"] == "flat"]
    for j in flat:
        own, attrs = read_exr(out / f"{j.id}.exr")
        assert ("normal" in own) != ("normal" in attrs.get(ATTR_LAYERS, "").split(","))


def test_resume_redoes_jobs_whose_gbuffer_is_missing_or_edited(tmp_path):
    out, jobs = _batch(tmp_path)
    [gfile] = sorted((out / "gbuffer").glob("*.exr"))
    assert all(job_complete(j, out) is not None for j in jobs)
    layers, attrs = read_exr(gfile)
    layers["position"] = layers["position"] + np.float32(1e-3)  # tampered, still a valid EXR
    write_exr(gfile, layers, attrs)
    assert all(job_complete(j, out) is None for j in jobs)
    gfile.unlink()
    assert all(job_complete(j, out) is None for j in jobs)
    assert cli.main(["batch", str(tmp_path / "m.toml"), "-o", str(out)]) == 0  # redone
    assert all(job_complete(j, out) is not None for j in jobs)
    _, attrs = read_exr(out / f"{jobs[0].id}.exr")
    assert attrs[ATTR_HASH] and (out / attrs[ATTR_PATH]).is_file()


def test_resume_checks_the_layers_the_job_asked_for(tmp_path):
    text = SWEEP.replace('layers = "all"', 'layers = "beauty,coverage,depth"')
    out, jobs = _batch(tmp_path, text)
    job, path = jobs[0], out / f"{jobs[0].id}.exr"
    assert job_complete(job, out) is not None
    own, attrs = read_exr(path)
    assert sorted(own) == ["beauty", "coverage"] and attrs[ATTR_LAYERS] == "depth"
    write_exr(path, {"beauty": own["beauty"]}, attrs)  # coverage gone
    assert job_complete(job, out) is None
    write_exr(path, own, {**attrs, ATTR_LAYERS: ""})  # depth no longer referenced
    assert job_complete(job, out) is None
    write_exr(path, own, attrs)
    assert job_complete(job, out) is not None


def test_manifest_layers_list_is_a_sweep_of_layer_sets(tmp_path):
    text = '[[render]]\nscene = "builtin:spheres"\nresolution = "40x30"\n'
    text += 'layers = ["beauty", "beauty,normal"]\n'
    out, jobs = _batch(tmp_path, text)
    assert [j.options["layers"] for j in jobs] == ["beauty", "beauty,normal"]
    assert channels_of(out / f"{jobs[0].id}.exr") == ["B", "G", "R"]
    assert sorted(read_exr(out / f"{jobs[1].id}.exr")[0]) == ["beauty", "normal"]


# ----------------------------------------------------------------- overlapped writes


def test_interrupt_while_a_write_is_in_flight_leaves_no_partial_file(tmp_path, monkeypatch):
    """The writer thread writes job N while job N+1 shades; an interrupt in the
    shading thread lets the write in flight finish (or leave nothing) and
    cancels the rest: every EXR present is complete, no temporary is left."""
    import localillum.outputs.exr as exr
    import localillum.renderer as R

    real_iter, real_write = R.render_iter, exr.write_exr
    started = []

    def slow_write(path, layers, attributes=None, compression="zip"):
        started.append(path)
        time.sleep(0.3)  # the temporary exists while the next job "shades"
        return real_write(path, layers, attributes, compression)

    def interrupted_iter(loaded, cfgs, **kw):
        for n, item in enumerate(real_iter(loaded, cfgs, **kw)):
            yield item
            if n == 1:
                raise Interrupted(signal.SIGINT)

    monkeypatch.setattr(exr, "write_exr", slow_write)
    monkeypatch.setattr(R, "render_iter", interrupted_iter)
    manifest = tmp_path / "m.toml"
    manifest.write_text(SWEEP)
    out = tmp_path / "out"
    status = cli.main(["batch", str(manifest), "-o", str(out)])
    assert status == 128 + signal.SIGINT
    assert started  # a write was in flight or queued
    left = [p for p in out.rglob("*") if TEMPORARY_NAME.match(p.name)]
    assert not left
    exrs = [p for p in out.rglob("*.exr")]
    assert all(is_complete_exr(p, ()) for p in exrs)
    jobs = load_manifest(manifest).jobs
    assert sum(job_complete(j, out) is not None for j in jobs) < len(jobs)


@pytest.mark.slow
def test_sigint_to_a_batch_process_leaves_complete_files_only(tmp_path):
    text = SWEEP.replace('"40x30"', '"320x240"').replace("[8.0, 64.0]", "[4.0, 8.0, 16.0, 64.0]")
    manifest = tmp_path / "m.toml"
    manifest.write_text(text)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "localillum", "batch", str(manifest), "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if out.is_dir() and any(out.glob("*.exr")):
                break
            time.sleep(0.002)
        assert proc.poll() is None, "the batch ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
    finally:
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGINT, err.decode()
    assert not [p for p in out.rglob("*") if TEMPORARY_NAME.match(p.name)]
    assert all(is_complete_exr(p, ()) for p in out.rglob("*.exr"))


def test_the_beauty_alone_is_summed_in_the_kernel_with_the_same_values():
    """With the beauty asked for and none of its parts (the default layers),
    the kernel sums the parts itself and the frame reads back 3 channels, not
    3 per part; the beauty is bit-identical to the read-back sum of the parts
    (layers = "all"), at 1 spp and with the film filter's samples."""
    from localillum import renderer as R
    from localillum.gbuffer import make_frame
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:spheres-ambient")  # ambient, diffuse, AO variance
    for spp in (1, 3):
        kw = dict(resolution=(40, 30), spp=spp, ao_samples=2)
        frame = make_frame(loaded, (40, 30), spp, 0)
        prep = R._prepare(loaded, RenderConfig(**kw), frame)
        assert set(R._frame_values(loaded, prep, frame)) == {"beauty", "coverage", "variance"}
        alone, every = (
            render(loaded, RenderConfig(**kw)),
            render(loaded, RenderConfig(layers="all", **kw)),
        )
        assert np.array_equal(alone.beauty, every.beauty) and np.array_equal(
            alone.variance, every.variance
        )
        assert np.array_equal(alone.layers["coverage"], every.layers["coverage"])


def test_the_writer_does_not_wait_while_a_result_is_reported(tmp_path, monkeypatch):
    """Job N+1's write is handed to the writer before job N's result is
    reported (summary.json and .csv, ``on_progress``): reporting a job never
    leaves the writer idle, and the results still come in job order."""
    import localillum.batch.jobs as jobs_module
    from localillum.batch import run_batch

    real_write = jobs_module._write_render
    events: list[tuple[str, str, float]] = []

    def traced_write(job, result, out_dir, gbuffer=None, ticket=None):
        events.append(("write", job["id"], time.perf_counter()))
        return real_write(job, result, out_dir, gbuffer, ticket)

    def slow_report(result):
        events.append(("report", result["id"], time.perf_counter()))
        time.sleep(0.25)  # a slow summary write

    monkeypatch.setattr(jobs_module, "_write_render", traced_write)
    manifest = tmp_path / "m.toml"
    manifest.write_text(SWEEP.replace('shading = ["phong", "flat"]\n', ""))
    order = [j.id for j in load_manifest(manifest).jobs]
    run_batch(load_manifest(manifest), tmp_path / "out", on_progress=slow_report)
    reports = [(i, t) for kind, i, t in events if kind == "report"]
    writes = {i: t for kind, i, t in events if kind == "write"}
    assert [i for i, _ in reports] == order
    first_reported = reports[0][1]
    assert writes[order[1]] < first_reported + 0.2  # began while job 1 was reported


def test_gbuffer_splits_run_in_ticket_order_whatever_thread_comes_first(tmp_path):
    """Two writer threads: the job queued first puts its layers in the G-buffer
    even when the second job's thread reaches ``split`` first, so the files
    are those of jobs written one by one (found: without the tickets, the
    later job's normals could become the G-buffer's)."""
    import threading

    from localillum.batch.gbuffer import GroupGBuffer

    first = {"beauty": np.zeros((4, 5, 3), np.float32), "normal": np.ones((4, 5, 3), np.float32)}
    second = {"beauty": np.ones((4, 5, 3), np.float32), "normal": np.full((4, 5, 3), 2, np.float32)}
    g = GroupGBuffer(tmp_path, "scene", "key", ("normal",))
    t0, t1 = g.ticket(), g.ticket()
    results = {}
    late = threading.Event()

    def split(name, layers, ticket, wait=None):
        if wait is not None:
            wait.wait(5)
        results[name] = g.split(layers, ticket)

    b = threading.Thread(target=split, args=("second", second, t1))
    b.start()  # reaches split first and waits for ticket 0
    time.sleep(0.1)
    assert b.is_alive() and "second" not in results
    late.set()
    split("first", first, t0, late)
    b.join(5)
    own0, ref0 = results["first"]
    own1, ref1 = results["second"]
    assert "normal" not in own0 and ref0[ATTR_LAYERS] == "normal"  # the G-buffer is job 0's
    assert np.array_equal(own1["normal"], second["normal"]) and ref1 == {}
    assert np.array_equal(read_exr(g.path)[0]["normal"], first["normal"])


def test_a_sweep_written_by_two_writers_equals_one_written_by_one(tmp_path, monkeypatch):
    import localillum.batch.jobs as jobs_module

    (tmp_path / "two").mkdir()
    (tmp_path / "one").mkdir()
    out2, jobs = _batch(tmp_path / "two")
    monkeypatch.setattr(jobs_module, "WRITERS", 1)
    monkeypatch.setattr(jobs_module, "WRITE_QUEUE", 1)
    out1, _ = _batch(tmp_path / "one")
    names = sorted(p.relative_to(out1).as_posix() for p in out1.rglob("*.exr"))
    assert names == sorted(p.relative_to(out2).as_posix() for p in out2.rglob("*.exr"))
    for n in names:
        a, b = read_exr(out1 / n), read_exr(out2 / n)
        assert sorted(a[0]) == sorted(b[0]), n
        assert all(a[0][k].tobytes() == b[0][k].tobytes() for k in a[0]), n
        assert a[1].keys() == b[1].keys(), n
        for k in (ATTR_PATH, ATTR_HASH, ATTR_LAYERS):
            assert a[1].get(k) == b[1].get(k), (n, k)


def test_render_metrics_equal_the_float64_definition():
    """The batch's metrics (computed without a float64 copy of the image) equal
    the float64 mean and peak of 0.2126 R + 0.7152 G + 0.0722 B: the peak
    exactly, the mean to 1e-12; ties, zeros, a negative channel, huge values
    and the render's planar layout."""
    from localillum.batch.jobs import _render_metrics

    def definition(rgb):
        x = rgb.astype(np.float64)
        lum = 0.2126 * x[..., 0] + 0.7152 * x[..., 1] + 0.0722 * x[..., 2]
        return lum.mean(), lum.max()

    rng = np.random.default_rng(7)
    for k in range(300):
        rgb = rng.random((24, 32, 3), dtype=np.float32) * rng.choice([1e-6, 1.0, 1e4, 1e30])
        rgb = rgb.astype(np.float32)
        if k % 3 == 0:
            rgb[...] = rgb[0, 0]  # every pixel ties
        if k % 5 == 0:
            rgb[rng.random((24, 32)) < 0.5] = 0
        if k % 7 == 0:
            rgb[3, 4, 1] = -0.25
        if k % 2:
            rgb = np.ascontiguousarray(rgb.transpose(2, 0, 1)).transpose(1, 2, 0)
        m = _render_metrics({"beauty": rgb, "coverage": (rgb[..., 0] > 0).astype(np.float32)})
        mean, peak = definition(rgb)
        assert m["max_luminance"] == peak, k
        assert abs(m["mean_luminance"] - mean) <= 1e-12 * abs(mean), k
        assert m["coverage"] == np.mean(rgb[..., 0] > 0)
    assert _render_metrics({"beauty": np.zeros((2, 3, 3), np.float32)})["max_luminance"] == 0.0
