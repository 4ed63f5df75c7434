"""Mesh helpers shared by the GPU path and its CPU reference (pure numpy; vertex normals: imavatar.mesh_utils)."""
from __future__ import annotations

import numpy as np


def corner_pairs(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """For every vertex, the other two corners of each face around it, ordered so that
    cross(p_a - p_v, p_b - p_v) is that face's (area-weighted) normal.

    -> ranges [V, 2] (start, count) into pairs [sum of counts, 2] (a, b), grouped by vertex
    in the order of the faces (a fixed order keeps the GPU sum deterministic).
    """
    faces = np.asarray(faces, np.int64)
    v = faces.reshape(-1)  # corner k of face f -> vertex
    a = np.roll(faces, -1, axis=1).reshape(-1)  # next corner
    b = np.roll(faces, -2, axis=1).reshape(-1)  # the one after
    order = np.argsort(v, kind="stable")
    counts = np.bincount(v, minlength=num_vertices)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ranges = np.stack([starts, counts], 1).astype(np.int32)
    pairs = np.stack([a[order], b[order]], 1).astype(np.int32)
    return ranges, pairs


def first_copies(copies: np.ndarray, num_vertices: int) -> np.ndarray:
    """copies [D]: the mesh vertex each drawn vertex copies (UV charts split vertices at seams)
    -> [V] the first drawn vertex copying each mesh vertex."""
    values, first = np.unique(np.asarray(copies, np.int64), return_index=True)
    if len(values) != num_vertices or values[0] != 0 or values[-1] != num_vertices - 1:
        raise ValueError(f"every one of the {num_vertices} mesh vertices needs a drawn copy, {len(values)} have one")
    return first


def copied_corner_pairs(faces: np.ndarray, num_vertices: int, copies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """corner_pairs for drawn vertices that copy mesh vertices (copies [D]): each copy gets the faces
    around its mesh vertex, their corners named by first copies, so all copies of a vertex sum the
    same terms in the same order (the same normal, bit for bit). -> ranges [D, 2], pairs [P, 2]"""
    ranges, pairs = corner_pairs(faces, num_vertices)
    return ranges[copies], first_copies(copies, num_vertices)[pairs].astype(np.int32)


def texel_layout(n: int, width: int = 1024) -> tuple[int, int]:
    """(W, H) = (width, rows) of a 2D texture holding n items at texel (i % W, i // W)."""
    return width, max(1, -(-n // width))


def pack_texels(values: np.ndarray, width: int = 1024) -> tuple[np.ndarray, tuple[int, int]]:
    """values [N, C] -> zero-padded [H * W, C] in texel order, and (W, H)."""
    n = values.shape[0]
    W, H = texel_layout(n, width)
    out = np.zeros((W * H,) + values.shape[1:], values.dtype)
    out[:n] = values
    return out, (W, H)


def closed_orientation(vertices: np.ndarray, faces: np.ndarray) -> int:
    """+1: closed, consistently oriented, every part facing outward (counter-clockwise seen
    from outside); -1: the same, every part inward; 0: open, inconsistent or mixed (back
    faces may be visible).

    Closed and consistent: every directed edge exactly once and its reverse once. Each
    connected part (a head and its eyeballs) must enclose a volume of the same sign.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, np.int64)
    n = int(faces.max()) + 1
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    uniq, counts = np.unique(key, return_counts=True)
    if (counts != 1).any() or not np.isin(rev, uniq).all():
        return 0
    graph = coo_matrix((np.ones(len(directed)), (directed[:, 0], directed[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    v = np.asarray(vertices, np.float64)[faces]
    volume = np.einsum("fi,fi->f", v[:, 0], np.cross(v[:, 1], v[:, 2])) / 6  # signed tetrahedra from the origin
    part_volume = np.bincount(label[faces[:, 0]], weights=volume)
    part_volume = part_volume[np.bincount(label[faces[:, 0]]) > 0]
    if (part_volume > 0).all():
        return 1
    if (part_volume < 0).all():
        return -1
    return 0
