"""Rays of a frame: a training batch (half uniform, half inside the face bbox, optionally a share drawn from a
grid of weighted cells) or every pixel.

Works on one item of FrameDataset (unbatched tensors). Pixel centres sit at
integer + 0.5 (docs/conventions.md); rays come from camera.pixel_rays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..errors import ImavatarError
from .camera import pixel_rays


@dataclass
class RayBatch:
    pixel_index: Tensor  # [N] long, row-major index v * W + u
    uv: Tensor  # [N, 2] pixel centres (u right, v down)
    rgb: Tensor  # [N, 3] in [0, 1]
    mask: Tensor  # [N] bool
    origins: Tensor  # [N, 3] world
    directions: Tensor  # [N, 3] unit, world
    extras: dict = field(default_factory=dict)  # "normal" [N, 3], "normal_mask" [N], "depth" [N], "semantic" [N] when present

    def __len__(self) -> int:
        return int(self.pixel_index.shape[0])


def _choose(count: int, n: int, generator: torch.Generator | None) -> Tensor:
    """n indices in [0, count): without replacement when there are enough, else with."""
    if n <= count:
        return torch.randperm(count, generator=generator)[:n]
    return torch.randint(count, (n,), generator=generator)


def bbox_pixel_range(bbox: Tensor, H: int, W: int) -> tuple[int, int, int, int]:
    """Rows/cols (r0, r1, c0, c1), inclusive, whose pixel centres lie strictly inside bbox [x0, y0, x1, y1]."""
    x0, y0, x1, y1 = (float(b) for b in bbox)
    c0, c1 = max(math.floor(x0 - 0.5) + 1, 0), min(math.ceil(x1 - 0.5) - 1, W - 1)
    r0, r1 = max(math.floor(y0 - 0.5) + 1, 0), min(math.ceil(y1 - 0.5) - 1, H - 1)
    return r0, r1, c0, c1


def sample_pixel_indices(H: int, W: int, bbox: Tensor, n: int, generator: torch.Generator | None = None,
                         where: str = "frame") -> Tensor:
    """n row-major pixel indices: n // 2 uniform over the image, the rest inside bbox (pixels)."""
    if n < 1:
        raise ImavatarError(f"ray sampler: the number of rays must be >= 1, got {n}")
    uniform = _choose(H * W, n // 2, generator)
    r0, r1, c0, c1 = bbox_pixel_range(bbox, H, W)
    if r1 < r0 or c1 < c0:
        raise ImavatarError(f"{where}: bbox {[round(float(b), 2) for b in bbox]} (pixels) contains no pixel "
                            f"of the {W}x{H} image")
    bw = c1 - c0 + 1
    inside = _choose((r1 - r0 + 1) * bw, n - n // 2, generator)
    in_bbox = (r0 + inside // bw) * W + (c0 + inside % bw)
    return torch.cat([uniform, in_bbox])


def gather_rays(item: dict, pixel_index: Tensor) -> RayBatch:
    """Colours, mask, ground truth and rays of the given pixels of one dataset item."""
    H, W = item["mask"].shape
    u = (pixel_index % W).float() + 0.5
    v = torch.div(pixel_index, W, rounding_mode="floor").float() + 0.5
    uv = torch.stack([u, v], -1)
    origins, dirs = pixel_rays(uv[None], item["world_mat"][None].float(), item["K"][None].float())
    extras = {}
    for key in ("normal", "normal_mask", "depth", "semantic"):
        if key in item:
            t = item[key]
            extras[key] = t.reshape(H * W, *t.shape[2:])[pixel_index]
    return RayBatch(
        pixel_index=pixel_index,
        uv=uv,
        rgb=item["image"].reshape(H * W, 3)[pixel_index],
        mask=item["mask"].reshape(H * W)[pixel_index],
        origins=origins[0],
        directions=dirs[0],
        extras=extras,
    )


def tile_of(pixel_index: Tensor, H: int, W: int, tiles: int) -> Tensor:
    """Row-major pixel indices [N] -> row-major cell indices [N] of a tiles x tiles grid over H x W."""
    row, col = pixel_index // W, pixel_index % W
    return (row * tiles // H) * tiles + col * tiles // W


def sample_from_tiles(weights: Tensor, H: int, W: int, n: int, generator: torch.Generator | None = None) -> Tensor:
    """n row-major pixel indices: cells drawn with probability proportional to weights [T, T] (with
    replacement), then a pixel uniformly inside each drawn cell."""
    T = weights.shape[0]
    cells = torch.multinomial(weights.reshape(-1).double(), n, replacement=True, generator=generator)
    r, c = cells // T, cells % T
    # cell i holds the rows tile_of puts in it: ceil(i H / T) .. ceil((i + 1) H / T) - 1 (non-empty for T <= H)
    r0, c0 = (r * H + T - 1) // T, (c * W + T - 1) // T
    r1, c1 = ((r + 1) * H + T - 1) // T, ((c + 1) * W + T - 1) // T
    u = torch.rand(n, generator=generator, dtype=torch.float64)
    v = torch.rand(n, generator=generator, dtype=torch.float64)
    rows = r0 + (u * (r1 - r0)).long().clamp_max(r1 - r0 - 1)
    cols = c0 + (v * (c1 - c0)).long().clamp_max(c1 - c0 - 1)
    return rows * W + cols


def silhouette_band(mask: Tensor, radius: int) -> Tensor:
    """Row-major indices [M] of the pixels within `radius` pixels (a square window) of the edge of mask [H, W]
    bool: those whose window holds both the person and the background, on either side of the edge."""
    m = mask.float()[None, None]
    k = 2 * int(radius) + 1
    grown = torch.nn.functional.max_pool2d(m, k, stride=1, padding=int(radius))[0, 0] > 0
    shrunk = -torch.nn.functional.max_pool2d(-m, k, stride=1, padding=int(radius))[0, 0] > 0
    return torch.nonzero((grown & ~shrunk).reshape(-1))[:, 0]


def sample_rays(item: dict, n_rays: int, generator: torch.Generator | None = None,
                tile_weights: Tensor | None = None, weighted: int = 0, edge: int = 0, edge_radius: int = 1) -> RayBatch:
    """A training batch of n_rays rays of one frame: `weighted` of them drawn from cells of a grid in proportion
    to tile_weights [T, T] (sample_from_tiles), `edge` of them uniformly from the pixels within edge_radius of
    its silhouette's edge (silhouette_band; none when the mask has no edge), the rest half uniform, half inside
    its keypoint bbox."""
    H, W = item["mask"].shape
    where = f"frame {int(item['index'])} of sequence '{item.get('sequence', '?')}'"
    band = silhouette_band(item["mask"], edge_radius) if edge else None
    edge = edge if band is not None and len(band) else 0
    index = sample_pixel_indices(H, W, item["bbox"], n_rays - weighted - edge, generator, where)
    if weighted:
        index = torch.cat([index, sample_from_tiles(tile_weights, H, W, weighted, generator)])
    if edge:
        index = torch.cat([index, band[_choose(len(band), edge, generator)]])
    return gather_rays(item, index)


def all_rays(item: dict) -> RayBatch:
    """Every pixel of one frame in row-major order (full-image rendering and evaluation)."""
    H, W = item["mask"].shape
    return gather_rays(item, torch.arange(H * W))
