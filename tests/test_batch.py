"""``localillum batch``: manifests, outputs, resume after SIGKILL, Dask, determinism."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from localillum import commands as cli
from localillum.batch import job_complete, load_manifest, parse_manifest
from localillum.batch.jobs import job_layers
from localillum.errors import BadInputError
from localillum.outputs.exr import TEMPORARY_NAME, is_complete_exr, read_exr

#: a small scene with a blinnphong BSDF (an XML file for the exponent sweep)
SCENE_XML = """<scene version="3.0.0">
  <sensor type="perspective" id="cam">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0,-5,2" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="32"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="point" id="lamp">
    <point name="position" value="2,-3,3"/><rgb name="intensity" value="20,18,16"/>
  </emitter>
  <bsdf type="blinnphong" id="glossy">
    <rgb name="diffuse_reflectance" value="0.4,0.3,0.2"/>
    <rgb name="specular_reflectance" value="0.5,0.5,0.5"/>
    <float name="exponent" value="30"/>
  </bsdf>
  <shape type="sphere" id="ball"><ref id="glossy"/></shape>
</scene>
"""

MANIFEST = """
[defaults]
resolution = "64x48"

[[render]]
scene = "builtin:coarse-sphere"
shading = ["flat", "gouraud", "phong"]

[[render]]
scene = "ball.xml"
exponent = [8, 128]
layers = "beauty,diffuse,specular,coverage"
"""


def batch_main(argv: list[str]) -> int:
    """``localillum batch ARGV`` through the CLI when wired, else the module's main."""
    return cli.main(["batch", *argv])


def batch_command() -> list[str]:
    return [sys.executable, "-m", "localillum", "batch"]


def write_manifest(folder: Path, text: str = MANIFEST, name: str = "batch.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ball.xml").write_text(SCENE_XML)
    path = folder / name
    path.write_text(text)
    return path


def pixels(path: Path) -> dict[str, np.ndarray]:
    return read_exr(path)[0]


def assert_same_pixels(a: Path, b: Path) -> None:
    la, lb = pixels(a), pixels(b)
    assert sorted(la) == sorted(lb)
    for k in la:
        assert la[k].tobytes() == lb[k].tobytes(), f"{a.name}: layer {k} differs"


def exr_outputs(folder: Path) -> list[Path]:
    return sorted(p for p in folder.glob("*.exr") if not p.name.startswith("."))


# --------------------------------------------------------------------------- manifest


def test_sweeps_expand_to_readable_unique_ids(tmp_path):
    m = load_manifest(write_manifest(tmp_path))
    assert [j.id for j in m.jobs] == [
        "coarse-sphere__shading=flat",
        "coarse-sphere__shading=gouraud",
        "coarse-sphere__shading=phong",
        "ball__exponent=8",
        "ball__exponent=128",
    ]
    ball = m.jobs[3]
    assert ball.scene == str((tmp_path / "ball.xml").resolve())  # relative to the manifest
    assert ball.options["resolution"] == "64x48"  # from [defaults]
    assert ball.options["exponent"] == 8.0 and ball.options["shading"] == "phong"
    assert len({j.hash for j in m.jobs}) == len(m.jobs)


def test_cartesian_product_and_clash_resolution(tmp_path):
    text = """
    [[render]]
    scene = "builtin:spheres"
    shading = ["flat", "phong"]
    shadows = [true, false]
    [[render]]
    scene = "builtin:spheres"
    spp = 2
    [[render]]
    scene = "builtin:spheres"
    spp = 4
    [[validate]]
    scene = "builtin:spheres"
    """
    ids = [j.id for j in parse_manifest(text, base_dir=tmp_path).jobs]
    assert ids[:4] == [
        "spheres__shading=flat__shadows=true",
        "spheres__shading=flat__shadows=false",
        "spheres__shading=phong__shadows=true",
        "spheres__shading=phong__shadows=false",
    ]
    assert ids[4:] == ["spheres__spp=2", "spheres__spp=4", "spheres"]
    assert len(set(ids)) == len(ids)


def test_the_same_job_twice_is_bad_input(tmp_path):
    text = '[[render]]\nscene = "builtin:spheres"\n[[render]]\nscene = "builtin:spheres"\n'
    with pytest.raises(BadInputError, match=r"\[\[render\]\] #1 and \[\[render\]\] #2"):
        parse_manifest(text, path="m.toml", base_dir=tmp_path)


