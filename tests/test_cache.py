"""The on-disk cache (localillum.cache): an unusable folder or a bad entry
costs time, never the run; entries are verified (key, schema, shape, finite)
and written atomically.

Process-level faults (a real read-only or full file system, kills) are in
test_faults.py; here the file system's refusals are injected in-process.
"""

from __future__ import annotations

import errno
import json
import logging
import os
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from localillum import cache
from localillum.commands import main
from localillum.outputs.exr import read_exr
from localillum.scene.loader import load_scene
from localillum.validation import planner
from localillum.validation.references import get_reference

#: tiny, one light: a reference renders in well under a second
RES = (16, 12)
SCENE = "builtin:shadowed-sphere"


@pytest.fixture
def cache_root(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV, str(root))
    monkeypatch.setattr(cache, "_UNWRITABLE", set())  # each test starts with a usable cache
    return root


@pytest.fixture(scope="module")
def spheres():
    return load_scene(SCENE)


def _warnings(caplog) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "localillum.cache" and r.levelno == logging.WARNING
    ]


def _one_warning(caplog, *words) -> str:
    msgs = _warnings(caplog)
    assert len(msgs) == 1, msgs
    assert "\n" not in msgs[0] and msgs[0].startswith("localillum: warning: ")
    for w in words:
        assert str(w) in msgs[0], (w, msgs[0])
    return msgs[0]


# --------------------------------------------------------------------------- an unusable folder


def _refuse_writes_below(monkeypatch, folder: Path, err: int) -> None:
    """os.open / os.mkdir under ``folder`` fail as the file system would."""
    real_open, real_mkdir = os.open, os.mkdir
    prefix = str(folder)

    def refuse_open(path, flags, *args, **kw):
        if str(path).startswith(prefix) and flags & (os.O_WRONLY | os.O_RDWR):
            raise OSError(err, os.strerror(err), str(path))
        return real_open(path, flags, *args, **kw)

    def refuse_mkdir(path, *args, **kw):
        if str(path).startswith(prefix) and err != errno.ENOSPC:
            raise OSError(err, os.strerror(err), str(path))
        return real_mkdir(path, *args, **kw)

    monkeypatch.setattr(os, "open", refuse_open)
    monkeypatch.setattr(os, "mkdir", refuse_mkdir)


@pytest.mark.parametrize("kind", ["a-file", "read-only", "full", "no-permission"])
def test_unusable_cache_folder_is_one_warning_and_the_run_goes_on(
    kind, cache_root, tmp_path, monkeypatch, caplog, capfd
):
    """Found: LOCALILLUM_CACHE read-only, full or a file made ``reference``
    exit 1 after rendering, with the output lost."""
    if kind == "a-file":
        cache_root.write_text("I am a file")
    else:
        err = {"read-only": errno.EROFS, "full": errno.ENOSPC, "no-permission": errno.EACCES}
        _refuse_writes_below(monkeypatch, cache_root, err[kind])
    out = tmp_path / "ref.exr"
    argv = ["reference", SCENE, "-o", str(out), "--resolution", "{}x{}".format(*RES)]
    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        assert main(argv) == 0
        assert main(argv) == 0  # again: still uncached, still one warning in all
    reason = {
        "a-file": "Not a directory",
        "read-only": "Read-only file system",
        "full": "No space left on device",
        "no-permission": "Permission denied",
    }[kind]
    _one_warning(caplog, cache_root, reason, "running without caching")
    layers, _ = read_exr(out)
    fresh = get_reference(
        load_scene(SCENE), 1, 0, resolution=RES, use_cache=False, pixel_centres=False
    )
    np.testing.assert_array_equal(layers["beauty"], fresh.image)
    assert "Traceback" not in capfd.readouterr().err


def test_a_read_only_cache_still_serves_its_entries(cache_root, spheres, monkeypatch, caplog):
    first = get_reference(spheres, 1, 0, resolution=RES)
    assert not first.cached
    _refuse_writes_below(monkeypatch, cache_root, errno.EROFS)
    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        again = get_reference(spheres, 1, 0, resolution=RES)
    assert again.cached and not _warnings(caplog)
    np.testing.assert_array_equal(again.image, first.image)


