"""Mesh of the zero level set of a signed distance field (inside negative).

The field is sampled on a regular grid in chunks (the networks cannot take 256^3
points at once), meshed with scikit-image's marching cubes, moved back to world
coordinates and reduced to its largest connected component (floaters from an
imperfect field are dropped, as in the authors' extraction).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes
from torch import Tensor
from tqdm.auto import tqdm

from ..errors import ImavatarError

SdfFn = Callable[[Tensor], Tensor]  # points [N, 3] float32 -> sdf [N]
AUTO_PROGRESS_POINTS = 4_000_000  # show a progress bar from about 160^3 samples on


def _box(bounds_min, bounds_max, resolution) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated bounds [3], [3] (float64) and per-axis sample counts [3]."""
    lo = np.asarray(bounds_min, dtype=np.float64).reshape(-1)
    hi = np.asarray(bounds_max, dtype=np.float64).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ImavatarError(f"mesh extraction: bounds must be 3 finite numbers each, got {lo.tolist()} and {hi.tolist()}")
    if not (hi > lo).all():
        raise ImavatarError(f"mesh extraction: bounds_max {hi.tolist()} must exceed bounds_min {lo.tolist()} on every axis")
    message = f"mesh extraction: resolution must be an integer >= 2 (or 3 of them), got {resolution!r}"
    try:
        given = np.broadcast_to(np.asarray(resolution, dtype=np.float64), (3,))
    except (TypeError, ValueError):
        raise ImavatarError(message) from None
    res = given.astype(np.int64)
    if not np.array_equal(res, given) or (res < 2).any():
        raise ImavatarError(message)
    return lo, hi, res


def sample_grid(sdf_fn: SdfFn, bounds_min, bounds_max, resolution: int | Sequence[int], chunk: int = 65536,
                *, device: str | torch.device = "cpu", progress: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """sdf on the grid: volume [Rx, Ry, Rz] float32 with volume[i, j, k] at bounds_min + (i, j, k) * spacing.

    The grid includes both bounds; returns (volume, spacing [3]).
    """
    lo, hi, res = _box(bounds_min, bounds_max, resolution)
    if int(chunk) < 1:
        raise ImavatarError(f"mesh extraction: chunk must be a positive number of points, got {chunk}")
    spacing = (hi - lo) / (res - 1)
    axes = [torch.linspace(float(lo[a]), float(hi[a]), int(res[a]), dtype=torch.float64).float().to(device)
            for a in range(3)]
    total = int(np.prod(res))
    ry, rz = int(res[1]), int(res[2])
    out = np.empty(total, dtype=np.float32)
    starts = range(0, total, int(chunk))
    show = total >= AUTO_PROGRESS_POINTS if progress is None else progress
    with torch.no_grad():
        for start in tqdm(starts, desc="sdf grid", unit="chunk", disable=not show):
            flat = torch.arange(start, min(start + int(chunk), total), device=device)
            i, j, k = flat // (ry * rz), (flat // rz) % ry, flat % rz
            pts = torch.stack([axes[0][i], axes[1][j], axes[2][k]], -1)  # [n, 3]
            sdf = sdf_fn(pts)
            if not isinstance(sdf, Tensor) or sdf.shape not in ((len(pts),), (len(pts), 1)):
                got = list(sdf.shape) if isinstance(sdf, Tensor) else type(sdf).__name__
                raise ImavatarError(f"mesh extraction: sdf_fn must return a tensor of shape [{len(pts)}] "
                                    f"for {len(pts)} points, got {got}")
            out[start:start + len(pts)] = sdf.reshape(-1).float().cpu().numpy()
    if not np.isfinite(out).all():
        raise ImavatarError(f"mesh extraction: sdf_fn returned {int((~np.isfinite(out)).sum())} NaN or infinite values")
    return out.reshape(tuple(int(r) for r in res)), spacing


def mesh_from_grid(volume: np.ndarray, bounds_min, spacing) -> trimesh.Trimesh:
    """Marching cubes at level 0 of an sdf grid [Rx, Ry, Rz] (inside negative), in world coordinates.

    Faces are wound so that their normals point towards positive sdf (outwards).
    """
    vmin, vmax = float(volume.min()), float(volume.max())
    if not (vmin <= 0.0 <= vmax):
        raise ImavatarError(f"mesh extraction: no surface in the box, the sdf ranges over [{vmin:.4g}, {vmax:.4g}] "
                            "and never crosses 0 (enlarge the bounds or check the field)")
    # 'descent' = values decrease towards the inside, which is the sdf convention; it winds
    # faces counter-clockwise seen from the positive side (checked in the tests)
    verts, faces, _, _ = marching_cubes(volume, level=0.0, spacing=tuple(float(s) for s in spacing),
                                        gradient_direction="descent")
    verts = verts.astype(np.float64) + np.asarray(bounds_min, dtype=np.float64)
    mesh = trimesh.Trimesh(verts, faces, process=True)  # merges duplicated vertices
    if len(mesh.faces) == 0:
        raise ImavatarError("mesh extraction: the zero level set has no area at this resolution "
                            "(increase the resolution)")
    return mesh


def largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The connected component (by shared edges) with the most faces."""
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh
    return max(parts, key=lambda m: len(m.faces))


def extract_mesh(sdf_fn: SdfFn, bounds_min, bounds_max, resolution: int | Sequence[int], chunk: int = 65536,
                 *, device: str | torch.device = "cpu", keep_largest: bool = True,
                 progress: bool | None = None) -> trimesh.Trimesh:
    """Mesh of {sdf = 0} inside the box, outward faces, largest component only.

    sdf_fn: batched callable, points [N, 3] float32 on `device` -> sdf [N], called
    under torch.no_grad on at most `chunk` points. bounds_min, bounds_max: [3].
    resolution: samples per axis (both bounds included), an int or 3 ints.
    progress: tqdm bar; None shows it for grids of 4M samples or more.
    Raises ImavatarError when the level set is empty inside the box.
    """
    volume, spacing = sample_grid(sdf_fn, bounds_min, bounds_max, resolution, chunk, device=device, progress=progress)
    mesh = mesh_from_grid(volume, np.asarray(bounds_min, dtype=np.float64).reshape(-1), spacing)
    return largest_component(mesh) if keep_largest else mesh
