"""The GT renderer on a real EGL context: an analytic sphere, Lambertian shading, anti-aliasing."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from imavatar.data.camera import default_world_mat, intrinsics_matrix, pixel_grid, pixel_rays, project
from imavatar.data.gt_render import Lights, MeshRasterizer
from imavatar.mesh_utils import vertex_normals
from imavatar.errors import ImavatarError

S = 32
R = 0.5


@pytest.fixture(scope="module")
def rasterizer():
    with MeshRasterizer(S, supersample=3) as r:
        yield r


def _camera(f=2.5):
    intr = torch.tensor([-f, f, 0.5, 0.5])
    return default_world_mat(), intrinsics_matrix(intr, S)


def _sphere_truth(world_mat, K):
    """Analytic hit of the pixel-centre rays with a sphere of radius R at the origin."""
    o, d = pixel_rays(pixel_grid(S, S)[None], world_mat[None], K[None])
    o, d = o[0].double().numpy(), d[0].double().numpy()
    b = (o * d).sum(-1)
    closest = np.linalg.norm(o - b[:, None] * d, axis=-1)  # distance of the ray to the centre
    disc = b ** 2 - ((o * o).sum(-1) - R ** 2)
    t = -b - np.sqrt(np.maximum(disc, 0))
    x = o + t[:, None] * d
    return closest.reshape(S, S), (x / R).reshape(S, S, 3), (4.0 - x[:, 2]).reshape(S, S)


@pytest.mark.gl
def test_sphere_matches_analytic_silhouette_depth_and_normals(rasterizer):
    ico = trimesh.creation.icosphere(subdivisions=4, radius=R)
    world_mat, K = _camera()
    out = rasterizer.render(np.asarray(ico.vertices), np.asarray(ico.faces), np.full((len(ico.vertices), 3), 0.7),
                            world_mat.numpy(), K.numpy())
    closest, normal, depth = _sphere_truth(world_mat, K)
    inside = closest < R
    # the inscribed polygon may only differ in a thin band at the rim
    band = np.abs(closest - R) < 0.01
    assert not (out.mask != inside)[~band].any()
    assert out.mask.sum() > 250
    core = closest < 0.9 * R
    assert np.abs(out.depth[core] - depth[core]).max() < 5e-3
    cos = (out.normal[core] * normal[core]).sum(-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.5
    assert (out.depth[~out.mask] == 0).all() and (out.normal[~out.mask] == 0).all()
    # white background more than a pixel (0.05 units at this depth) away from the rim
    assert (out.rgb[closest > R + 0.05] == 1).all()
    # the centre of the sphere projects onto the image centre (camera convention)
    uv = project(torch.zeros(1, 1, 3), world_mat[None], K[None])[0, 0]
    assert uv.tolist() == [S / 2, S / 2]


@pytest.mark.gl
def test_inward_faces_give_the_same_normals(rasterizer):
    ico = trimesh.creation.icosphere(subdivisions=3, radius=R)
    world_mat, K = _camera()
    args = (np.full((len(ico.vertices), 3), 0.7), world_mat.numpy(), K.numpy())
    a = rasterizer.render(np.asarray(ico.vertices), np.asarray(ico.faces), *args)
    b = rasterizer.render(np.asarray(ico.vertices), np.asarray(ico.faces)[:, ::-1], *args)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_allclose(a.normal, b.normal, atol=1e-5)
    assert a.normal[a.mask][:, 2].min() > 0  # every visible normal faces the camera


@pytest.mark.gl
def test_lambertian_shading_and_antialiasing(rasterizer):
    ico = trimesh.creation.icosphere(subdivisions=4, radius=R)
    world_mat, K = _camera()
    albedo = np.array([0.8, 0.6, 0.4])
    out = rasterizer.render(np.asarray(ico.vertices), np.asarray(ico.faces), np.tile(albedo, (len(ico.vertices), 1)),
                            world_mat.numpy(), K.numpy())
    lights = Lights()
    ldir = lights.directions / np.linalg.norm(lights.directions, axis=1, keepdims=True)
    shade = lights.ambient + (np.maximum(out.normal @ ldir.T, 0) * lights.powers).sum(-1)
    expected = np.clip(albedo * shade[..., None], 0, 1)
    # interior pixels (3x3 neighbourhood inside): the supersampled colour is the shading of the normal
    m = out.mask
    interior = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    interior = np.pad(interior, 1)
    assert np.abs(out.rgb[interior] - expected[interior]).max() < 0.02
    # appearance depends on the normal: shading varies a lot across the sphere
    assert out.rgb[interior][:, 0].max() - out.rgb[interior][:, 0].min() > 0.3
    # anti-aliasing: rim pixels blend the object with the white background
    lum = out.rgb.mean(-1)
    assert ((lum > 0.05) & (lum < 0.95) & ~interior & ~m).any()


@pytest.mark.gl
def test_renderer_is_deterministic_and_checks_arguments(rasterizer):
    ico = trimesh.creation.icosphere(subdivisions=2, radius=R)
    world_mat, K = _camera()
    rng = np.random.default_rng(0)
    cols = rng.random((len(ico.vertices), 3))
    a = rasterizer.render(np.asarray(ico.vertices), np.asarray(ico.faces), cols, world_mat.numpy(), K.numpy())
    b = rasterizer.render(np.asarray(ico.vertices), np.asarray(ico.faces), cols, world_mat.numpy(), K.numpy())
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.depth.tobytes() == b.depth.tobytes()
    with pytest.raises(ImavatarError, match="odd"):
        MeshRasterizer(8, supersample=2)


def test_vertex_normals_of_a_sphere_are_radial():
    ico = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    n = vertex_normals(np.asarray(ico.vertices), np.asarray(ico.faces))
    radial = np.asarray(ico.vertices) / 2.0
    assert np.degrees(np.arccos(np.clip((n * radial).sum(-1), -1, 1))).max() < 1.0  # area weighting on an icosphere: ~0.7 deg


@pytest.mark.gl
@pytest.mark.parametrize("size,s", [((24, 40), 3), ((17, 17), 5), ((9, 12), 1)])
def test_gpu_resolve_equals_the_numpy_reference(size, s):
    """The full-screen resolve pass against reading every sample back (non-square, several s)."""
    ico = trimesh.creation.icosphere(subdivisions=2, radius=R)
    cols = np.random.default_rng(1).random((len(ico.vertices), 3))
    world_mat = default_world_mat()
    K = intrinsics_matrix(torch.tensor([-2.5, 2.5, 0.45, 0.55]), size)
    args = (np.asarray(ico.vertices), np.asarray(ico.faces), cols, world_mat.numpy(), K.numpy())
    with MeshRasterizer(size, supersample=s) as r:
        fast = r.render(*args)
        ref = r.render(*args, resolve_on_gpu=False)
    assert fast.rgb.shape == (*size, 3) and fast.mask.any() and not fast.mask.all()
    np.testing.assert_array_equal(fast.mask, ref.mask)
    np.testing.assert_allclose(fast.rgb, ref.rgb, atol=1e-6)
    np.testing.assert_array_equal(fast.normal, ref.normal)
    np.testing.assert_array_equal(fast.depth, ref.depth)
