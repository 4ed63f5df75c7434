from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from imavatar.errors import ImavatarError
from imavatar.fields import (BlobSDF, DeformationField, FieldsConfig, GeometryConfig, GeometryField,
                             PositionalEncoding, SphereSDF, TextureField, preset)
from imavatar.fields.mlp import Softplus
from imavatar.fields.presets import DeformationConfig, TextureConfig


def test_positional_encoding_values():
    pe = PositionalEncoding(3, 2)
    x = torch.tensor([[0.5, -1.0, 2.0]])
    y = pe(x)
    assert y.shape == (1, pe.out_dim) == (1, 15)
    expected = torch.cat([x, torch.sin(x), torch.cos(x), torch.sin(2 * x), torch.cos(2 * x)], -1)
    torch.testing.assert_close(y, expected)


def test_softplus_matches_torch_and_keeps_gradient():
    x = torch.linspace(-1, 1, 2001, dtype=torch.float64, requires_grad=True)
    ours = Softplus(100)(x)
    ref = F.softplus(x, beta=100)
    assert (ours - ref).abs().max() < 1e-10
    g_ours, = torch.autograd.grad(ours.sum(), x)
    g_ref, = torch.autograd.grad(ref.sum(), x)
    assert (g_ours - g_ref).abs().max() < 1e-8


@pytest.mark.parametrize("name", ["cpu", "paper", "hashgrid"])
def test_geometry_starts_as_a_sphere(name):
    torch.manual_seed(0)
    # the hash grid leaves the MLP's initial sphere untouched (its input columns start at zero)
    cfg = replace(preset("cpu").geometry, encoding="hashgrid") if name == "hashgrid" else preset(name).geometry
    g = GeometryField(cfg)
    dirs = torch.nn.functional.normalize(torch.randn(64, 3), dim=-1)
    r = torch.linspace(0, 1.2, 49)
    with torch.no_grad():
        sdf = g.sdf((dirs[:, None] * r[None, :, None]).reshape(-1, 3)).reshape(64, 49)
    assert (sdf[:, 0] < 0).all() and (sdf[:, -1] > 0).all()
    crossing = r[(sdf > 0).float().argmax(1)]  # first radius outside along each direction
    # a lumpy sphere of radius ~0.6 (narrower networks approximate |x| less evenly)
    assert 0.5 < crossing.mean() < 0.75 and crossing.min() > 0.4 and crossing.max() < 0.9, crossing
    x = (0.6 * dirs).requires_grad_(True)
    grad, = torch.autograd.grad(g.sdf(x).sum(), x)
    assert grad.norm(dim=-1).min() > 0.5 and grad.norm(dim=-1).max() < 1.5


def test_geometry_latent_input_and_outputs():
    torch.manual_seed(0)
    g = GeometryField(GeometryConfig(n_layers=2, hidden=32, feature_dim=5, latent_dim=4))
    x = torch.randn(7, 3)
    sdf, feat = g(x, torch.randn(7, 4))
    assert sdf.shape == (7,) and feat.shape == (7, 5)
    # the initial field ignores the latent code (its input columns start at zero) ...
    torch.testing.assert_close(g.sdf(x, torch.randn(7, 4)), g.sdf(x, torch.zeros(7, 4)))
    # ... but the code is a real input
    lat = torch.zeros(7, 4, requires_grad=True)
    with torch.no_grad():
        for p in g.parameters():
            p.add_(0.1 * torch.randn_like(p))
    assert torch.autograd.grad(g.sdf(x, lat).sum(), lat)[0].abs().sum() > 0
    with pytest.raises(ImavatarError, match="latent"):
        g(x, torch.zeros(7, 3))
    with pytest.raises(ImavatarError, match="points"):
        g(torch.zeros(7, 2))


def test_deformation_field_starts_at_zero_bases_and_uniform_weights():
    f = DeformationField(DeformationConfig(n_layers=2, hidden=16))
    out = f(torch.randn(9, 3))
    assert out.E.shape == (9, 50, 3) and out.P.shape == (9, 36, 3) and out.W.shape == (9, 5)
    assert out.E.abs().max() == 0 and out.P.abs().max() == 0
    torch.testing.assert_close(out.W, torch.full((9, 5), 0.2))


