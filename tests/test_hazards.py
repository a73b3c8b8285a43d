"""Hazards of a demanding user or an attacker (issue 21), one test each.

- data loss: an output that is an input (diff, render, reference, batch),
  a folder localillum did not make in the way (batch validate jobs,
  ``validate -o``), a scene folder as a batch's output;
- concurrency: two batches on one output folder (a lock; a dead holder's
  lock recovered);
- names: jobs whose outputs clash, unicode job names;
- signals and messages: SIGHUP, truncated EXRs, FIFOs, paths with spaces, an
  interrupted ``validate``;
- determinism across Dr.Jit thread counts; scale (many lights, many ``-D``).

Every message is one line; bad input is exit 2 with nothing destroyed.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from localillum import commands as cli
from localillum.batch import load_manifest
from localillum.outputs.exr import read_exr, write_exr
from localillum.outputs.safety import LOCK_NAME, OWNER_MARKER, FolderLock

ROOT = Path(__file__).resolve().parents[1]
#: a bound on every subprocess here [s] (a loaded 2-core CI machine)
TIMEOUT_S = 240


def _digest(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` → its SHA-256 (what "untouched" means)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("LOCALILLUM_DEBUG", None)
    return env


SCENE_XML = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0,-5,2" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="12"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="point" id="lamp">
    <point name="position" value="2,-3,3"/><rgb name="intensity" value="20,18,16"/>
  </emitter>
  <shape type="ply"><string name="filename" value="{mesh}"/></shape>
</scene>
"""

#: a one-triangle ASCII PLY
PLY = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    "-1 0 -1\n1 0 -1\n0 0 1\n3 0 1 2\n"
)


def scene_folder(folder: Path, mesh: str = "mesh/tri.ply") -> Path:
    """A scene whose mesh lives in a sub-folder (``mesh/``)."""
    (folder / mesh).parent.mkdir(parents=True, exist_ok=True)
    (folder / mesh).write_text(PLY)
    scene = folder / "scene.xml"
    scene.write_text(SCENE_XML.format(mesh=mesh))
    return scene


# --------------------------------------------------------------------------- data loss


