"""Training objectives of the paper (Eq. 11-14), as pure functions on per-ray tensors."""
from __future__ import annotations

import torch
import torch.nn.functional as Fn
from torch import Tensor


def rgb_loss(pred: Tensor, gt: Tensor, inside: Tensor) -> Tensor:
    """Eq. 11: L1 over the pixels P_in with a surface hit, normalised by all pixels |P|.

    pred, gt: [N, 3], inside: [N] bool
    """
    if not inside.any():
        return pred.sum() * 0.0
    return (pred[inside] - gt[inside]).abs().sum() / (3 * pred.shape[0])


def mask_loss(sdf: Tensor, gt_mask: Tensor, outside: Tensor, alpha: float) -> Tensor:
    """Eq. 12: cross-entropy of the occupancy sigmoid(-alpha * sdf) against the GT mask,
    over the rays outside P_in, normalised by all pixels |P|.

    sdf: [N] (at x_c*, the minimum-sdf point of the ray for misses), gt_mask: [N] float, outside: [N] bool
    """
    if not outside.any():
        return sdf.sum() * 0.0
    logits = -alpha * sdf[outside]
    return Fn.binary_cross_entropy_with_logits(logits, gt_mask[outside], reduction="sum") / (alpha * sdf.shape[0])


def flame_loss(pred: dict, gt: dict, valid: Tensor | dict, n_total: int, w_e: float, w_p: float,
               w_w: float) -> Tensor:
    """Eq. 13: E, P, W of the deformation field against the nearest template vertex's.

    pred/gt: dicts with E [N, 50, 3], P [N, 36, 3], W [N, 5]; valid: [N] bool (points near the template),
    or one such mask per key (the pseudo ground truth by semantic class, train/pseudo_gt.py)
    """
    masks = valid if isinstance(valid, dict) else {k: valid for k in ("E", "P", "W")}
    if not any(m.any() for m in masks.values()):
        return pred["W"].sum() * 0.0

    def sq(k):
        m = masks[k]
        return ((pred[k][m] - gt[k][m]) ** 2).flatten(1).sum(-1).sum()
    return (w_e * sq("E") + w_p * sq("P") + w_w * sq("W")) / n_total


def skinning_weight_error(W: Tensor, target: Tensor, kind: str = "kl", eps: float = 1e-6) -> Tensor:
    """Per-point error [N] of skinning weights W [N, J] (rows on the simplex) against targets [N, J]:
    "l2" the squared error, "kl" KL(target || W) = sum_j t_j log(t_j / W_j). Through a softmax the squared
    error's gradient on a joint's logit scales with that joint's weight, so a point whose W sits on the wrong
    joint (W_j ~ 1e-4) barely moves; the KL's gradient is W - target whatever W is."""
    if kind == "l2":
        return ((W - target) ** 2).sum(-1)
    if kind != "kl":
        raise ValueError(f"skinning_weight_error: kind must be 'kl' or 'l2', got {kind!r}")
    t = target.clamp_min(0)
    return (t * (torch.log(t.clamp_min(eps)) - torch.log(W.clamp_min(eps)))).sum(-1)


def clearance_loss(signed_distance: Tensor, margin: float, n_total: int) -> Tensor:
    """Hair lies on the skin, never in it: the squared shortfall of the traced canonical points of hair
    rays below `margin` outside the template (signed_distance [n], differentiable in the points), summed
    and normalised by all rays like Eq. 11-13. It pushes a surface the template left under the hair
    (the ears, the scalp) out towards the hair the images show."""
    return (torch.relu(margin - signed_distance) ** 2).sum() / max(int(n_total), 1)


def eikonal_loss(grad: Tensor) -> Tensor:
    """IDR's regulariser that keeps the canonical field a signed distance: (|grad f| - 1)^2.

    grad: [M, 3]
    """
    return ((grad.norm(dim=-1) - 1) ** 2).mean()


def albedo_smoothness_loss(albedo: Tensor, jittered: Tensor) -> Tensor:
    """Mean L1 change of the albedo between surface points and jittered copies of them (a total-variation
    prior: it keeps edges, and leaves smooth shading to the geometry). albedo, jittered: [M, 3]"""
    return (albedo - jittered).abs().sum(-1).mean()


def psnr(pred: Tensor, gt: Tensor) -> Tensor:
    mse = ((pred - gt) ** 2).mean()
    return -10 * torch.log10(mse.clamp_min(1e-12))


def flame_distance_loss(squared_distance: Tensor, n_total: int) -> Tensor:
    """The authors' FLAME distance term: squared distance of traced canonical surface points to the
    canonical template, summed over the rays that count (their skin pixels; here hits inside the GT
    mask) and normalised by all rays |P| like Eq. 11-13, so data-parallel ranks add up to the batch.
    squared_distance: [n] of those rays' points (differentiable in the points)"""
    return squared_distance.sum() / max(int(n_total), 1)


def milestone_weight(weight: float, decay: float, every: int, step: int) -> float:
    """weight * decay ** (number of milestones passed): the authors' milestone schedule."""
    return weight * decay ** (step // every)
