r"""Triangle-mesh geometry in NumPy (float64) and its Mitsuba meshes.

UV spheres, hemispherical bowls, height fields, quads and boxes, and model
matrices applied in NumPy, not through Mitsuba's ``to_world``: positions by
``M``, vertex normals by the normal matrix

.. math:: G = (M_{3\times3}^{-1})^T, \qquad \mathbf n' = G\mathbf n / |G\mathbf n|

so the mesh data carries the normal matrix explicitly. Vertex normals are the
lecture's average of the adjacent unit face normals (``uniform`` weights,
:func:`localillum.oracle.vertex_normals`), computed in object space and then
carried by ``G``; a vertex whose faces are all degenerate gets the zero
normal. Face winding is counter-clockwise seen from the front, so the face
normal :math:`(\mathbf p_1-\mathbf p_0)\times(\mathbf p_2-\mathbf p_0)` points
out of the surface. :func:`to_mitsuba_mesh` turns a mesh into an ``mi.Mesh``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .. import oracle
from ..errors import BadInputError

__all__ = [
    "TriangleMesh",
    "make_mesh",
    "uv_sphere",
    "hemisphere",
    "height_field",
    "quad",
    "box",
    "concatenate",
    "transform_mesh",
    "translate",
    "scale",
    "rotate",
    "to_mitsuba_mesh",
]

# ---------------------------------------------------------------------------
# Triangle meshes (NumPy, float64)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TriangleMesh:
    """An indexed triangle mesh.

    Attributes
    ----------
    positions : (V, 3) float64 vertex positions [m].
    faces : (F, 3) uint32 vertex indices, counter-clockwise seen from the front.
    normals : (V, 3) float64 unit vertex normals (zero where undefined).
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray

    @property
    def vertex_count(self) -> int:
        return int(self.positions.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])


def make_mesh(positions, faces) -> TriangleMesh:
    """A mesh whose vertex normals are the uniform average of its face normals."""
    P = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
    F = np.ascontiguousarray(faces, dtype=np.uint32).reshape(-1, 3)
    if F.size and int(F.max()) >= P.shape[0]:
        raise ValueError(f"face index {int(F.max())} out of range for {P.shape[0]} vertices")
    return TriangleMesh(P, F, oracle.vertex_normals(P, F.astype(np.int64), "uniform"))


def _ring_faces(rows: np.ndarray) -> list[np.ndarray]:
    """Quads between consecutive rings of vertex indices (closed in φ).

    ``rows[i, j]`` is the vertex of ring i (top to bottom) at longitude j;
    each quad (a b / c d) becomes the outward triangles (a, b, c), (b, d, c).
    """
    a, b = rows[:-1], np.roll(rows[:-1], -1, axis=1)
    c, d = rows[1:], np.roll(rows[1:], -1, axis=1)
    return [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)]


def _ring_vertices(theta: np.ndarray, segments: int, radius: float) -> np.ndarray:
    """Vertices at polar angles ``theta`` (from +y) and ``segments`` longitudes."""
    phi = 2.0 * np.pi * np.arange(segments) / segments
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    x = radius * st * np.cos(phi)[None, :]
    z = radius * st * np.sin(phi)[None, :]
    y = np.broadcast_to(radius * ct, x.shape)
    return np.stack([x, y, z], -1).reshape(-1, 3)


def uv_sphere(rings: int = 64, segments: int = 128, radius: float = 1.0) -> TriangleMesh:
    """A closed UV sphere centred at the origin, poles on ±y.

    ``rings`` latitude bands and ``segments`` longitude segments; one vertex per
    pole and no duplicated seam, so the averaged vertex normals are smooth
    everywhere. 2·segments·(rings − 1) triangles.
    """
    if rings < 2 or segments < 3:
        raise ValueError(f"uv_sphere needs rings >= 2 and segments >= 3, got {rings}, {segments}")
    theta = np.pi * np.arange(1, rings) / rings
    body = _ring_vertices(theta, segments, radius)
    P = np.concatenate([[[0.0, radius, 0.0]], body, [[0.0, -radius, 0.0]]])
    rows = 1 + np.arange((rings - 1) * segments).reshape(rings - 1, segments)
    north, south = 0, P.shape[0] - 1
    top = np.stack(
        [np.full(segments, north), np.roll(rows[0], -1), rows[0]], -1
    )  # (b, d, c) with b = pole
    bottom = np.stack([rows[-1], np.roll(rows[-1], -1), np.full(segments, south)], -1)
    F = np.concatenate([top, *_ring_faces(rows), bottom])
    return make_mesh(P, F)