@pytest.mark.parametrize(
    "text, words",
    [
        ('[[render]]\nscene = "builtin:spheres"\nshadow = true\n', ["[[render]] #1", "'shadow'"]),
        (
            '[defaults]\ncolour = 1\n[[render]]\nscene = "builtin:spheres"\n',
            ["[defaults]", "colour"],
        ),
        (
            '[[validate]]\nscene = "builtin:spheres"\nshading = "flat"\n',
            ["[[validate]] #1", "shading"],
        ),
        ('[render]\nscene = "builtin:spheres"\n', ["'render'", "array of tables"]),
        ('jobs = 3\n[[render]]\nscene = "builtin:spheres"\n', ["top-level", "'jobs'"]),
        ('[[render]]\nshading = "flat"\n', ["[[render]] #1", "'scene'"]),
        ('[[render]]\nscene = "builtin:nope"\n', ["scene", "nope"]),
        ('[[render]]\nscene = "missing.xml"\n', ["scene", "missing.xml", "not found"]),
        (
            '[[render]]\nscene = "builtin:spheres"\nshading = "toon"\n',
            ["shading", '"toon"', "choose one of phong"],
        ),
        ('[[render]]\nscene = "builtin:spheres"\nshading = []\n', ["shading", "empty"]),
        ('[[render]]\nscene = "builtin:spheres"\nspp = 0\n', ["spp = 0", "must be in 1.."]),
        ('[[render]]\nscene = "builtin:spheres"\nspp = true\n', ["spp = true", "integer"]),
        ('[[render]]\nscene = "builtin:spheres"\nspp = 1.5\n', ["spp = 1.5", "integer"]),
        ('[[render]]\nscene = "builtin:spheres"\nexponent = nan\n', ["exponent = nan", "finite"]),
        ('[[render]]\nscene = "builtin:spheres"\nexponent = -inf\n', ["exponent = -inf"]),
        (
            '[[render]]\nscene = "builtin:spheres"\nexponent = -2\n',
            ["exponent = -2", "must be in 0.."],
        ),
        ('[[render]]\nscene = "builtin:spheres"\nresolution = "0x0"\n', ["resolution", '"0x0"']),
        ('[[render]]\nscene = "builtin:spheres"\nresolution = [64, 48]\n', ["resolution = 64"]),
        ('[[render]]\nscene = "builtin:spheres"\nshadows = "yes"\n', ['shadows = "yes"']),
        ('[[render]]\nscene = "builtin:spheres"\nshading = ["flat", "flat"]\n', ["repeats"]),
        ('[defaults]\nvariant = "cpu"\n[[render]]\nscene = "builtin:spheres"\n', ["variant"]),
        ("[[render]]\nscene = 'builtin:spheres'\nspp = [" + "1," * 20 + "1]\n", ["repeats"]),
        ("", ["no jobs"]),
        ("[[render]\n", ["malformed TOML"]),
    ],
)
def test_manifest_errors_name_the_table_key_and_value(tmp_path, text, words):
    with pytest.raises(BadInputError) as info:
        parse_manifest(text, path="m.toml", base_dir=tmp_path)
    msg = str(info.value)
    assert msg.startswith("m.toml") and "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_too_many_jobs_is_bad_input(tmp_path):
    text = (
        '[[render]]\nscene = "builtin:spheres"\n'
        f"seed = {list(range(200))}\nspp = {list(range(1, 101))}\n"
    )
    with pytest.raises(BadInputError, match="more than 10000 jobs"):
        parse_manifest(text, base_dir=tmp_path)


def test_job_hash_follows_settings_and_scene_content(tmp_path):
    path = write_manifest(tmp_path)
    before = {j.id: j.hash for j in load_manifest(path).jobs}
    (tmp_path / "ball.xml").write_text(SCENE_XML.replace("20,18,16", "21,18,16"))
    after = {j.id: j.hash for j in load_manifest(path).jobs}
    assert {k for k in before if before[k] != after[k]} == {
        "ball__exponent=8",
        "ball__exponent=128",
    }
    path.write_text(MANIFEST.replace("64x48", "64x40"))
    assert not set(after.values()) & {j.hash for j in load_manifest(path).jobs}


# --------------------------------------------------------------------------- running


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """One uninterrupted in-process run of MANIFEST."""
    folder = tmp_path_factory.mktemp("reference")
    manifest = write_manifest(folder)
    assert batch_main([str(manifest), "-o", str(folder / "out")]) == 0
    return manifest, folder / "out"


