"""Provenance of a report (report.json's ``provenance`` and per-scene
identity) and its rows in report.md / report.html."""

from __future__ import annotations

import os
import platform
import socket
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

# ----------------------------------------------------------------- provenance


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def provenance(command: str, variant: str) -> dict[str, Any]:
    """report.json's ``provenance``: what made the report, where and when.

    ``command`` is the command line (or the API call) that ran; ``created``
    is an ISO 8601 time with its UTC offset.
    """
    import drjit as dr
    import mitsuba as mi

    from ... import LIBLLVM_PATH, __version__

    return {
        "command": command,
        "created": datetime.now(timezone.utc).astimezone().isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "cpu": _cpu_name(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "drjit_version": dr.__version__,
        "variant": variant,
        "libllvm": LIBLLVM_PATH,
    }


def scene_provenance(loaded, seed: int) -> dict[str, Any]:
    """Per-scene provenance keys of report.json: ``content_hash`` (what the
    reference cache keys on), ``seed``, and ``path`` (the XML file, or None)."""
    src = loaded.source
    path = None
    if src.kind == "xml":
        path = str(Path(src.label).resolve()) if Path(src.label).exists() else src.label
    return {
        "content_hash": loaded.content_hash(),
        "seed": int(seed),
        "path": path,
        "defines": dict(getattr(src, "defines", {}) or {}),
    }


def _provenance_rows(report: dict) -> list[tuple[str, str]]:
    p = report.get("provenance") or {}
    rows = [
        ("command", p.get("command")),
        ("created", p.get("created")),
        ("host", p.get("host")),
        ("CPU", f"{p.get('cpu')} ({p.get('cpu_count')} threads)" if p.get("cpu") else None),
        (
            "versions",
            f"localillum {report.get('localillum_version')}, Mitsuba "
            f"{report.get('mitsuba_version')}, Dr.Jit {p.get('drjit_version', '?')}",
        ),
        ("variant", report.get("variant") or p.get("variant")),
    ]
    return [(k, str(v)) for k, v in rows if v]
