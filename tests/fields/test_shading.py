"""Spherical-harmonics shading: the basis, its start, and that it can light a Lambertian surface."""
from __future__ import annotations

import math

import torch

from imavatar.fields.presets import FieldsConfig, TextureConfig
from imavatar.fields.shading import SHShading, sh_basis
from imavatar.fields.texture import TextureField


def fibonacci_sphere(n: int) -> torch.Tensor:
    """n nearly uniform unit vectors [n, 3] (equal-area quadrature on the sphere)."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5 ** 0.5) * i
    r = (1 - z * z).sqrt()
    return torch.stack([r * phi.cos(), r * phi.sin(), z], -1)


def test_the_basis_is_orthonormal_on_the_sphere():
    n = fibonacci_sphere(40_000)
    Y = sh_basis(n)
    gram = 4 * math.pi * Y.T @ Y / len(n)  # the integral of Y_i Y_j over the sphere
    assert torch.allclose(gram, torch.eye(9, dtype=gram.dtype), atol=2e-3)


def test_shading_starts_at_one_so_the_texture_starts_as_its_albedo():
    n = torch.nn.functional.normalize(torch.randn(100, 3), dim=-1)
    assert torch.allclose(SHShading()(n), torch.ones(100, 3), atol=1e-5)


def test_nine_coefficients_light_a_lambertian_surface_under_several_lights():
    # the synthetic data's lights: clamped cosines of three directions plus ambient
    n = fibonacci_sphere(10_000).float()
    n = n[n[:, 2] > 0]  # the normals a camera sees (z towards it)
    dirs = torch.nn.functional.normalize(torch.tensor([[-0.45, 0.55, 1.0], [0.7, 0.1, 0.6], [0.0, -0.6, 0.8]]), dim=-1)
    target = 0.2 + (torch.tensor([0.75, 0.3, 0.15]) * (n @ dirs.T).clamp_min(0)).sum(-1)
    coeffs = torch.linalg.lstsq(sh_basis(n), target[:, None]).solution
    rms = float((sh_basis(n) @ coeffs - target[:, None]).pow(2).mean().sqrt())
    assert rms < 0.05 * float(target.mean())  # measured: 3.7% of the mean irradiance


def test_a_shaded_texture_reaches_the_normal_and_an_old_config_has_no_shading():
    field = TextureField(TextureConfig(n_layers=1, hidden=16, n_freqs=2, shading="sh"), feature_dim=4)
    n = torch.nn.functional.normalize(torch.randn(8, 3), dim=-1).requires_grad_(True)
    with torch.no_grad():
        field.shading.coeffs[1:] = 0.3  # some directional light
    rgb = field(torch.rand(8, 3), n, torch.zeros(8, 50), torch.zeros(8, 3), torch.rand(8, 4))
    grad, = torch.autograd.grad(rgb.sum(), n)
    assert float(grad.abs().sum()) > 0
    assert FieldsConfig.from_dict({"texture": {"n_layers": 2}}).texture.shading == "none"


def test_the_lights_get_their_own_learning_rate():
    from imavatar.train.template_init import parameter_groups

    field = TextureField(TextureConfig(n_layers=1, hidden=16, n_freqs=2, shading="sh"), feature_dim=4)
    groups = parameter_groups(field, table_lr_factor=10.0, shading_lr_factor=25.0)
    lights = [g for g in groups if any(p is field.shading.coeffs for p in g["params"])]
    assert len(lights) == 1 and lights[0]["lr_factor"] == 25.0 and len(lights[0]["params"]) == 1
    assert all(g["lr_factor"] == 1.0 for g in groups if g is not lights[0])


def test_baked_mesh_colours_are_the_albedo_at_the_exposure_of_the_renders():
    from imavatar.models.implicit import ImplicitAvatar
    from imavatar.morphable.head import MorphableHead
    from imavatar.morphable.subject import resolve_subject

    avatar = ImplicitAvatar.from_preset(MorphableHead(resolve_subject("builtin:0")), "cpu")
    assert avatar.texture.shading is not None  # the cpu preset shades
    verts = avatar.head.canonical_mesh()[::100]  # all round the head
    frame = torch.zeros(verts.shape[0], dtype=torch.long)
    before = avatar.bake(verts)["rgb"]
    lit_before = avatar.surface_attributes(verts, frame, avatar.canonical_condition())["rgb"].detach()
    with torch.no_grad():
        avatar.texture.shading.coeffs[2] = 1.0  # light from the front
    baked = avatar.bake(verts)
    # the viewer and glTF light the mesh themselves: the bake is the albedo, at the renders' exposure
    expo = avatar.texture.shading.exposure(baked["normal"]).detach()
    assert expo.min() > 1.0
    assert torch.allclose(baked["rgb"], (before * expo).clamp(0, 1), atol=1e-6)
    lit_after = avatar.surface_attributes(verts, frame, avatar.canonical_condition())["rgb"].detach()
    assert not torch.allclose(lit_after, lit_before)
    # the images cannot tell a reddish light on a grey albedo from a white light on a reddish one:
    # the bake keeps the light's colour, so a mesh has the colour the renders show
    with torch.no_grad():
        avatar.texture.shading.coeffs[2] = 0.0
        avatar.texture.shading.coeffs[0] *= torch.tensor([1.2, 1.0, 0.8])
    tinted = avatar.bake(verts)["rgb"]
    assert torch.allclose(tinted, (before * torch.tensor([1.2, 1.0, 0.8])).clamp(0, 1), atol=1e-6)