def test_batch_writes_every_output_and_the_summary(reference_run):
    manifest, out = reference_run
    jobs = load_manifest(manifest).jobs
    for j in jobs:
        path = out / f"{j.id}.exr"
        assert is_complete_exr(path, job_layers(j))
        attrs = read_exr(path)[1]
        assert attrs["localillum.job"] == j.hash and attrs["localillum.job_id"] == j.id
    assert read_exr(out / "ball__exponent=8.exr")[1]["localillum.exponent"] == 8.0  # typed float
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"] == {"total": 5, "done": 5, "skipped": 0, "failed": 0, "pending": 0}
    rows = {r["id"]: r for r in summary["jobs"]}
    assert list(rows) == [j.id for j in jobs]
    for r in rows.values():
        assert r["status"] == "done" and r["time_s"] > 0
        assert r["metrics"]["width"] == 64 and r["metrics"]["coverage"] > 0.05
        assert np.isfinite(r["metrics"]["mean_luminance"])
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert csv_lines[0].startswith("id,kind,status,scene,time_s")
    assert len(csv_lines) == 1 + len(jobs)


def test_exponent_sweep_changes_the_highlight_only(reference_run):
    _, out = reference_run
    lo, hi = pixels(out / "ball__exponent=8.exr"), pixels(out / "ball__exponent=128.exr")
    assert np.array_equal(lo["diffuse"], hi["diffuse"])
    assert not np.array_equal(lo["specular"], hi["specular"])
    assert hi["specular"].max() > lo["specular"].max()  # (α+8)/8π: a tighter, brighter peak


