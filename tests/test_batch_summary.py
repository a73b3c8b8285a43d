"""A batch's ``summary.json`` / ``.csv``: rewritten as jobs finish, but
throttled (a rewrite lists every job, so one per job made a batch O(N²)), and
always complete when the batch ends, however it ends."""

from __future__ import annotations

import json

import pytest

import localillum.batch.summary as summary_module
from localillum.batch import load_manifest, run_batch
from localillum.batch.summary import Summary

#: 30 quick jobs of one scene (an exponent sweep at 8x8)
MANY = """
[[render]]
scene = "builtin:spheres"
resolution = "8x8"
exponent = [{values}]
"""


def _manifest(tmp_path, n: int):
    path = tmp_path / "m.toml"
    path.write_text(MANY.format(values=", ".join(str(2 + k) for k in range(n))))
    return load_manifest(path)


def _count_summary_writes(monkeypatch) -> list[str]:
    written: list[str] = []
    real = summary_module.atomic_write

    def counted(path, text, *a, **k):
        if path.name == "summary.json":
            written.append(json.loads(text)["counts"]["done"])
        return real(path, text, *a, **k)

    monkeypatch.setattr(summary_module, "atomic_write", counted)
    return written


def test_a_batch_of_quick_jobs_rewrites_its_summary_a_few_times_not_per_job(tmp_path, monkeypatch):
    """30 jobs finishing within a few seconds: the summary is written at the
    start, at most about once a second while they run, and at the end with
    every job done (rewritten after each job it was written 31 times)."""
    monkeypatch.setattr(summary_module, "SUMMARY_INTERVAL_S", 60.0)
    written = _count_summary_writes(monkeypatch)
    result = run_batch(_manifest(tmp_path, 30), tmp_path / "out")
    assert result.counts["done"] == 30
    assert len(written) <= 3, written  # start, perhaps the first job, the end
    assert written[0] == 0 and written[-1] == 30
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert on_disk["counts"] == {"total": 30, "done": 30, "skipped": 0, "failed": 0, "pending": 0}
    assert all(r["status"] == "done" and r["metrics"] for r in on_disk["jobs"])
    csv_rows = (tmp_path / "out" / "summary.csv").read_text().splitlines()
    assert len(csv_rows) == 31 and all(",done," in row for row in csv_rows[1:])


def test_with_the_default_interval_a_summary_still_follows_a_slow_batch(tmp_path, monkeypatch):
    """Jobs slower than the interval: the summary is rewritten as each one
    finishes, so a watcher sees progress."""
    clock = {"t": 0.0}

    def two_seconds_pass(result):
        clock["t"] += 2.0  # on the summary's clock, each job takes 2 s

    monkeypatch.setattr(summary_module.time, "perf_counter", lambda: clock["t"])
    written = _count_summary_writes(monkeypatch)
    run_batch(_manifest(tmp_path, 4), tmp_path / "out", on_progress=two_seconds_pass)
    # the start; job 1 (at t = 0, within the interval of the start); jobs 2-4; the end
    assert written == [0, 2, 3, 4, 4], written


def test_an_interrupted_batch_leaves_a_summary_of_the_jobs_it_finished(tmp_path, monkeypatch):
    """Ctrl-C after the third job: the summary on disk lists those three as
    done and the rest as pending (the final rewrite runs however the batch
    ends), even with rewrites while it ran throttled away."""
    monkeypatch.setattr(summary_module, "SUMMARY_INTERVAL_S", 60.0)
    seen = []

    def interrupt(result):
        seen.append(result["id"])
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch(_manifest(tmp_path, 8), tmp_path / "out", on_progress=interrupt)
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    status = {r["id"]: r["status"] for r in on_disk["jobs"]}
    assert [status[i] for i in seen] == ["done"] * 3
    assert on_disk["counts"]["done"] == 3 and on_disk["counts"]["pending"] == 5


def test_write_soon_waits_the_interval_and_ten_times_the_last_rewrite(tmp_path, monkeypatch):
    clock = {"t": 100.0}
    monkeypatch.setattr(summary_module.time, "perf_counter", lambda: clock["t"])
    s = Summary(_manifest(tmp_path, 2), tmp_path, None)
    assert s.write_soon()  # nothing written yet
    clock["t"] += 0.5
    assert not s.write_soon()  # within SUMMARY_INTERVAL_S
    clock["t"] += 0.6
    assert s.write_soon()
    real = summary_module.atomic_write

    def slow(path, text, *a, **k):
        clock["t"] += 0.25  # a slow disk: each file 0.25 s, the rewrite 0.5 s
        return real(path, text, *a, **k)

    monkeypatch.setattr(summary_module, "atomic_write", slow)
    clock["t"] += 2.0
    assert s.write_soon()
    assert s.write_cost == pytest.approx(0.5)
    clock["t"] += 4.0
    assert not s.write_soon()  # 4 s < 10 x 0.5 s
    clock["t"] += 1.5
    assert s.write_soon()


def test_a_summary_that_cannot_be_written_at_the_end_does_not_hide_what_ended_the_batch(
    tmp_path, monkeypatch
):
    """The batch is interrupted and the disk is full: the interrupt is what
    the caller sees, not the summary's OSError from the final rewrite."""
    import errno

    monkeypatch.setattr(summary_module, "SUMMARY_INTERVAL_S", 60.0)
    real = summary_module.atomic_write
    calls = []

    def full_disk_after_the_start(path, text, *a, **k):
        calls.append(path.name)
        if len(calls) > 2:  # the start wrote both files
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, text, *a, **k)

    def interrupt(result):
        raise KeyboardInterrupt

    monkeypatch.setattr(summary_module, "atomic_write", full_disk_after_the_start)
    with pytest.raises(KeyboardInterrupt):
        run_batch(_manifest(tmp_path, 3), tmp_path / "out", on_progress=interrupt)
    assert len(calls) == 3  # the final rewrite was tried
