"""The training priors by semantic class: pseudo ground truth, the skin-only FLAME distance, the hair
clearance term, and the bounding sphere fitted to what the cameras see."""
from __future__ import annotations

import math

import pytest
import torch

from imavatar.data import semantics as sem
from imavatar.data.camera import frustum_radius, intrinsics_matrix
from imavatar.models import losses as L
from imavatar.train.pseudo_gt import GLOBAL, JAW, NECK, class_targets, head_rigid_weights


def _gt(n):
    g = torch.Generator().manual_seed(0)
    W = torch.rand(n, 5, generator=g)
    return {"E": torch.randn(n, 50, 3, generator=g), "P": torch.randn(n, 36, 3, generator=g), "W": W / W.sum(1, True)}


def test_head_rigid_weights_put_everything_on_the_neck():
    W = torch.tensor([[0.3, 0.2, 0.4, 0.05, 0.05], [1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.1, 0.9, 0.0, 0.0]])
    out = head_rigid_weights(W)
    assert NECK == 1
    torch.testing.assert_close(out, torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0]] * 3))  # hair beside the chin too


def test_class_targets_follow_the_authors_segmentation_rules():
    classes = torch.tensor([sem.SKIN, sem.EYES, sem.MOUTH, sem.HAIR, sem.CLOTH, sem.OTHER, sem.SKIN, sem.HAIR])
    near = torch.tensor([True, True, True, False, False, True, False, False])
    inside = torch.tensor([True] * 7 + [False])
    gt = _gt(8)
    target, valid = class_targets(gt, near, inside, classes)
    # skin/eyes/mouth near the template, hair and cloth at any distance, other never, misses never
    expect = torch.tensor([True, True, True, True, True, False, False, False])
    for k in ("E", "P", "W"):
        assert torch.equal(valid[k], expect)
    torch.testing.assert_close(target["E"][:3], gt["E"][:3])
    assert (target["E"][[3, 4]] == 0).all() and (target["P"][[2, 3, 4]] == 0).all()  # mouth: no correctives
    torch.testing.assert_close(target["P"][:2], gt["P"][:2])
    torch.testing.assert_close(target["W"][3], head_rigid_weights(gt["W"][3:4])[0])
    assert target["W"][3, NECK] + target["W"][3, JAW] == pytest.approx(1.0)
    torch.testing.assert_close(target["W"][4], torch.eye(5)[GLOBAL])
    assert torch.equal(gt["E"], _gt(8)["E"])  # the lookup's tensors are not changed in place
    # without classes: every hit near the template, the targets untouched
    same, plain = class_targets(gt, near, inside, None)
    assert same is gt and torch.equal(plain["W"], inside & near)


def test_flame_loss_with_one_mask_per_key_equals_the_single_mask_sum():
    pred, gt = _gt(6), _gt(6)
    pred = {k: v + 0.1 for k, v in pred.items()}
    m = torch.tensor([True, False, True, True, False, True])
    single = L.flame_loss(pred, gt, m, 6, 1000.0, 1000.0, 0.1)
    masks = L.flame_loss(pred, gt, {"E": m, "P": m, "W": m}, 6, 1000.0, 1000.0, 0.1)
    torch.testing.assert_close(single, masks)
    only_w = L.flame_loss(pred, gt, {"E": ~torch.ones(6, dtype=bool), "P": ~torch.ones(6, dtype=bool), "W": m}, 6,
                          1000.0, 1000.0, 0.1)
    torch.testing.assert_close(only_w, 0.1 * ((pred["W"][m] - gt["W"][m]) ** 2).sum() / 6)


def test_clearance_loss_value_and_gradient_push_out_of_the_skin():
    d = torch.tensor([-0.01, 0.0, 0.01, 0.05], requires_grad=True)
    loss = L.clearance_loss(d, 0.02, 8)
    assert float(loss.detach()) == pytest.approx((0.03 ** 2 + 0.02 ** 2 + 0.01 ** 2) / 8)
    loss.backward()
    assert (d.grad[:3] < 0).all() and d.grad[3] == 0  # descending raises the distance: out of the template
    assert float(L.clearance_loss(torch.zeros(0), 0.02, 8)) == 0.0


def test_skinning_weight_error_kl_keeps_its_gradient_where_softmax_saturates():
    target = torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.7, 0.3, 0.0, 0.0]])
    W = torch.tensor([[0.2, 0.5, 0.1, 0.1, 0.1], [0.1, 0.6, 0.3, 0.0, 0.0]])
    kl = L.skinning_weight_error(W, target, "kl")
    assert torch.allclose(kl[0], -torch.log(torch.tensor(0.5)))
    assert torch.allclose(kl[1], 0.7 * torch.log(torch.tensor(0.7 / 0.6)) + 0.3 * torch.log(torch.tensor(1.0)))
    assert torch.allclose(L.skinning_weight_error(target, target, "kl"), torch.zeros(2), atol=1e-6)
    assert torch.allclose(L.skinning_weight_error(W, target, "l2"), ((W - target) ** 2).sum(-1))
    # W on the wrong joint through a softmax (hair on the template's shoulder): d/dlogits of the KL is W - target
    z = torch.tensor([[9.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    t = target[:1].double()
    L.skinning_weight_error(torch.softmax(z, -1), t, "kl").sum().backward()
    assert torch.allclose(z.grad, torch.softmax(z, -1).detach() - t, atol=1e-6)
    g_kl = z.grad.abs().max()
    z.grad = None
    L.skinning_weight_error(torch.softmax(z, -1), t, "l2").sum().backward()
    assert g_kl > 500 * z.grad.abs().max()
    with pytest.raises(ValueError, match="'kl' or 'l2'"):
        L.skinning_weight_error(W, target, "l1")


def test_frustum_radius_of_a_centred_camera_is_the_corner_rays_distance():
    S, f, dist = 64, 2.0, 4.0  # f = focal / image size
    world = torch.tensor([[[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, -dist]]], dtype=torch.float64)
    K = intrinsics_matrix(torch.tensor([-f, f, 0.5, 0.5], dtype=torch.float64), S)
    # the corner ray leaves the camera at angle a to the axis, tan a = sqrt(2) * 0.5 / f; its distance to
    # the origin is dist * sin a
    a = math.atan(math.sqrt(2) * 0.5 / f)
    assert frustum_radius(world, K, S, S) == pytest.approx(dist * math.sin(a), rel=1e-6)
    wider = intrinsics_matrix(torch.tensor([-f / 2, f / 2, 0.5, 0.5], dtype=torch.float64), S)
    assert frustum_radius(world, wider, S, S) > frustum_radius(world, K, S, S)
