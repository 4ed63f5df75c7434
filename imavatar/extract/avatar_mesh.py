"""Meshes of a trained avatar.

Surface avatars (IMAvatar, the Sec. 4.2 baselines): the canonical level set, baked once and moved
by the learned deformation. Avatars whose geometry depends on the condition and that have no
canonical surface to deform (`per_condition_geometry`, e.g. NerFACE's density): the level set
re-extracted for each expression/pose. `AvatarGeometry` picks the right one.
"""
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


def level_set_fn(avatar):
    """The avatar's surface as a field that is negative inside, (points [M, 3], frame [M], cond) -> [M]:
    its own `level_set_points` where it has one (a density level set), else its sdf."""
    return getattr(avatar, "level_set_points", None) or avatar.sdf_points


DEFAULT_RADIUS = 1.2  # the tracer's default bounding sphere (render/config.py)


def mesh_radius(avatar, radius: float | None = None) -> float:
    """The half-size of the extraction cube: `radius`, else the sphere the avatar was traced in (a trained
    avatar records it: fitted to its cameras, it holds the shoulders and long hair), else the default."""
    return float(radius if radius is not None else getattr(avatar, "bounding_radius", DEFAULT_RADIUS))


@torch.no_grad()
def _level_set_mesh(avatar, cond, resolution: int, radius: float | None, progress: bool | None) -> trimesh.Trimesh:
    """Marching cubes of frame 0 of `cond` in the avatar's field space, inside the bounding cube."""
    field = level_set_fn(avatar)
    radius = mesh_radius(avatar, radius)

    def fn(points: torch.Tensor) -> torch.Tensor:
        points = points.to(avatar.device, avatar.dtype)
        frame = torch.zeros(points.shape[0], dtype=torch.long, device=points.device)
        return field(points, frame, cond)

    return extract_mesh(fn, [-radius] * 3, [radius] * 3, resolution, chunk=16384, progress=progress)


def canonical_mesh(avatar, resolution: int = 128, radius: float | None = None, progress: bool | None = None) -> trimesh.Trimesh:
    """Marching cubes of the canonical level set (see level_set_fn) inside the bounding cube, largest component."""
    return _level_set_mesh(avatar, avatar.canonical_condition(), resolution, radius, progress)


@torch.no_grad()
def condition_mesh(avatar, cond, b: int = 0, resolution: int = 128, radius: float | None = None,
                   progress: bool | None = None) -> trimesh.Trimesh:
    """The level set of frame b of `cond` itself (extracted in the field's space under that
    condition, carried to deformed space by the avatar's deformer), coloured by avatar.bake."""
    one = cond.select([b])
    mesh = _level_set_mesh(avatar, one, resolution, radius, progress)
    verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=avatar.dtype, device=avatar.device)
    frame = torch.zeros(verts.shape[0], dtype=torch.long, device=verts.device)
    x_d = avatar.deformer.forward_points(verts, frame, one)
    rgb = avatar.bake(verts, one)["rgb"].clamp(0, 1).cpu().numpy()
    return trimesh.Trimesh(x_d.cpu().numpy(), np.asarray(mesh.faces),
                           vertex_colors=(rgb * 255).round().astype(np.uint8), process=False)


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


class AvatarGeometry:
    """Meshes of one avatar for any condition, the way its kind allows: the canonical mesh baked
    once and deformed per condition, or (per_condition_geometry) a level set extracted per condition."""

    def __init__(self, avatar, resolution: int = 128, radius: float | None = None, progress: bool | None = None):
        self.avatar, self.resolution, self.radius, self.progress = avatar, resolution, radius, progress
        self.per_condition = bool(getattr(avatar, "per_condition_geometry", False))
        self._mesh: trimesh.Trimesh | None = None
        self._baked: BakedMesh | None = None

    def baked(self) -> BakedMesh:
        """The canonical mesh with its baked fields (extracted on first use)."""
        if self._baked is None:
            self._mesh = canonical_mesh(self.avatar, self.resolution, self.radius, self.progress)
            self._baked = bake_mesh(self.avatar, self._mesh)
        return self._baked

    def canonical(self) -> trimesh.Trimesh:
        """The mesh at the canonical condition (zero expression, jaw 0.2 rad), with vertex colours."""
        if self.per_condition:
            return self.posed(self.avatar.canonical_condition())
        baked = self.baked()
        return trimesh.Trimesh(np.asarray(self._mesh.vertices), baked.faces, vertex_colors=baked.colors_uint8,
                               process=False)

    def posed(self, cond, b: int = 0) -> trimesh.Trimesh:
        """The mesh of frame b of `cond` in deformed space, with vertex colours."""
        if self.per_condition:
            return condition_mesh(self.avatar, cond, b, self.resolution, self.radius, self.progress)
        return posed_trimesh(self.avatar, self.baked(), cond, b)
