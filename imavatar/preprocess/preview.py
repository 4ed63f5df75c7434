"""A PNG grid to judge the tracking: each cell a frame with the projected posed mesh
(front-facing triangles as a light wireframe), the detected landmarks (green) and the
fitted ones (red), and beside it the frame's semantic classes over the image."""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from ..data.semantics import colorize

DETECTED = (40, 220, 40, 255)
FITTED = (235, 40, 40, 255)
MESH = (80, 160, 255, 70)
SEMANTIC_ALPHA = 0.6  # weight of the class colours over the image: the classes read, the face still shows


def front_faces(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Projected vertices [V, 2] (u right, v down), faces [F, 3] -> bool [F] of triangles facing the camera.

    Faces are counter-clockwise seen from outside (y up); with v pointing down a visible
    triangle is clockwise on screen, i.e. has a negative signed area.
    """
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return area < 0


def draw_cell(image: np.ndarray, mesh_uv: np.ndarray | None, faces: np.ndarray | None,
              detected: np.ndarray, fitted: np.ndarray) -> Image.Image:
    """image [S, S, 3] uint8; mesh_uv [V, 2]; landmarks [K, 2] in pixels -> RGB cell."""
    base = Image.fromarray(image).convert("RGBA")
    layer = Image.new("RGBA", base.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    if mesh_uv is not None:
        for tri in faces[front_faces(mesh_uv, faces)]:
            draw.polygon([tuple(p) for p in mesh_uv[tri]], outline=MESH)
    r = max(1.0, image.shape[0] / 160)
    for pts, colour in ((detected, DETECTED), (fitted, FITTED)):
        for u, v in pts:
            draw.ellipse([u - r, v - r, u + r, v + r], fill=colour)
    return Image.alpha_composite(base, layer).convert("RGB")


def semantic_panel(image: np.ndarray, classes: np.ndarray, alpha: float = SEMANTIC_ALPHA) -> Image.Image:
    """image [S, S, 3] uint8, classes [S, S] (data/semantics.py) -> the class colours blended over the image."""
    blend = (1 - alpha) * image.astype(np.float32) + alpha * colorize(classes).astype(np.float32)
    return Image.fromarray(np.clip(blend + 0.5, 0, 255).astype(np.uint8))


def side_by_side(left: Image.Image, right: Image.Image) -> Image.Image:
    """Two images of one height -> one, left first."""
    out = Image.new("RGB", (left.width + right.width, left.height))
    out.paste(left, (0, 0))
    out.paste(right, (left.width, 0))
    return out


def grid(cells: list[Image.Image], columns: int = 4) -> Image.Image:
    """Cells of one size -> one image, row-major."""
    W, H = cells[0].size
    rows = (len(cells) + columns - 1) // columns
    cols = min(columns, len(cells))
    out = Image.new("RGB", (cols * W, rows * H), (255, 255, 255))
    for i, c in enumerate(cells):
        out.paste(c, ((i % columns) * W, (i // columns) * H))
    return out
