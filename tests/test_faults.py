"""Fault injection on real processes (``python -m localillum``).

- SIGINT, SIGTERM and SIGKILL at random (seeded) points of render, reference,
  validate and batch;
- an interrupt while a long Dr.Jit kernel runs, and while a temporary file
  is open;
- a tiny full file system (a tmpfs mounted for the test, we run as root;
  else the writes are refused by fault injection in-process);
- corrupt and foreign cache entries.

Invariants checked after every fault: every output is complete and valid
(equal to a clean run's) or absent; after SIGINT / SIGTERM no temporary file
is left and the exit status is 130 / 143; every message is one line and
nothing prints a traceback; after SIGKILL a rerun completes every output.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from localillum import cache
from localillum import commands as cli
from localillum.outputs import exr
from localillum.outputs.exr import TEMPORARY_NAME, is_complete_exr, read_exr
from localillum.settings import DEFAULT_LAYERS

ROOT = Path(__file__).resolve().parents[1]
#: the random points of every fault are drawn from this seed
SEED = 13
#: how long an interrupted command may take to end [s]. The watchdog ends it
#: GRACE_S after the signal; the old behaviour waited for the running kernel
#: (90 s and more). The margin is for a loaded CI machine.
INTERRUPT_BOUND_S = 5.0
#: no command here may run longer than this [s]
RUN_TIMEOUT_S = 300
#: no fault comes earlier [s]: before localillum's first line runs, a signal
#: ends the interpreter itself (exit status -signal, nothing written)
STARTUP_S = 0.3
SCENE = "builtin:shadowed-sphere"  # one light: little work per process
RENDER_LAYERS = DEFAULT_LAYERS  # what `render` writes without --layers

# Run localillum as ``python -m localillum`` would, with SIGINT's default
# disposition whatever the parent's (a shell's background job ignores it).
_LAUNCH = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "sys.argv = ['localillum', *sys.argv[1:]]; "
    "runpy.run_module('localillum', run_name='__main__', alter_sys=True)"
)


def _env(cache_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env[cache.ENV] = str(cache_dir)
    env.pop("LOCALILLUM_DEBUG", None)
    return env


@dataclass
class Run:
    rc: int
    stderr: str
    wall_s: float
    after_signal_s: float | None = None

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]


def run(argv, cache_dir: Path, *, signal_at: float | None = None, sig=None) -> Run:
    """Run ``localillum ARGV``; with ``signal_at``, send ``sig`` that many
    seconds after the start (unless it ended before)."""
    t0 = time.monotonic()
    p = subprocess.Popen(
        [sys.executable, "-c", _LAUNCH, *map(str, argv)],
        cwd=ROOT,
        env=_env(cache_dir),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    sent = None
    if signal_at is not None:
        try:
            p.wait(timeout=signal_at)
        except subprocess.TimeoutExpired:
            p.send_signal(sig)
            sent = time.monotonic()
    try:
        _, err = p.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
        raise AssertionError(f"localillum {argv[0]} did not end: {err}") from None
    end = time.monotonic()
    return Run(p.returncode, err, end - t0, None if sent is None else end - sent)


def temporaries(*folders: Path) -> list[Path]:
    return [p for f in folders if f.exists() for p in f.rglob("*") if TEMPORARY_NAME.match(p.name)]


def assert_messages_are_lines(r: Run) -> None:
    """No traceback, no message continued on a second line."""
    assert "Traceback" not in r.stderr, r.stderr
    assert not [ln for ln in r.lines if ln.lstrip().startswith(('File "', "^"))], r.stderr


def assert_same_exr(a: Path, b: Path) -> None:
    la, _ = read_exr(a)
    lb, _ = read_exr(b)
    assert sorted(la) == sorted(lb), (a, b)
    for k in la:
        np.testing.assert_array_equal(la[k], lb[k], err_msg=f"{a.name}: {k}")


# --------------------------------------------------------------------------- the workloads


@dataclass
class Workload:
    """One command, the outputs it makes and how to tell them valid."""

    name: str
    argv: list
    outputs: list[str]  # relative to the output folder

    def argv_in(self, out: Path) -> list[str]:
        return [str(a).replace("{out}", str(out)) for a in self.argv]


BATCH_MANIFEST = f"""
[defaults]
resolution = "24x16"

