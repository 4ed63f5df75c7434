"""The template prior of the deformation field: the template's E, P, W as a continuous field."""
from __future__ import annotations

import pytest
import torch

from imavatar.fields.deformation import DeformationField
from imavatar.fields.presets import DeformationConfig
from imavatar.fields.template_prior import TemplatePrior, trilinear_corners
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject


@pytest.fixture(scope="module")
def head():
    return MorphableHead(resolve_subject("builtin:0"))


@pytest.fixture(scope="module")
def field(head):
    f = DeformationField(DeformationConfig(n_layers=2, hidden=32))
    f.attach_prior(TemplatePrior.from_head(head, resolution=64))
    return f


def test_trilinear_weights_are_a_partition_of_unity_and_exact_at_nodes():
    lo, hi, R = torch.zeros(3), torch.ones(3), 5
    x = torch.rand(200, 3)
    flat, w = trilinear_corners(x, lo, hi, R)
    assert torch.allclose(w.sum(-1), torch.ones(200), atol=1e-6) and (w >= 0).all()
    assert flat.min() >= 0 and flat.max() < R ** 3
    node = torch.tensor([[0.25, 0.5, 0.75]])  # a grid node: all weight on it
    flat, w = trilinear_corners(node, lo, hi, R)
    assert float(w.max()) == pytest.approx(1.0) and int(flat[0, w[0].argmax()]) == (1 * R + 2) * R + 3


def test_untrained_field_with_prior_deforms_as_the_template_at_its_vertices(head, field):
    verts = head.canonical_mesh().detach()
    with torch.no_grad():
        out = field(verts)
    # a vertex blends the vertices nearest its 8 grid nodes: neighbours, whose values are close
    # (relative squared error at 64^3: E 0.022, P 0.060, W 0.025; 0.09, 0.22, 0.08 at 32^3)
    for pred, gt in ((out.E, head.expr_dirs), (out.P, head.pose_dirs), (out.W, head.weights)):
        rel = float((pred - gt).pow(2).mean() / gt.pow(2).mean())
        assert rel < 0.1
    assert torch.allclose(out.W.sum(-1), torch.ones(len(verts)), atol=1e-5)


def test_blended_path_equals_contracting_the_full_bases(field):
    x = torch.rand(300, 3) * 0.8 - 0.4
    coeffs, frame = torch.randn(3, 86), torch.randint(0, 3, (300,))
    with torch.no_grad():
        out = field(x)
        offset, W = field.blended(x, coeffs, frame)
        assert torch.allclose(offset, torch.einsum("nkd,nk->nd", out.bases, coeffs[frame]), atol=1e-6)
        assert torch.allclose(W, out.W, atol=1e-6)
        assert torch.allclose(field.skinning_weights(x), out.W, atol=1e-6)


def test_prior_offset_is_continuous_and_its_gradient_matches_finite_differences(field):
    torch.manual_seed(0)
    x = (torch.rand(16, 3) * 0.6 - 0.3).double().requires_grad_(True)
    coeffs, frame = torch.randn(1, 86).double(), torch.zeros(16, dtype=torch.long)
    prior = field.prior
    offset, _ = prior.blended(x, coeffs, frame)
    grad = torch.autograd.grad(offset[:, 0].sum(), x)[0]
    h = 1e-6
    for d in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[d] = h
        with torch.no_grad():
            fd = (prior.blended(x + e, coeffs, frame)[0][:, 0] - prior.blended(x - e, coeffs, frame)[0][:, 0]) / (2 * h)
        assert torch.allclose(grad[:, d], fd, rtol=1e-4, atol=1e-7)


def test_prior_adds_no_state_so_checkpoints_keep_their_keys(head, field):
    plain = DeformationField(DeformationConfig(n_layers=2, hidden=32))
    assert list(field.state_dict()) == list(plain.state_dict())
