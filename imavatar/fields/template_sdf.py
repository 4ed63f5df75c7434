"""The morphable template's signed distance as a grid: the start of the canonical sdf.

A network fitted to the canonical template for a minute still misses its relief (10.6 deg
test normal error right after the fit, against 3.7 for the template itself), and the
photometric loss cannot put it back. Instead the geometry field adds its learned output to
the template's own signed distance, sampled on a grid over the template's box and blended
trilinearly: an untrained residual is the template, to grid accuracy, and training learns
the person's difference from it (with the deformation field's template prior, an untrained
avatar scores 5.9 deg on the detailed demo subject's test split at 128^3, the template itself
3.7; the grid's own normals are 2.9 deg from the template's face normals). Outside the box the
distance to the box is added, which keeps the field continuous and growing away from the head.

Node values are exact near the surface (the signed distance to the tangent plane of the
nearest of 200k surface samples, which is the surface's distance within the sample spacing)
and coarse farther out (distance to the nearest vertex, signed by its normal), where only
the sign and a rough size matter to the ray marcher.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch import Tensor, nn

from ..morphable.template_surface import TemplateSurface, face_frames
from .template_prior import template_box, trilinear_corners

BAND_CELLS = 3.0  # nodes within this many cells (plus an edge length) of the surface get exact values


def bake_signed_distance(surface: TemplateSurface, lo: np.ndarray, hi: np.ndarray, resolution: int) -> Tensor:
    """Signed distance of surface at the nodes of a resolution^3 grid over [lo, hi] -> [R, R, R] (float32)."""
    axes = [np.linspace(lo[d], hi[d], resolution) for d in range(3)]
    nodes = torch.from_numpy(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)).to(surface.vertices)
    d = surface.signed_distance(nodes)
    cell = float(((hi - lo) / (resolution - 1)).max())
    tri = surface.vertices[surface.faces]
    edge = float((tri[:, 0] - tri[:, 1]).norm(dim=-1).mean())  # the coarse values are over by up to half an edge
    band = d.abs() < BAND_CELLS * cell + edge
    d[band] = surface.tangent_signed_distance(nodes[band])
    return d.float().reshape(resolution, resolution, resolution)


def mesh_components(faces: np.ndarray) -> list[np.ndarray]:
    """faces: [F, 3] -> the face indices of each connected component (largest first)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = int(faces.max()) + 1
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    face_label = label[faces[:, 0]]
    parts = [np.flatnonzero(face_label == k) for k in np.unique(face_label)]
    return sorted(parts, key=len, reverse=True)


def bake_union(vertices: Tensor, faces: Tensor, lo: np.ndarray, hi: np.ndarray, resolution: int,
               n_dense: int = 200_000) -> Tensor:
    """Signed distance of a union of closed parts (vertices [V, 3], faces [F, 3]) on the grid -> [R, R, R].

    A template's parts pierce each other (the built-in head's eyeballs stand out of its skin), so
    the grid is the minimum of each part's own signed distance: one distance to the nearest sample
    of all parts would call the skin's inside next to an eyeball outside, a thin shell around the
    eyes that the tracer hits and marching cubes meshes. Dense samples are shared by area."""
    parts = []
    for idx in mesh_components(faces.cpu().numpy()):
        used, local = torch.unique(faces[idx], return_inverse=True)  # the part's own vertices
        parts.append((vertices[used], local, float(face_frames(vertices, faces[idx])[1].sum())))
    total = sum(area for _, _, area in parts)
    grids = [bake_signed_distance(TemplateSurface(v, f, max(10_000, int(n_dense * area / total))), lo, hi, resolution)
             for v, f, area in parts]
    return torch.stack(grids).amin(0)


def bake_head(head, resolution: int) -> tuple[Tensor, Tensor, Tensor]:
    """The head's canonical template -> grid [R, R, R], lo [3], hi [3] (a few seconds at 128^3)."""
    with torch.no_grad():
        verts = head.canonical_mesh()
    lo, hi = template_box(verts.double().cpu().numpy())
    return bake_union(verts, head.faces, lo, hi, resolution), torch.from_numpy(lo), torch.from_numpy(hi)


class TemplateSDF(nn.Module):
    """A resolution^3 grid of signed distances (persistent buffers, so a checkpoint carries them).

    bake: () -> (grid [R, R, R], lo [3], hi [3]), called on first use unless a state dict was
    loaded first, so loading a checkpoint does not pay the bake."""

    def __init__(self, resolution: int, bake: Callable[[], tuple[Tensor, Tensor, Tensor]] | None = None):
        super().__init__()
        self.resolution = int(resolution)
        self.register_buffer("grid", torch.zeros(self.resolution ** 3))  # [R^3]
        self.register_buffer("lo", torch.zeros(3))
        self.register_buffer("hi", torch.ones(3))
        self._bake = bake
        self.register_load_state_dict_post_hook(lambda module, keys: setattr(module, "_bake", None))
        self.register_state_dict_pre_hook(lambda module, prefix, keep_vars: module.ensure())

    @classmethod
    def from_head(cls, head, resolution: int = 128) -> "TemplateSDF":
        return cls(resolution, lambda: bake_head(head, resolution))

    @torch.no_grad()
    def ensure(self) -> None:
        """Bakes the grid if it was neither baked nor loaded yet."""
        if self._bake is None:
            return
        grid, lo, hi = self._bake()
        self._bake = None
        self.grid.copy_(grid.reshape(-1))
        self.lo.copy_(lo)
        self.hi.copy_(hi)

    def forward(self, x: Tensor) -> Tensor:
        """x: [N, 3] -> sdf [N] (differentiable in x)"""
        self.ensure()
        lo, hi = self.lo.to(x), self.hi.to(x)
        flat, w = trilinear_corners(x, lo, hi, self.resolution)
        inside = (self.grid.to(x.dtype)[flat] * w).sum(-1)
        beyond = torch.maximum(lo - x, x - hi).clamp_min(0)  # [N, 3], zero inside the box
        outside = beyond.detach().amax(-1) > 0
        return inside + torch.where(outside, (beyond.pow(2).sum(-1) + 1e-20).sqrt(), torch.zeros_like(inside))
