"""A slow, readable CPU rasteriser: the reference for the GPU mesh view.

Projects with the library's camera code (imavatar.data.camera), covers a pixel when its
centre lies inside a triangle (as GL does, ties aside), interpolates perspective-correctly
and keeps the nearest surface. Used by the tests as the oracle of the GPU path and by
the ground-truth source as a clearly labelled stand-in for the implicit view.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from imavatar.data.camera import project, world_to_camera
from imavatar.mesh_utils import vertex_normals

from .camera import NEAR, ViewCamera
from .shading import BACKGROUND, normal_colour, shade

MAX_CANDIDATES = 2_000_000  # pixel/triangle pairs per chunk (memory bound)


class Cancelled(Exception):
    """Raised inside a render when its cancel check fires."""


@dataclass
class Fragments:
    face: np.ndarray  # [H, W] int, -1 where no surface
    bary: np.ndarray  # [H, W, 3] perspective-correct barycentrics
    depth: np.ndarray  # [H, W] z-distance along the viewing axis (positive; 0 = background)
    front: np.ndarray  # [H, W] bool, the visible side is the triangle's front (counter-clockwise on screen)


def _edge(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """2D cross product (b - a) x (p - a), broadcasting over leading dims."""
    return (b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (p[..., 0] - a[..., 0])


def rasterize(vertices: np.ndarray, faces: np.ndarray, camera: ViewCamera,
              check: Callable[[], None] | None = None) -> Fragments:
    """vertices [V, 3] world, faces [F, 3] -> Fragments of a camera.size image."""
    W, H = camera.size
    wm = torch.as_tensor(camera.world_mat, dtype=torch.float64)[None]
    pts = torch.as_tensor(vertices, dtype=torch.float64)[None]
    depth_v = -world_to_camera(pts, wm)[0, :, 2].numpy()  # [V] positive in front
    uv = project(pts, wm, torch.as_tensor(camera.K())[None])[0].numpy()  # [V, 2] pixels, v down
    faces = np.asarray(faces, np.int64)
    keep = (depth_v[faces] > NEAR).all(1)
    faces_kept = np.nonzero(keep)[0]
    tri_uv = uv[faces[faces_kept]]  # [F', 3, 2]
    lo = np.ceil(tri_uv.min(1) - 0.5).astype(np.int64).clip(0, [W, H])  # first pixel whose centre may be inside
    hi = np.floor(tri_uv.max(1) - 0.5).astype(np.int64).clip(-1, [W - 1, H - 1])
    n = (hi - lo + 1).clip(0)  # [F', 2]
    counts = n[:, 0] * n[:, 1]
    best_depth = np.full(H * W, np.inf)
    best_face = np.full(H * W, -1, np.int64)
    best_bary = np.zeros((H * W, 3))
    best_front = np.zeros(H * W, bool)
    # chunks of faces with at most about MAX_CANDIDATES pixel candidates each
    cum = np.cumsum(counts)
    total = int(cum[-1]) if len(cum) else 0
    edges = [0, *np.searchsorted(cum, np.arange(MAX_CANDIDATES, total, MAX_CANDIDATES), side="right"), len(counts)]
    for start, stop in zip(edges[:-1], edges[1:]):
        if check is not None:
            check()
        idx = np.nonzero(counts[start:stop])[0] + start
        if len(idx) == 0:
            continue
        c = counts[idx]
        f = np.repeat(idx, c)  # candidate -> index into faces_kept
        local = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        px = lo[f, 0] + local % n[f, 0]
        py = lo[f, 1] + local // n[f, 0]
        p = np.stack([px + 0.5, py + 0.5], -1)
        a, b, cc = tri_uv[f, 0], tri_uv[f, 1], tri_uv[f, 2]
        area = _edge(a, b, cc)
        ok = np.abs(area) > 1e-12
        area = np.where(ok, area, 1.0)
        l0, l1, l2 = _edge(b, cc, p) / area, _edge(cc, a, p) / area, _edge(a, b, p) / area
        inside = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        if not inside.any():
            continue
        f, px, py, l0, l1, l2, area = (x[inside] for x in (f, px, py, l0, l1, l2, area))
        d = depth_v[faces[faces_kept[f]]]  # [M, 3]
        inv = l0 / d[:, 0] + l1 / d[:, 1] + l2 / d[:, 2]  # 1/depth is linear on screen
        depth = 1 / inv
        bary = np.stack([l0 / d[:, 0], l1 / d[:, 1], l2 / d[:, 2]], -1) * depth[:, None]
        pix = py * W + px
        order = np.lexsort((depth, pix))  # nearest first within each pixel
        pix_sorted = pix[order]
        first = order[np.r_[True, pix_sorted[1:] != pix_sorted[:-1]]]
        pix_f = pix[first]
        better = depth[first] < best_depth[pix_f]
        sel, pix_b = first[better], pix_f[better]
        best_depth[pix_b] = depth[sel]
        best_face[pix_b] = faces_kept[f[sel]]
        best_bary[pix_b] = bary[sel]
        # screen v points down, so a counter-clockwise (GL front) triangle has negative area here
        best_front[pix_b] = area[sel] < 0
    hit = best_face >= 0
    return Fragments(best_face.reshape(H, W), best_bary.reshape(H, W, 3),
                     np.where(hit, best_depth, 0.0).reshape(H, W), best_front.reshape(H, W))


def render_reference(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, camera: ViewCamera,
                     check: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
    """Shaded colour, camera-frame normals and mask of a posed mesh, as the mesh view draws them.

    -> rgb [H, W, 3] (background BACKGROUND), normal [H, W, 3] unit (0 background),
       mask [H, W] bool, depth [H, W]
    """
    frag = rasterize(vertices, faces, camera, check)
    hit = frag.face >= 0
    corners = np.asarray(faces)[frag.face[hit]]  # [M, 3]
    R = np.asarray(camera.world_mat)[:, :3]
    n_world = vertex_normals(np.asarray(vertices, np.float64), np.asarray(faces)).astype(np.float32)
    n = np.einsum("mk,mkd->md", frag.bary[hit], n_world[corners].astype(np.float64)) @ R.T
    n /= np.clip(np.linalg.norm(n, axis=1, keepdims=True), 1e-12, None)
    n = np.where(frag.front[hit][:, None], n, -n)  # two-sided, like gl_FrontFacing
    albedo = np.einsum("mk,mkd->md", frag.bary[hit], np.asarray(colors, np.float64)[corners])
    H, W = hit.shape
    rgb = np.empty((H, W, 3))
    rgb[:] = BACKGROUND
    rgb[hit] = shade(albedo, n)
    normal = np.zeros((H, W, 3))
    normal[hit] = n
    return dict(rgb=rgb, normal=normal, mask=hit, depth=frag.depth)


def normal_image(normal: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Unit normals [H, W, 3] -> the mesh view's 'normals' colours (background BACKGROUND)."""
    out = np.empty(normal.shape)
    out[:] = BACKGROUND
    out[mask] = normal_colour(normal[mask])
    return out