# --------------------------------------------------------------------------- bad entries


def _write_raw_exr(path: Path, planes: dict[str, np.ndarray], attrs: dict[str, str]) -> None:
    """An EXR written around localillum's checks (NaN allowed)."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **attrs}
    OpenEXR.File(header, {k: np.ascontiguousarray(v, np.float32) for k, v in planes.items()}).write(
        str(path)
    )


def _planes(h, w, value=0.5):
    names = ["R", "G", "B"] + [f"variance.{c}" for c in "RGB"]
    return {n: np.full((h, w), value, np.float32) for n in names}


def _corrupt(case: str, path: Path, key: str, other: Path) -> str:
    """Damage the entry at ``path`` (made for ``key``); the reason the warning gives."""
    w, h = RES
    good = {cache.KEY_ATTRIBUTE: key, cache.SCHEMA_ATTRIBUTE: str(cache.SCHEMA)}
    if case == "truncated":  # a killed writer without atomic writes, a full disk
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        return "unreadable"
    if case == "empty":
        path.write_bytes(b"")
        return "unreadable"
    if case == "foreign":  # another key's entry under this name (copied, renamed)
        path.write_bytes(other.read_bytes())
        return "made for key"
    if case == "wrong-size":  # the right key, another film size
        _write_raw_exr(path, _planes(h // 2, w // 2), good)
        return "shape"
    if case == "nan":
        planes = _planes(h, w)
        planes["variance.G"][3, 4] = np.nan
        _write_raw_exr(path, planes, good)
        return "NaN"
    if case == "old-schema":
        _write_raw_exr(path, _planes(h, w), {**good, cache.SCHEMA_ATTRIBUTE: "0"})
        return "schema"
    if case == "no-variance":
        planes = {n: v for n, v in _planes(h, w).items() if not n.startswith("variance")}
        _write_raw_exr(path, planes, good)
        return "variance"
    raise AssertionError(case)


BAD_ENTRIES = ["truncated", "empty", "foreign", "wrong-size", "nan", "old-schema", "no-variance"]


@pytest.mark.parametrize("case", BAD_ENTRIES)
def test_a_bad_reference_entry_is_recomputed_and_rewritten(case, cache_root, spheres, caplog):
    """Found: a cache EXR of the wrong size was used, and validate failed with
    exit 2 "img has shape …" naming no file."""
    first = get_reference(spheres, 1, 0, resolution=RES)
    other = get_reference(spheres, 1, 5, resolution=(8, 6))  # another key's entry
    why = _corrupt(case, first.path, first.path.stem, other.path)
    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        again = get_reference(spheres, 1, 0, resolution=RES)
    assert not again.cached
    assert again.image.shape == (RES[1], RES[0], 3)
    np.testing.assert_array_equal(again.image, first.image)
    np.testing.assert_array_equal(again.variance, first.variance)
    _one_warning(caplog, first.path, why, "recomputing")
    third = get_reference(spheres, 1, 0, resolution=RES)  # the entry was rewritten
    assert third.cached
    np.testing.assert_array_equal(third.image, first.image)


# --------------------------------------------------------------------------- JSON entries


def test_json_entries_round_trip_and_carry_their_key(cache_root):
    data = {"a": {"x": 1.5, "y": [1, 2]}}
    path = cache.write_json("things", "k1", data)
    assert path == cache_root / "things" / "k1.json"
    assert cache.read_json("things", "k1") == data
    assert json.loads(path.read_text())["key"] == "k1"


@pytest.mark.parametrize(
    "text, why",
    [
        ("", "not valid JSON"),
        ("{}", "not a cache entry"),
        ('{"key": "k1", "schema": 1, "data": {"a": NaN}}', "non-finite"),
        ('{"key": "other", "schema": 1, "data": {}}', "made for key other"),
        ('{"key": "k1", "schema": 0, "data": {}}', "schema 0"),
        ('{"key": "k1", "schema": 1, "data": {"a": 1}}', "checked: no 'b'"),
        ('{"key": "k1", "schema": 1, "da', "not valid JSON"),
    ],
)
def test_bad_json_entries_are_misses_with_one_warning(cache_root, caplog, text, why):
    (cache_root / "things").mkdir(parents=True)
    path = cache_root / "things" / "k1.json"
    path.write_text(text)

    def check(data):
        return None if "b" in data else "checked: no 'b'"

    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        assert cache.read_json("things", "k1", check) is None
    _one_warning(caplog, path, why)


def test_json_with_nan_is_not_written(cache_root, caplog):
    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        assert cache.write_json("things", "k1", {"a": float("nan")}) is None
    assert not (cache_root / "things" / "k1.json").exists()
    _one_warning(caplog, "not caching")
    assert cache.write_json("things", "k2", {"a": 1.0}) is not None  # the cache still works


def test_a_failed_write_keeps_the_previous_entry(cache_root, monkeypatch, caplog):
    cache.write_json("things", "k1", {"v": 1})

    def crash(*args):
        raise OSError(errno.EIO, "Input/output error")

    with pytest.MonkeyPatch.context() as mp, caplog.at_level(logging.WARNING):
        mp.setattr(os, "replace", crash)
        assert cache.write_json("things", "k1", {"v": 2}) is None
    assert cache.read_json("things", "k1") == {"v": 1}
    assert [p.name for p in (cache_root / "things").iterdir()] == ["k1.json"]  # no temporary
    _one_warning(caplog, "Input/output error")


# --------------------------------------------------------------------------- the planner's cache


def _fake_timing(loaded, cands, runs, **_):
    """Deterministic costs (simpler is cheaper): the choice does not depend on
    this machine's load, and no time goes into timing runs."""
    from localillum.timing import Timing

    t = {c.label: 1e-3 * (1 + sum(c.complexity)) for c in cands}
    return {k: Timing(v, (v,) * runs) for k, v in t.items()}, {}