def test_folded_blend_equals_explicit_contraction():
    torch.manual_seed(0)
    f = DeformationField(DeformationConfig(n_layers=2, hidden=16)).double()
    with torch.no_grad():
        for p in f.parameters():
            p.normal_(0, 0.5)
    x = torch.randn(20, 3, dtype=torch.float64)
    out = f(x)
    for B in (1, 3):
        coeffs = torch.randn(B, 86, dtype=torch.float64)
        frame = torch.randint(0, B, (20,))
        offset, W = f.blended(x, coeffs, frame)
        explicit = torch.einsum("nk,nkd->nd", coeffs[frame], out.bases)
        torch.testing.assert_close(offset, explicit)
        torch.testing.assert_close(W, out.W)
    torch.testing.assert_close(out.W.sum(-1), torch.ones(20, dtype=torch.float64))


def test_texture_field_inputs_and_range():
    t = TextureField(TextureConfig(n_layers=2, hidden=16), feature_dim=6)
    n = 5
    rgb = t(torch.randn(n, 3), torch.randn(n, 3), torch.randn(n, 50), torch.randn(n, 3), torch.randn(n, 6))
    assert rgb.shape == (n, 3) and (rgb > 0).all() and (rgb < 1).all()
    good = [torch.randn(n, 3), torch.randn(n, 3), torch.randn(n, 50), torch.randn(n, 3), torch.randn(n, 6)]
    for i, name in enumerate(["points", "normal", "expression", "jaw_pose", "feature"]):
        bad = list(good)
        bad[i] = torch.randn(n, bad[i].shape[1] + 1)
        with pytest.raises(ImavatarError, match=name):
            t(*bad)


def _n_linear(module):
    return sum(1 for m in module.modules() if isinstance(m, torch.nn.Linear))


def test_presets_sizes_and_round_trip():
    paper = preset("paper")
    g = GeometryField(paper.geometry)
    assert _n_linear(g) == 9 and g.layers[1].out_features == 512  # 8 hidden layers + output
    d = DeformationField(paper.deformation)
    assert _n_linear(d.trunk) == 4 and d.trunk[0].out_features == 128
    t = TextureField(paper.texture, paper.geometry.feature_dim)
    assert _n_linear(t.mlp) == 5 and t.mlp[0].out_features == 512
    cpu = preset("cpu", latent_dim=8)
    assert cpu.geometry.latent_dim == 8 and cpu.geometry.hidden < paper.geometry.hidden
    assert FieldsConfig.from_dict(cpu.to_dict()) == cpu
    with pytest.raises(ImavatarError, match="unknown preset"):
        preset("huge")
    with pytest.raises(ImavatarError, match="unknown GeometryConfig option"):
        FieldsConfig.from_dict({"geometry": {"width": 3}})


def test_analytic_sdfs():
    s = SphereSDF(0.5, (0.1, 0.0, 0.0), feature_dim=2)
    x = torch.tensor([[0.1, 0.0, 0.0], [1.1, 0.0, 0.0]])
    sdf, feat = s(x)
    torch.testing.assert_close(sdf, torch.tensor([-0.5, 0.5]))
    assert feat.shape == (2, 2)
    blob = BlobSDF([[0, 0, 0], [1, 0, 0]], [0.3, 0.3], k=1e-4)
    far = torch.tensor([[-1.0, 0.0, 0.0], [0.5, 2.0, 0.0]])
    exact = torch.minimum(far.norm(dim=-1), (far - torch.tensor([1.0, 0, 0])).norm(dim=-1)) - 0.3
    torch.testing.assert_close(blob(far)[0], exact, atol=1e-4, rtol=0)
    assert blob(torch.tensor([[0.5, 0.0, 0.0]]))[0] > 0  # small blend: the spheres stay apart
    # the smooth union lies below the hard union, by at most k/4
    smooth = BlobSDF([[0, 0, 0], [0.5, 0, 0]], [0.3, 0.3], k=0.2)
    pts = torch.randn(100, 3)
    hard = torch.minimum(pts.norm(dim=-1), (pts - torch.tensor([0.5, 0, 0])).norm(dim=-1)) - 0.3
    gap = hard - smooth(pts)[0]
    assert (gap >= -1e-6).all() and (gap <= 0.05 + 1e-6).all()
