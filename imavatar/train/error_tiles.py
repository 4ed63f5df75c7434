"""Error-driven ray sampling: a coarse map of where the avatar is still wrong, shared by all frames.

The image is cut into tiles x tiles cells. After each step the rays' errors (colour L1 inside the
silhouette, 1 where the traced silhouette disagrees with the mask) are averaged per cell and blended
into the map; a share of the next batch's rays is drawn from cells in proportion to their error. One map
serves every frame because a head video keeps its framing: the eyes, the mouth, the hair's edge and a
shirt's pattern sit in the same cells from frame to frame, while a frame is visited only a few times in
a run. Cells not seen yet keep the start value 1 (the largest error a ray can have), so every cell is
tried before the map settles.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..data.ray_sampling import sample_from_tiles, tile_of


def ray_errors(rgb: Tensor, gt_rgb: Tensor, hit: Tensor, gt_mask: Tensor) -> Tensor:
    """Per-ray error [N] in [0, 1]: mean |rgb - gt| where ray and mask agree on the person, 1 where the traced
    silhouette and the mask disagree, 0 on agreed background. rgb, gt_rgb: [N, 3]; hit, gt_mask: [N] bool."""
    colour = (rgb.detach() - gt_rgb).abs().mean(-1).clamp(0, 1)
    inside = hit & gt_mask
    return torch.where(inside, colour, (hit != gt_mask).to(colour.dtype))


class ErrorTiles:
    """The map [tiles, tiles] and its update; `blend` is the weight of a step's mean in a visited cell."""

    def __init__(self, tiles: int = 16, blend: float = 0.1, floor: float = 0.01):
        self.tiles, self.blend, self.floor = tiles, blend, floor
        self.error = torch.ones(tiles, tiles, dtype=torch.float64)

    def update(self, pixel_index: Tensor, errors: Tensor, H: int, W: int) -> None:
        """Blend the mean error of the rays in each cell they fall in into that cell."""
        cell = tile_of(pixel_index.cpu(), H, W, self.tiles)
        flat = self.error.reshape(-1)
        total = torch.zeros_like(flat).index_add_(0, cell, errors.detach().cpu().double())
        count = torch.zeros_like(flat).index_add_(0, cell, torch.ones_like(cell, dtype=flat.dtype))
        seen = count > 0
        flat[seen] = (1 - self.blend) * flat[seen] + self.blend * total[seen] / count[seen]

    def weights(self) -> Tensor:
        """Sampling weights [T, T]: the errors with a small floor, so no cell is ever ruled out."""
        return self.error + self.floor * self.error.mean()

    def sample(self, H: int, W: int, n: int, generator: torch.Generator | None = None) -> Tensor:
        return sample_from_tiles(self.weights(), H, W, n, generator)

    def state_dict(self) -> dict:
        return {"error": self.error.clone(), "tiles": self.tiles}

    def load_state_dict(self, state: dict) -> None:
        if state and int(state.get("tiles", -1)) == self.tiles:  # a different grid starts afresh
            self.error = torch.as_tensor(state["error"], dtype=torch.float64).clone()
