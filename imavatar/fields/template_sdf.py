"""The morphable template's signed distance as a grid: the start of the canonical sdf.

A network fitted to the canonical template for a minute still misses its relief (10.6 deg
test normal error right after the fit, against 3.7 for the template itself), and the
photometric loss cannot put it back. Instead the geometry field adds its learned output to
the template's own signed distance, sampled on a grid over the template's box and blended
trilinearly: an untrained residual is the template, to grid accuracy, and training learns
the person's difference from it (with the deformation field's template prior, an untrained
avatar scores 5.9 deg on the detailed demo subject's test split at 128^3, the template itself
3.7). Outside the box the distance to the box is added, which keeps the field continuous and
growing away from the head. Optionally (`parts`) small closed parts (the eyeballs) get finer
grids of their own and the field is their minimum at query time, so the crease where they leave
the skin stays sharp: untrained 5.55 deg, the eyelid margins' normals no longer blended over a
cell. Optionally (`smooth`) the template is Loop-subdivided before the bake, so the field has the
smooth normals the template's renders show rather than its facets' (with both and the deformation
prior sampled on the surface, untrained 5.31 deg; docs/design-notes.md). Optionally (`gradient`
'node') the field's derivative is the trilinear blend of the grid's node gradients rather than the
derivative of the trilinear blend, which jumps at every cell face (untrained 5.11 deg; on the plain
head's rest pose 1.74 against 3.36). Optionally (`face`) the inner face (the box of the brow, eye,
nose and mouth landmarks, and the mouth's depth behind them) gets a finer grid of its own that
replaces the main one there, fading into it over a margin: the lips' contact, the mouth corners and
the eyelids are thinner than a main cell.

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
from .template_prior import blend_rows, gather_rows, template_box, trilinear_corners

BAND_CELLS = 3.0  # nodes within this many cells (plus an edge length) of the surface get exact values
SMALL_PART = 0.35  # parts narrower than this fraction of the template's box get a grid of their own
PART_CELL = 0.25  # a small part's grid cell, as a fraction of the main grid's
PART_PAD = 0.3  # a small part's box margin, as a fraction of its size
FACE_LANDMARKS = slice(17, 68)  # brows, nose, eyes and mouth of the 68 (not the jaw line)
FACE_PAD = 0.15  # the face grid's margin around those landmarks, as a fraction of their extent
FACE_DEPTH = 0.5  # how far behind the landmarks the face box reaches (the mouth's inside), a fraction of their width
FACE_RAMP = 2.0  # main cells over which the face grid fades into the main grid inside its box faces
PART_FADE = 2.0  # main cells over which a learned residual fades out inside a small part's box faces
BAKE_VERSION = "1"  # of bake_head's cached grids: raise it when what a bake computes changes


def grid_nodes(lo: np.ndarray, hi: np.ndarray, resolution: int) -> Tensor:
    """The nodes of a resolution^3 grid over [lo, hi] -> [R^3, 3] float64, in the grids' flat order."""
    axes = [np.linspace(lo[d], hi[d], resolution) for d in range(3)]
    return torch.from_numpy(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))


def bake_signed_distance(surface: TemplateSurface, lo: np.ndarray, hi: np.ndarray, resolution: int,
                         coarse: TemplateSurface | None = None, region_signs: bool = False) -> Tensor:
    """Signed distance of surface at the nodes of a resolution^3 grid over [lo, hi] -> [R, R, R] (float32).

    Far values come from `coarse` (default: the surface itself), a mesh of the same shape with fewer
    vertices: the nearest-vertex query over millions of nodes is what a bake spends its time on
    (51 s of 56 on a Loop-subdivided head, 16x the vertices). region_signs (for a closed surface
    only, whose inside no path of far nodes can leave): one sign per region of far nodes."""
    coarse = coarse or surface
    nodes = grid_nodes(lo, hi, resolution).to(surface.vertices)
    d = coarse.signed_distance(nodes)
    cell = float(((hi - lo) / (resolution - 1)).max())
    tri = coarse.vertices[coarse.faces]
    edge = float((tri[:, 0] - tri[:, 1]).norm(dim=-1).mean())  # the coarse values are over by up to half an edge
    band = d.abs() < BAND_CELLS * cell + edge
    d[band] = surface.tangent_signed_distance(nodes[band])
    if region_signs:
        d = _majority_signs(d, band, resolution)
    return d.float().reshape(resolution, resolution, resolution)