def test_rerun_skips_complete_outputs_and_redoes_invalid_ones(reference_run, tmp_path):
    _, ref = reference_run
    manifest = write_manifest(tmp_path)  # a copy this test may edit
    out = tmp_path / "out"
    assert batch_main([str(manifest), "-o", str(out)]) == 0
    mtimes = {p.name: p.stat().st_mtime_ns for p in exr_outputs(out)}
    # corrupt one output, give another a foreign job hash, leave a stale temporary
    flat = out / "coarse-sphere__shading=flat.exr"
    flat.write_bytes(flat.read_bytes()[: flat.stat().st_size // 2])
    stale = out / ".ball__exponent=8.exr.0123456789ab.localillum-tmp"
    stale.write_bytes(b"partial")
    foreign = out / "notes" / ".x.backup_1.tmp"  # someone else's: kept
    foreign.parent.mkdir()
    foreign.write_bytes(b"mine")
    assert batch_main([str(manifest), "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    status = {r["id"]: r["status"] for r in summary["jobs"]}
    assert status.pop("coarse-sphere__shading=flat") == "done"
    assert set(status.values()) == {"skipped"}
    assert not stale.exists()
    assert foreign.read_bytes() == b"mine"
    for p in exr_outputs(out):
        if p.name != flat.name:
            assert p.stat().st_mtime_ns == mtimes[p.name]  # untouched
        assert_same_pixels(p, ref / p.name)
    # a changed manifest invalidates exactly the jobs it changes
    manifest.write_text(manifest.read_text().replace("[8, 128]", "[8, 128]\nspp = 2"))
    assert batch_main([str(manifest), "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    status = {r["id"]: r["status"] for r in summary["jobs"]}
    assert status == {
        "coarse-sphere__shading=flat": "skipped",
        "coarse-sphere__shading=gouraud": "skipped",
        "coarse-sphere__shading=phong": "skipped",
        "ball__exponent=8": "done",
        "ball__exponent=128": "done",
    }


def test_validate_job_writes_reports_and_resumes(tmp_path):
    text = '[[validate]]\nscene = "builtin:coarse-sphere"\nquick = true\nruns = 1\nmax_side = 24\n'
    manifest = write_manifest(tmp_path, text)
    out = tmp_path / "out"
    assert batch_main([str(manifest), "-o", str(out)]) == 0
    (job,) = load_manifest(manifest).jobs
    report = json.loads((out / job.id / "report.json").read_text())
    assert report["scenes"][0]["scene"] == "builtin:coarse-sphere"
    assert (out / job.id / ".complete").read_text().strip() == job.hash
    assert job_complete(job, out)["implementation_failed"] == 0
    assert batch_main([str(manifest), "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["jobs"][0]["status"] == "skipped"
    assert summary["jobs"][0]["metrics"]["configs"] >= 3
    (out / job.id / "report.html").unlink()  # incomplete: redone
    assert job_complete(job, out) is None


def test_same_batch_twice_gives_bit_identical_pixels(reference_run, tmp_path):
    manifest, ref = reference_run
    assert batch_main([str(manifest), "-o", str(tmp_path / "again")]) == 0
    names = [p.name for p in exr_outputs(ref)]
    assert names == [p.name for p in exr_outputs(tmp_path / "again")] and len(names) == 5
    for name in names:
        assert_same_pixels(ref / name, tmp_path / "again" / name)


def test_same_render_twice_gives_bit_identical_pixels(tmp_path):
    args = ["builtin:spheres-ambient", "--resolution", "48x32", "--ao", "4", "--spp", "2"]
    for name in ("a.exr", "b.exr"):
        assert cli.main(["render", *args, "--seed", "7", "-o", str(tmp_path / name)]) == 0
    assert_same_pixels(tmp_path / "a.exr", tmp_path / "b.exr")


# --------------------------------------------------------------------------- SIGKILL


KILL_MANIFEST = """
[defaults]
resolution = "320x240"
spp = 4

[[render]]
scene = "builtin:spheres"
shading = ["phong", "gouraud", "flat"]
shadows = [true, false]

[[render]]
scene = "ball.xml"
exponent = [8, 64]
"""


def test_sigkill_mid_batch_then_rerun_completes_every_output(tmp_path):
    manifest = write_manifest(tmp_path, KILL_MANIFEST)
    jobs = load_manifest(manifest).jobs
    assert len(jobs) == 8
    out = tmp_path / "out"
    log = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(
        [*batch_command(), str(manifest), "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=log,
    )
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if out.is_dir() and len(exr_outputs(out)) >= 2:
                break
            time.sleep(0.005)
        assert proc.poll() is None, "the batch ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        log.close()
    assert proc.returncode == -signal.SIGKILL
    finished = exr_outputs(out)
    assert 2 <= len(finished) < len(jobs)
    by_id = {j.id: j for j in jobs}
    for p in finished:  # what a kill leaves is complete and valid, never partial
        assert job_complete(by_id[p.stem], out) is not None, p.name
    summary = json.loads((out / "summary.json").read_text())  # a valid summary
    assert summary["counts"]["total"] == 8
    assert summary["counts"]["done"] <= len(finished)

    assert batch_main([str(manifest), "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["done"] + summary["counts"]["skipped"] == 8
    assert summary["counts"]["skipped"] >= len(finished)
    assert not [p for p in out.rglob("*") if TEMPORARY_NAME.match(p.name)]
    clean = tmp_path / "clean"
    assert batch_main([str(manifest), "-o", str(clean)]) == 0
    for j in jobs:
        assert job_complete(j, out) is not None
        assert_same_pixels(out / f"{j.id}.exr", clean / f"{j.id}.exr")


# --------------------------------------------------------------------------- Dask


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        silence_logs=40,
    ) as c:
        yield c


def test_local_cluster_results_equal_the_in_process_run(cluster, reference_run, tmp_path):
    manifest, ref = reference_run
    out = tmp_path / "dask"
    assert (
        batch_main([str(manifest), "-o", str(out), "--scheduler", cluster.scheduler_address]) == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scheduler"] == cluster.scheduler_address
    assert summary["counts"]["done"] == 5
    workers = {r["worker"] for r in summary["jobs"]}
    assert all(not w.endswith(f":{os.getpid()}") for w in workers)  # ran on the workers
    names = [p.name for p in exr_outputs(ref)]
    assert names == [p.name for p in exr_outputs(out)]
    for name in names:
        assert_same_pixels(ref / name, out / name)
    # resume works the same way on the cluster
    assert (
        batch_main([str(manifest), "-o", str(out), "--scheduler", cluster.scheduler_address]) == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["skipped"] == 5


def test_workers_set_the_variant_once(cluster):
    from distributed import Client

    with Client(cluster.scheduler_address, set_as_default=False) as client:
        from localillum.batch import cluster as batch_cluster

        client.register_plugin(
            batch_cluster.VariantPlugin("llvm_ad_rgb"), name="localillum-variant"
        )
        variants = client.run(lambda: __import__("mitsuba").variant())
    assert set(variants.values()) == {"llvm_ad_rgb"} and len(variants) == 2