def test_diff_refuses_an_error_map_over_its_own_input(tmp_path, capsys):
    a = write_exr(tmp_path / "A.exr", {"beauty": np.full((4, 5, 3), 0.5, np.float32)})
    b = write_exr(tmp_path / "B.exr", {"beauty": np.full((4, 5, 3), 0.25, np.float32)})
    os.link(a, tmp_path / "hard.exr")
    (tmp_path / "sym.exr").symlink_to(b)
    before = _digest(tmp_path)
    for out in (a, b, tmp_path / "hard.exr", tmp_path / "sym.exr", tmp_path / "." / "A.exr"):
        assert cli.main(["diff", str(a), str(b), "-o", str(out)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert "is an input of this run" in line and str(out) in line
    assert _digest(tmp_path) == before  # nothing written, nothing replaced
    assert cli.main(["diff", str(a), str(b), "-o", str(tmp_path / "err.exr")]) == 0


def test_render_and_reference_refuse_an_output_the_scene_reads(tmp_path, capsys):
    scene = scene_folder(tmp_path)
    tex = tmp_path / "tex.exr"
    write_exr(tex, {"beauty": np.full((2, 2, 3), 0.5, np.float32)})
    # the scene reads tex.exr as a bitmap texture
    text = scene.read_text().replace(
        '<shape type="ply">',
        '<shape type="ply"><bsdf type="diffuse"><texture type="bitmap" name="reflectance">'
        '<string name="filename" value="tex.exr"/></texture></bsdf>',
    )
    scene.write_text(text)
    before = _digest(tmp_path)
    for command in ("render", "reference"):
        assert cli.main([command, str(scene), "-o", str(tex)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert "is an input of this run" in line, line
    assert _digest(tmp_path) == before


def _validate_manifest(folder: Path, name: str = "job") -> Path:
    m = folder / "m.toml"
    m.write_text(
        f'[[validate]]\nscene = "builtin:coarse-sphere"\nname = "{name}"\nquick = true\n'
        "runs = 1\nmax_side = 16\nper_light = false\n"
    )
    return m


def test_batch_never_empties_a_validate_folder_it_did_not_make(tmp_path, capsys):
    m = _validate_manifest(tmp_path)
    out = tmp_path / "out"
    (out / "job").mkdir(parents=True)
    (out / "job" / "holiday.jpg").write_bytes(b"\xff\xd8 my holiday")
    before = _digest(out)
    assert cli.main(["batch", str(m), "-o", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "job" in line and "not made by localillum" in line, line
    assert _digest(out) == before  # untouched, and no summary / marker written


def test_batch_refuses_the_scene_folder_whose_mesh_is_named_like_a_job(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    scene = scene_folder(scenes, "mesh/tri.ply")
    m = tmp_path / "m.toml"
    m.write_text(
        f'[[validate]]\nscene = "{scene}"\nname = "mesh"\nquick = true\nruns = 1\n'
        "max_side = 16\nper_light = false\n"
    )
    before = _digest(scenes)
    # an owned folder (a marker put there) does not make the mesh removable
    for owned in (False, True):
        if owned:
            (scenes / OWNER_MARKER).write_text("localillum batch\n")
            before = _digest(scenes)
        assert cli.main(["batch", str(m), "-o", str(scenes)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert "mesh" in line, line
        assert _digest(scenes) == before


def test_batch_refuses_files_of_its_names_in_a_folder_it_did_not_make(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"mine": true}')
    m = tmp_path / "m.toml"
    m.write_text('[[render]]\nscene = "builtin:coarse-sphere"\nresolution = "8x6"\n')
    assert cli.main(["batch", str(m), "-o", str(out)]) == 2
    assert "summary.json" in _one_error_line(capsys.readouterr().err)
    assert json.loads((out / "summary.json").read_text()) == {"mine": True}
    # an empty folder is claimed; a rerun resumes in it
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli.main(["batch", str(m), "-o", str(empty)]) == 0
    assert (empty / OWNER_MARKER).is_file()
    assert cli.main(["batch", str(m), "-o", str(empty)]) == 0


def test_batch_redoes_an_outdated_validate_job_in_its_own_folder(tmp_path, capsys):
    m = _validate_manifest(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["batch", str(m), "-o", str(out)]) == 0
    assert (out / "job" / OWNER_MARKER).is_file()
    (out / "job" / ".complete").write_text("outdated\n")
    assert cli.main(["batch", str(m), "-o", str(out)]) == 0  # its own folder: redone
    summary = json.loads((out / "summary.json").read_text())
    assert summary["jobs"][0]["status"] == "done"


def test_validate_refuses_reports_over_files_it_did_not_make(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.html").write_text("my own report")
    args = ["validate", "builtin:coarse-sphere", "--quick", "--runs", "1", "--max-side", "16"]
    assert cli.main([*args, "--no-per-light", "-o", str(out)]) == 2
    assert "report.html" in _one_error_line(capsys.readouterr().err)
    assert (out / "report.html").read_text() == "my own report"
    assert sorted(p.name for p in out.iterdir()) == ["report.html"]


def test_report_save_refuses_a_folder_with_files_of_its_names(tmp_path):
    import localillum as li
    from localillum.errors import BadInputError

    rep = li.validate("builtin:coarse-sphere", quick=True, runs=1, max_side=16, per_light=False)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.json").write_text("{}")
    with pytest.raises(BadInputError, match="report.json"):
        rep.save(mine)
    assert (mine / "report.json").read_text() == "{}"
    paths = rep.save(tmp_path / "new")
    assert paths["json"].is_file() and not (tmp_path / "new" / "INCOMPLETE").exists()


# --------------------------------------------------------------------------- names


def test_job_names_that_clash_in_the_output_folder_are_bad_input(tmp_path, capsys):
    cases = {
        "summary": '[[validate]]\nscene = "builtin:coarse-sphere"\nname = "summary.json"\n',
        "exr": '[[render]]\nscene = "builtin:coarse-sphere"\nname = "a"\n'
        '[[validate]]\nscene = "builtin:coarse-sphere"\nname = "a.exr"\n',
        "case": '[[render]]\nscene = "builtin:coarse-sphere"\nname = "A"\n'
        '[[render]]\nscene = "builtin:spheres"\nname = "a"\n',
    }
    for text in cases.values():
        m = tmp_path / "m.toml"
        m.write_text(text)
        out = tmp_path / "out"
        assert cli.main(["batch", str(m), "-o", str(out)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert "would write" in line and "m.toml" in line, line
        assert not out.exists()


def test_unicode_job_names_keep_their_letters(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[[render]]\nscene = "builtin:coarse-sphere"\nname = "ünïcødé ☃ 名前/../x"\n')
    (job,) = load_manifest(m).jobs
    assert job.id == "ünïcødé-☃-名前-..-x"
    assert "/" not in job.id and not job.id.startswith(".")


# --------------------------------------------------------------------------- concurrency


def test_a_held_batch_folder_refuses_a_second_batch_with_the_holder(tmp_path, capsys):
    m = tmp_path / "m.toml"
    m.write_text('[[render]]\nscene = "builtin:coarse-sphere"\nresolution = "8x6"\n')
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(  # another process holds the lock
        [
            sys.executable,
            "-c",
            "import sys, time; from localillum.outputs.safety import FolderLock\n"
            f"with FolderLock({str(out)!r}, 'batch'):\n"
            "    print('held', flush=True); time.sleep(120)",
        ],
        stdout=subprocess.PIPE,
        env=_env(),
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        assert cli.main(["batch", str(m), "-o", str(out)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert f"pid {holder.pid}" in line and "in use by another localillum batch" in line
        assert not (out / "summary.json").exists()
    finally:
        holder.kill()
        holder.wait(timeout=30)
    # the holder died (kill -9): its lock is gone with it, the next batch runs
    assert "pid" in (out / LOCK_NAME).read_text()
    assert cli.main(["batch", str(m), "-o", str(out)]) == 0


def test_two_batches_on_one_folder_one_runs_one_refuses(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text(
        '[defaults]\nresolution = "320x240"\nspp = 16\n[[render]]\nscene = "builtin:spheres"\n'
        'shading = ["flat", "gouraud", "phong"]\nshadows = [true, false]\n'
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "localillum", "batch", str(m), "-o", str(out)]
    first = subprocess.Popen(cmd, stderr=subprocess.PIPE, env=_env(), text=True)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not (out / LOCK_NAME).exists() or not (out / LOCK_NAME).read_text():
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        second = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=TIMEOUT_S)
    finally:
        _, err1 = first.communicate(timeout=TIMEOUT_S)
    if first.returncode == 0 and second.returncode == 0:
        pytest.skip("the first batch ended before the second started (a fast machine)")
    assert first.returncode == 0, err1
    assert second.returncode == 2, second.stderr
    assert "in use by another localillum batch" in _one_error_line(second.stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["done"] == 6
    for p in out.glob("*.exr"):
        read_exr(p)  # every output valid


def test_folder_lock_is_exclusive_in_one_process_too(tmp_path):
    from localillum.errors import BadInputError

    with FolderLock(tmp_path, "batch"):
        with pytest.raises(BadInputError, match=f"pid {os.getpid()}"):
            FolderLock(tmp_path, "batch").acquire()
    with FolderLock(tmp_path, "batch"):  # released
        pass


# --------------------------------------------------------------------------- determinism

#: one render with sampling (spp 4, AO, a ``pow`` that underflows into the
#: denormals at the highlight's edge) and one Mitsuba reference, under the
#: Dr.Jit thread count given; prints a digest of every layer
_THREADS_SCRIPT = """
import hashlib, sys
import drjit as dr
import localillum as li
from localillum.validation.references import get_reference
li.use_variant("llvm_ad_rgb")
dr.set_thread_count(int(sys.argv[1]))
scenes = (("builtin:spheres", 0), ("builtin:spheres-ambient", 4), ("builtin:cornell-box", 0))
for scene, ao in scenes:
    img = li.render(scene, spp=4, ao_samples=ao, resolution=(64, 48), seed=3, layers="all")
    for k, a in sorted(img.layers.items()):
        print(scene, k, hashlib.sha256(a.tobytes()).hexdigest())
    ref = get_reference(li.load(scene).loaded, 4, 1, resolution=(32, 24), use_cache=False)
    print(scene, "reference", hashlib.sha256(ref.image.tobytes()).hexdigest())
    print(scene, "variance", hashlib.sha256(ref.variance.tobytes()).hexdigest())
"""


def test_renders_and_references_are_bit_identical_under_1_2_and_3_threads():
    digests = {}
    for n in (1, 2, 3):
        r = subprocess.run(
            [sys.executable, "-c", _THREADS_SCRIPT, str(n)],
            capture_output=True,
            text=True,
            env=_env(),
            timeout=TIMEOUT_S,
        )
        assert r.returncode == 0, r.stderr
        digests[n] = r.stdout.splitlines()
        assert len(digests[n]) >= 3 * 8
    assert digests[1] == digests[2] == digests[3]


def test_kernels_flush_denormals_whatever_the_thread_count():
    """The cause of the differences: Dr.Jit's workers flush denormals to zero;
    the calling thread, which runs the kernels at a thread count of 1, does
    not. localillum never renders at a thread count of 1."""
    import drjit as dr
    import mitsuba as mi

    from localillum.variant import MIN_KERNEL_THREADS, ensure_kernel_threads

    before = dr.thread_count()
    try:
        dr.set_thread_count(1)
        ensure_kernel_threads()
        assert dr.thread_count() == MIN_KERNEL_THREADS
        x = mi.Float(np.full(1 << 16, 1e-20, np.float32))
        assert not np.any((x * x).numpy())  # 1e-40 flushed to 0
    finally:
        dr.set_thread_count(max(before, MIN_KERNEL_THREADS))


# --------------------------------------------------------------------------- scale


def _lights_scene(path: Path, n: int) -> Path:
    lights = "\n".join(
        f'<emitter type="point"><point name="position" value="{i % 100 * 0.1 - 5},'
        f'{i // 100 * 0.1 - 5},5"/><rgb name="intensity" value="0.01"/></emitter>'
        for i in range(n)
    )
    path.write_text(
        SCENE_XML.replace(
            '<shape type="ply"><string name="filename" value="{mesh}"/></shape>',
            '<shape type="sphere"/>',
        ).replace("</scene>", lights + "\n</scene>")
    )
    return path


def test_loading_is_linear_in_the_number_of_lights(tmp_path):
    from localillum.scene.loader import load_scene

    def best_of_two(n: int) -> float:
        scene = _lights_scene(tmp_path / f"l{n}.xml", n)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            assert len(load_scene(scene).emitters) == n + 1  # + the lamp
            times.append(time.perf_counter() - t0)
        return min(times)

    small, large = best_of_two(150), best_of_two(600)
    # 4x the lights: 4x the time when linear; the margin is for a loaded machine
    assert large / small < 8.0, (small, large)


def test_instantiation_matches_property_names_once_per_property(tmp_path, monkeypatch):
    """The cause of the N² load: every child object was matched (a regular
    expression) against every property of its parent (9e6 matches at 3000
    lights). Counted here, as time on a shared machine is too noisy to see it
    at a test's size."""
    import re

    from localillum.scene import source
    from localillum.scene.loader import load_scene

    calls = [0]

    class Counting:
        def __init__(self, inner):
            self._inner = inner

        def fullmatch(self, *a, **k):
            calls[0] += 1
            return self._inner.fullmatch(*a, **k)

        def __getattr__(self, name):
            return getattr(self._inner, name)

    monkeypatch.setattr(source, "re", Counting(re))
    if hasattr(source, "_NUMBERED"):
        monkeypatch.setattr(source, "_NUMBERED", Counting(source._NUMBERED))
    n = 600
    load_scene(_lights_scene(tmp_path / "l.xml", n))
    assert calls[0] < 10 * n, calls[0]  # was n² = 360,000


def test_a_long_bad_define_is_refused_fast_and_shortened(tmp_path, capsys):
    scene = tmp_path / "s.xml"
    scene.write_text(SCENE_XML.replace('value="16"', 'value="$w"').format(mesh="tri.ply"))
    (tmp_path / "tri.ply").write_text(PLY)
    value = "1" * 130_000 + "x"
    t0 = time.perf_counter()
    assert cli.main(["render", str(scene), "-D", f"w={value}", "-o", str(tmp_path / "o.exr")]) == 2
    took = time.perf_counter() - t0
    line = _one_error_line(capsys.readouterr().err)
    assert len(line) < 600 and "130001 characters" in line, line[:300]
    assert took < 20, took  # was ~60 s (a backtracking pattern over the value)
    bad = "k" * 100_000  # no '=': the item itself is shortened
    assert cli.main(["render", str(scene), "-D", bad, "-o", str(tmp_path / "o.exr")]) == 2
    assert len(_one_error_line(capsys.readouterr().err)) < 400


def test_thousands_of_defines_are_one_clear_line(tmp_path, capsys):
    scene = tmp_path / "s.xml"
    scene.write_text(SCENE_XML.replace('value="16"', 'value="$w"').format(mesh="tri.ply"))
    (tmp_path / "tri.ply").write_text(PLY)
    defines = [a for i in range(5000) for a in ("-D", f"k{i}=1")]
    out = tmp_path / "o.exr"
    assert cli.main(["render", str(scene), "-D", "w=16", *defines, "-o", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "unused -D parameters" in line and "$k0" in line and "4995 more" in line, line
    assert "keyword arguments" not in line and not out.exists()
    assert cli.main(["render", str(scene), "-D", "w=16", "-o", str(out)]) == 0


# --------------------------------------------------------------------------- signals, messages


def _signal_when(cmd: list[str], ready, sig: int) -> tuple[int, str]:
    """Run ``cmd``; send ``sig`` once ``ready()`` holds; (exit status, stderr)."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while not ready():
            if p.poll() is not None:
                raise AssertionError(f"ended before the signal: {p.stderr.read().decode()}")
            assert time.monotonic() < deadline, "never got ready"
            time.sleep(0.02)
        p.send_signal(sig)
        _, err = p.communicate(timeout=TIMEOUT_S)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)
    return p.returncode, err.decode()


def _ends_with_the_interrupt(err: str, name: str) -> None:
    """The interrupt's one line last, after the stage lines; no traceback and
    no "Exception ignored in ..." noise."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines and f"interrupted by {name}" in lines[-1], err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert sum("interrupted" in ln for ln in lines) == 1, err


_VALIDATE = ["validate", "builtin:coarse-sphere", "--quick", "--runs", "1", "--max-side", "24"]


def test_an_interrupted_validate_leaves_incomplete_and_no_report(tmp_path):
    import signal

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "localillum", *_VALIDATE, "--no-cache", "-o", str(out)]
    rc, err = _signal_when(
        cmd, lambda: (out / "builtin_coarse-sphere" / "reference.exr").exists(), signal.SIGTERM
    )
    assert rc == 143, err
    _ends_with_the_interrupt(err, "SIGTERM")
    assert (out / "INCOMPLETE").is_file() and not (out / "report.json").exists()
    # a full run into the same folder (its own) ends with reports and no INCOMPLETE
    assert cli.main([*_VALIDATE, "--no-per-light", "-o", str(out)]) == 0
    assert (out / "report.json").is_file() and not (out / "INCOMPLETE").exists()


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_a_signal_during_a_batch_validate_job_is_one_line(name, tmp_path):
    import signal

    sig = getattr(signal, name)
    m = _validate_manifest(tmp_path)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "localillum", "batch", str(m), "-o", str(out)]
    rc, err = _signal_when(cmd, lambda: (out / "job" / OWNER_MARKER).exists(), sig)
    assert rc == 128 + sig, err
    _ends_with_the_interrupt(err, name)


def test_diff_of_a_truncated_exr_or_a_fifo_is_one_clear_line(tmp_path, capfd):
    a = write_exr(tmp_path / "a.exr", {"beauty": np.random.default_rng(1).random((64, 64, 3))})
    data = a.read_bytes()
    (tmp_path / "t.exr").write_bytes(data[: len(data) // 2])
    os.mkfifo(tmp_path / "f.exr")
    for bad, words in (("t.exr", "truncated"), ("f.exr", "not a regular file")):
        assert cli.main(["diff", str(tmp_path / bad), str(a)]) == 2
        out, err = capfd.readouterr()
        assert not out.strip()
        line = _one_error_line(err)
        assert words in line and str(tmp_path / bad) in line, line


def test_paths_with_spaces_are_shown_whole(tmp_path, capsys):
    folder = tmp_path / "sp ace"
    folder.mkdir()
    scene = folder / "sp ace.xml"
    scene.write_text(
        '<scene version="3.0.0">\n<shape type="sphere"><float name="radius" value="abc"/>'
        "</shape>\n</scene>\n"
    )
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "o.exr")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"{scene}:2: could not parse" in line, line
    assert line.count("sp ace") == 2, line  # the folder and the file, once each


# --------------------------------------------------------------------------- Dask


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=_env(),
    )


def _wait_for_port(port: int, p: subprocess.Popen) -> None:
    import socket

    deadline = time.monotonic() + TIMEOUT_S
    while True:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        assert p.poll() is None and time.monotonic() < deadline, "the scheduler did not start"
        time.sleep(0.1)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    p.wait(timeout=30)


DASK_MANIFEST = """
[defaults]
resolution = "160x120"
spp = 4
[[render]]
scene = "builtin:spheres"
shading = ["phong", "gouraud", "flat"]
shadows = [true, false]
"""


@pytest.mark.slow
def test_a_lost_dask_worker_or_scheduler_is_one_line_and_resume_is_identical(tmp_path):
    pytest.importorskip("distributed")
    m = tmp_path / "m.toml"
    m.write_text(DASK_MANIFEST)
    local = tmp_path / "local"
    assert cli.main(["batch", str(m), "-o", str(local)]) == 0
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched_args = ["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port)]
    scheduler = _spawn([*sched_args, "--no-dashboard"])
    _wait_for_port(port, scheduler)
    worker_args = ["distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny"]
    procs = [scheduler]
    try:
        out = tmp_path / "dask"
        batch = [sys.executable, "-m", "localillum", "batch", str(m), "-o", str(out)]
        batch += ["--scheduler", address, "--worker-timeout", "4"]

        # 1. a scheduler with no worker: one line within the timeout
        t0 = time.monotonic()
        r = subprocess.run(batch, capture_output=True, text=True, env=_env(), timeout=TIMEOUT_S)
        assert r.returncode == 1, r.stderr
        errors = [ln for ln in r.stderr.splitlines() if "error" in ln]
        assert len(errors) == 1 and "no Dask worker for 4 s" in errors[0], r.stderr
        assert time.monotonic() - t0 < 4 + 60  # the timeout, plus start-up on a loaded machine

        # 2. the only worker killed mid-batch: one line, the finished outputs kept
        worker = _spawn(worker_args)
        procs.append(worker)
        p = subprocess.Popen(batch, stderr=subprocess.PIPE, env=_env(), text=True)
        deadline = time.monotonic() + TIMEOUT_S
        while len(list(out.glob("*.exr"))) < 1 and p.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        worker.kill()
        _, err = p.communicate(timeout=TIMEOUT_S)
        if p.returncode != 0:  # (0: it finished before the kill)
            assert p.returncode == 1, err
            errors = [ln for ln in err.splitlines() if "error" in ln]
            assert len(errors) == 1 and "no Dask worker for 4 s" in errors[0], err
            assert "Traceback" not in err

        # 3. a new worker: the rerun resumes and every output equals the local run's
        procs.append(_spawn(worker_args))
        r = subprocess.run(batch, capture_output=True, text=True, env=_env(), timeout=TIMEOUT_S)
        assert r.returncode == 0, r.stderr
        for p in sorted(local.glob("*.exr")):
            a, b = read_exr(p)[0], read_exr(out / p.name)[0]
            assert all(a[k].tobytes() == b[k].tobytes() for k in a), p.name

        # 4. the scheduler killed mid-batch: one line, bounded
        out2 = tmp_path / "dask2"
        batch2 = [*batch[:6], str(out2), *batch[7:]]
        p = subprocess.Popen(batch2, stderr=subprocess.PIPE, env=_env(), text=True)
        deadline = time.monotonic() + TIMEOUT_S
        while len(list(out2.glob("*.exr"))) < 1 and p.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        scheduler.kill()
        _, err = p.communicate(timeout=TIMEOUT_S)
        if p.returncode == 0:
            pytest.skip("the batch finished before the scheduler was killed")
        assert p.returncode == 1, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len([ln for ln in lines if "error" in ln]) == 1, err
        assert "scheduler" in err and "Traceback" not in err and len(lines) <= 3, err
    finally:
        for proc in procs:
            _stop(proc)


@pytest.mark.slow
def test_a_result_held_by_a_lost_worker_is_not_waited_for_forever():
    """A task done on a worker that is then killed before its result is
    gathered (the race CI hit: the batch hung past its --worker-timeout in
    ``fut.result()``, which waits for the task to run again): the result is
    "not yet" within the poll interval, and the batch's loop goes on counting
    the time with no worker."""
    pytest.importorskip("distributed")
    from distributed import Client

    from localillum.batch import cluster

    port = _free_port()
    scheduler = _spawn(["distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                        "--port", str(port), "--no-dashboard"])  # fmt: skip
    procs = [scheduler]
    try:
        _wait_for_port(port, scheduler)
        worker = _spawn(["distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                         "--nthreads", "1", "--no-nanny"])  # fmt: skip
        procs.append(worker)
        client = Client(f"tcp://127.0.0.1:{port}", timeout=60, set_as_default=False)
        try:
            client.wait_for_workers(1, timeout=TIMEOUT_S)
            fut = client.submit(abs, -3, pure=False)
            deadline = time.monotonic() + TIMEOUT_S
            while not fut.done():
                assert time.monotonic() < deadline
                time.sleep(0.05)
            worker.kill()
            worker.wait(timeout=30)
            pool = concurrent.futures.ThreadPoolExecutor(1)  # a hang fails, not blocks
            with cluster._quiet_distributed():
                got = pool.submit(cluster._result, fut, None)
                try:
                    assert got.result(timeout=cluster.POLL_S + 60) is None
                except concurrent.futures.TimeoutError:
                    pytest.fail("the result of a lost worker was waited for (no bound)")
            pool.shutdown(wait=False)
        finally:
            cluster.close(client)
    finally:
        for proc in procs:
            _stop(proc)


def test_a_signal_after_the_command_returned_keeps_its_exit_status(tmp_path):
    """SIGTERM in the shutdown after a complete run (Python's finalization
    resets handled signals to the default action): the run's own status, not
    -15 with no line. The signal is sent right after ``python -m localillum``
    returned, where the shutdown begins."""
    code = (
        "import os, runpy, signal, sys\n"
        "sys.argv = ['localillum', 'scenes']\n"
        "try:\n"
        "    runpy.run_module('localillum', run_name='__main__')\n"
        "except SystemExit as e:\n"
        "    status = e.code\n"
        "os.kill(os.getpid(), signal.SIGTERM)\n"
        "sys.exit(status)\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=TIMEOUT_S
    )
    assert p.returncode == 0, (p.returncode, p.stderr)
    assert "interrupted" not in p.stderr and "Traceback" not in p.stderr, p.stderr