[[render]]
scene = "{SCENE}"
shading = ["phong", "gouraud", "flat"]
spp = [1, 4]
"""

WORKLOADS = {
    "render": Workload(
        "render",
        ["render", SCENE, "-o", "{out}/r.exr", "--resolution", "24x16", "--spp", "4"],
        ["r.exr"],
    ),
    "reference": Workload(
        "reference",
        ["reference", SCENE, "-o", "{out}/ref.exr", "--resolution", "24x16", "--spp", "16"],
        ["ref.exr"],
    ),
    "validate": Workload(
        "validate",
        ["validate", SCENE, "-o", "{out}/v", "--quick", "--max-side", "24", "--runs", "1"],
        ["v/report.json", "v/report.md", "v/report.html"],
    ),
    "batch": Workload("batch", ["batch", "{manifest}", "-o", "{out}/b"], ["b/summary.json"]),
}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A folder with the batch manifest and each workload's clean run."""
    base = tmp_path_factory.mktemp("faults")
    (base / "batch.toml").write_text(BATCH_MANIFEST)
    return base


def _argv(w: Workload, lab: Path, out: Path) -> list[str]:
    return [a.replace("{manifest}", str(lab / "batch.toml")) for a in w.argv_in(out)]


_CLEAN: dict[str, tuple[Path, float]] = {}


def clean_run(name: str, lab: Path) -> tuple[Path, float]:
    """The workload run to completion (its output folder, its wall time)."""
    if name not in _CLEAN:
        out = lab / f"clean-{name}"
        out.mkdir()
        r = run(_argv(WORKLOADS[name], lab, out), lab / f"cache-clean-{name}")
        assert r.rc == 0, r.stderr
        _CLEAN[name] = (out, r.wall_s)
    return _CLEAN[name]


def check_outputs(name: str, out: Path, clean: Path, *, complete: bool) -> None:
    """Every output complete and valid or absent; ``complete``: all present."""
    w = WORKLOADS[name]
    for rel in w.outputs:
        p = out / rel
        if not p.exists():
            assert not complete, f"{rel} missing"
            continue
        if p.suffix == ".json":
            doc = json.loads(p.read_text())  # parses: complete
            assert doc, rel
        elif p.suffix == ".html":
            assert p.read_text().rstrip().endswith("</html>"), rel
        elif p.suffix == ".exr":
            assert is_complete_exr(p, RENDER_LAYERS if name == "render" else ("beauty",)), rel
            assert_same_exr(p, clean / rel)
        else:
            assert p.stat().st_size > 0, rel
    for p in out.rglob("*.exr"):  # every EXR anyone wrote (validate's, batch's)
        assert is_complete_exr(p), p
        rel = p.relative_to(out)
        if name == "batch" and (clean / rel).exists():
            assert_same_exr(p, clean / rel)


def check_cache(cache_dir: Path) -> None:
    """Every cache entry is valid for its own key or absent."""
    for p in (cache_dir / "references").glob("*.exr") if cache_dir.exists() else []:
        layers, attrs = read_exr(p)
        assert attrs.get(cache.KEY_ATTRIBUTE) == p.stem, p
        assert all(np.isfinite(v).all() for v in layers.values()), p
    for p in (cache_dir / "planner").glob("*.json") if cache_dir.exists() else []:
        assert json.loads(p.read_text())["key"] == p.stem, p


