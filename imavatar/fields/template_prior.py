"""The morphable template's E, P, W as a continuous field of the canonical point.

A grid over the canonical template's bounding box stores, at every node, where its values come
from on the template, and a point's fields are the trilinear blend of its eight surrounding
nodes' values. The blend is continuous in x (so root finding and the Jacobian of w(x_c) see no
jumps), and the grid holds a few integers and weights per node instead of the 263 values of
every node. The deformation field adds its learned output to this prior: an untrained field
deforms exactly as the template does near its surface, which is where the FLAME pseudo-GT
(Eq. 13) would pull it anyway.

Two samplings of the template at a node (DeformationConfig.prior_sampling):
  - "vertex": the nearest template vertex (8 gathers per point). A node's value jumps as its
    nearest vertex changes, up to an edge length away, and the Jacobian of the blend carries the
    jumps into the deformed normals (a speckle of a few degrees over the face, scales on the neck;
    a finer grid makes it worse: 4.07 deg at 128^3 against 3.63 at 64^3 untrained on plain data);
  - "surface": the template's own barycentric interpolation at the node's nearest surface point
    (24 gathers per point): the field varies along the surface as the mesh does, the speckle goes.

A node's sources depend only on the template's canonical mesh and the grid, so they are cached on disk
(morphable/builtin/cache.py) under a digest of both: every avatar built or loaded otherwise spends 2-3 s here.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

CORNERS = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # [8, 3]
PAD = 0.1  # a template's grid box is its bounds grown by this fraction of their size
BAND_CELLS = 4.0  # "surface" sampling: nodes within this many cells of the surface take its interpolation


def template_box(vertices: np.ndarray, pad: float = PAD) -> tuple[np.ndarray, np.ndarray]:
    """vertices: [V, 3] -> box corners lo, hi [3], the vertices' bounds grown by pad times their size."""
    size = vertices.max(0) - vertices.min(0)
    return vertices.min(0) - pad * size, vertices.max(0) + pad * size


