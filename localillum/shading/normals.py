r"""Normals: face normals from the winding, vertex-normal averaging, and the
normal matrix (the lecture's "Shading – The Normal" slides, docs/design.md §5).

All functions are Dr.Jit kernels over the active variant's types.

- Face normal of triangle (p0, p1, p2):
  :math:`(\mathbf p_1-\mathbf p_0)\times(\mathbf p_2-\mathbf p_0)`
  — counter-clockwise winding seen from the front gives the front side (the
  lecture writes the operands the other way round; docs/design.md §5 fixes the
  order to Mitsuba's and OpenGL's convention).
- Vertex normal: :math:`\mathbf n = \sum_j w_j \hat{\mathbf n}_j / |\sum_j w_j\hat{\mathbf n}_j|`
  over the faces adjacent to the vertex with ``uniform`` (w = 1, the
  lecture), ``area`` (w = triangle area) or ``angle`` (w = corner angle,
  Thürmer & Wüthrich 1998) weights.
- Normal matrix: :math:`G = (M^{-1})^T` of the upper 3×3 of the model matrix;
  it keeps normals orthogonal to tangents under non-uniform scale and shear,
  where M itself does not.
"""

from __future__ import annotations

from typing import Literal

import drjit as dr

from ..settings import CHOICES
from .kernels import safe_normalize

__all__ = [
    "VERTEX_NORMAL_WEIGHTS",
    "face_normal",
    "unit_face_normal",
    "corner_angles",
    "vertex_normals",
    "normal_matrix",
    "transform_normal",
]

VERTEX_NORMAL_WEIGHTS = CHOICES["vertex_normals"]


def face_normal(p0, p1, p2):
    """Unnormalized face normal ``(p1 − p0) × (p2 − p0)``; its length is twice the area."""
    return dr.cross(p1 - p0, p2 - p0)


def unit_face_normal(p0, p1, p2):
    """Unit face normal; the zero vector for degenerate (zero-area) triangles."""
    return safe_normalize(face_normal(p0, p1, p2))


def _angle(a, b):
    """Angle between two edge vectors [rad], 0 for a zero-length edge."""
    a, b = safe_normalize(a), safe_normalize(b)
    return dr.acos(dr.clip(dr.dot(a, b), -1, 1)) * (
        dr.select((dr.squared_norm(a) > 0) & (dr.squared_norm(b) > 0), 1, 0)
    )


def corner_angles(p0, p1, p2):
    """Interior angles of the triangle at p0, p1 and p2 [rad]."""
    return _angle(p1 - p0, p2 - p0), _angle(p2 - p1, p0 - p1), _angle(p0 - p2, p1 - p2)


def vertex_normals(
    positions,
    faces,
    weighting: Literal["uniform", "area", "angle"] = "uniform",
):
    """Per-vertex normals averaged from the adjacent faces.

    Parameters
    ----------
    positions : ``Point3f`` / ``Vector3f`` of width V (vertex positions [m]).
    faces : ``Array3u`` of width F (vertex indices, counter-clockwise).
    weighting : ``uniform`` (lecture), ``area`` or ``angle``.

    Returns
    -------
    ``Vector3f`` of width V, unit; the zero vector for a vertex whose
    adjacent faces are all degenerate (or that no face uses).
    """
    if weighting not in VERTEX_NORMAL_WEIGHTS:
        raise ValueError(f"weighting {weighting!r} must be one of {VERTEX_NORMAL_WEIGHTS}")
    Vec = type(positions)
    p = [dr.gather(Vec, positions, faces[k]) for k in range(3)]
    fn = face_normal(*p)
    un = safe_normalize(fn)
    if weighting == "uniform":
        w = [un, un, un]
    elif weighting == "area":
        w = [0.5 * fn] * 3
    else:
        a = corner_angles(*p)
        w = [un * a[0], un * a[1], un * a[2]]
    n_vertices = dr.width(positions)
    acc = dr.zeros(Vec, n_vertices)
    for k in range(3):
        dr.scatter_reduce(dr.ReduceOp.Add, acc, w[k], faces[k])
    return safe_normalize(acc)


def normal_matrix(M):
    r"""The normal matrix :math:`G = (M^{-1})^T` of the upper 3×3 of ``M``.

    ``M`` is a Dr.Jit 3×3 or 4×4 matrix (e.g. ``mi.ScalarMatrix4f``). A
    singular ``M`` yields non-finite entries; callers reject it as bad input.
    """
    if dr.size_v(M) == 4:
        import sys

        mod = sys.modules[type(M).__module__]
        Mat3 = getattr(mod, type(M).__name__.replace("4", "3"))
        M = Mat3(*[M[i, j] for i in range(3) for j in range(3)])
    return dr.rcp(M).T


def transform_normal(G, n):
    """``normalize(G · n)``: a normal carried by the normal matrix ``G``."""
    return safe_normalize(G @ n)