def _majority_signs(d: Tensor, band: Tensor, resolution: int) -> Tensor:
    """Far values [R^3] with one sign per connected region of far nodes, the majority of their nearest-vertex
    signs. The exact band is cells thick, so no face-connected path of far nodes crosses a closed
    surface, while a nearest vertex's normal can point the wrong way in a concave spot (3 of 2M nodes
    of the built-in head, 6 cells inside its chin, read as outside: a bubble marching cubes would mesh).
    An open surface (a FLAME head's neck) lets the inside's region join the outside's: not for it."""
    from scipy import ndimage

    shape = (resolution,) * 3
    labels, n = ndimage.label((~band).reshape(shape).cpu().numpy())
    if n == 0:
        return d
    votes = ndimage.sum(np.sign(d.detach().cpu().numpy().reshape(shape)), labels, index=np.arange(1, n + 1))
    sign = np.concatenate([[0.0], np.where(np.asarray(votes) < 0, -1.0, 1.0)])[labels.reshape(-1)]
    far = ~band
    out = d.clone()
    out[far] = d[far].abs() * torch.from_numpy(sign[far.cpu().numpy()]).to(d)
    return out


def _bake_part(vertices: Tensor, faces: Tensor, boxes: list, n_dense: int, smooth: int) -> list[Tensor]:
    """One part (vertices [v, 3], faces [f, 3]), Loop-subdivided `smooth` times, on the grid of each box
    (lo [3], hi [3], resolution R) -> [R, R, R] each (the part's surfaces are built once for all)."""
    closed = is_closed(faces.cpu().numpy())
    if smooth <= 0:
        fine, coarse = TemplateSurface(vertices, faces, n_dense), None
    else:
        fine = TemplateSurface(*loop_smoothed(vertices, faces, smooth), n_dense)
        coarse = TemplateSurface(vertices, faces, 1000)
    return [bake_signed_distance(fine, lo, hi, res, coarse=coarse, region_signs=closed) for lo, hi, res in boxes]


def is_closed(faces: np.ndarray) -> bool:
    """faces [F, 3] -> whether every edge is shared by exactly two faces (no boundary, no fin)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    return bool((count == 2).all())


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
               n_dense: int = 200_000, smooth: int = 0) -> Tensor:
    """Signed distance of a union of closed parts (vertices [V, 3], faces [F, 3]) on the grid -> [R, R, R].

    A template's parts pierce each other (the built-in head's eyeballs stand out of its skin), so
    the grid is the minimum of each part's own signed distance: one distance to the nearest sample
    of all parts would call the skin's inside next to an eyeball outside, a thin shell around the
    eyes that the tracer hits and marching cubes meshes. Dense samples are shared by area. Each part
    is Loop-subdivided `smooth` times first (loop_smoothed)."""
    return _bake_union_boxes(vertices, faces, [(lo, hi, resolution)], n_dense, smooth)[0]


def _bake_union_boxes(vertices: Tensor, faces: Tensor, boxes: list, n_dense: int, smooth: int) -> list[Tensor]:
    """bake_union on the grid of each box (lo, hi, resolution) -> [R, R, R] each, every part's surface
    sampled (and smoothed) once."""
    parts = [_own_part(vertices, faces[idx]) for idx in mesh_components(faces.cpu().numpy())]
    total = sum(area for _, _, area in parts)
    grids = [_bake_part(v, f, boxes, max(10_000, int(n_dense * area / total)), smooth) for v, f, area in parts]
    return [torch.stack(per_box).amin(0) for per_box in zip(*grids)]


def _own_part(vertices: Tensor, faces: Tensor) -> tuple[Tensor, Tensor, float]:
    """One part's own vertices [v, 3], its faces [f, 3] indexing them, and its area."""
    used, local = torch.unique(faces, return_inverse=True)
    return vertices[used], local, float(face_frames(vertices, faces)[1].sum())


