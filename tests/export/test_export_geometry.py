"""The export's geometric helpers against brute force: closest points on triangles, the UV rasteriser."""
from __future__ import annotations

import numpy as np

from imavatar.export.decimate import closest_surface_points
from imavatar.mesh_utils import closest_on_triangles
from imavatar.export.uv import rasterize_uv


def test_closest_point_on_triangle_beats_dense_sampling():
    rng = np.random.default_rng(0)
    tri, p = rng.normal(size=(300, 3, 3)), 2 * rng.normal(size=(300, 3))
    _, bary = closest_on_triangles(p, tri)
    assert (bary >= -1e-12).all() and np.allclose(bary.sum(1), 1)
    dist = np.linalg.norm(np.einsum("nk,nkd->nd", bary, tri) - p, axis=1)
    u = rng.random((20000, 2))
    u[u.sum(1) > 1] = 1 - u[u.sum(1) > 1]
    samples = np.einsum("sk,nkd->nsd", np.c_[1 - u.sum(1), u], tri)
    sampled = np.linalg.norm(samples - p[:, None], axis=-1).min(1)
    assert (dist <= sampled + 1e-9).all()
    assert np.abs(dist - sampled).max() < 0.02  # and the sampling comes close to it


def test_projection_onto_a_mesh_lands_on_it():
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pos, face, bary = closest_surface_points(np.asarray(ico.vertices), np.asarray(ico.faces), 1.02 * dirs)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", bary, ico.vertices[ico.faces[face]]), pos, atol=1e-12)
    # the polyhedron's radius lies between its inradius and 1: points project radially inwards
    r = np.linalg.norm(pos, axis=1)
    assert (r <= 1 + 1e-9).all() and (r > 0.98).all()
    assert np.abs(pos / r[:, None] - dirs).max() < 0.02


def test_uv_rasteriser_covers_each_texel_once():
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    S = 16
    texel, face, bary = rasterize_uv(uv, faces, S)
    assert np.array_equal(texel, np.arange(S * S))
    centre = np.stack([(texel % S + 0.5) / S, (texel // S + 0.5) / S], 1)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", bary, uv[faces[face]]), centre, atol=1e-12)
    # texels above the diagonal v > u belong to the second triangle
    assert ((centre[:, 1] > centre[:, 0] + 1e-9) == (face == 1))[np.abs(centre[:, 1] - centre[:, 0]) > 1e-9].all()


def test_projection_finds_the_closest_of_all_triangles():
    """Points near a bumpy closed mesh (as texels of a decimated copy are) against brute force over every face."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(ico.vertices) * (1 + 0.1 * np.sin(5 * np.asarray(ico.vertices)[:, :1]))
    f = np.asarray(ico.faces)
    rng = np.random.default_rng(2)
    face = rng.integers(0, len(f), 500)
    bary = rng.dirichlet(np.ones(3), 500)
    p = np.einsum("nk,nkd->nd", bary, v[f[face]]) + 0.01 * rng.normal(size=(500, 3))
    pos, _, _ = closest_surface_points(v, f, p)
    d2, b = closest_on_triangles(p, np.broadcast_to(v[f], (500,) + v[f].shape))  # [500, F]
    brute = np.einsum("nk,nkd->nd", b[np.arange(500), d2.argmin(1)], v[f[d2.argmin(1)]])
    np.testing.assert_allclose(pos, brute, atol=1e-12)


def test_curvature_scale_shortens_edges_where_the_surface_bends():
    import trimesh

    from imavatar.export.decimate import curvature_scale

    # most vertices on a sphere of radius 1 (the median curvature), a few on one of radius 0.2
    big = trimesh.creation.icosphere(subdivisions=4)
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    v = np.concatenate([big.vertices, small.vertices + [3.0, 0, 0]])
    f = np.concatenate([big.faces, small.faces + len(big.vertices)])
    scale = curvature_scale(v, f)
    # (k_median / k)^(1/2): 1 on the big sphere, 1 / sqrt(5) on the one 5 times as curved
    np.testing.assert_allclose(scale[:len(big.vertices)], 1.0, rtol=0.02)
    np.testing.assert_allclose(scale[len(big.vertices):], 1 / np.sqrt(5), rtol=0.05)