def check_interrupted(r: Run, sig, finished: bool) -> None:
    """The exit status, the time and the message of a signalled run;
    ``finished``: every output is there."""
    if r.rc == 0:  # it finished before the signal came
        return
    if r.rc == -sig and (finished or not r.stderr.strip()):
        # ended by the signal outside localillum's code: in the interpreter's
        # own startup (nothing written) or its shutdown (all written)
        return
    assert r.rc == 128 + sig, (r.rc, r.stderr)
    assert r.after_signal_s is not None and r.after_signal_s < INTERRUPT_BOUND_S, r
    assert_messages_are_lines(r)
    assert f"interrupted by {signal.Signals(sig).name}" in r.lines[-1], r.stderr


def _trials(name: str, sigs, repeat: int = 1) -> list[tuple[str, str, float]]:
    """(command, signal, point as a fraction of a clean run's time), seeded."""
    rng = random.Random(f"{SEED}-{name}")
    return [(name, s, rng.random()) for s in sigs for _ in range(repeat)]


def _fault_trial(name, signame, u, lab, tmp_path):
    sig = getattr(signal, signame)
    clean, wall = clean_run(name, lab)
    out, cache_dir = tmp_path / "out", tmp_path / "cache"
    out.mkdir()
    at = STARTUP_S + u * wall  # a seeded point of a clean run's time
    r = run(_argv(WORKLOADS[name], lab, out), cache_dir, signal_at=at, sig=sig)
    check_cache(cache_dir)
    if sig == signal.SIGKILL:
        assert r.rc in (0, -signal.SIGKILL), r.stderr
        check_outputs(name, out, clean, complete=r.rc == 0)
        again = run(_argv(WORKLOADS[name], lab, out), cache_dir)  # resume / redo
        assert again.rc == 0, again.stderr
        assert_messages_are_lines(again)
        check_outputs(name, out, clean, complete=True)
        check_cache(cache_dir)
        if name == "batch":
            assert not temporaries(out), "the resumed batch left temporaries"
        return
    check_outputs(name, out, clean, complete=r.rc == 0)
    finished = all((out / rel).exists() for rel in WORKLOADS[name].outputs)
    check_interrupted(r, sig, finished)
    assert not temporaries(out, cache_dir), r.stderr


FAST = _trials("render", ["SIGINT", "SIGTERM", "SIGKILL"], repeat=2)
SLOW = [
    t
    for name in ("reference", "validate", "batch")
    for t in _trials(name, ["SIGINT", "SIGTERM", "SIGKILL"])
]


@pytest.mark.parametrize("name, signame, u", FAST, ids=[f"{n}-{s}-{u:.2f}" for n, s, u in FAST])
def test_a_fault_at_a_random_point_of_render(name, signame, u, lab, tmp_path):
    _fault_trial(name, signame, u, lab, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name, signame, u", SLOW, ids=[f"{n}-{s}-{u:.2f}" for n, s, u in SLOW])
def test_a_fault_at_a_random_point_of_a_command(name, signame, u, lab, tmp_path):
    _fault_trial(name, signame, u, lab, tmp_path)


# --------------------------------------------------------------------------- interrupts


SIGNALS = pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["INT", "TERM"])


@SIGNALS
def test_an_interrupt_during_a_long_kernel_ends_the_command_at_once(sig, lab, tmp_path):
    """Found: Ctrl-C during a long kernel (``--spp 1000000``) was ignored
    for 90 s and more: Python runs a handler only between bytecodes."""
    _, wall = clean_run("render", lab)  # by then the long render is in its kernel
    out = tmp_path / "long.exr"
    argv = ["render", SCENE, "-o", out, "--resolution", "64x48", "--spp", "1000000"]
    r = run(argv, tmp_path / "cache", signal_at=wall + 1.0, sig=sig)
    assert r.rc == 128 + sig, r.stderr
    assert r.after_signal_s < INTERRUPT_BOUND_S, r
    assert r.lines == [f"localillum render: interrupted by {sig.name}; incomplete outputs removed"]
    assert not out.exists() and not temporaries(tmp_path)