def small_part_box(verts: np.ndarray, main_cell: float) -> tuple[np.ndarray, np.ndarray, int]:
    """A small part's vertices [v, 3] -> its own grid's lo [3], hi [3] and resolution (cells a
    PART_CELL of the main grid's, padded by PART_PAD of its size and at least two main cells)."""
    size = verts.max(0) - verts.min(0)
    pad = max(PART_PAD * float(size.max()), 2 * main_cell)
    lo, hi = verts.min(0) - pad, verts.max(0) + pad
    res = int(np.clip(np.ceil(float((hi - lo).max()) / (PART_CELL * main_cell)) + 1, 8, 96))
    return lo, hi, res


def bake_parts(vertices: Tensor, faces: Tensor, lo: np.ndarray, hi: np.ndarray, resolution: int,
               n_dense: int = 200_000, smooth: int = 0, face_box: tuple | None = None) -> tuple:
    """A template of closed parts -> (main grid [R, R, R] over [lo, hi], small parts).

    The union of the large parts (the skin) is baked on the main grid; each small part (an eyeball:
    narrower than SMALL_PART of the box) on its own finer grid over its own box, and TemplateSDF
    takes the minimum when it is queried. Trilinear blending of one grid's min() rounds the crease
    where an eyeball leaves the skin over a cell, and the eyelid margins' normals with it.
    small parts: (grids [P, r, r, r], lo [P, 3], hi [P, 3]), every part at the largest resolution r.
    face_box (lo [3], hi [3], resolution): the large parts are baked on it too, a third item
    (grid [r, r, r], lo [3], hi [3]) of the result."""
    main_cell = float(((hi - lo) / (resolution - 1)).max())
    big, small = [], []  # faces of the large parts; (own vertices, local faces) of the small ones
    for idx in mesh_components(faces.cpu().numpy()):
        v, local, _ = _own_part(vertices, faces[idx])
        extent = float((v.max(0).values - v.min(0).values).max())
        if big and extent < SMALL_PART * float((hi - lo).max()):  # the largest part is always on the main grid
            small.append((v, local))
        else:
            big.append(faces[idx])
    # the face grid, if any, is the large parts' union again, on its own box
    boxes = [(lo, hi, resolution)] + ([face_box] if face_box is not None else [])
    main, *face = _bake_union_boxes(vertices, torch.cat(big), boxes, n_dense, smooth)
    boxes = [small_part_box(v.double().cpu().numpy(), main_cell) for v, _ in small]
    res = max((r for _, _, r in boxes), default=2)
    grids = [_bake_part(v, local, [(plo, phi, res)], 20_000, smooth)[0]
             for (v, local), (plo, phi, _) in zip(small, boxes)]
    stack = lambda xs, shape: torch.stack(xs) if xs else torch.zeros(shape)  # noqa: E731
    parts = (stack(grids, (0, res, res, res)), stack([torch.from_numpy(b[0]) for b in boxes], (0, 3)).float(),
             stack([torch.from_numpy(b[1]) for b in boxes], (0, 3)).float())
    if face_box is None:
        return main, parts
    return main, parts, (face[0], torch.from_numpy(face_box[0]).float(), torch.from_numpy(face_box[1]).float())


