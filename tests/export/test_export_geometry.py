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
