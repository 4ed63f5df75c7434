"""The morphable head's canonical surface as a triangle mesh: samples, interpolation, distance.

Both the template initialisation (fit the sdf to this surface) and the FLAME distance
term (keep traced surface points near it) use it. Distances are to the surface, not
to the nearest vertex: the built-in head's edges are ~0.02 scaled units long, so a
vertex distance would not be zero on the template itself.
"""
from __future__ import annotations

import torch
from scipy.spatial import cKDTree
from torch import Tensor


def face_frames(vertices: Tensor, faces: Tensor) -> tuple[Tensor, Tensor]:
    """vertices: [V, 3], faces: [F, 3] -> unit normals [F, 3], areas [F]"""
    tri = vertices[faces]
    cross = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    area = cross.norm(dim=-1) / 2
    return cross / (2 * area[:, None]).clamp_min(1e-12), area


def outward_faces(vertices: Tensor, faces: Tensor) -> Tensor:
    """faces [F, 3] wound so normals point outwards (positive enclosed volume of the closed mesh)."""
    tri = vertices[faces].double()
    volume = (tri[:, 0] * torch.cross(tri[:, 1], tri[:, 2], dim=-1)).sum() / 6
    return faces if volume >= 0 else faces[:, [0, 2, 1]]


def _workers(points: Tensor) -> int:
    """Threads for a tree query: all cores for a grid's millions of points, one for a training
    batch (spawning threads costs more than a thousand queries)."""
    return -1 if points.shape[0] > 65536 else 1


class TemplateSurface:
    """The canonical template: vertices [V, 3], faces [F, 3] (outward), with a dense sample
    cloud (n_dense points) for nearest-surface queries."""

    def __init__(self, vertices: Tensor, faces: Tensor, n_dense: int = 200_000, seed: int = 0):
        self.vertices = vertices.detach()
        self.faces = outward_faces(self.vertices, faces)
        self.normals, self.areas = face_frames(self.vertices, self.faces)
        gen = torch.Generator().manual_seed(seed)
        self.dense, _, face, _ = self.sample(n_dense, gen)
        self.dense_normals = self.normals[face]
        # samples lie within about this tangential distance of any surface point
        self.spacing = float((self.areas.sum() / n_dense).sqrt())
        self._tree = cKDTree(self.dense.cpu().double().numpy())
        # far from the surface the dense tree is slow to search; the vertices answer coarsely
        self.vertex_normals = torch.nn.functional.normalize(
            torch.zeros_like(self.vertices).index_add_(0, self.faces.flatten(),
                                                       (self.normals * self.areas[:, None]).repeat_interleave(3, 0)),
            dim=-1)
        self._vertex_tree = cKDTree(self.vertices.cpu().double().numpy())

    @classmethod
    def from_head(cls, head, n_dense: int = 200_000) -> "TemplateSurface":
        """The head's template in IMAvatar's canonical pose (zero expression, jaw opened 0.2 rad)."""
        with torch.no_grad():
            return cls(head.canonical_mesh(), head.faces, n_dense)

    def sample(self, n: int, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Area-uniform surface samples -> points [n, 3], normals [n, 3], face [n], barycentrics [n, 3]."""
        face = torch.multinomial(self.areas.cpu().double(), n, replacement=True, generator=generator)
        face = face.to(self.faces.device)
        r = torch.rand(n, 2, generator=generator, dtype=torch.float64)
        s = r[:, 0].sqrt()
        bary = torch.stack([1 - s, s * (1 - r[:, 1]), s * r[:, 1]], -1).to(self.vertices)
        return self.interpolate(self.vertices, face, bary), self.normals[face], face, bary

    def interpolate(self, values: Tensor, face: Tensor, bary: Tensor) -> Tensor:
        """Per-vertex values [V, ...] at surface samples (face [n], bary [n, 3]) -> [n, ...]"""
        corner = values[self.faces[face]]  # [n, 3, ...]
        w = bary.reshape(*bary.shape, *([1] * (corner.dim() - 2))).to(corner.dtype)
        return (w * corner).sum(1)

    def nearest(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """points: [N, 3] -> nearest dense sample [N, 3] and its face normal [N, 3] (no gradient)."""
        _, idx = self._tree.query(points.detach().cpu().double().numpy(), k=1, workers=_workers(points))
        idx = torch.as_tensor(idx, dtype=torch.long, device=self.dense.device)
        return self.dense[idx].to(points), self.dense_normals[idx].to(points)

    def squared_distance(self, points: Tensor) -> Tensor:
        """Differentiable squared distance to the surface: points [N, 3] -> [N].

        The offset from the nearest sample splits into its part along that sample's face
        normal (the distance to the tangent plane: exact near the surface) and a tangential
        part beyond the sample spacing (which only grows far from the surface, e.g. past
        the neck's end), so the value is ~0 on the template and its gradient points along
        the normal towards it."""
        along, beyond = self._offset(points)
        return along ** 2 + beyond ** 2

    def tangent_signed_distance(self, points: Tensor) -> Tensor:
        """The same distance, signed by the nearest sample's normal: points [N, 3] -> [N]"""
        along, beyond = self._offset(points)
        return torch.where(along < 0, -1.0, 1.0).to(points) * (along ** 2 + beyond ** 2).sqrt()

    def _offset(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """points [N, 3] -> distance along the nearest sample's normal [N] and tangential distance
        beyond the sample spacing [N] (>= 0)"""
        p, n = self.nearest(points)
        r = points - p
        along = (r * n).sum(-1)
        tangential = r - along[:, None] * n
        beyond = ((tangential ** 2).sum(-1) + 1e-12).sqrt() - self.spacing
        return along, beyond.clamp_min(0)

    def signed_distance(self, points: Tensor) -> Tensor:
        """Coarse sdf for points away from the surface (no gradient): distance to the nearest
        vertex (over by at most about half an edge), signed by its normal. points: [N, 3] -> [N]"""
        _, idx = self._vertex_tree.query(points.detach().cpu().double().numpy(), k=1, workers=_workers(points))
        idx = torch.as_tensor(idx, dtype=torch.long, device=self.vertices.device)
        p, n = self.vertices[idx].to(points), self.vertex_normals[idx].to(points)
        r = points - p
        return torch.where((r * n).sum(-1) < 0, -1.0, 1.0).to(points) * r.norm(dim=-1)
