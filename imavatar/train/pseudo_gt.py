"""FLAME pseudo ground truth for Eq. 13: E, P, W of the nearest canonical template vertex."""
from __future__ import annotations

import torch
from torch import Tensor


class NearestVertexLookup:
    """Nearest-vertex queries against the canonical template of a MorphableHead."""

    def __init__(self, vertices: Tensor, E: Tensor, P: Tensor, W: Tensor, max_distance: float):
        """vertices: [V, 3], E: [V, 50, 3], P: [V, 36, 3], W: [V, 5]; max_distance in scene units."""
        self.vertices, self.E, self.P, self.W = vertices, E, P, W
        self.max_distance = max_distance

    @classmethod
    def from_head(cls, head, max_distance: float) -> "NearestVertexLookup":
        gt = head.pseudo_gt()
        return cls(gt["vertices"], gt["E"], gt["P"], gt["W"], max_distance)

    @torch.no_grad()
    def nearest(self, points: Tensor, chunk: int = 4096) -> tuple[Tensor, Tensor]:
        """points: [N, 3] -> (vertex index [N], distance [N])."""
        idx, dist = [], []
        for p in points.split(chunk):
            d = torch.cdist(p, self.vertices)  # [n, V]
            best = d.min(-1)
            idx.append(best.indices)
            dist.append(best.values)
        if not idx:
            return torch.zeros(0, dtype=torch.long), torch.zeros(0)
        return torch.cat(idx), torch.cat(dist)

    def __call__(self, points: Tensor) -> tuple[dict, Tensor]:
        """points: [N, 3] canonical -> ({E, P, W} of the nearest vertex, valid [N] within max_distance)."""
        idx, dist = self.nearest(points.detach())
        return dict(E=self.E[idx], P=self.P[idx], W=self.W[idx]), dist < self.max_distance
