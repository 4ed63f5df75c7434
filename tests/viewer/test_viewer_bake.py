"""The mesh view's texture bake (viewer/bake.py) against a slow per-texel reference on a sphere avatar,
whose surface point under a texel is known exactly: the radial projection of the texel's mesh point."""
import numpy as np
import pytest
import torch
import trimesh

from imavatar.errors import ImavatarError
from viewer.bake import (SurfaceTexture, TexelSurface, bake_surface_texture, lattice_bary, lattice_weights,
                         newton_step, surface_samples)

RADIUS = 0.5  # the sphere avatar's (conftest.py)
SIZES = {"lattice": 48, "direct": 24}  # texels per side: more texels than lattice points (1200) or fewer


@pytest.fixture(scope="module")
def coarse_sphere(sphere_avatar):
    assert sphere_avatar.geometry.radius.item() == RADIUS
    ico = trimesh.creation.icosphere(subdivisions=1, radius=RADIUS)  # chords up to ~0.03 inside the sphere
    return np.asarray(ico.vertices), np.asarray(ico.faces)


@pytest.fixture(scope="module", params=list(SIZES))
def baked(request, sphere_avatar, coarse_sphere):
    return request.param, bake_surface_texture(sphere_avatar, *coarse_sphere, SIZES[request.param], progress=False)


def test_lattice_weights_rebuild_the_barycentrics():
    bary = np.random.default_rng(0).dirichlet([1, 1, 1], 500)
    bary = np.concatenate([bary, np.eye(3), [[0.5, 0.5, 0.0], [0.0, 0.25, 0.75]]])  # corners and edges too
    for k in (1, 3, 4):
        idx, w = lattice_weights(bary, k)
        assert (w >= -1e-12).all() and np.allclose(w.sum(1), 1)
        np.testing.assert_allclose(np.einsum("nk,nkd->nd", w, lattice_bary(k)[idx]), bary, atol=1e-12)


def test_newton_steps_land_on_the_surface_and_are_capped():
    x = torch.tensor([[0.9, 0.0, 0.0], [0.1, 0.2, 0.3]])
    r = x.norm(dim=-1, keepdim=True)
    for scale in (1.0, 3.0):  # Newton's step does not care how the sdf is scaled
        sdf, grad = scale * (r[:, 0] - RADIUS), scale * x / r
        np.testing.assert_allclose(newton_step(x, sdf, grad).norm(dim=-1), RADIUS, atol=1e-6)
    sdf, grad = 0.1 * (r[:, 0] - RADIUS), 0.1 * x / r  # a flat field: the step is capped at 2 |sdf|
    moved = (newton_step(x, sdf, grad) - x).norm(dim=-1)
    np.testing.assert_allclose(moved, 2 * sdf.abs(), rtol=1e-5)


def _reference(avatar, texture: SurfaceTexture, vertices: np.ndarray):
    """Per texel, slowly: the texel centre's triangle in the charts (first found), its mesh point and the
    sphere's nearest point to it; then the texture field's colour and the sphere's normal at those points.
    -> colour [S, S, 3], normal [S, S, 3], covered [S, S]"""
    S = texture.size
    corners = vertices[texture.vertex]
    a, b, c = (texture.uv[texture.faces[:, k]] for k in range(3))  # [F, 2] each
    det = (b - a)[:, 0] * (c - a)[:, 1] - (c - a)[:, 0] * (b - a)[:, 1]
    points, covered = np.zeros((S, S, 3)), np.zeros((S, S), bool)
    for row in range(S):
        for col in range(S):
            d = np.array([(col + 0.5) / S, (row + 0.5) / S]) - a  # the texel centre, from each triangle's corner a
            with np.errstate(divide="ignore", invalid="ignore"):
                l1 = (d[:, 0] * (c - a)[:, 1] - (c - a)[:, 0] * d[:, 1]) / det
                l2 = ((b - a)[:, 0] * d[:, 1] - d[:, 0] * (b - a)[:, 1]) / det
            inside = np.nonzero((np.abs(det) > 1e-14) & (np.minimum(np.minimum(1 - l1 - l2, l1), l2) >= -1e-9))[0]
            if len(inside) == 0:
                continue
            f = inside[0]
            tri = corners[texture.faces[f]]
            point = (1 - l1[f] - l2[f]) * tri[0] + l1[f] * tri[1] + l2[f] * tri[2]
            points[row, col], covered[row, col] = RADIUS * point / np.linalg.norm(point), True
    x = torch.tensor(points[covered], dtype=torch.float32)
    n = x / RADIUS
    _, feature = avatar.geometry_points(x)
    with torch.no_grad():
        colour = avatar.color_points(x, n, feature, torch.zeros(len(x), dtype=torch.long),
                                     avatar.canonical_condition(), lit=False)
    out_colour, out_normal = np.zeros((S, S, 3)), np.zeros((S, S, 3))
    out_colour[covered], out_normal[covered] = colour.numpy(), n.numpy()
    return out_colour, out_normal, covered


def test_bake_equals_the_per_texel_reference(sphere_avatar, coarse_sphere, baked):
    """Both ways to the surface: the texels' points interpolated on projected lattices, or projected one by one."""
    path, baked = baked
    vertices, faces = coarse_sphere
    assert baked.validate(len(vertices), "test") is baked and len(baked.faces) == len(faces)
    colour, normal, covered = _reference(sphere_avatar, baked, vertices)
    assert 0.3 < covered.mean() < 0.95
    lattice_points = TexelSurface(sphere_avatar, vertices[baked.vertex], baked.faces).lattice_points()
    assert (covered.sum() > lattice_points) == (path == "lattice")
    got_colour = baked.albedo[covered] / 255.0
    got_normal = baked.normal[covered] / 255.0 * 2 - 1
    # the bake interpolates a 4-lattice of projections: its points are within the sub-triangles'
    # sagitta (~1e-3 here) of the exact ones; 8-bit storage adds half a level. (Reading the mesh's
    # own points instead, unprojected, is off by up to 40 levels, 6 on average.)
    assert np.abs(got_colour - colour[covered]).max() < 6 / 255
    assert np.abs(got_colour - colour[covered]).mean() < 1.5 / 255
    angle = np.degrees(np.arccos(np.clip((got_normal * normal[covered]).sum(1) / np.linalg.norm(got_normal, axis=1),
                                         -1, 1)))
    assert angle.max() < 0.8
    # without the projection the mesh's chords would be read: far off the reference
    chord = surface_samples(sphere_avatar, torch.tensor(vertices[faces].mean(1), dtype=torch.float32), steps=0,
                            progress=False)
    assert np.abs(np.linalg.norm(chord["x"], axis=1) - RADIUS).max() > 0.02
    # texels outside every chart are filled from their neighbours, never left black
    assert (baked.albedo[~covered].max(-1) > 0).mean() > 0.9


def test_bad_textures_are_named(baked):
    _, baked = baked
    with pytest.raises(ImavatarError, match="at least 8 texels"):
        bake_surface_texture(None, np.zeros((3, 3)), np.array([[0, 1, 2]]), 4)
    broken = SurfaceTexture(baked.vertex, baked.faces, baked.uv, baked.albedo[:, :5], baked.normal)
    with pytest.raises(ImavatarError, match="texture field 'albedo'"):
        broken.validate(int(baked.vertex.max()) + 1, "mesh.npz")
    with pytest.raises(ImavatarError, match="outside"):
        baked.validate(int(baked.vertex.max()), "mesh.npz")
