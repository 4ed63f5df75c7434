"""The coarse canonical mesh that seeds the fast path: marching cubes of the current sdf.

Vertices carry what the deformer needs to move them per frame without the
networks (for the morphing deformer: E, P, W evaluated once per refresh).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..deform.condition import Condition


@dataclass
class CoarseMesh:
    verts: Tensor  # [V, 3] canonical
    faces: Tensor  # [F, 3] long, wound so face normals point outwards (towards increasing sdf)
    baked: dict  # deformer.bake(verts)

    @property
    def empty(self) -> bool:
        return self.faces.shape[0] == 0

    def to_state(self) -> dict:
        """Tensors only, so a checkpoint holding the mesh opens with torch's weights-only loader."""
        return {"verts": self.verts, "faces": self.faces, "baked": dict(self.baked)}

    @classmethod
    def from_state(cls, state) -> "CoarseMesh | None":
        """Inverse of to_state; None stays None, and a CoarseMesh (older checkpoints held the object) passes."""
        if state is None or isinstance(state, CoarseMesh):
            return state
        return cls(state["verts"], state["faces"], dict(state["baked"]))

    def deform(self, deformer, cond: Condition, b: int) -> Tensor:
        """Vertices in frame b's deformed space: [V, 3]"""
        frame = torch.full((self.verts.shape[0],), b, dtype=torch.long, device=self.verts.device)
        return deformer.forward_baked(self.baked, frame, cond)


def _sdf_grid(avatar, lo: np.ndarray, hi: np.ndarray, res: int, cond, chunk: int) -> np.ndarray:
    axes = [torch.linspace(float(lo[i]), float(hi[i]), res, dtype=avatar.dtype, device=avatar.device) for i in range(3)]
    pts = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    frame = torch.zeros(pts.shape[0], dtype=torch.long, device=pts.device)
    sdf = torch.cat([avatar.sdf_points(pts[s:s + chunk], frame[s:s + chunk], cond)
                     for s in range(0, pts.shape[0], chunk)])
    return sdf.reshape(res, res, res).float().cpu().numpy()


def face_normals(verts: Tensor, faces: Tensor) -> Tensor:
    """Unit face normals [F, 3] (right-hand rule on the face's vertex order)."""
    tri = verts[faces]
    return torch.nn.functional.normalize(torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1), dim=-1)


def _orient_outwards(avatar, verts: Tensor, faces: Tensor, cond, h: float) -> Tensor:
    """Flip the winding, if needed, so face normals point towards increasing sdf."""
    pick = faces[torch.linspace(0, faces.shape[0] - 1, min(256, faces.shape[0]), device=faces.device).long()]
    centre = verts[pick].mean(1)
    n = face_normals(verts, pick)
    frame = torch.zeros(pick.shape[0], dtype=torch.long, device=verts.device)
    rise = avatar.sdf_points(centre + h * n, frame, cond) - avatar.sdf_points(centre - h * n, frame, cond)
    return faces if (rise > 0).float().mean() >= 0.5 else faces[:, [0, 2, 1]]


@torch.no_grad()
def build_coarse_mesh(avatar, resolution: int = 64, radius: float = 1.2, center=(0.0, 0.0, 0.0),
                      cond: Condition | None = None, chunk: int = 16384) -> CoarseMesh:
    """Marching cubes of the canonical sdf (frame 0 of `cond` for latent-conditioned geometry).

    A 32^3 pass over the bounding cube finds the occupied box; the mesh grid covers only
    that box, so `resolution` is spent on the head rather than on empty space.
    """
    from skimage.measure import marching_cubes

    c = np.asarray(center, dtype=np.float64)
    lo, hi = c - radius, c + radius
    coarse_res = 32
    grid = _sdf_grid(avatar, lo, hi, coarse_res, cond, chunk)
    cell = (hi - lo) / (coarse_res - 1)
    near = np.argwhere(grid < np.linalg.norm(cell))
    empty = CoarseMesh(torch.zeros(0, 3, dtype=avatar.dtype, device=avatar.device),
                       torch.zeros(0, 3, dtype=torch.long, device=avatar.device), {})
    if near.size == 0:
        return empty
    lo, hi = lo + (near.min(0) - 1) * cell, lo + (near.max(0) + 1) * cell
    grid = _sdf_grid(avatar, lo, hi, resolution, cond, chunk)
    if not (grid.min() < 0 < grid.max()):
        return empty
    spacing = (hi - lo) / (resolution - 1)
    verts, faces, _, _ = marching_cubes(grid, level=0.0, spacing=tuple(spacing))
    verts = torch.as_tensor(verts + lo, dtype=avatar.dtype, device=avatar.device)
    faces = torch.as_tensor(faces.astype(np.int64), device=avatar.device)
    faces = _orient_outwards(avatar, verts, faces, cond, float(spacing.min()))
    baked = {}
    parts = [avatar.deformer.bake(verts[s:s + chunk]) for s in range(0, verts.shape[0], chunk)]
    for k in parts[0]:
        baked[k] = torch.cat([p[k] for p in parts])
    return CoarseMesh(verts, faces, baked)
