"""The CPU reference rasteriser against analytic answers."""
import numpy as np
import pytest
import trimesh

from viewer.camera import OrbitCamera, ViewCamera
from imavatar.mesh_utils import vertex_normals
from viewer.geometry import corner_pairs
from viewer.reference_raster import rasterize, render_reference


def test_vertex_normals_of_a_sphere_are_radial_and_corner_pairs_sum_to_them():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    n = vertex_normals(v, f)
    np.testing.assert_allclose(n, v / np.linalg.norm(v, axis=1, keepdims=True), atol=0.02)  # area weighting on a coarse sphere
    ranges, pairs = corner_pairs(f, len(v))
    assert ranges[:, 1].sum() == 3 * len(f) and (ranges[:, 1] >= 5).all()
    acc = np.zeros_like(v)
    for i, (start, count) in enumerate(ranges):
        a, b = pairs[start:start + count].T
        acc[i] = np.cross(v[a] - v[i], v[b] - v[i]).sum(0)
    np.testing.assert_allclose(acc / np.linalg.norm(acc, axis=1, keepdims=True), n, atol=1e-6)


def test_sphere_depth_and_silhouette_are_analytic():
    r, S = 0.5, 96
    s = trimesh.creation.icosphere(subdivisions=5, radius=r)
    cam = OrbitCamera(focal=2.0).view((S, S))
    out = render_reference(np.asarray(s.vertices), np.asarray(s.faces), np.full((len(s.vertices), 3), 0.5), cam)
    # silhouette radius: the tangent cone from distance 4, tan(a) = r / sqrt(16 - r^2)
    radius_px = 2.0 * S * r / np.sqrt(16 - r * r)
    assert out["mask"].sum() == pytest.approx(np.pi * radius_px ** 2, rel=0.03)
    # depth at the centre pixel ray (pixel centres at +0.5: the centre of a 96 image is a corner)
    c = S // 2
    assert out["depth"][c, c] == pytest.approx(4 - r, abs=2e-3)
    # the visible normals face the camera (+z in the camera frame)
    assert (out["normal"][out["mask"]][:, 2] > 0).all()


def test_pixel_centres_decide_coverage():
    # a right triangle covering exactly the pixel centres with u + v <= 4 (v down) in a 6x6 image
    cam = ViewCamera(world_mat=np.c_[np.eye(3), [0, 0, -1.0]], intrinsics=np.array([-1.0, 1.0, 0.0, 0.0]), size=(6, 6))
    # with K = [[-6, 0, 0], [0, 6, 0]], pixel (u, v) at depth 1 is x = -u/6 ... so place vertices via inverse projection
    uv = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    verts = np.c_[uv[:, 0] / 6.0, -uv[:, 1] / 6.0, np.zeros(3)]
    frag = rasterize(verts, np.array([[0, 1, 2]]), cam)
    vv, uu = np.mgrid[0:6, 0:6]
    expect = (uu + 0.5) + (vv + 0.5) <= 5
    np.testing.assert_array_equal(frag.face >= 0, expect)
    np.testing.assert_allclose(frag.depth[expect], 1.0)
    np.testing.assert_allclose(frag.bary[expect].sum(-1), 1.0)
