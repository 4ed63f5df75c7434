"""Skinning math of a FLAME-structured head, as stateless torch functions.

Reads like the paper: Eq. 1-2 (FLAME) and Eq. 5 (IMAvatar's forward morphing).
Everything is batch-first and works in float32 and float64.
"""
from __future__ import annotations

import torch
from torch import Tensor


def batch_rodrigues(rotvec: Tensor) -> Tensor:
    """Axis-angle [..., 3] -> rotation matrices [..., 3, 3]."""
    # the small epsilon keeps the angle differentiable at zero rotation
    angle = torch.sqrt((rotvec * rotvec).sum(-1, keepdim=True) + 1e-16)  # [..., 1]
    axis = rotvec / angle
    cos, sin = torch.cos(angle)[..., None], torch.sin(angle)[..., None]  # [..., 1, 1]
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(K)
    return eye + sin * K + (1 - cos) * (K @ K)


def pose_features(rot_mats: Tensor) -> Tensor:
    """FLAME pose-corrective features: (R_j - I) of the non-root joints.

    rot_mats: [B, 5, 3, 3] -> [B, 36]
    """
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)


def blend_shapes(coeffs: Tensor, dirs: Tensor) -> Tensor:
    """Linear blendshape offsets with shared bases.

    coeffs: [B, K], dirs: [V, K, 3] -> [B, V, 3]
    """
    return torch.einsum("bk,vkd->bvd", coeffs, dirs)


def blend_shapes_per_point(coeffs: Tensor, dirs: Tensor) -> Tensor:
    """Blendshape offsets where every point has its own bases (the learned fields).

    coeffs: [B, K], dirs: [B, N, K, 3] -> [B, N, 3]
    """
    return torch.einsum("bk,bnkd->bnd", coeffs, dirs)


def vertices2joints(j_regressor: Tensor, vertices: Tensor) -> Tensor:
    """j_regressor: [J, V], vertices: [B, V, 3] -> joints [B, J, 3]."""
    return torch.einsum("jv,bvd->bjd", j_regressor, vertices)


def transform_mat(R: Tensor, t: Tensor) -> Tensor:
    """R: [..., 3, 3], t: [..., 3] -> homogeneous [..., 4, 4]."""
    top = torch.cat([R, t[..., None]], -1)  # [..., 3, 4]
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], -2)


def batch_rigid_transform(rot_mats: Tensor, joints: Tensor, parents: Tensor) -> tuple[Tensor, Tensor]:
    """Chain local joint rotations along the kinematic tree.

    rot_mats: [B, J, 3, 3], joints: [B, J, 3] rest-pose joint locations, parents: [J]
    returns posed joints [B, J, 3] and relative transforms [B, J, 4, 4] that map a
    rest-pose point rigidly attached to joint j to its posed location.
    """
    rel_joints = joints.clone()
    rel_joints[:, 1:] = joints[:, 1:] - joints[:, parents[1:]]
    local = transform_mat(rot_mats, rel_joints)  # [B, J, 4, 4]
    chain = [local[:, 0]]
    for j in range(1, parents.shape[0]):
        chain.append(chain[int(parents[j])] @ local[:, j])
    world = torch.stack(chain, 1)  # [B, J, 4, 4]
    posed_joints = world[:, :, :3, 3]
    # remove the rest-pose joint location so the transform acts on rest-pose points
    offset = torch.einsum("bjik,bjk->bji", world[:, :, :3, :3], joints)
    rel = world.clone()
    rel[:, :, :3, 3] = world[:, :, :3, 3] - offset
    return posed_joints, rel


def skin_points(points: Tensor, weights: Tensor, transforms: Tensor) -> Tensor:
    """Linear blend skinning.

    points: [B, N, 3], weights: [B, N, J] or [N, J], transforms: [B, J, 4, 4] -> [B, N, 3]
    """
    if weights.dim() == 2:
        weights = weights.expand(points.shape[0], -1, -1)
    T = torch.einsum("bnj,bjrc->bnrc", weights, transforms)  # [B, N, 4, 4]
    return torch.einsum("bnrc,bnc->bnr", T[..., :3, :3], points) + T[..., :3, 3]


def lbs(expression: Tensor, pose: Tensor, v_template: Tensor, expr_dirs: Tensor, pose_dirs: Tensor,
        j_regressor: Tensor, parents: Tensor, weights: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """FLAME: M(theta, psi) = LBS(T_P(theta, psi), J(psi), theta, W)  (Eq. 1-2).

    expression: [B, 50], pose: [B, 15], v_template: [V, 3], expr_dirs: [V, 50, 3],
    pose_dirs: [V, 36, 3], j_regressor: [J, V], parents: [J], weights: [V, J]
    returns vertices [B, V, 3], posed joints [B, J, 3], transforms [B, J, 4, 4]
    """
    B = expression.shape[0]
    # 1. expression blendshapes: B_E(psi; E)
    v_shaped = v_template + blend_shapes(expression, expr_dirs)  # [B, V, 3]
    # 2. joints regressed from the expressed template: J(psi)
    joints = vertices2joints(j_regressor, v_shaped)  # [B, J, 3]
    # 3. pose correctives: B_P(theta; P)
    rot_mats = batch_rodrigues(pose.reshape(B, -1, 3))  # [B, J, 3, 3]
    v_posed = v_shaped + blend_shapes(pose_features(rot_mats), pose_dirs)
    # 4. skinning
    posed_joints, A = batch_rigid_transform(rot_mats, joints, parents)
    return skin_points(v_posed, weights, A), posed_joints, A


def morph_points(x_c: Tensor, E: Tensor, P: Tensor, W: Tensor, expression: Tensor,
                 pose_feature: Tensor, transforms: Tensor) -> Tensor:
    """IMAvatar forward morphing (Eq. 5) of canonical points with per-point fields.

    x_d = LBS(x_c + B_P(theta; P) + B_E(psi; E), J(psi), theta, W)

    x_c: [B, N, 3], E: [B, N, 50, 3], P: [B, N, 36, 3], W: [B, N, J],
    expression: [B, 50], pose_feature: [B, 36] (relative to the canonical pose),
    transforms: [B, J, 4, 4] (canonical -> deformed bone transforms) -> x_d [B, N, 3]
    """
    offset = blend_shapes_per_point(expression, E) + blend_shapes_per_point(pose_feature, P)
    return skin_points(x_c + offset, W, transforms)
