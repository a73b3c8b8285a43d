"""Tests of localillum.shading.normals: winding, averaging, normal matrix."""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest
from helpers import np3, vec

from localillum import oracle as O
from localillum.shading import normals as N

#: float32 tolerance for unit normals
ATOL = 2e-6


def _grid_mesh(rng, n=40):
    """A bumpy n×n height field: irregular triangles with shared vertices."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    z = 0.2 * np.sin(5 * x) * np.cos(3 * y) + 0.01 * rng.normal(size=x.shape)
    P = np.stack([x, y, z], -1).reshape(-1, 3)
    P[:, :2] += 0.003 * rng.normal(size=(P.shape[0], 2))
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    F = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]).reshape(-1, 3)
    return P.astype(np.float32).astype(np.float64), F.astype(np.uint32)


def test_face_normal_follows_winding():
    p0, p1, p2 = vec([(0, 0, 0)]), vec([(1, 0, 0)]), vec([(0, 1, 0)])
    # counter-clockwise seen from +z: normal +z, length = twice the area (1)
    assert np3(N.face_normal(p0, p1, p2))[0].tolist() == [0, 0, 1]
    # reversed winding: -z
    assert np3(N.face_normal(p0, p2, p1))[0].tolist() == [0, 0, -1]
    # degenerate (collinear) and zero-area triangles: the zero vector, finite
    deg = N.unit_face_normal(vec([(0, 0, 0)]), vec([(1, 1, 1)]), vec([(2, 2, 2)]))
    assert np3(deg)[0].tolist() == [0, 0, 0]
    pt = N.unit_face_normal(p0, p0, p0)
    assert np3(pt)[0].tolist() == [0, 0, 0]


def test_corner_angles_of_right_triangle():
    a = N.corner_angles(vec([(0, 0, 0)]), vec([(1, 0, 0)]), vec([(0, 1, 0)]))
    got = [float(x.numpy()[0]) for x in a]
    assert got == pytest.approx([math.pi / 2, math.pi / 4, math.pi / 4], abs=1e-6)


@pytest.mark.parametrize("weighting", N.VERTEX_NORMAL_WEIGHTS)
def test_vertex_normals_match_oracle(rng, weighting):
    P, F = _grid_mesh(rng)
    got = np3(
        N.vertex_normals(vec(P, mi.Point3f), mi.Vector3u(F[:, 0], F[:, 1], F[:, 2]), weighting)
    )
    ref = O.vertex_normals(P, F.astype(np.int64), weighting)
    assert np.allclose(got, ref, atol=1e-5)
    assert np.allclose(np.linalg.norm(got, axis=1), 1, atol=ATOL)


def test_vertex_normal_weightings_differ_on_a_cube_corner():
    # one vertex shared by a big and a small triangle: the weights matter
    P = np.array([(0, 0, 0), (4, 0, 0), (0, 4, 0), (0, 0, 1), (0, -1, 0)], np.float64)
    F = np.array([(0, 1, 2), (0, 3, 4)], np.uint32)  # +z big (area 8), +x small (area 0.5)
    res = {}
    for w in N.VERTEX_NORMAL_WEIGHTS:
        res[w] = np3(
            N.vertex_normals(vec(P, mi.Point3f), mi.Vector3u(F[:, 0], F[:, 1], F[:, 2]), w)
        )[0]
    # uniform and angle (two right angles): the bisector of +z and +x
    assert res["uniform"] == pytest.approx([math.sqrt(0.5), 0, math.sqrt(0.5)], abs=ATOL)
    assert res["angle"] == pytest.approx(res["uniform"], abs=ATOL)
    # area: the big face (area 8) dominates the small one (area 0.5)
    expected = np.array([0.5, 0, 8.0]) / np.hypot(0.5, 8.0)
    assert res["area"] == pytest.approx(expected, abs=ATOL)
    # a vertex no face uses gets the zero vector
    iso = np.vstack([P, [(9, 9, 9)]])
    out = np3(N.vertex_normals(vec(iso, mi.Point3f), mi.Vector3u(F[:, 0], F[:, 1], F[:, 2])))
    assert out[-1].tolist() == [0, 0, 0]


def test_normal_matrix_keeps_orthogonality_where_M_breaks_it(rng):
    """Non-uniform scale plus shear: M·n is no longer normal to the surface,
    G·n = (M⁻¹)ᵀ·n is (the lecture's last slide)."""
    M = np.array([[2.0, 0.7, 0.0], [0.0, 0.5, 0.3], [0.0, 0.0, 3.0]])  # scale + shear
    M4 = mi.ScalarMatrix4f(np.block([[M, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))
    G = N.normal_matrix(M4)
    assert np.allclose(np.array(G), O.normal_matrix(M), atol=1e-6)
    # random planes: tangent t and normal n with t.n = 0
    n0 = O.normalize(rng.normal(size=(1000, 3)))
    t0 = np.cross(n0, O.normalize(rng.normal(size=(1000, 3))))
    t1 = t0 @ M.T  # tangents move with M
    n_M = O.normalize(n0 @ M.T)
    n_G = np3(N.transform_normal(mi.Matrix3f(G), vec(n0)))
    cos_M = np.abs(O.dot(n_M, O.normalize(t1)))
    cos_G = np.abs(O.dot(n_G, O.normalize(t1)))
    assert np.median(cos_M) > 0.1  # M visibly skews the normals
    assert np.max(cos_G) < 1e-5  # G keeps them orthogonal


def test_normal_matrix_of_rotation_is_the_rotation():
    R = mi.ScalarTransform4f().rotate(list(O.normalize(np.array([1.0, 2.0, 3.0]))), 40).matrix
    G = np.array(N.normal_matrix(R))
    assert np.allclose(G, np.array(R)[:3, :3], atol=1e-6)
