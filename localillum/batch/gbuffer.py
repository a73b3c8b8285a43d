"""The configuration-independent layers of a batch sweep, written once.

Jobs of one scene that share a camera (resolution, spp, seed) often ask for
layers that do not depend on their configuration: ``position``, ``depth``,
and, for the same shading and materials, ``normal`` and ``albedo``. A batch
writes such a layer once, into ``DIR/gbuffer/<scene>.<hash>.exr``, and each
job's EXR names that file instead of holding the layer again
(docs/design.md §6, third round):

- ``localillum.gbuffer``: the G-buffer file, relative to the job's EXR;
- ``localillum.gbuffer.sha256``: the :func:`content_hash` of its layers;
- ``localillum.gbuffer.layers``: the layers the job takes from it.

Whether a layer is shared is decided on the data, never assumed: of the
layers of :data:`SHAREABLE` that two or more jobs of a camera group ask for,
the first job that has them puts them in the G-buffer; every job's own layer is compared with it
(``np.array_equal``) and written into the job's own file when it differs
(e.g. ``normal`` under flat shading). Coverage (``A``) stays in every job's
file, so that each is an R, G, B, A image on its own.

Resume (:func:`check_reference`) re-reads the G-buffer, recomputes the hash
and checks the layers: a missing or edited G-buffer file redoes the job.
"""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path

import numpy as np

from ..errors import BadInputError

__all__ = ["SHAREABLE", "GBUFFER_DIR", "content_hash", "GroupGBuffer", "check_reference"]

#: layers a sweep may write once per scene and camera
SHAREABLE = ("position", "normal", "albedo", "depth")
#: the folder of G-buffer files under a batch's DIR
GBUFFER_DIR = "gbuffer"

ATTR_PATH = "localillum.gbuffer"
ATTR_HASH = "localillum.gbuffer.sha256"
ATTR_LAYERS = "localillum.gbuffer.layers"


def content_hash(layers: dict[str, np.ndarray]) -> str:
    """SHA-256 of layers' names, shapes and float32 values (what a lossless
    EXR round trip keeps; the file's bytes would change with the codec)."""
    h = hashlib.sha256()
    for name in sorted(layers):
        a = np.ascontiguousarray(np.asarray(layers[name], np.float32))
        h.update(f"{name}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class GroupGBuffer:
    """The shared layers of one camera group of a batch (see the module docs).

    ``split(job_layers, ticket)`` takes a job's layers and returns what the job's own
    file holds and the attributes naming the G-buffer; the G-buffer file is
    written (atomically) the first time a job uses it.

    A batch's writer threads may split several jobs at once: each job takes
    a :meth:`ticket` when it is queued (in job order, on one thread), and
    ``split(layers, ticket)`` runs the splits in ticket order, so the jobs
    that put their layers in the G-buffer, and every file, are the same as
    when the jobs are written one by one."""

    def __init__(self, out_dir: Path, stem: str, key: str, candidates: tuple[str, ...]):
        self.out_dir, self.stem, self.key = out_dir, stem, key
        #: the shareable layers two or more jobs of the group ask for
        self.candidates = candidates
        self.layers: dict[str, np.ndarray] = {}
        self.path: Path | None = None
        self.digest = ""
        self._turn = threading.Condition()
        self._issued = self._next = 0

    def ticket(self) -> int:
        """The next job's place in the order of splits."""
        self._issued += 1
        return self._issued - 1

    def split(self, layers: dict[str, np.ndarray], ticket: int) -> tuple[dict, dict]:
        with self._turn:
            self._turn.wait_for(lambda: self._next == ticket)
            try:
                return self._split(layers)
            finally:
                self._next += 1
                self._turn.notify_all()

    def _split(self, layers: dict[str, np.ndarray]) -> tuple[dict, dict]:
        if self.path is None:
            shared = {k: layers[k] for k in self.candidates if k in layers}
            if not shared:
                return layers, {}
            self._write(shared)
        own, taken = {}, []
        for k, a in layers.items():
            if k in self.layers and np.array_equal(self.layers[k], a):
                taken.append(k)
            else:
                own[k] = a
        if not taken:
            return layers, {}
        if not own:  # an EXR needs a layer: keep the smallest shared one
            k = min(taken, key=lambda n: self.layers[n].size)
            own[k] = layers[k]
            taken.remove(k)
        rel = os.path.relpath(self.path, self.out_dir)
        return own, {ATTR_PATH: rel, ATTR_HASH: self.digest, ATTR_LAYERS: ",".join(taken)}

    def _write(self, shared: dict[str, np.ndarray]) -> None:
        from ..outputs.exr import read_exr, write_exr

        digest = content_hash(shared)
        folder = self.out_dir / GBUFFER_DIR
        folder.mkdir(exist_ok=True)
        path = folder / f"{self.stem}.{digest[:16]}.exr"
        keep = False
        if path.is_file():  # an earlier run's: the same name is the same content
            try:
                keep = content_hash(read_exr(path)[0]) == digest
            except BadInputError:
                keep = False
        if not keep:
            write_exr(path, shared, {"localillum.gbuffer.key": self.key})
        self.layers, self.path, self.digest = shared, path, digest


def check_reference(exr_path: Path, attrs: dict, own: dict) -> dict | None:
    """The layers a job's EXR takes from its G-buffer (``{}`` when it names
    none), or None when the G-buffer is missing, edited or lacks them."""
    rel = attrs.get(ATTR_PATH)
    if rel is None:
        return {}
    from ..outputs.exr import read_exr

    names = [n for n in str(attrs.get(ATTR_LAYERS, "")).split(",") if n]
    try:
        layers, _ = read_exr(exr_path.parent / str(rel))
    except BadInputError:
        return None
    if content_hash(layers) != attrs.get(ATTR_HASH) or any(n not in layers for n in names):
        return None
    shape = next(iter(own.values())).shape[:2]
    if any(layers[n].shape[:2] != shape for n in names):
        return None
    return {n: layers[n] for n in names}