@pytest.fixture(scope="module")
def planner_entry(tmp_path_factory):
    """A plan of a tiny scene and its cache entry (path, text)."""
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("planner-cache")
    mp.setenv(cache.ENV, str(root))
    mp.setattr(planner.sweep, "time_candidates", _fake_timing)
    try:
        first = planner.plan(PLANNED, resolution=(16, 16))
        (path,) = (root / "planner").iterdir()
        yield first, path, path.read_text(), root
    finally:
        mp.undo()


#: one light, no occluder: few candidates
PLANNED = "builtin:coarse-sphere"


@pytest.mark.parametrize(
    "content, why",
    [
        ("", "not valid JSON"),  # left empty by a full disk
        ("{}", "not a cache entry"),
        ("[1, 2]", "not a cache entry"),
        ("drop-a-candidate", "no entry for"),
        ("nan-error", "non-finite"),
        ("string-error", "non-finite"),
        ("no-metrics", "has no metrics"),
    ],
)
def test_bad_planner_entries_are_misses(planner_entry, monkeypatch, caplog, content, why):
    first, path, text, root = planner_entry
    monkeypatch.setenv(cache.ENV, str(root))
    doc = json.loads(text)
    entry = next(iter(doc["data"].values()))
    if content == "drop-a-candidate":
        doc["data"].pop(next(iter(doc["data"])))
    elif content == "nan-error":
        entry["metrics"][next(iter(entry["metrics"]))] = float("nan")
    elif content == "string-error":
        entry["cold_s"] = "0.1"
    elif content == "no-metrics":
        del entry["metrics"]
    if content in ("drop-a-candidate", "nan-error", "string-error", "no-metrics"):
        content = json.dumps(doc)
    path.write_text(content)
    try:
        with caplog.at_level(logging.WARNING, logger="localillum.cache"):
            assert planner._read_cache(path.stem, [c.label for c in first.candidates]) is None
        _one_warning(caplog, path, why)
    finally:
        path.write_text(text)
    assert planner._read_cache(path.stem, [c.label for c in first.candidates]) is not None


@pytest.mark.parametrize("content", ["", "{}"])
def test_an_empty_planner_entry_is_recomputed(planner_entry, monkeypatch, caplog, content):
    """Found: an empty or ``{}`` planner cache file made every later
    ``--model auto`` exit 1 (JSONDecodeError / KeyError)."""
    first, path, text, root = planner_entry
    monkeypatch.setenv(cache.ENV, str(root))
    monkeypatch.setattr(planner.sweep, "time_candidates", _fake_timing)
    path.write_text(content)
    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        p = planner.plan(PLANNED, resolution=(16, 16))
    assert not p.cached and p.met and p.chosen.label == first.chosen.label
    _one_warning(caplog, path, "recomputing")
    again = planner.plan(PLANNED, resolution=(16, 16))
    assert again.cached and again.chosen.label == first.chosen.label


