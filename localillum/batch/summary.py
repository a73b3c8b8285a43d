"""``summary.json`` / ``summary.csv`` of a batch: written when the batch
starts, while it runs (at most once per :data:`SUMMARY_INTERVAL_S`, and never
spending more than about a tenth of the batch's time on it) and when it ends,
however it ends."""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import Any

from .. import __version__
from ..outputs.files import atomic_write
from .manifest import RENDER_KEYS, VALIDATE_KEYS, Job, Manifest

__all__ = ["Summary"]

#: the least time between two rewrites of the summaries while jobs finish [s]
SUMMARY_INTERVAL_S = 1.0
#: and at least this many times the last rewrite's own duration: a rewrite
#: serializes every job's row, so rewriting after each of N jobs cost O(N²)
#: (a 1000-job summary takes ~110 ms to write; 1000 rewrites ~1 min)
SUMMARY_COST_FACTOR = 10.0


class Summary:
    """``summary.json`` / ``summary.csv``, each rewritten atomically: by
    :meth:`write` (now) and :meth:`write_soon` (throttled)."""

    def __init__(self, manifest: Manifest, out_dir: Path, scheduler: str | None):
        import mitsuba as mi

        self.out_dir = out_dir
        self.t0 = time.perf_counter()
        self.head = {
            "localillum_version": __version__,
            "mitsuba_version": mi.__version__,
            "manifest": str(manifest.path),
            "output": str(out_dir),
            "variant": manifest.variant,
            "scheduler": scheduler or "in-process",
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self.rows = {
            j.id: {
                "id": j.id,
                "kind": j.kind,
                "scene": j.scene_as_written,
                "status": "pending",
                "time_s": None,
                "output": j.output,
                "error": None,
                "worker": None,
                "hash": j.hash,
                "table": j.table,
                "swept": j.swept,
                "config": j.options,
                "metrics": {},
            }
            for j in manifest.jobs
        }
        self.previous = self._previous_rows()
        self.last_write = -float("inf")  # perf_counter() when the last rewrite ended
        self.write_cost = 0.0  # how long it took [s]

    def _previous_rows(self) -> dict[tuple[str, str], dict]:
        """Rows of an earlier summary.json (their times and metrics), by (id, hash)."""
        try:
            old = json.loads((self.out_dir / "summary.json").read_text())
            return {
                (r["id"], r["hash"]): r
                for r in old["jobs"]
                if r.get("status") in ("done", "skipped") and isinstance(r.get("metrics"), dict)
            }
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return {}

    def skipped(self, job: Job, metrics: dict) -> None:
        old = self.previous.get((job.id, job.hash), {})
        self.rows[job.id].update(
            status="skipped",
            metrics={**old.get("metrics", {}), **metrics},
            time_s=old.get("time_s"),
            worker=old.get("worker"),
        )

    def finished(self, result: dict) -> None:
        row = self.rows[result["id"]]
        for k in ("status", "time_s", "error", "worker", "metrics"):
            row[k] = result.get(k)

    def counts(self) -> dict[str, int]:
        c = {"total": len(self.rows), "done": 0, "skipped": 0, "failed": 0, "pending": 0}
        for r in self.rows.values():
            c[r["status"]] += 1
        return c

    def write_soon(self) -> bool:
        """Rewrite the summaries if :data:`SUMMARY_INTERVAL_S` and
        :data:`SUMMARY_COST_FACTOR` times the last rewrite have passed since
        it; True if it did. The batch calls :meth:`write` when it ends."""
        wait = max(SUMMARY_INTERVAL_S, SUMMARY_COST_FACTOR * self.write_cost)
        if time.perf_counter() - self.last_write < wait:
            return False
        self.write()
        return True

    def write(self) -> None:
        """Rewrite both summaries now."""
        t0 = time.perf_counter()
        doc = {
            **self.head,
            "wall_s": time.perf_counter() - self.t0,
            "counts": self.counts(),
            "jobs": list(self.rows.values()),
        }
        atomic_write(self.out_dir / "summary.json", json.dumps(doc, indent=1, allow_nan=False))
        atomic_write(self.out_dir / "summary.csv", self._csv())
        self.last_write = time.perf_counter()
        self.write_cost = self.last_write - t0

    def _csv(self) -> str:
        fixed = ["id", "kind", "status", "scene", "time_s", "output", "error", "worker"]
        config_keys = [k for k in RENDER_KEYS if k not in ("scene", "name")]
        config_keys += [k for k in VALIDATE_KEYS if k not in ("scene", "name", *config_keys)]
        metric_keys: list[str] = []
        for r in self.rows.values():
            metric_keys += [k for k in r["metrics"] if k not in metric_keys]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(fixed + config_keys + metric_keys)
        for r in self.rows.values():
            w.writerow(
                [_cell(r[k]) for k in fixed]
                + [_cell(r["config"].get(k)) for k in config_keys]
                + [_cell(r["metrics"].get(k)) for k in metric_keys]
            )
        return buf.getvalue()


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)
