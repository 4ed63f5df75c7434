import pytest
import torch

from imavatar.deform import Condition, MorphingDeformer, SearchConfig, select_min_sdf
from imavatar.deform.morphing import morph_pointwise
from imavatar.deform.toy import toy_head_spec
from imavatar.errors import ImavatarError
from imavatar.fields import DeformationConfig
from imavatar.morphable import MorphableHead
from imavatar.morphable.lbs import morph_points


def _setup(B=2, seed=0, search=None):
    torch.manual_seed(seed)
    head = MorphableHead(toy_head_spec()).double()
    expr, pose = head.zeros(B)
    expr.normal_(0, 1.0)
    pose[:, 3:9] = 0.25 * torch.randn(B, 6, dtype=torch.float64)  # neck and jaw
    cond = Condition.from_head(head, expr, pose)
    deformer = MorphingDeformer(search=search, cfg=DeformationConfig(n_layers=2, hidden=32)).double()
    with torch.no_grad():
        deformer.field.skinning.weight.normal_(0, 0.3)
        deformer.field.blendshapes.weight.normal_(0, 0.002)
    return head, cond, deformer


def test_forward_matches_lbs_morph_points():
    head, cond, deformer = _setup(B=3)
    x = 0.4 * torch.randn(3, 40, 3, dtype=torch.float64)
    ours = deformer.forward_map(x, cond)
    out = deformer.field(x.reshape(-1, 3))
    E, P, W = (t.reshape(3, 40, *t.shape[1:]) for t in (out.E, out.P, out.W))
    ref = morph_points(x, E, P, W, cond.expression, cond.pose_feature, cond.transforms)
    torch.testing.assert_close(ours, ref)
    frame = torch.randint(0, 3, (40,))
    torch.testing.assert_close(morph_pointwise(x[0], out.bases[:40], out.W[:40],
                                               torch.cat([cond.expression, cond.pose_feature], -1),
                                               cond.transforms, frame),
                               deformer.forward_points(x[0], frame, cond))
    baked = deformer.bake(x[0])
    torch.testing.assert_close(deformer.forward_baked(baked, frame, cond), deformer.forward_points(x[0], frame, cond))


def test_search_recovers_canonical_points():
    head, cond, deformer = _setup(search=SearchConfig(max_steps=30, cvg_thresh=1e-9))
    x_c = 0.35 * torch.randn(2, 200, 3, dtype=torch.float64)
    x_d = deformer.forward_map(x_c, cond)
    cands, valid = deformer.search(x_d, cond)
    assert cands.shape == (2, 200, 3, 3) and valid.shape == (2, 200, 3)
    err = (cands - x_c[:, :, None]).norm(dim=-1)
    assert valid.any(-1).all()
    assert (err[valid] < 1e-6).all()
    # converged candidates really are roots
    back = deformer.forward_map(cands.reshape(2, -1, 3), cond).reshape(2, 200, 3, 3)
    assert ((back - x_d[:, :, None]).norm(dim=-1)[valid] < 1e-8).all()


def test_canonical_condition_is_identity_and_seeds_are_exact_for_rigid_bones():
    head, _, deformer = _setup()
    cond = Condition.from_head(head, *head.canonical_condition(1))
    torch.testing.assert_close(cond.transforms, torch.eye(4, dtype=torch.float64).expand(1, 5, 4, 4))
    x = 0.3 * torch.randn(1, 10, 3, dtype=torch.float64)
    torch.testing.assert_close(deformer.forward_map(x, cond), x)  # E = P = 0 effect aside (pose features 0)
    # a pure neck rotation with every point skinned to the neck: the neck seed is the answer
    expr, pose = head.canonical_condition(1)
    pose[0, 3:6] = torch.tensor([0.3, -0.4, 0.1], dtype=torch.float64)
    cond = Condition.from_head(head, expr, pose)
    with torch.no_grad():
        deformer.field.skinning.weight.zero_()
        deformer.field.skinning.bias.copy_(torch.tensor([0, 1.0, 0, 0, 0]))
        deformer.field.blendshapes.weight.zero_()
    x_d = deformer.forward_map(x, cond)
    cands, valid = deformer.search(x_d, cond)
    assert valid[..., 1].all()
    torch.testing.assert_close(cands[0, :, 1], x[0], atol=1e-6, rtol=0)


def test_select_min_sdf_picks_the_valid_minimum():
    x_c = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0], [0.9, 0, 0]], [[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]]])
    valid = torch.tensor([[False, True, True], [False, False, False]])
    x, sdf, ok = select_min_sdf(x_c, valid, torch.zeros(2, dtype=torch.long), lambda p, f: p[:, 0] - 0.7)
    torch.testing.assert_close(x[0], torch.tensor([0.5, 0, 0]))
    assert sdf[0].item() == pytest.approx(-0.2) and sdf[1].item() == float("inf")
    assert ok.tolist() == [True, False]


def test_jacobian_matches_finite_differences():
    head, cond, deformer = _setup(B=1)
    x = 0.3 * torch.randn(5, 3, dtype=torch.float64)
    frame = torch.zeros(5, dtype=torch.long)
    _, J = deformer.jacobian(x, frame, cond)
    h = 1e-6
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = h
        fd = (deformer.forward_points(x + e, frame, cond) - deformer.forward_points(x - e, frame, cond)) / (2 * h)
        torch.testing.assert_close(J[:, :, k], fd, atol=1e-7, rtol=0)


def test_bad_inputs_are_reported():
    head, cond, deformer = _setup()
    expr, pose = head.zeros(2)
    with pytest.raises(ImavatarError, match="expression"):
        Condition.from_head(head, expr[:, :10], pose)
    with pytest.raises(ImavatarError, match="latent"):
        Condition.from_head(head, expr, pose, latent=torch.zeros(3, 4))
    with pytest.raises(ImavatarError, match=r"B=2, N, 3"):
        deformer.search(torch.zeros(3, 4, 3, dtype=torch.float64), cond)
    with pytest.raises(ImavatarError, match="points"):
        deformer.forward_map(torch.zeros(2, 4, 2, dtype=torch.float64), cond)
    sub = cond.select([1])
    assert sub.batch_size == 1
    torch.testing.assert_close(sub.transforms[0], cond.transforms[1])