_HOLDS_A_TEMPORARY = """
import sys, time
from pathlib import Path
import localillum
from localillum.commands import interruptible, _end_process
from localillum.errors import Interrupted
from localillum.outputs.exr import atomic_output
out, mode = Path(sys.argv[1]), sys.argv[2]
try:
    with interruptible("probe", own_process=True):
        with atomic_output(out) as f:
            f.write(b"partial data")
            f.flush()
            if mode == "kernel":  # the main thread waits in Dr.Jit, as a long render does
                import drjit as dr, mitsuba as mi
                from localillum.variant import set_variant
                set_variant("llvm_ad_rgb")
                x, i = dr.arange(mi.Float, 1 << 16), mi.UInt32(0)
                @dr.syntax
                def f(x, i):
                    while i < 100000000:
                        x = dr.sin(dr.fma(x, 1.0000001, 0.5))
                        i += 1
                    return x
                y = f(x, i)
                dr.eval(y)
                print("ready", flush=True)
                dr.sync_thread()
            else:  # Python code between short launches
                print("ready", flush=True)
                while True:
                    time.sleep(0.01)
except Interrupted as e:
    _end_process("probe", e.signum)
"""


@pytest.mark.parametrize("mode", ["python", "kernel"])
@SIGNALS
def test_an_interrupt_removes_the_open_temporary_file(mode, sig, tmp_path):
    script = tmp_path / "probe.py"
    script.write_text(_HOLDS_A_TEMPORARY)
    out = tmp_path / "out" / "x.exr"
    out.parent.mkdir()
    p = subprocess.Popen(
        [sys.executable, str(script), str(out), mode],
        cwd=ROOT,
        env=_env(tmp_path / "cache"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "ready", p.stderr.read()
    assert len(temporaries(out.parent)) == 1  # the temporary is there, and then:
    p.send_signal(sig)
    t = time.monotonic()
    _, err = p.communicate(timeout=RUN_TIMEOUT_S)
    assert time.monotonic() - t < INTERRUPT_BOUND_S
    assert p.returncode == 128 + sig, err
    assert err.strip() == f"localillum probe: interrupted by {sig.name}; incomplete outputs removed"
    assert list(out.parent.iterdir()) == []


_SIGNAL_IN_AN_IMPORT = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[2])
import localillum
from localillum.commands import interruptible
from localillum.outputs.exr import atomic_output
out = Path(sys.argv[1])
with interruptible("probe", own_process=True):
    with atomic_output(out) as f:
        f.write(b"partial data")
        import signals_itself  # its import is where the signal comes
"""

_SIGNALS_ITSELF = """
import os, signal, sys, time
os.kill(os.getpid(), signal.SIG{sig})
time.sleep(0.2)  # the handler runs at the next bytecode: here
(__import__("pathlib").Path(sys.argv[1]).parent / "unwound").write_text("the import went on")
"""


@SIGNALS
def test_a_signal_inside_an_import_ends_the_process_there(sig, tmp_path):
    """Found: SIGTERM 0.3 s into ``validate`` (Dr.Jit and Mitsuba loading)
    aborted the process (exit -6, a traceback through enum.py) or crashed it
    at exit (-11) in 6 of 60 trials: an exception raised while an extension
    module builds its types cannot be unwound. A signal inside an import now
    ends the process where it is: exit 128 + N, the one line, the open
    temporary removed, and nothing after the signal runs."""
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / "signals_itself.py").write_text(_SIGNALS_ITSELF.format(sig=sig.name[3:]))
    script = tmp_path / "probe.py"
    script.write_text(_SIGNAL_IN_AN_IMPORT)
    out = tmp_path / "out" / "x.exr"
    out.parent.mkdir()
    argv = [sys.executable, str(script), str(out), str(tmp_path / "mods")]
    r = subprocess.run(argv, cwd=ROOT, env=_env(tmp_path / "cache"), capture_output=True,
                       text=True, timeout=RUN_TIMEOUT_S)  # fmt: skip
    assert r.returncode == 128 + sig, r.stderr
    line = f"localillum probe: interrupted by {sig.name}; incomplete outputs removed"
    assert r.stderr.strip() == line
    assert list(out.parent.iterdir()) == []  # no temporary, and no "unwound"


@SIGNALS
def test_in_process_an_interrupt_returns_the_status_and_restores_the_handlers(
    sig, tmp_path, monkeypatch, capfd
):
    """``main(argv)`` (a caller's process, as these tests): the status is
    returned, not the process ended, and the caller's handlers come back."""
    from localillum.errors import RECEIVED_SIGNALS

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    out = tmp_path / "x.exr"

    def run_interrupted(args):
        with exr.atomic_output(out) as f:
            f.write(b"partial")
            os.kill(os.getpid(), sig)  # delivered at the next bytecode
            time.sleep(RUN_TIMEOUT_S)
        raise AssertionError("not interrupted")

    monkeypatch.setattr(cli.render, "run", run_interrupted)
    r = _in_process(["render", SCENE, "-o", out], capfd)
    assert r.rc == 128 + sig and r.lines == [
        f"localillum render: interrupted by {sig.name}; incomplete outputs removed"
    ]
    assert list(tmp_path.iterdir()) == []
    assert {s: signal.getsignal(s) for s in before} == before and not RECEIVED_SIGNALS


# --------------------------------------------------------------------------- a full disk


def _mount_tmpfs(folder: Path, size: str) -> bool:
    if shutil.which("mount") is None or os.geteuid() != 0:
        return False
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0777", "tmpfs", str(folder)],
        capture_output=True,
    )
    return r.returncode == 0


def _fill(folder: Path) -> None:
    """Take every free byte of the file system of ``folder``."""
    with open(folder / "filler", "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError as e:
            assert e.errno == errno.ENOSPC


@pytest.fixture(params=["tmpfs", "injected"])
def full_disk(request, tmp_path):
    """A folder on a full file system (a tmpfs mounted here), with a ``cache``
    folder made before it filled; None for fault-injected writes instead
    (always tried too, and all there is where the test cannot mount)."""
    folder = tmp_path / "full"
    folder.mkdir()
    if request.param == "injected" or not _mount_tmpfs(folder, "256k"):
        yield None
        return
    try:
        (folder / "cache" / "references").mkdir(parents=True)
        (folder / "cache" / "planner").mkdir()
        _fill(folder)
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def _no_space_below(monkeypatch, folder: Path) -> None:
    """Fault injection where nothing can be mounted: every write of a file
    below ``folder`` fails as on a full disk."""
    real = os.fdopen
    prefix = str(folder)

    class Full:
        def __init__(self, file):
            self._file = file

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self._file, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._file.close()

    def fdopen(fd, *args, **kw):
        f = real(fd, *args, **kw)
        if os.readlink(f"/proc/self/fd/{fd}").startswith(prefix):
            return Full(f)
        return f

    monkeypatch.setattr(os, "fdopen", fdopen)


def _in_process(argv, capfd) -> Run:
    """``localillum ARGV`` in this process; its stderr as a process's (the
    cache's warnings included, which pytest's log capture would take)."""
    log = logging.getLogger("localillum.cache")
    handler = logging.StreamHandler(sys.stderr)
    log.addHandler(handler)
    t0 = time.monotonic()
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    finally:
        log.removeHandler(handler)
    _, err = capfd.readouterr()
    return Run(rc, err, time.monotonic() - t0)


def _run_on_full_disk(argv, full_disk, tmp_path, monkeypatch, capfd, cache_dir) -> Run:
    if full_disk is not None:
        return run(argv, cache_dir)
    _no_space_below(monkeypatch, tmp_path / "full")
    monkeypatch.setenv(cache.ENV, str(cache_dir))
    monkeypatch.setattr(cache, "_UNWRITABLE", set())
    return _in_process(argv, capfd)


def test_disk_full_is_one_line_with_the_path_and_no_output(full_disk, tmp_path, monkeypatch, capfd):
    """Found: a full disk gave "internal error: OSError [Errno 28]" naming no path."""
    folder = full_disk or tmp_path / "full"
    out = folder / "image.exr"
    argv = ["render", SCENE, "-o", out, "--resolution", "64x48"]
    r = _run_on_full_disk(argv, full_disk, tmp_path, monkeypatch, capfd, tmp_path / "cache")
    assert r.rc == 1, r.stderr
    # the write's own error, or the same line found before rendering with the estimate after it
    (line,) = r.lines
    assert re.fullmatch(
        rf"localillum render: error: {re.escape(str(out))}: No space left on device \(ENOSPC\)"
        r"(: the EXR of 64x48 .* needs about .* free)?",
        line,
    ), line
    assert not out.exists() and not temporaries(folder)


def test_a_full_cache_is_one_warning_and_the_output_is_right(
    full_disk, lab, tmp_path, monkeypatch, capfd
):
    """Found: a full LOCALILLUM_CACHE made ``reference`` exit 1 after rendering."""
    clean, _ = clean_run("reference", lab)
    folder = full_disk or tmp_path / "full"
    out = tmp_path / "out"
    out.mkdir()
    argv = _argv(WORKLOADS["reference"], lab, out)
    r = _run_on_full_disk(argv, full_disk, tmp_path, monkeypatch, capfd, folder / "cache")
    assert r.rc == 0, r.stderr
    assert_messages_are_lines(r)
    warnings = [ln for ln in r.lines if "warning" in ln]
    assert len(warnings) == 1 and "No space left on device" in warnings[0], r.stderr
    assert str(folder / "cache") in warnings[0] and "running without caching" in warnings[0]
    check_outputs("reference", out, clean, complete=True)
    assert not temporaries(folder)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["validate", "batch"])
def test_a_full_disk_under_validate_and_batch(name, full_disk, lab, tmp_path, monkeypatch, capfd):
    folder = full_disk or tmp_path / "full"
    clean, _ = clean_run(name, lab)
    argv = _argv(WORKLOADS[name], lab, folder)
    r = _run_on_full_disk(argv, full_disk, tmp_path, monkeypatch, capfd, tmp_path / "cache")
    assert r.rc == 1, r.stderr
    assert_messages_are_lines(r)
    assert "No space left on device" in r.stderr and str(folder) in r.stderr
    check_outputs(name, folder, clean, complete=False)
    assert not temporaries(folder)


# --------------------------------------------------------------------------- bad cache entries


@pytest.mark.parametrize("damage", ["truncated", "foreign"])
def test_a_corrupt_or_foreign_cache_entry_costs_one_warning(damage, lab, tmp_path):
    clean, _ = clean_run("reference", lab)
    cache_dir = tmp_path / "cache"
    shutil.copytree(lab / "cache-clean-reference", cache_dir)
    (entry,) = (cache_dir / "references").glob("*.exr")
    if damage == "truncated":
        entry.write_bytes(entry.read_bytes()[:1000])
    else:  # another scene's reference, renamed to this key
        other = tmp_path / "other"
        other.mkdir()
        argv = ["reference", "builtin:coarse-sphere", "-o", other / "o.exr"]
        assert run([*argv, "--resolution", "24x16", "--spp", "16"], other).rc == 0
        (theirs,) = (other / "references").glob("*.exr")
        shutil.copyfile(theirs, entry)
    out = tmp_path / "out"
    out.mkdir()
    r = run(_argv(WORKLOADS["reference"], lab, out), cache_dir)
    assert r.rc == 0, r.stderr
    assert_messages_are_lines(r)
    (warning,) = [ln for ln in r.lines if "warning" in ln]
    assert str(entry) in warning and "recomputing" in warning
    check_outputs("reference", out, clean, complete=True)
    check_cache(cache_dir)
    assert exr.read_exr(entry)[1][cache.KEY_ATTRIBUTE] == entry.stem  # rewritten