def face_grid_box(landmarks: np.ndarray, main_cell: float, cell: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Canonical landmarks [68, 3] (+z the face's front) -> the face grid's lo [3], hi [3] and resolution,
    its cell `cell` times the main grid's along the box's longest side."""
    pts = landmarks[FACE_LANDMARKS]
    size = pts.max(0) - pts.min(0)
    pad = FACE_PAD * float(size.max()) + FACE_RAMP * main_cell  # the fade lies outside the landmarks
    lo, hi = pts.min(0) - pad, pts.max(0) + pad
    lo[2] = min(lo[2], pts[:, 2].min() - FACE_DEPTH * float(size[0]))
    res = int(np.ceil(float((hi - lo).max()) / (cell * main_cell))) + 1
    return lo, hi, res


def loop_smoothed(vertices: Tensor, faces: Tensor, levels: int) -> tuple[Tensor, Tensor]:
    """vertices [V, 3], faces [F, 3] -> the mesh after `levels` Loop subdivisions ([V', 3], [4^levels F, 3]).

    A template's facets are flat while its renders (and the face it models) are smooth-shaded: a
    distance baked from the facets has face normals, ~4.6 deg off the interpolated vertex normals
    over the built-in face. Loop's limit surface is smooth and within a fraction of a millimetre of
    the facets (it rounds convex parts slightly inwards); each part stays a part of its own."""
    if levels <= 0:
        return vertices, faces
    from trimesh.remesh import subdivide_loop

    v, f = subdivide_loop(vertices.detach().cpu().double().numpy(), faces.cpu().numpy(), iterations=levels)
    return torch.from_numpy(v).to(vertices), torch.from_numpy(f).to(faces)


def bake_head(head, resolution: int, parts: bool = False, smooth: int = 0, face: float = 0.0) -> tuple:
    """The head's canonical template (Loop-subdivided `smooth` times) -> grid [R, R, R], lo [3], hi [3]
    and, with parts, the small parts' grids (bake_parts; without, every part is on the main grid) and,
    with face > 0 (parts only; a head without landmarks has none), the face grid at `face` times the
    main cell. The box is the unsmoothed template's, as the deformation prior's is. A few seconds at 128^3
    (5-12 s with smoothing, about 2 s more for the face grid) on every avatar started from a head, so the
    grids are cached on disk (morphable/builtin/cache.py) under a digest of the template and the settings."""
    from ..morphable.builtin.cache import array_digest, load_or_build

    with torch.no_grad():
        verts = head.canonical_mesh()
        landmarks = (head.landmarks(verts[None], "the template sdf's face grid")[0]
                     if parts and face > 0 and getattr(getattr(head, "spec", None), "has_landmarks", False) else None)
    key = array_digest((verts.double().cpu().numpy(), head.faces.cpu().numpy().astype(np.int64),
                        np.zeros(0) if landmarks is None else landmarks.double().cpu().numpy()),
                       repr((resolution, bool(parts), int(smooth), float(face), BAND_CELLS, SMALL_PART, PART_CELL,
                             PART_PAD, FACE_PAD, FACE_DEPTH, FACE_RAMP)))
    arrays = load_or_build(f"template-sdf-{key}", BAKE_VERSION,
                           lambda: bake_arrays(verts, head.faces, landmarks, resolution, parts, smooth, face))
    return baked_grids(arrays)


def baked_grids(arrays: dict) -> tuple:
    """bake_arrays' named arrays -> what TemplateSDF's bake returns: (grid, lo, hi[, parts[, face]]) tensors."""
    t = {k: torch.from_numpy(np.asarray(v)) for k, v in arrays.items()}
    out = (t["grid"], t["lo"], t["hi"])
    if "part_grid" in t:
        out += ((t["part_grid"], t["part_lo"], t["part_hi"]),)
    if "face_grid" in t:
        out += ((t["face_grid"], t["face_lo"], t["face_hi"]),)
    return out


def bake_arrays(verts: Tensor, faces: Tensor, landmarks: Tensor | None, resolution: int, parts: bool, smooth: int,
                face: float, box: tuple | None = None) -> dict:
    """bake_head's grids as named arrays (what its cache holds). landmarks: [68, 3] canonical, or None (no face
    grid); box: (lo [3], hi [3]) of the main grid, default the template's box."""
    lo, hi = box if box is not None else template_box(verts.double().cpu().numpy())
    out = {"lo": lo, "hi": hi}
    if not parts:
        out["grid"] = bake_union(verts, faces, lo, hi, resolution, smooth=smooth).cpu().numpy()
        return out
    face_box = None
    if landmarks is not None:
        main_cell = float(((hi - lo) / (resolution - 1)).max())
        face_box = face_grid_box(landmarks.double().cpu().numpy(), main_cell, face)
    main, *rest = bake_parts(verts, faces, lo, hi, resolution, smooth=smooth, face_box=face_box)
    out["grid"] = main.cpu().numpy()
    for prefix, arrays in zip(("part", "face"), rest):
        out.update({f"{prefix}_{k}": a.cpu().numpy() for k, a in zip(("grid", "lo", "hi"), arrays)})
    return out


SDF_GRADIENTS = ("cell", "node")


def node_gradients(grid: Tensor, lo: Tensor, hi: Tensor, resolution: int) -> Tensor:
    """Central differences of a resolution^3 grid (flat [R^3]) over [lo, hi] at its nodes -> [R^3, 3]
    (second-order one-sided at the box faces). Near the surface the nodes hold the exact distance, so
    these are its gradient to O(h^2)."""
    g = grid.detach().double().reshape(resolution, resolution, resolution)
    h = ((hi - lo) / (resolution - 1)).double().tolist()
    return torch.stack(torch.gradient(g, spacing=h, edge_order=2), -1).reshape(-1, 3).to(grid.dtype)


def _blend_values(grid: Tensor, flat: Tensor, w: Tensor) -> Tensor:
    """grid [R^3], trilinear_corners' flat [N, 8] and w [N, 8] -> the blended values [N]."""
    return (gather_rows(grid.to(w.dtype), flat) * w).sum(-1)


class _NodeGradientBlend(torch.autograd.Function):
    """The trilinear value of a grid whose derivative is the trilinear blend of its node gradients.

    The derivative of a trilinear blend is constant along each cell's axes and jumps at cell faces:
    on a curved surface the normals are off by about (cell / curvature radius), 3.4 deg over the
    face of the plain built-in head's untrained avatar at 128^3 (2.4 at 256^3). Blending the node
    gradients instead leaves an O(cell^2) error (1.7 deg at 128^3). The backward pass is written in
    differentiable operations of x, so second derivatives (the normals' own gradient in training)
    are the derivative of that blend."""

    @staticmethod
    def forward(ctx, x: Tensor, grid: Tensor, grad: Tensor, lo: Tensor, hi: Tensor, resolution: int) -> Tensor:
        with torch.no_grad():
            flat, w = trilinear_corners(x, lo, hi, resolution)
            value = _blend_values(grid, flat, w)
        ctx.save_for_backward(x, grad, lo, hi, flat, w)
        ctx.resolution = resolution
        return value

    @staticmethod
    def backward(ctx, g: Tensor):
        x, grad, lo, hi, flat, w = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph: the blend weights again, as functions of x
            flat, w = trilinear_corners(x, lo, hi, ctx.resolution)
        blended = blend_rows(grad.to(x.dtype), flat, w)  # [N, 3]
        within = (x >= lo) & (x <= hi)  # beyond the box the value is clamped along that axis, as trilinear_corners does
        return g[:, None] * blended * within, None, None, None, None, None


def grid_lookup(grid: Tensor, lo: Tensor, hi: Tensor, resolution: int, x: Tensor,
                node_grad: Tensor | None = None) -> Tensor:
    """Trilinear value of a resolution^3 grid (flat [R^3]) over [lo, hi] at x [N, 3] -> [N]; outside the
    box the distance to the box is added, which keeps the field continuous and growing away.
    node_grad ([R^3, 3], node_gradients of the grid): the derivative in x is the blend of the node
    gradients instead of the trilinear blend's own (_NodeGradientBlend); values are the same."""
    lo, hi = lo.to(x), hi.to(x)
    if node_grad is None:
        inside = _blend_values(grid, *trilinear_corners(x, lo, hi, resolution))
    else:
        inside = _NodeGradientBlend.apply(x, grid, node_grad, lo, hi, resolution)
    beyond = torch.maximum(lo - x, x - hi).clamp_min(0)  # [N, 3], zero inside the box
    outside = beyond.detach().amax(-1) > 0
    return inside + torch.where(outside, (beyond.pow(2).sum(-1) + 1e-20).sqrt(), torch.zeros_like(inside))


def box_fade(x: Tensor, lo: Tensor, hi: Tensor, ramp: float | Tensor) -> Tensor:
    """x [N, 3] -> [N] weight of a box's own grid: 0 outside [lo, hi], 1 deeper inside than ramp, a
    smoothstep per axis between (so the blended field's gradient stays continuous)."""
    t = (torch.minimum(x - lo.to(x), hi.to(x) - x) / ramp).clamp(0, 1)
    return (t * t * (3 - 2 * t)).prod(-1)


class TemplateSDF(nn.Module):
    """A resolution^3 grid of signed distances, and the template's small parts on finer grids of
    their own, the field being their minimum, and the inner face on a finer grid that replaces the
    main one there (persistent buffers, so a checkpoint carries them).

    bake: () -> (grid [R, R, R], lo [3], hi [3][, small parts (grids [P, r, r, r], lo [P, 3], hi [P, 3])
    [, face (grid [f, f, f], lo [3], hi [3])]]), called on first use unless a state dict was loaded
    first, so loading a checkpoint does not pay the bake. Checkpoints from before the part grids (one
    grid) load with no parts, those from before the face grid with none.
    gradient (SDF_GRADIENTS): 'cell', the derivative of the trilinear blend; 'node', the blend of the
    grids' node gradients (derived from the grids when first needed, not stored)."""

    def __init__(self, resolution: int, bake: Callable[[], tuple] | None = None, gradient: str = "cell"):
        super().__init__()
        if gradient not in SDF_GRADIENTS:
            raise ValueError(f"TemplateSDF: gradient must be one of {SDF_GRADIENTS}, got {gradient!r}")
        self.resolution = int(resolution)
        self.gradient = gradient
        self.register_buffer("grid", torch.zeros(self.resolution ** 3))  # [R^3]
        self.register_buffer("lo", torch.zeros(3))
        self.register_buffer("hi", torch.ones(3))
        self._set_parts(torch.zeros(0, 8), torch.zeros(0, 3), torch.zeros(0, 3))
        self._set_face(torch.zeros(0), torch.zeros(3), torch.zeros(3))
        self._bake = bake
        self._node_grads: tuple | None = None  # (main [R^3, 3], parts [P, r^3, 3], face [f^3, 3] | None)
        self.register_load_state_dict_post_hook(lambda module, keys: module._loaded())
        self.register_state_dict_pre_hook(lambda module, prefix, keep_vars: module.ensure())

    def _loaded(self) -> None:
        self._bake = None
        self._node_grads = None

    def _set_parts(self, grids: Tensor, lo: Tensor, hi: Tensor) -> None:
        dtype = self.grid.dtype  # a module moved to float64 before its bake keeps it
        self.register_buffer("part_grid", grids.flatten(1).to(dtype).contiguous())  # [P, r^3]
        self.register_buffer("part_lo", lo.to(dtype).reshape(-1, 3))  # [P, 3]
        self.register_buffer("part_hi", hi.to(dtype).reshape(-1, 3))  # [P, 3]

    def _set_face(self, grid: Tensor, lo: Tensor, hi: Tensor) -> None:
        dtype = self.grid.dtype
        self.register_buffer("face_grid", grid.reshape(-1).to(dtype).contiguous())  # [f^3], empty: no face grid
        self.register_buffer("face_lo", lo.to(dtype).reshape(3))
        self.register_buffer("face_hi", hi.to(dtype).reshape(3))

    @property
    def face_resolution(self) -> int:
        return round(self.face_grid.numel() ** (1 / 3))

    @property
    def part_resolution(self) -> int:
        return round(self.part_grid.shape[1] ** (1 / 3)) if self.part_grid.shape[0] else 0

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # the part and face buffers take the checkpoint's shapes (a checkpoint written before them has none)
        for names, empty, setter in ((("part_grid", "part_lo", "part_hi"), ((0, 8), (0, 3), (0, 3)), self._set_parts),
                                     (("face_grid", "face_lo", "face_hi"), ((0,), (3,), (3,)), self._set_face)):
            keys = [prefix + k for k in names]
            if all(k not in state_dict for k in keys):
                state_dict.update(zip(keys, (torch.zeros(shape) for shape in empty)))
            if all(k in state_dict for k in keys):
                setter(*(torch.zeros_like(state_dict[k]) for k in keys))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @classmethod
    def from_head(cls, head, resolution: int = 128, parts: bool = False, smooth: int = 0,
                  gradient: str = "cell", face: float = 0.0) -> "TemplateSDF":
        return cls(resolution, lambda: bake_head(head, resolution, parts, smooth, face), gradient)

    @torch.no_grad()
    def ensure(self) -> None:
        """Bakes the grids if they were neither baked nor loaded yet."""
        if self._bake is None:
            return
        baked = self._bake()
        self._bake = None
        self._node_grads = None
        grid, lo, hi = baked[:3]
        self.grid.copy_(grid.reshape(-1))
        self.lo.copy_(lo)
        self.hi.copy_(hi)
        dev = self.grid.device
        if len(baked) > 3:
            self._set_parts(*(t.to(dev) for t in baked[3]))
        if len(baked) > 4:
            self._set_face(*(t.to(dev) for t in baked[4]))

    def node_grads(self) -> tuple[Tensor, list, Tensor | None]:
        """'node' gradients: main grid [R^3, 3], parts [r^3, 3] each, face grid [f^3, 3] or None (derived once
        per bake, load or device)."""
        self.ensure()
        if self._node_grads is None or self._node_grads[0].device != self.grid.device:
            r, f = self.part_resolution, self.face_resolution
            self._node_grads = (node_gradients(self.grid, self.lo, self.hi, self.resolution),
                                [node_gradients(self.part_grid[p], self.part_lo[p], self.part_hi[p], r)
                                 for p in range(self.part_grid.shape[0])],
                                node_gradients(self.face_grid, self.face_lo, self.face_hi, f) if f else None)
        return self._node_grads

    def _main_cell(self, x: Tensor) -> Tensor:
        """The main grid's largest cell side, a 0-d tensor of x's dtype and device (no host sync)."""
        return ((self.hi - self.lo) / (self.resolution - 1)).max().to(x)

    def _with_face(self, sdf: Tensor, x: Tensor, node_grad: Tensor | None) -> Tensor:
        """The main grid's sdf [N] at x [N, 3] -> with the face grid's values inside its box, faded in over
        FACE_RAMP main cells from its faces (only the points inside look it up)."""
        f = self.face_resolution
        if not f:
            return sdf
        ramp = FACE_RAMP * self._main_cell(x)
        w = box_fade(x, self.face_lo, self.face_hi, ramp)
        idx = (w.detach() > 0).nonzero()[:, 0]
        if not len(idx):
            return sdf
        face = grid_lookup(self.face_grid, self.face_lo, self.face_hi, f, x[idx], node_grad)
        return sdf + torch.zeros_like(sdf).index_put((idx,), w[idx] * (face - sdf[idx]))

    def outside_parts(self, x: Tensor) -> Tensor:
        """x: [N, 3] -> [N] weight, 0 deep inside a small part's box (the eyeballs), 1 outside all of them,
        a smoothstep over PART_FADE main cells between: where a residual over the template may act."""
        self.ensure()
        ramp = PART_FADE * self._main_cell(x)
        keep = torch.ones_like(x[:, 0])
        for p in range(self.part_grid.shape[0]):
            keep = keep * (1 - box_fade(x, self.part_lo[p], self.part_hi[p], ramp))
        return keep

    def forward(self, x: Tensor) -> Tensor:
        """x: [N, 3] -> sdf [N] (differentiable in x)"""
        self.ensure()
        main_grad, part_grads, face_grad = (self.node_grads() if self.gradient == "node"
                                            else (None, [None] * len(self.part_grid), None))
        sdf = self._with_face(grid_lookup(self.grid, self.lo, self.hi, self.resolution, x, main_grad), x, face_grad)
        r = self.part_resolution
        for p in range(self.part_grid.shape[0]):
            sdf = torch.minimum(sdf, grid_lookup(self.part_grid[p], self.part_lo[p], self.part_hi[p], r, x,
                                                 part_grads[p]))
        return sdf
