"""Albedo on a finer mesh (data/albedo.py) and the midpoint levels it rests on (morphable/subdivide.py)."""
from __future__ import annotations

import numpy as np
import pytest

from imavatar.data.albedo import FILE, DenseAlbedo, read_albedo, write_albedo
from imavatar.errors import ImavatarError
from imavatar.morphable.builtin import build_builtin_head
from imavatar.morphable.subdivide import midpoint_levels, midpoint_vertices, subdivide


@pytest.fixture(scope="module")
def head():
    return build_builtin_head(0)


def test_one_midpoint_level_numbers_the_mesh_as_subdivide_does(head):
    dense = subdivide(head)
    edges, faces = midpoint_levels(head.faces, head.num_vertices, 1)
    np.testing.assert_array_equal(faces, dense.faces)
    np.testing.assert_allclose(midpoint_vertices(head.v_template, edges), dense.v_template, atol=1e-12)
    # two levels at once = one level of the subdivided head
    edges2, faces2 = midpoint_levels(head.faces, head.num_vertices, 2)
    e_again, f_again = midpoint_levels(dense.faces, dense.num_vertices, 1)
    np.testing.assert_array_equal(faces2, f_again)
    np.testing.assert_array_equal(edges2[1], e_again[0])


def test_midpoints_lie_on_the_surface_and_split_each_face_in_its_plane(head):
    edges, faces = midpoint_levels(head.faces, head.num_vertices, 1)
    rest = head.v_template.astype(np.float64)
    dense = midpoint_vertices(rest, edges)
    tri = rest[head.faces]  # [F, 3, 3]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    sub = dense[faces].reshape(len(head.faces), 4, 3, 3)
    sub_area = 0.5 * np.linalg.norm(np.cross(sub[:, :, 1] - sub[:, :, 0], sub[:, :, 2] - sub[:, :, 0]), axis=2)
    np.testing.assert_allclose(sub_area.sum(1), area, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(sub_area, np.repeat(area[:, None] / 4, 4, 1), rtol=1e-9, atol=1e-15)


def test_dense_albedo_keeps_the_other_parts_after_the_subdivided_head():
    # two triangles of a "head" (vertices 0-3) and one of a second part (vertices 4-6)
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0]], np.float64)
    head_faces = np.array([[0, 1, 2], [1, 3, 2]])
    rest_faces = np.array([[4, 5, 6]])
    n_dense = 4 + 5  # 5 unique edges
    colors = np.linspace(0, 1, n_dense * 3).reshape(n_dense, 3).astype(np.float32)
    a = DenseAlbedo(head_faces, 4, 1, colors, np.full((3, 3), 0.5, np.float32), rest_faces)
    v = a.vertices(verts)
    assert v.shape == (n_dense + 3, 3) and a.faces.shape == (8 + 1, 3)
    np.testing.assert_array_equal(v[n_dense:], verts[4:])
    np.testing.assert_array_equal(v[a.faces[-1]], verts[rest_faces[0]])  # the other part's face is unchanged
    assert a.render_colors.shape == (n_dense + 3, 3)
    with pytest.raises(ImavatarError, match="colours for a head of 9 vertices"):
        DenseAlbedo(head_faces, 4, 1, colors[:-1], np.zeros((3, 3)), rest_faces)


def test_albedo_file_round_trip_and_one_line_errors(tmp_path, head):
    edges, _ = midpoint_levels(head.faces, head.num_vertices, 1)
    n = head.num_vertices + len(edges[0])
    colors = np.random.default_rng(0).random((n, 3)).astype(np.float32)
    write_albedo(tmp_path, colors, 1, head.num_vertices)
    a = read_albedo(tmp_path, head.faces, head.num_vertices)
    assert a.extra == 1 and a.n_dense == n
    np.testing.assert_allclose(a.colors, colors, atol=0.5 / 255 + 1e-6)  # stored as 8 bits
    assert read_albedo(tmp_path / "elsewhere", head.faces, head.num_vertices) is None
    with pytest.raises(ImavatarError, match="for a head of 6847 vertices; this head has 12") as err:
        read_albedo(tmp_path, head.faces[:4], 12)
    assert "\n" not in str(err.value)
    (tmp_path / FILE).write_bytes(b"not a zip")
    with pytest.raises(ImavatarError, match="not a readable albedo file"):
        read_albedo(tmp_path, head.faces, head.num_vertices)
