import math

import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.extract.marching import extract_mesh, mesh_from_grid, sample_grid


def sphere_sdf(centre=(0.0, 0.0, 0.0), r=0.6):
    c = torch.tensor(centre)

    def sdf(p):  # [N, 3] -> [N]
        assert p.dtype == torch.float32 and p.ndim == 2 and p.shape[1] == 3
        assert not torch.is_grad_enabled()
        return (p - c).norm(dim=-1) - r

    return sdf


@pytest.mark.parametrize("res", [48, (40, 52, 61)])
def test_sphere_reference(res):
    r = 0.6
    lo, hi = np.array([-1.0, -0.9, -0.8]), np.array([1.0, 0.8, 0.9])
    mesh = extract_mesh(sphere_sdf(r=r), lo, hi, res)
    voxel = ((hi - lo) / (np.broadcast_to(res, 3) - 1)).max()
    radii = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(radii - r).max() < 0.5 * voxel
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(4 / 3 * math.pi * r ** 3, rel=0.01)
    # outward: every face normal points away from the centre (towards positive sdf)
    assert (np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center) > 0).all()


def test_open_surface_faces_point_to_positive_sdf():
    n = torch.tensor([0.3, -0.2, 1.0])
    n = n / n.norm()
    mesh = extract_mesh(lambda p: p @ n - 0.1, [-1] * 3, [1] * 3, 24)
    assert not mesh.is_watertight
    assert np.allclose(mesh.face_normals, n.numpy(), atol=1e-4)
    assert np.allclose(mesh.vertices @ n.numpy(), 0.1, atol=1e-5)


def test_keeps_the_largest_component():
    big, small = sphere_sdf((-0.4, 0, 0), 0.35), sphere_sdf((0.55, 0, 0), 0.15)

    def two(p):
        return torch.minimum(big(p), small(p))

    mesh = extract_mesh(two, [-1] * 3, [1] * 3, 64)
    assert mesh.is_watertight and mesh.vertices[:, 0].max() < 0
    assert mesh.volume == pytest.approx(4 / 3 * math.pi * 0.35 ** 3, rel=0.02)
    both = extract_mesh(two, [-1] * 3, [1] * 3, 64, keep_largest=False)
    assert len(both.split(only_watertight=False)) == 2


def test_chunking_does_not_change_the_grid():
    sdf = sphere_sdf((0.1, -0.05, 0.0), 0.5)
    full, spacing = sample_grid(sdf, [-1] * 3, [1] * 3, 20, chunk=10 ** 9)
    small, _ = sample_grid(sdf, [-1] * 3, [1] * 3, 20, chunk=333)
    assert np.array_equal(full, small)
    # slow reference: the grid point by point
    axis = np.linspace(-1, 1, 20)
    i, j, k = 3, 11, 17
    p = torch.tensor([[axis[i], axis[j], axis[k]]], dtype=torch.float32)
    with torch.no_grad():
        assert full[i, j, k] == pytest.approx(float(sdf(p)[0]), abs=1e-6)
    assert np.allclose(spacing, 2 / 19)


def test_module_sdf_with_parameters_builds_no_graph():
    net = torch.nn.Linear(3, 1)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[0.0, 0.0, 1.0]]))
        net.bias.fill_(-0.2)
    mesh = extract_mesh(lambda p: net(p)[:, 0], [-1] * 3, [1] * 3, 16)
    assert np.allclose(mesh.vertices[:, 2], 0.2, atol=1e-5)
    assert net.weight.grad is None


@pytest.mark.parametrize("sdf, match", [
    (lambda p: p.norm(dim=-1) + 1.0, "no surface in the box"),
    (lambda p: -p.norm(dim=-1) - 1.0, "no surface in the box"),
    (lambda p: p.norm(dim=-1)[:-1], r"shape \["),
    (lambda p: p, r"shape \["),
    (lambda p: p.norm(dim=-1).numpy(), "ndarray"),
    (lambda p: torch.full((len(p),), float("nan")), "NaN or infinite"),
])
def test_bad_fields(sdf, match):
    with pytest.raises(ImavatarError, match=match):
        extract_mesh(sdf, [-1] * 3, [1] * 3, 8)


@pytest.mark.parametrize("lo, hi, res, match", [
    ([-1, -1], [1, 1, 1], 8, "3 finite numbers"),
    ([1, -1, -1], [1, 1, 1], 8, "must exceed"),
    ([-1] * 3, [1] * 3, 1, "integer >= 2"),
    ([-1] * 3, [1] * 3, 8.5, "integer >= 2"),
    ([-1] * 3, [1] * 3, "high", "integer >= 2"),
    ([-1] * 3, [1] * 3, (8, 8), "integer >= 2"),
])
def test_bad_boxes(lo, hi, res, match):
    with pytest.raises(ImavatarError, match=match):
        extract_mesh(sphere_sdf(), lo, hi, res)


def test_box_cuts_the_surface():
    # a sphere reaching past the box still meshes, open where the box cuts it
    vol, spacing = sample_grid(sphere_sdf(r=1.2), [-1] * 3, [1] * 3, 24)
    mesh = mesh_from_grid(vol, np.full(3, -1.0), spacing)
    assert len(mesh.faces) > 0 and not mesh.is_watertight
