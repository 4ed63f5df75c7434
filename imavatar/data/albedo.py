"""A subject's albedo given on a finer mesh than its geometry: per-vertex colours of its head midpoint-subdivided.

    <sequence>/albedo.npz   levels, base_vertices, colors [V_L, 3] uint8 (optional)

Vertex colours at the head's own density (1.7 mm edges on the built-in face after `--detail`'s subdivision)
blur a photograph at 256 px, so a photo-textured subject (`synth --texture photo`) carries its colours
on the head subdivided once more, at the new vertices too. The surface is the same piecewise-planar one
(midpoints split each triangle into four in its plane), so images, masks and depths are the geometry's.
The file holds the colours in the numbering of the *template's* connectivity subdivided `levels` times
(base_vertices is the template's vertex count): the template-only floor paints the template with the
subject's own albedo from it (eval/template.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from ..morphable.subdivide import midpoint_levels, midpoint_vertices

FILE = "albedo.npz"


@dataclass
class DenseAlbedo:
    """Colours of a mesh's first `n_head` vertices on their faces `head_faces` subdivided `extra` times;
    the vertices after n_head (hair and torso solids) keep `rest_colors`."""

    head_faces: np.ndarray  # [F, 3] the head part's faces (vertex ids < n_head)
    n_head: int
    extra: int  # midpoint levels on top of the subject's head mesh
    colors: np.ndarray  # [V_L, 3] float32 in [0, 1], the subdivided head's vertices
    rest_colors: np.ndarray  # [V - n_head, 3] float32 colours of the other parts
    rest_faces: np.ndarray  # [G, 3] the other parts' faces (ids >= n_head, numbered as in the subject)

    def __post_init__(self):
        self.edges, self.dense_faces = midpoint_levels(self.head_faces, self.n_head, self.extra)
        n_dense = self.n_head + sum(len(e) for e in self.edges)
        if len(self.colors) != n_dense:
            raise ImavatarError(f"dense albedo: {len(self.colors)} colours for a head of {n_dense} vertices "
                                f"({self.n_head} subdivided {self.extra} time(s))")
        self.n_dense = n_dense

    def vertices(self, verts: np.ndarray) -> np.ndarray:
        """The subject's posed vertices [V, 3] -> the render mesh's [V_L + V - n_head, 3]."""
        return np.concatenate([midpoint_vertices(verts[:self.n_head], self.edges), verts[self.n_head:]])

    @property
    def faces(self) -> np.ndarray:
        """[F 4^extra + G, 3] the render mesh's faces."""
        return np.concatenate([self.dense_faces, self.rest_faces - self.n_head + self.n_dense])

    @property
    def render_colors(self) -> np.ndarray:
        """[V_L + V - n_head, 3] the render mesh's colours."""
        return np.concatenate([self.colors, self.rest_colors]).astype(np.float32)


def write_albedo(seq_dir: str | Path, colors: np.ndarray, levels: int, base_vertices: int) -> Path:
    """Store colours [V_L, 3] of the template (base_vertices) subdivided `levels` times; -> the file."""
    path = Path(seq_dir) / FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, levels=np.int64(levels), base_vertices=np.int64(base_vertices),
                        colors=np.rint(np.clip(colors, 0, 1) * 255).astype(np.uint8))
    tmp.replace(path)
    return path


def read_albedo(seq_dir: str | Path, faces: np.ndarray, n_vertices: int) -> DenseAlbedo | None:
    """The stored albedo of a sequence, for the template of `n_vertices` vertices and `faces` (None when the
    sequence has none); a file for another head or a damaged one is a one-line error."""
    path = Path(seq_dir) / FILE
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            levels, base, colors = int(z["levels"]), int(z["base_vertices"]), z["colors"]
    except (OSError, KeyError, ValueError) as e:
        raise ImavatarError(f"{path}: not a readable albedo file (levels, base_vertices, colors): {e}") from None
    if base != n_vertices:
        raise ImavatarError(f"{path}: the albedo is for a head of {base} vertices; this head has {n_vertices}")
    if colors.ndim != 2 or colors.shape[1] != 3 or levels < 0:
        raise ImavatarError(f"{path}: colors must be [V, 3] and levels >= 0, got {list(colors.shape)} and {levels}")
    return DenseAlbedo(np.asarray(faces, np.int64), n_vertices, levels, colors.astype(np.float32) / 255.0,
                       np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64))
