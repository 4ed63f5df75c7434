"""Meshes of a trained avatar: the canonical level set, moved by the learned deformation."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from .marching import extract_mesh


@dataclass
class BakedMesh:
    """The canonical mesh with what deforming and colouring it needs, evaluated once."""

    vertices: torch.Tensor  # [V, 3] canonical
    faces: np.ndarray  # [F, 3]
    fields: dict  # avatar.bake: E [V, 50, 3], P [V, 36, 3], W [V, 5], rgb [V, 3], normal [V, 3]
    deform: dict  # deformer.bake: whatever its forward_baked needs

    @property
    def colors_uint8(self) -> np.ndarray:
        return (self.fields["rgb"].clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)


@torch.no_grad()
def canonical_mesh(avatar, resolution: int = 128, radius: float = 1.2, progress: bool | None = None) -> trimesh.Trimesh:
    """Marching cubes of the canonical sdf inside the bounding cube, largest component."""
    cond = avatar.canonical_condition()

    def sdf(points: torch.Tensor) -> torch.Tensor:
        points = points.to(avatar.device, avatar.dtype)
        frame = torch.zeros(points.shape[0], dtype=torch.long, device=points.device)
        return avatar.sdf_points(points, frame, cond)

    return extract_mesh(sdf, [-radius] * 3, [radius] * 3, resolution, chunk=16384, progress=progress)


def bake_mesh(avatar, mesh: trimesh.Trimesh) -> BakedMesh:
    verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=avatar.dtype, device=avatar.device)
    return BakedMesh(verts, np.asarray(mesh.faces), avatar.bake(verts), avatar.deformer.bake(verts))


@torch.no_grad()
def posed_vertices(avatar, baked: BakedMesh, cond, b: int = 0) -> torch.Tensor:
    """Vertices of the baked mesh in frame b of `cond`: [V, 3]."""
    frame = torch.full((baked.vertices.shape[0],), b, dtype=torch.long, device=baked.vertices.device)
    return avatar.deformer.forward_baked(baked.deform, frame, cond)


def posed_trimesh(avatar, baked: BakedMesh, cond, b: int = 0) -> trimesh.Trimesh:
    verts = posed_vertices(avatar, baked, cond, b).cpu().numpy()
    return trimesh.Trimesh(verts, baked.faces, vertex_colors=baked.colors_uint8, process=False)