def hemisphere(rings: int = 24, segments: int = 64, radius: float = 1.0) -> TriangleMesh:
    """An open bowl: the lower half of a UV sphere (pole at −y, rim at y = 0).

    Normals point out of the sphere, so the inside of the bowl shows back faces.
    """
    if rings < 1 or segments < 3:
        raise ValueError(f"hemisphere needs rings >= 1 and segments >= 3, got {rings}, {segments}")
    theta = 0.5 * np.pi + 0.5 * np.pi * np.arange(rings) / rings
    body = _ring_vertices(theta, segments, radius)
    P = np.concatenate([body, [[0.0, -radius, 0.0]]])
    rows = np.arange(rings * segments).reshape(rings, segments)
    south = P.shape[0] - 1
    bottom = np.stack([rows[-1], np.roll(rows[-1], -1), np.full(segments, south)], -1)
    F = np.concatenate([*_ring_faces(rows), bottom]) if rings > 1 else bottom
    return make_mesh(P, F)


def _grid_faces(nx: int, nz: int) -> np.ndarray:
    """Faces of an (nx + 1) × (nz + 1) vertex grid (index i·(nz+1) + k), normal +y."""
    idx = np.arange((nx + 1) * (nz + 1)).reshape(nx + 1, nz + 1)
    v00, v01 = idx[:-1, :-1], idx[:-1, 1:]
    v10, v11 = idx[1:, :-1], idx[1:, 1:]
    t0 = np.stack([v00, v01, v10], -1).reshape(-1, 3)
    t1 = np.stack([v10, v01, v11], -1).reshape(-1, 3)
    return np.stack([t0, t1], 1).reshape(-1, 3)


def height_field(
    f: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    nx: int = 1,
    nz: int = 1,
    size: tuple[float, float] = (2.0, 2.0),
) -> TriangleMesh:
    """A grid y = f(x, z) over [−sx/2, sx/2] × [−sz/2, sz/2], front side +y.

    ``nx`` × ``nz`` cells of two triangles each; ``f = None`` is the plane y = 0.
    """
    if nx < 1 or nz < 1:
        raise ValueError(f"height_field needs nx, nz >= 1, got {nx}, {nz}")
    x = np.linspace(-0.5 * size[0], 0.5 * size[0], nx + 1)
    z = np.linspace(-0.5 * size[1], 0.5 * size[1], nz + 1)
    X, Z = np.meshgrid(x, z, indexing="ij")
    Y = np.zeros_like(X) if f is None else np.asarray(f(X, Z), np.float64)
    P = np.stack([X, Y, Z], -1).reshape(-1, 3)
    return make_mesh(P, _grid_faces(nx, nz))


def quad(size: tuple[float, float] = (2.0, 2.0), nx: int = 1, nz: int = 1) -> TriangleMesh:
    """A flat rectangle in the xz plane (front side +y), optionally subdivided."""
    return height_field(None, nx, nz, size)


def box() -> TriangleMesh:
    """The cube [−1, 1]³ with 24 vertices (4 per face), so its normals are flat."""
    side = transform_mesh(quad((2.0, 2.0)), translate((0.0, 1.0, 0.0)))  # +y face
    faces = [
        side,
        transform_mesh(side, rotate((1, 0, 0), 180)),  # −y
        transform_mesh(side, rotate((1, 0, 0), 90)),  # +z
        transform_mesh(side, rotate((1, 0, 0), -90)),  # −z
        transform_mesh(side, rotate((0, 0, 1), -90)),  # +x
        transform_mesh(side, rotate((0, 0, 1), 90)),  # −x
    ]
    return concatenate(faces)


