"""Baking the export's textures from the full-resolution surface.

Each texel of the (possibly decimated) export mesh stands for a point of it; that point is
projected onto the full-resolution surface (the extracted mesh, or the head's own mesh)
and the colour is evaluated there: the texture field for a trained avatar, the source's
vertex colours for a head. Decimation therefore costs geometry, not texture detail. The
normal map stores the full-resolution surface's normal at the same point, in the tangent
frame the renderer builds on the export mesh (tangents.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from tqdm.auto import tqdm

from ..mesh_utils import vertex_normals
from .decimate import closest_surface_points, interpolate
from .tangents import encode_normals, interpolated_frame
from .uv import bake_texture

# points [K, 3] on the full surface (canonical, metres), their face [K] and barycentrics [K, 3] -> sRGB [K, 3]
ColorAt = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
TEXELS_PER_STEP = 65536  # texels per projection/evaluation step (memory bound, progress granularity)


@dataclass
class FineSurface:
    """The full-resolution surface the export is baked from, in canonical space (metres)."""

    vertices: np.ndarray  # [N, 3]
    faces: np.ndarray  # [M, 3]
    color_at: ColorAt
    normals: np.ndarray = field(init=False)  # [N, 3] unit vertex normals

    def __post_init__(self):
        self.normals = vertex_normals(np.asarray(self.vertices, np.float64), self.faces)


@dataclass
class MeshOnSurface:
    """The export mesh with what baking on it needs: V' vertices after the UV seams split them."""

    canonical: np.ndarray  # [V', 3] canonical positions (metres)
    faces: np.ndarray  # [F', 3]
    uv: np.ndarray  # [V', 2]
    normals: np.ndarray  # [V', 3] the exported unit normals
    tangents: np.ndarray | None  # [V', 4] the exported tangents (None: no normal map)
    on_fine: bool  # the export mesh is the full surface itself (face f of one is face f of the other)


def bake_maps(mesh: MeshOnSurface, fine: FineSurface, size: int,
              progress: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """-> colour texture [S, S, 3] uint8 sRGB, normal map [S, S, 3] uint8 (None without tangents)"""
    with_normals = mesh.tangents is not None
    bar = tqdm(desc="texture", unit="texel", unit_scale=True, disable=not progress)

    def sample(face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        out = np.empty((len(face), 6 if with_normals else 3), np.float32)
        bar.reset(total=len(face))
        for s in range(0, len(face), TEXELS_PER_STEP):
            f, b = face[s:s + TEXELS_PER_STEP], bary[s:s + TEXELS_PER_STEP]
            points = interpolate(mesh.canonical, mesh.faces, f, b)
            if mesh.on_fine:
                fine_face, fine_bary = f, b
            else:
                points, fine_face, fine_bary = closest_surface_points(fine.vertices, fine.faces, points)
            out[s:s + len(f), :3] = fine.color_at(points, fine_face, fine_bary)
            if with_normals:
                target = interpolate(fine.normals, fine.faces, fine_face, fine_bary)
                target /= np.maximum(np.linalg.norm(target, axis=1, keepdims=True), 1e-20)
                frame = interpolated_frame(mesh.normals, mesh.tangents, mesh.faces, f, b)
                out[s:s + len(f), 3:] = encode_normals(target, frame)
            bar.update(len(f))
        return out

    image = bake_texture(mesh.uv, mesh.faces, size, sample)
    bar.close()
    return image[..., :3], (image[..., 3:] if with_normals else None)
