"""Baseline deformers against analytic answers and finite differences."""
import pytest
import torch

from imavatar.baselines.backward import BackwardMorphDeformer, DisplacementDeformer
from imavatar.baselines.forward import RigidHeadDeformer, SkinningOnlyDeformer
from imavatar.fields.presets import DeformationConfig
from imavatar.morphable.subject import resolve_subject
from imavatar.morphable.head import MorphableHead


@pytest.fixture(scope="module")
def head():
    return MorphableHead(resolve_subject("builtin:0")).double()


def condition(head, seed=0, B=2):
    from imavatar.deform.condition import Condition
    g = torch.Generator().manual_seed(seed)
    expr = 0.5 * torch.randn(B, 50, generator=g, dtype=torch.float64)
    pose = 0.15 * torch.randn(B, 15, generator=g, dtype=torch.float64)
    return Condition.from_head(head, expr, pose)


def randomise(module, scale=0.05, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            if p.requires_grad:
                p.copy_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return module


def points(n=64, seed=2):
    g = torch.Generator().manual_seed(seed)
    return 0.3 * torch.randn(n, 3, generator=g, dtype=torch.float64), torch.arange(n) % 2


def test_rigid_head_deformer_inverts_exactly_and_has_the_rotation_as_jacobian(head):
    cond, (x_c, frame) = condition(head), points()
    dfm = RigidHeadDeformer()
    x_d, J = dfm.jacobian(x_c, frame, cond)
    cands, ok = dfm.search_points(x_d, frame, cond)
    assert ok.all() and torch.allclose(cands[:, 0], x_c, atol=1e-10)
    assert torch.allclose(J, cond.transforms[frame, 1, :3, :3], atol=1e-10)


def test_skinning_only_deformer_keeps_blendshapes_at_zero(head):
    dfm = SkinningOnlyDeformer(cfg=DeformationConfig(n_layers=2, hidden=16)).double()
    fields = dfm.point_fields(points()[0])
    assert not any(p.requires_grad for p in dfm.field.blendshapes.parameters())
    assert fields["E"].abs().max() == 0 and fields["P"].abs().max() == 0
    assert dfm.field.skinning.weight.requires_grad


@pytest.mark.parametrize("kind", [BackwardMorphDeformer, DisplacementDeformer])
def test_backward_deformer_forward_map_inverts_the_backward_map(head, kind):
    dfm = randomise(kind(DeformationConfig(n_layers=2, hidden=16)).double())
    cond, (x_c, frame) = condition(head), points()
    with torch.no_grad():
        x_d = dfm.forward_points(x_c, frame, cond)
        back = dfm.backward_points(x_d, frame, cond)
        cands, ok = dfm.search_points(x_d, frame, cond)
    assert torch.allclose(back, x_c, atol=1e-6)
    assert ok.all() and torch.allclose(cands[:, 0], back)


@pytest.mark.parametrize("kind", [BackwardMorphDeformer, DisplacementDeformer])
def test_backward_deformer_gradients_match_finite_differences(head, kind):
    dfm = randomise(kind(DeformationConfig(n_layers=2, hidden=16)).double())
    cond, (x_c, frame) = condition(head), points(8)
    # d x_d / d x_c is the inverse of the backward map's Jacobian
    _, J = dfm.jacobian(x_c, frame, cond)
    eps = 1e-6
    with torch.no_grad():
        cols = [(dfm.forward_points(x_c + eps * e, frame, cond) - dfm.forward_points(x_c - eps * e, frame, cond))
                / (2 * eps) for e in torch.eye(3, dtype=torch.float64)]
    assert torch.allclose(J, torch.stack(cols, -1), atol=1e-5)
    # ... and the parameters get the derivative of the root
    p = dfm.field.out.bias
    (dfm.forward_points(x_c, frame, cond) ** 2).sum().backward()
    analytic = p.grad.clone()
    k = int(analytic.abs().argmax())
    with torch.no_grad():
        p[k] += eps
        up = (dfm.forward_points(x_c, frame, cond) ** 2).sum()
        p[k] -= 2 * eps
        down = (dfm.forward_points(x_c, frame, cond) ** 2).sum()
        p[k] += eps
    assert float(analytic[k]) == pytest.approx(float((up - down) / (2 * eps)), rel=1e-4, abs=1e-8)
