"""Previews of the tracking: the posed mesh and the landmarks drawn over the crops (and beside
them the semantic classes, where given), as a PNG grid of a few frames and/or an mp4 of every
frame (drawing in preview.py)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from PIL import Image

from ..data.camera import project
from ..errors import ImavatarError
from ..morphable.head import MorphableHead
from ..video_writer import write_mp4
from .preview import draw_cell, grid, semantic_panel, side_by_side

PREVIEW_KINDS = ("png", "mp4", "both")


def mesh_uv(head: MorphableHead, expression: np.ndarray, pose: np.ndarray, world_mats: np.ndarray,
            K: np.ndarray) -> np.ndarray:
    """Projected posed vertices [B, V, 2] (pixels) of expression [B, 50], pose [B, 15],
    world_mats [B, 3, 4] and intrinsics K [3, 3]."""
    B = len(expression)
    with torch.no_grad():
        verts = head(torch.as_tensor(expression, dtype=torch.float32), torch.as_tensor(pose, dtype=torch.float32)).vertices
        uv = project(verts, torch.as_tensor(world_mats, dtype=torch.float32),
                     torch.as_tensor(K, dtype=torch.float32).expand(B, 3, 3))
    return uv.numpy()


def overlay_cells(head: MorphableHead, images: np.ndarray, detected: np.ndarray, track, K: np.ndarray,
                  positions: np.ndarray, batch: int = 16, semantic: np.ndarray | None = None) -> Iterator[Image.Image]:
    """One annotated cell per position: images [M, S, S, 3], detected [M, K, 2] crop pixels,
    track with per-frame expression/pose/world_mats()/landmarks; semantic [M, S, S] classes
    (data/semantics.py) add a second panel on the right. Crops smaller than 256 px are enlarged
    so the overlay stays legible."""
    S = images.shape[1]
    z = max(1, 256 // S)
    faces = head.faces.cpu().numpy()
    world = track.world_mats()
    for start in range(0, len(positions), batch):
        pos = positions[start:start + batch]
        uv = mesh_uv(head, track.expression[pos], track.pose[pos], world[pos], K)
        for j, p in enumerate(pos):
            img = images[p] if z == 1 else np.array(Image.fromarray(images[p]).resize((S * z, S * z), Image.BILINEAR))
            cell = draw_cell(img, uv[j] * z, faces, detected[p] * z, track.landmarks[p] * z)
            if semantic is not None:
                # labels are repeated, not interpolated
                classes = semantic[p] if z == 1 else np.repeat(np.repeat(semantic[p], z, 0), z, 1)
                cell = side_by_side(cell, semantic_panel(img, classes))
            yield cell


def write_previews(out: Path, kind: str, head: MorphableHead, images: np.ndarray, detected: np.ndarray, track,
                   K: np.ndarray, fps: float, cells: int = 12, progress: bool = True,
                   semantic: np.ndarray | None = None) -> list[Path]:
    """out/preview.png (a grid of `cells` frames spread over the video) and/or out/preview.mp4
    (every frame at `fps`), as `kind` says ('png', 'mp4' or 'both') -> the paths written.
    semantic [M, S, S]: each frame's classes, shown beside it."""
    from tqdm import tqdm

    if kind not in PREVIEW_KINDS:
        raise ImavatarError(f"--preview: expected one of {', '.join(PREVIEW_KINDS)}, got '{kind}'")
    M = len(images)
    out.mkdir(parents=True, exist_ok=True)
    pick = np.unique(np.linspace(0, M - 1, min(cells, M)).round().astype(int))
    picked = {}
    if kind in ("mp4", "both"):
        def every_frame():  # the grid's cells are kept on the way
            for p, cell in enumerate(overlay_cells(head, images, detected, track, K, np.arange(M), semantic=semantic)):
                if p in pick:
                    picked[p] = cell
                yield cell
        frames = tqdm(every_frame(), total=M, desc="preview video", disable=not progress, leave=False)
        write_mp4(out / "preview.mp4", frames, fps)
    paths = []
    if kind in ("png", "both"):
        cells_png = ([picked[p] for p in pick] if picked
                     else list(overlay_cells(head, images, detected, track, K, pick, semantic=semantic)))
        grid(cells_png).save(out / "preview.png")
        paths.append(out / "preview.png")
    if kind in ("mp4", "both"):
        paths.append(out / "preview.mp4")
    return paths
