"""FLAME pseudo ground truth for Eq. 13: E, P, W of the nearest canonical template vertex."""
from __future__ import annotations

import torch
from scipy.spatial import cKDTree
from torch import Tensor


class NearestVertexLookup:
    """Nearest-vertex queries against the canonical template of a MorphableHead."""

    def __init__(self, vertices: Tensor, E: Tensor, P: Tensor, W: Tensor, max_distance: float):
        """vertices: [V, 3], E: [V, 50, 3], P: [V, 36, 3], W: [V, 5]; max_distance in scene units."""
        self.vertices, self.E, self.P, self.W = vertices, E, P, W
        self.max_distance = max_distance
        self._tree = cKDTree(vertices.detach().cpu().double().numpy())  # the template never moves

    @classmethod
    def from_head(cls, head, max_distance: float) -> "NearestVertexLookup":
        gt = head.pseudo_gt()
        return cls(gt["vertices"], gt["E"], gt["P"], gt["W"], max_distance)

    @torch.no_grad()
    def nearest(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """points: [N, 3] -> (vertex index [N], distance [N]), on the points' device."""
        dist, idx = self._tree.query(points.detach().cpu().double().numpy(), k=1)
        return (torch.as_tensor(idx, dtype=torch.long, device=points.device),
                torch.as_tensor(dist, dtype=points.dtype, device=points.device))

    @torch.no_grad()
    def nearest_brute_force(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """The readable reference of nearest(): all pairwise distances."""
        best = torch.cdist(points, self.vertices, compute_mode="donot_use_mm_for_euclid_dist").min(-1)
        return best.indices, best.values

    def __call__(self, points: Tensor) -> tuple[dict, Tensor]:
        """points: [N, 3] canonical -> ({E, P, W} of the nearest vertex, valid [N] within max_distance)."""
        idx, dist = self.nearest(points.detach())
        return dict(E=self.E[idx], P=self.P[idx], W=self.W[idx]), dist < self.max_distance
