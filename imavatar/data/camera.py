"""Pinhole cameras in the authors' convention (see docs/conventions.md).

world_mat [3, 4] maps world to OpenGL-like camera coordinates (camera looks down -z);
intrinsics [-fx/S, fy/S, cx/S, cy/S] are normalised by the image size S.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ..errors import ImavatarError

DEFAULT_DISTANCE = 4.0  # the camera sits at (0, 0, 4) looking at the origin


def default_world_mat(distance: float = DEFAULT_DISTANCE) -> Tensor:
    """[3, 4] extrinsic of a camera at (0, 0, distance) looking down -z."""
    mat = torch.zeros(3, 4)
    mat[:3, :3] = torch.eye(3)
    mat[2, 3] = -distance
    return mat


def intrinsics_matrix(intrinsics: Tensor, size: int | tuple[int, int]) -> Tensor:
    """Normalised intrinsics [..., 4] -> K [..., 3, 3] in pixels for an image of `size` (S or (H, W)).

    Non-square images scale x by W and y by H, as the normalisation was done per axis.
    """
    H, W = (size, size) if isinstance(size, int) else size
    i = intrinsics
    K = torch.zeros(*i.shape[:-1], 3, 3, dtype=i.dtype, device=i.device)
    K[..., 0, 0] = i[..., 0] * W
    K[..., 1, 1] = i[..., 1] * H
    K[..., 0, 2] = i[..., 2] * W
    K[..., 1, 2] = i[..., 3] * H
    K[..., 2, 2] = 1
    return K


def camera_center(world_mat: Tensor) -> Tensor:
    """world_mat [..., 3, 4] -> camera centre in world coordinates [..., 3] (= -R^T t)."""
    R, t = world_mat[..., :3, :3], world_mat[..., :3, 3]
    return -(R.transpose(-1, -2) @ t[..., None])[..., 0]


def world_to_camera(points: Tensor, world_mat: Tensor) -> Tensor:
    """points [B, N, 3], world_mat [B, 3, 4] -> camera coordinates [B, N, 3]."""
    return points @ world_mat[:, :3, :3].transpose(1, 2) + world_mat[:, None, :3, 3]


def project(points: Tensor, world_mat: Tensor, K: Tensor) -> Tensor:
    """points [B, N, 3] world -> pixel coordinates [B, N, 2] (u right, v down)."""
    cam = world_to_camera(points, world_mat)
    uvw = cam @ K.transpose(1, 2)
    return uvw[..., :2] / uvw[..., 2:3]


def pixel_grid(H: int, W: int, dtype=torch.float32, device=None) -> Tensor:
    """Pixel centres [H*W, 2] as (u, v) in row-major order."""
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype, device=device) + 0.5,
                          torch.arange(W, dtype=dtype, device=device) + 0.5, indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], -1)


def pixel_rays(uv: Tensor, world_mat: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Rays through pixel positions.

    uv: [B, N, 2] pixels, world_mat: [B, 3, 4], K: [B, 3, 3]
    -> origins [B, N, 3], unit directions [B, N, 3] in world coordinates.
    """
    if uv.dim() != 3 or uv.shape[-1] != 2:
        raise ImavatarError(f"pixel_rays: uv must be [B, N, 2], got {list(uv.shape)}")
    fx, fy = K[:, 0, 0, None], K[:, 1, 1, None]
    cx, cy = K[:, 0, 2, None], K[:, 1, 2, None]
    # a pixel sees the points Z * ((u-cx)/K00, (v-cy)/K11, 1) with Z < 0
    d_cam = -torch.stack([(uv[..., 0] - cx) / fx, (uv[..., 1] - cy) / fy, torch.ones_like(uv[..., 0])], -1)
    d_cam = d_cam / d_cam.norm(dim=-1, keepdim=True)
    R = world_mat[:, :3, :3]
    dirs = d_cam @ R  # row-vector form of R^T d
    origins = camera_center(world_mat)[:, None].expand_as(dirs)
    return origins, dirs


def keypoints_to_pixels(kp: Tensor, H: int, W: int) -> Tensor:
    """flame_keypoints in [-1, 1] -> pixels (u, v)."""
    scale = torch.tensor([W, H], dtype=kp.dtype, device=kp.device)
    return (kp + 1) * 0.5 * scale


def pixels_to_keypoints(uv: Tensor, H: int, W: int) -> Tensor:
    scale = torch.tensor([W, H], dtype=uv.dtype, device=uv.device)
    return 2 * uv / scale - 1


def gl_projection(K: np.ndarray, H: int, W: int, near: float, far: float) -> np.ndarray:
    """OpenGL clip matrix [4, 4] for camera coordinates (looking down -z) and pixel intrinsics K.

    Pixel u = K00 X/Z + cx (K00 < 0) maps to x_ndc = 2u/W - 1; v (down) maps to
    y_ndc = 1 - 2v/H; w_clip = -Z.
    """
    P = np.zeros((4, 4))
    P[0, 0] = -2.0 * K[0, 0] / W
    P[0, 2] = 1.0 - 2.0 * K[0, 2] / W
    P[1, 1] = 2.0 * K[1, 1] / H
    P[1, 2] = 2.0 * K[1, 2] / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def frustum_radius(world_mats: Tensor, K: Tensor, H: int, W: int, center=(0.0, 0.0, 0.0)) -> float:
    """How far from `center` the cameras see: the largest distance from it to a ray through an image
    corner, at the ray's closest approach. world_mats: [B, 3, 4], K: [3, 3] pixels of an H x W image.
    A sphere of this radius holds all a frame shows around the head (shoulders, long hair)."""
    corners = torch.tensor([[0.0, 0.0], [W, 0.0], [0.0, H], [W, H]], dtype=world_mats.dtype)
    B = world_mats.shape[0]
    o, d = pixel_rays(corners[None].expand(B, -1, -1), world_mats, K[None].to(world_mats).expand(B, -1, -1))
    q = torch.tensor(center, dtype=o.dtype) - o  # [B, 4, 3]
    along = (q * d).sum(-1, keepdim=True)
    return float((q - along * d).norm(dim=-1).max())