# --------------------------------------------------------------------------- read-ahead


def test_a_read_ahead_reference_equals_the_plain_read(cache_root, spheres):
    """The bytes a ReferenceReadAhead read in its thread decode to the same
    arrays and attributes as the file read by get_reference itself."""
    from localillum.validation.references import ReferenceReadAhead, reference_key

    made = [get_reference(spheres, 1, s, resolution=RES) for s in (0, 1)]
    assert not any(r.cached for r in made)
    ahead = ReferenceReadAhead(spheres, 1, (0, 1), RES)
    for s, m in zip((0, 1), made):
        plain = get_reference(spheres, 1, s, resolution=RES)
        key = reference_key(spheres, 1, s, True, RES)
        assert ahead._futures[key].result() is not None  # the thread read the file
        early = get_reference(spheres, 1, s, resolution=RES, read_ahead=ahead)
        assert plain.cached and early.cached
        for r in (plain, early):
            assert np.array_equal(r.image, m.image) and np.array_equal(r.variance, m.variance)
            assert r.render_time_s == plain.render_time_s
    assert not ahead._futures  # each entry is handed out once, then dropped
    a, b = read_exr(made[0].path), read_exr(made[0].path, made[0].path.read_bytes())
    assert sorted(a[0]) == sorted(b[0]) and all(np.array_equal(a[0][k], b[0][k]) for k in a[0])
    assert {k: str(v) for k, v in a[1].items()} == {k: str(v) for k, v in b[1].items()}


@pytest.mark.parametrize("damage", ["truncated", "other key"])
def test_a_bad_entry_read_ahead_is_recomputed_and_rewritten(
    damage, cache_root, spheres, caplog, capfd
):
    """A corrupt cache file read ahead is one warning naming the file, is
    rendered again (the same image as the first time) and overwritten."""
    from localillum.validation.references import ReferenceReadAhead

    first = get_reference(spheres, 1, 0, resolution=RES)
    data = first.path.read_bytes()
    if damage == "truncated":
        first.path.write_bytes(data[: len(data) // 2])
    else:
        key = first.path.stem
        first.path.write_bytes(data.replace(key.encode(), b"0" * len(key)))
    ahead = ReferenceReadAhead(spheres, 1, (0,), RES)
    capfd.readouterr()
    with caplog.at_level(logging.WARNING, logger="localillum.cache"):
        again = get_reference(spheres, 1, 0, resolution=RES, read_ahead=ahead)
    assert not again.cached
    _one_warning(caplog, first.path)
    out, err = capfd.readouterr()
    assert "EXR_ERR" not in out + err  # OpenEXR's raw lines are captured, not shown
    assert np.array_equal(again.image, first.image)
    third = get_reference(
        spheres, 1, 0, resolution=RES, read_ahead=ReferenceReadAhead(spheres, 1, (0,), RES)
    )
    assert third.cached and np.array_equal(third.image, first.image)


def test_a_reference_over_the_read_ahead_limit_is_read_from_its_file(
    cache_root, spheres, monkeypatch
):
    """Bounded memory: a cache file larger than READ_AHEAD_MAX_BYTES is not
    held by the read-ahead; get_reference reads the file itself, the same."""
    from localillum.validation import references
    from localillum.validation.references import ReferenceReadAhead, reference_key

    made = get_reference(spheres, 1, 0, resolution=RES)
    monkeypatch.setattr(references, "READ_AHEAD_MAX_BYTES", made.path.stat().st_size - 1)
    ahead = ReferenceReadAhead(spheres, 1, (0,), RES)
    assert ahead._futures[reference_key(spheres, 1, 0, True, RES)].result() is None
    got = get_reference(spheres, 1, 0, resolution=RES, read_ahead=ahead)
    assert got.cached and np.array_equal(got.image, made.image)