def grid_nearest_vertex(verts: np.ndarray, lo: np.ndarray, hi: np.ndarray, resolution: int) -> np.ndarray:
    """verts: [V, 3]; lo, hi: [3] box corners -> [R, R, R] index of the nearest vertex of every node."""
    from scipy.spatial import cKDTree

    axes = [np.linspace(lo[d], hi[d], resolution) for d in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    _, idx = cKDTree(verts).query(nodes, workers=-1)  # every avatar built or loaded pays this
    return idx.reshape(resolution, resolution, resolution)


def grid_nearest_surface(verts: np.ndarray, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray, resolution: int,
                         n_samples: int = 200_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The template's barycentric coordinates at the nearest surface point of every node of the grid:
    verts [V, 3], faces [F, 3] -> vertex ids [R^3, 3] and weights [R^3, 3] (rows sum to 1).

    The nearest point is the nearest of n_samples area-uniform samples (spacing ~0.5 mm on a FLAME
    head): exact enough for a node. Nodes farther than BAND_CELLS cells from every sample take their
    nearest vertex instead: far from the surface the values only need to be continuous, and the
    dense tree answers far queries slowly (17 s for a 64^3 grid, against 1 s with the band)."""
    from scipy.spatial import cKDTree

    from ..morphable.template_surface import TemplateSurface

    surface = TemplateSurface(torch.from_numpy(verts), torch.from_numpy(faces), n_dense=1000)
    points, _, face, bary = surface.sample(n_samples, torch.Generator().manual_seed(seed))
    points, bary = points.numpy(), bary.numpy()
    sample_faces = surface.faces.numpy()[face.numpy()]  # each sample's own face (wound outwards, bary to match)
    axes = [np.linspace(lo[d], hi[d], resolution) for d in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    cell = float(((hi - lo) / (resolution - 1)).max())
    dist, idx = cKDTree(points).query(nodes, workers=-1, distance_upper_bound=BAND_CELLS * cell)
    far = ~np.isfinite(dist)
    vid, weight = sample_faces[np.where(far, 0, idx)], bary[np.where(far, 0, idx)]
    if far.any():
        _, nearest = cKDTree(verts).query(nodes[far], workers=-1)
        vid[far], weight[far] = nearest[:, None], np.array([1.0, 0.0, 0.0])
    return vid, weight


def node_sources(verts: np.ndarray, faces: np.ndarray | None, lo: np.ndarray, hi: np.ndarray, resolution: int,
                 sampling: str) -> tuple[np.ndarray, np.ndarray]:
    """Every node's template vertex ids [R^3, k] and weights [R^3, k] (k = 3 for "surface", 1 for "vertex"),
    from the disk cache when the same mesh and grid were seen before."""
    from ..morphable.builtin.cache import array_digest, load_or_build

    def build() -> dict:
        if sampling == "surface":
            vid, bary = grid_nearest_surface(verts, faces, lo, hi, resolution)
        else:
            vid = grid_nearest_vertex(verts, lo, hi, resolution).reshape(-1, 1)
            bary = np.ones_like(vid, dtype=np.float64)
        return {"vid": vid.astype(np.int32), "bary": bary.astype(np.float32)}  # what the buffers hold

    key = array_digest((verts.astype(np.float64), np.zeros(0) if faces is None else faces.astype(np.int64),
                        lo.astype(np.float64), hi.astype(np.float64)), f"{resolution}-{sampling}-{BAND_CELLS}")
    arrays = load_or_build(f"prior-{key}", "1", build)
    return arrays["vid"], arrays["bary"]


def trilinear_corners(x: Tensor, lo: Tensor, hi: Tensor, resolution: int) -> tuple[Tensor, Tensor]:
    """x: [N, 3] -> flat node indices [N, 8] and trilinear weights [N, 8] (points outside are clamped),
    corners in the order of CORNERS."""
    u = ((x - lo) / (hi - lo)).clamp(0, 1) * (resolution - 1)
    base = u.detach().floor().clamp(max=resolution - 2).long()  # [N, 3]
    frac = u - base  # differentiable in x: the blend weights carry the Jacobian
    R = resolution
    offsets = (CORNERS[:, 0] * R + CORNERS[:, 1]) * R + CORNERS[:, 2]  # [8]
    flat = ((base[:, 0] * R + base[:, 1]) * R + base[:, 2])[:, None] + offsets.to(x.device)
    wx, wy, wz = (torch.stack([1 - frac[:, d], frac[:, d]], -1) for d in range(3))  # [N, 2] each
    w = (wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]).reshape(-1, 8)  # i, j, k nested
    return flat, w


def trilinear_corners_reference(x: Tensor, lo: Tensor, hi: Tensor, resolution: int) -> tuple[Tensor, Tensor]:
    """The same per corner, as written in the definition (the test oracle of trilinear_corners)."""
    u = ((x - lo) / (hi - lo)).clamp(0, 1) * (resolution - 1)
    base = u.detach().floor().clamp(max=resolution - 2).long()
    frac = u - base
    corner = base[:, None, :] + CORNERS.to(x.device)  # [N, 8, 3]
    flat = (corner[..., 0] * resolution + corner[..., 1]) * resolution + corner[..., 2]
    c = CORNERS.to(x)
    w = torch.where(c.bool(), frac[:, None, :], 1 - frac[:, None, :]).prod(-1)  # [N, 8]
    return flat, w


def gather_rows(table: Tensor, index: Tensor) -> Tensor:
    """table[index] for a table [T, *C] and any integer index shape [*I] -> [*I, *C].

    index_select on the flattened index: the same rows as advanced indexing, 2-5x faster on a CPU
    (advanced indexing takes a general path for every gathered element)."""
    return table.index_select(0, index.reshape(-1)).reshape(*index.shape, *table.shape[1:])


def blend_rows(table: Tensor, index: Tensor, weight: Tensor) -> Tensor:
    """sum_k weight[n, k] table[index[n, k]]: table [T, C], index [N, K], weight [N, K] -> [N, C]
    (one batched matrix product over the gathered rows)."""
    rows = gather_rows(table, index)  # [N, K, C]
    return torch.bmm(weight.to(rows.dtype)[:, None, :], rows)[:, 0]


PRIOR_SAMPLINGS = ("vertex", "surface")


class TemplatePrior(nn.Module):
    """bases: [V, 86, 3] E then P of the template, weights: [V, 5], verts: [V, 3] canonical vertices,
    faces: [F, 3] (needed by sampling "surface")."""

    def __init__(self, bases: Tensor, weights: Tensor, verts: Tensor, resolution: int = 64, pad: float = PAD,
                 faces: Tensor | None = None, sampling: str = "vertex"):
        super().__init__()
        v = verts.detach().cpu().double().numpy()
        lo, hi = template_box(v, pad)
        self.resolution = int(resolution)
        if sampling not in PRIOR_SAMPLINGS:
            raise ValueError(f"TemplatePrior: sampling must be one of {PRIOR_SAMPLINGS}, got {sampling!r}")
        if sampling == "surface" and faces is None:
            raise ValueError("TemplatePrior: sampling 'surface' needs the template's faces")
        f = None if faces is None else faces.cpu().numpy().astype(np.int64)
        vid, bary = node_sources(v, f, lo, hi, self.resolution, sampling)
        # derived from the head at construction, so not part of the state dict (checkpoints hold the head)
        self.register_buffer("node_vertex", torch.from_numpy(vid).long(), persistent=False)  # [R^3, k]
        self.register_buffer("node_weight", torch.from_numpy(bary).float(), persistent=False)  # [R^3, k]
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32), persistent=False)
        self.register_buffer("bases", bases.detach().float().clone(), persistent=False)  # [V, 86, 3]
        # the same numbers as one [86, V*3] matrix: a frame's per-vertex offsets are then one GEMV
        self.register_buffer("bases_by_coeff", self.bases.permute(1, 0, 2).reshape(bases.shape[1], -1).contiguous(),
                             persistent=False)
        self.register_buffer("weights", weights.detach().float().clone(), persistent=False)  # [V, 5]

    @classmethod
    def from_head(cls, head, resolution: int = 64, sampling: str = "vertex") -> "TemplatePrior":
        with torch.no_grad():
            verts = head.canonical_mesh()
        return cls(torch.cat([head.expr_dirs, head.pose_dirs], 1), head.weights, verts, resolution,
                   faces=head.faces, sampling=sampling)

    def _corners(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x: [N, 3] -> template vertex ids [N, 8k] and their blend weights [N, 8k] (k vertices per node)."""
        flat, w = trilinear_corners(x, self.lo.to(x), self.hi.to(x), self.resolution)
        vid = gather_rows(self.node_vertex, flat)  # [N, 8, k]
        w = w.to(x.dtype)[..., None] * gather_rows(self.node_weight.to(x.dtype), flat)
        return vid.flatten(1), w.flatten(1)

    def fields(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x: [N, 3] -> bases [N, 86, 3], W [N, 5]"""
        vid, w = self._corners(x)
        bases = blend_rows(self.bases.to(x.dtype).flatten(1), vid, w).reshape(x.shape[0], *self.bases.shape[1:])
        return bases, self.skinning(x, vid, w)

    def skinning(self, x: Tensor, vid: Tensor | None = None, w: Tensor | None = None) -> Tensor:
        """x: [N, 3] -> W [N, 5] (rows sum to 1: a convex blend of rows that do)"""
        if vid is None:
            vid, w = self._corners(x)
        return blend_rows(self.weights.to(x.dtype), vid, w)

    def blended(self, x: Tensor, coeffs: Tensor, frame: Tensor) -> tuple[Tensor, Tensor]:
        """sum_k c_k [E; P]_k at x and W: x [N, 3], coeffs [B, 86], frame [N] -> offset [N, 3], W [N, 5].

        Each frame's offset is formed per template vertex first ([B, V, 3]) and then blended,
        the same value as blending the bases and contracting them with the coefficients."""
        vid, w = self._corners(x)
        V = self.bases.shape[0]
        per_vertex = (coeffs.to(x.dtype) @ self.bases_by_coeff.to(x.dtype)).reshape(-1, 3)  # [B V, 3]
        offset = blend_rows(per_vertex, frame[:, None] * V + vid, w)
        return offset, self.skinning(x, vid, w)