def concatenate(meshes: Sequence[TriangleMesh]) -> TriangleMesh:
    """One mesh from several (vertex normals kept as they are)."""
    offsets = np.cumsum([0] + [m.vertex_count for m in meshes[:-1]])
    return TriangleMesh(
        np.concatenate([m.positions for m in meshes]),
        np.concatenate([m.faces + np.uint32(o) for m, o in zip(meshes, offsets)]).astype(np.uint32),
        np.concatenate([m.normals for m in meshes]),
    )


# ---------------------------------------------------------------------------
# Transforms (4×4 NumPy matrices, applied in NumPy)
# ---------------------------------------------------------------------------


def translate(t: Sequence[float]) -> np.ndarray:
    """4×4 translation by ``t`` [m]."""
    M = np.eye(4)
    M[:3, 3] = t
    return M


def scale(s: float | Sequence[float]) -> np.ndarray:
    """4×4 (possibly non-uniform) scale."""
    return np.diag([*np.broadcast_to(np.asarray(s, np.float64), 3), 1.0])


def rotate(axis: Sequence[float], degrees: float) -> np.ndarray:
    """4×4 rotation by ``degrees`` about ``axis`` (right-handed, Rodrigues).

    Entries within 1e-15 of 0 or ±1 are snapped, so multiples of 90° are exact.
    """
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(degrees)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * (K @ K)
    for target in (0.0, 1.0, -1.0):
        R[np.abs(R - target) < 1e-15] = target
    M = np.eye(4)
    M[:3, :3] = R
    return M


def transform_mesh(
    mesh: TriangleMesh, M: np.ndarray, normals: Literal["G", "M"] = "G"
) -> TriangleMesh:
    r"""Apply the model matrix ``M`` (4×4 affine) to a mesh, in NumPy.

    Positions: :math:`\mathbf p' = M\mathbf p`. Normals (``normals="G"``, the
    right way): :math:`\mathbf n' = G\mathbf n/|G\mathbf n|` with
    :math:`G = (M_{3\times3}^{-1})^T`, which keeps them perpendicular to the
    transformed surface; ``normals="M"`` carries them with
    :math:`M_{3\times3}` itself (the wrong way: it fails under non-uniform
    scale and shear). A mirroring ``M`` (det < 0) also reverses the winding, so
    the front side stays the side the normals point to.
    """
    M = np.asarray(M, np.float64)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise BadInputError(f"model matrix {M.tolist()} is not a finite 4×4 matrix")
    A = M[:3, :3]
    det = float(np.linalg.det(A))
    if abs(det) < 1e-12:
        raise BadInputError(f"model matrix {M.tolist()} is singular (det = {det:g})")
    if normals == "G":
        N = mesh.normals @ oracle.normal_matrix(M).T
    elif normals == "M":
        N = mesh.normals @ A.T
    else:
        raise BadInputError(f"normals = {normals!r} must be 'G' (normal matrix) or 'M'")
    P = mesh.positions @ A.T + M[:3, 3]
    F = mesh.faces if det > 0 else mesh.faces[:, ::-1].copy()
    return TriangleMesh(P, np.ascontiguousarray(F), oracle.normalize(N))


# ---------------------------------------------------------------------------
# Mitsuba objects
# ---------------------------------------------------------------------------


def to_mitsuba_mesh(name: str, mesh: TriangleMesh, bsdf: Any):
    """An ``mi.Mesh`` named ``name`` with vertex normals and the BSDF object ``bsdf``.

    Buffers are stored as float32 / uint32; the normals are the mesh's as they
    are (Mitsuba normalizes the interpolated shading normal per hit).
    """
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = bsdf
    m = mi.Mesh(name, mesh.vertex_count, mesh.face_count, props, has_vertex_normals=True)
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(mesh.positions.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(mesh.faces.astype(np.uint32).ravel())
    params["vertex_normals"] = mi.Float(mesh.normals.astype(np.float32).ravel())
    params.update()
    return m
