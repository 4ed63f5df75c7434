"""Rays in deformed (world) space and their intersection with the bounding sphere."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..data.camera import pixel_grid, pixel_rays
from ..errors import ImavatarError


@dataclass
class Rays:
    """A batch of rays, one row of N per frame.

    The camera fields are optional: the dense tracer needs only origins and
    directions; the mesh-seeded fast path rasterises, so it needs the camera.
    """

    origins: Tensor  # [B, N, 3]
    dirs: Tensor  # [B, N, 3] unit directions
    uv: Tensor | None = None  # [B, N, 2] pixel positions (u right, v down)
    world_mat: Tensor | None = None  # [B, 3, 4]
    K: Tensor | None = None  # [B, 3, 3]
    image_size: tuple[int, int] | None = None  # (H, W)

    def __post_init__(self) -> None:
        o, d = self.origins, self.dirs
        if o.dim() != 3 or o.shape[-1] != 3 or o.shape != d.shape:
            raise ImavatarError(
                f"rays: origins and dirs must both be [B, N, 3], got {list(o.shape)} and {list(d.shape)}")

    @classmethod
    def from_pixels(cls, uv: Tensor, world_mat: Tensor, K: Tensor, image_size: tuple[int, int]) -> "Rays":
        """uv: [B, N, 2] pixels, world_mat: [B, 3, 4], K: [B, 3, 3] pixel intrinsics."""
        if world_mat.dim() != 3 or tuple(world_mat.shape[1:]) != (3, 4):
            raise ImavatarError(f"rays: world_mat must be [B, 3, 4], got {list(world_mat.shape)}")
        if K.dim() != 3 or tuple(K.shape[1:]) != (3, 3):
            raise ImavatarError(f"rays: K must be [B, 3, 3], got {list(K.shape)}")
        o, d = pixel_rays(uv, world_mat, K)
        return cls(o, d, uv, world_mat, K, (int(image_size[0]), int(image_size[1])))

    @classmethod
    def full_image(cls, world_mat: Tensor, K: Tensor, H: int, W: int) -> "Rays":
        """Every pixel centre of an H x W image, row-major; world_mat [3, 4] or [B, 3, 4]."""
        world_mat = world_mat[None] if world_mat.dim() == 2 else world_mat
        K = K[None] if K.dim() == 2 else K
        uv = pixel_grid(H, W, dtype=world_mat.dtype, device=world_mat.device)
        return cls.from_pixels(uv.expand(world_mat.shape[0], -1, -1), world_mat, K, (H, W))

    @property
    def batch_size(self) -> int:
        return int(self.origins.shape[0])

    @property
    def num_rays(self) -> int:
        return int(self.origins.shape[1])

    @property
    def has_camera(self) -> bool:
        return self.uv is not None and self.world_mat is not None and self.K is not None and self.image_size is not None

    def flat(self) -> tuple[Tensor, Tensor]:
        """origins [B*N, 3], dirs [B*N, 3]"""
        return self.origins.reshape(-1, 3), self.dirs.reshape(-1, 3)

    def subset(self, index: Tensor) -> "Rays":
        """The rays at positions `index` ([n] into N) of every frame."""
        pick = lambda t: None if t is None else t[:, index]  # noqa: E731
        return Rays(pick(self.origins), pick(self.dirs), pick(self.uv), self.world_mat, self.K, self.image_size)


def sphere_intersection(origins: Tensor, dirs: Tensor, radius: float,
                        center=(0.0, 0.0, 0.0)) -> tuple[Tensor, Tensor, Tensor]:
    """Entry/exit distances of unit rays through a sphere.

    origins, dirs: [M, 3] -> t_near [M], t_far [M], hit [M] (t_near clamped at 0 for
    origins inside the sphere)
    """
    c = torch.as_tensor(center, dtype=origins.dtype, device=origins.device)
    oc = origins - c
    b = (oc * dirs).sum(-1)
    disc = b * b - ((oc * oc).sum(-1) - radius * radius)
    hit = disc > 0
    root = torch.sqrt(disc.clamp_min(0))
    t_near = (-b - root).clamp_min(0)
    t_far = -b + root
    return t_near, t_far, hit & (t_far > 0)


def closest_to_center(origins: Tensor, dirs: Tensor, center=(0.0, 0.0, 0.0)) -> Tensor:
    """Distance along each ray to its point closest to `center`: [M] (>= 0)."""
    c = torch.as_tensor(center, dtype=origins.dtype, device=origins.device)
    return ((c - origins) * dirs).sum(-1).clamp_min(0)
