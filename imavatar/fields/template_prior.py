"""The morphable template's E, P, W as a continuous field of the canonical point.

A grid over the canonical template's bounding box stores, at every node, the index of
its nearest template vertex; a point's fields are the trilinear blend of its eight
surrounding nodes' vertex values. The blend is continuous in x (so root finding and the
Jacobian of w(x_c) see no jumps) and costs eight gathers per point, and the grid holds
one integer per node instead of the 263 values of every node. The deformation field adds
its learned output to this prior: an untrained field deforms exactly as the template
does near its surface, which is where the FLAME pseudo-GT (Eq. 13) would pull it anyway.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

CORNERS = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # [8, 3]
PAD = 0.1  # a template's grid box is its bounds grown by this fraction of their size


def template_box(vertices: np.ndarray, pad: float = PAD) -> tuple[np.ndarray, np.ndarray]:
    """vertices: [V, 3] -> box corners lo, hi [3], the vertices' bounds grown by pad times their size."""
    size = vertices.max(0) - vertices.min(0)
    return vertices.min(0) - pad * size, vertices.max(0) + pad * size


def grid_nearest_vertex(verts: np.ndarray, lo: np.ndarray, hi: np.ndarray, resolution: int) -> np.ndarray:
    """verts: [V, 3]; lo, hi: [3] box corners -> [R, R, R] index of the nearest vertex of every node."""
    from scipy.spatial import cKDTree

    axes = [np.linspace(lo[d], hi[d], resolution) for d in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    _, idx = cKDTree(verts).query(nodes, workers=-1)  # every avatar built or loaded pays this
    return idx.reshape(resolution, resolution, resolution)


def trilinear_corners(x: Tensor, lo: Tensor, hi: Tensor, resolution: int) -> tuple[Tensor, Tensor]:
    """x: [N, 3] -> flat node indices [N, 8] and trilinear weights [N, 8] (points outside are clamped)."""
    u = ((x - lo) / (hi - lo)).clamp(0, 1) * (resolution - 1)
    base = u.detach().floor().clamp(max=resolution - 2).long()  # [N, 3]
    frac = u - base  # differentiable in x: the blend weights carry the Jacobian
    corner = base[:, None, :] + CORNERS.to(x.device)  # [N, 8, 3]
    flat = (corner[..., 0] * resolution + corner[..., 1]) * resolution + corner[..., 2]
    c = CORNERS.to(x)
    w = torch.where(c.bool(), frac[:, None, :], 1 - frac[:, None, :]).prod(-1)  # [N, 8]
    return flat, w


class TemplatePrior(nn.Module):
    """bases: [V, 86, 3] E then P of the template, weights: [V, 5], verts: [V, 3] canonical vertices."""

    def __init__(self, bases: Tensor, weights: Tensor, verts: Tensor, resolution: int = 64, pad: float = PAD):
        super().__init__()
        v = verts.detach().cpu().double().numpy()
        lo, hi = template_box(v, pad)
        self.resolution = int(resolution)
        nearest = grid_nearest_vertex(v, lo, hi, self.resolution).reshape(-1)
        # derived from the head at construction, so not part of the state dict (checkpoints hold the head)
        self.register_buffer("node_vertex", torch.from_numpy(nearest).long(), persistent=False)  # [R^3]
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32), persistent=False)
        self.register_buffer("bases", bases.detach().float().clone(), persistent=False)  # [V, 86, 3]
        # the same numbers as one [86, V*3] matrix: a frame's per-vertex offsets are then one GEMV
        self.register_buffer("bases_by_coeff", self.bases.permute(1, 0, 2).reshape(bases.shape[1], -1).contiguous(),
                             persistent=False)
        self.register_buffer("weights", weights.detach().float().clone(), persistent=False)  # [V, 5]

    @classmethod
    def from_head(cls, head, resolution: int = 64) -> "TemplatePrior":
        with torch.no_grad():
            verts = head.canonical_mesh()
        return cls(torch.cat([head.expr_dirs, head.pose_dirs], 1), head.weights, verts, resolution)

    def _corners(self, x: Tensor) -> tuple[Tensor, Tensor]:
        flat, w = trilinear_corners(x, self.lo.to(x), self.hi.to(x), self.resolution)
        return self.node_vertex[flat], w.to(x.dtype)  # [N, 8] vertex ids, [N, 8]

    def fields(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x: [N, 3] -> bases [N, 86, 3], W [N, 5]"""
        vid, w = self._corners(x)
        bases = (self.bases.to(x.dtype)[vid] * w[..., None, None]).sum(1)
        return bases, self.skinning(x, vid, w)

    def skinning(self, x: Tensor, vid: Tensor | None = None, w: Tensor | None = None) -> Tensor:
        """x: [N, 3] -> W [N, 5] (rows sum to 1: a convex blend of rows that do)"""
        if vid is None:
            vid, w = self._corners(x)
        return (self.weights.to(x.dtype)[vid] * w[..., None]).sum(1)

    def blended(self, x: Tensor, coeffs: Tensor, frame: Tensor) -> tuple[Tensor, Tensor]:
        """sum_k c_k [E; P]_k at x and W: x [N, 3], coeffs [B, 86], frame [N] -> offset [N, 3], W [N, 5].

        Each frame's offset is formed per template vertex first ([B, V, 3]) and then blended,
        the same value as blending the bases and contracting them with the coefficients."""
        vid, w = self._corners(x)
        per_vertex = (coeffs.to(x.dtype) @ self.bases_by_coeff.to(x.dtype)).reshape(coeffs.shape[0], -1, 3)  # [B, V, 3]
        offset = (per_vertex[frame[:, None], vid] * w[..., None]).sum(1)
        return offset, self.skinning(x, vid, w)
