"""Edge-collapse decimation of a closed triangle mesh towards a target edge-length field.

Marching cubes gives nearly uniform triangles; a head needs ~2 mm edges at the
lips and eyelids but ~9 mm over the scalp. Short edges (relative to the target
length at their midpoint) are collapsed in rounds. Each round picks a set of
edges no two of which touch the same triangle (so every check made on the
old mesh stays valid), rejects collapses that would break the surface (link
condition, flipped or degenerate triangles, overlong new edges), moves the kept
vertex to the midpoint and removes the two vanished triangles.
Everything is vectorised over the edges of a round.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.sparse import coo_matrix

from .sdf import norm

Field = Callable[[np.ndarray], np.ndarray]  # [N, 3] -> [N]


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Undirected edges [E, 2] (sorted pairs) of a triangle list [F, 3]."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    n = int(faces.max()) + 1
    key = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1])  # one integer per pair: fast unique
    return np.stack([key // n, key % n], 1)


def _adjacency(n: int, edges: np.ndarray):
    i, j = edges[:, 0], edges[:, 1]
    A = coo_matrix((np.ones(2 * len(i), dtype=np.int8), (np.r_[i, j], np.r_[j, i])), shape=(n, n))
    return A.tocsr()


def _normals(tri: np.ndarray) -> np.ndarray:
    """Unnormalised normals [T, 3] of triangles given as vertex positions [T, 3, 3]."""
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def _validate(verts, faces, A, degree, ea, eb, goal):
    """Which of the independent collapses (ea[i], eb[i]) to their midpoints keep the surface sound.

    goal: [len(ea)] target edge length around each collapse.
    """
    n = len(verts)
    # link condition: the two endpoints share exactly their two opposite vertices
    common = np.asarray(A[ea].multiply(A[eb]).sum(1)).ravel()
    ok = (common == 2) & (degree[ea] + degree[eb] - 4 >= 4)
    new = 0.5 * (verts[ea] + verts[eb])
    # every triangle touches at most one of these edges: find it, and test the moved triangles
    owner = np.full(n, -1)
    owner[ea] = np.arange(ea.size)
    owner[eb] = np.arange(ea.size)
    face_owner = owner[faces].max(1)
    touched = np.flatnonzero(face_owner >= 0)
    f_t, k_t = faces[touched], face_owner[touched]
    is_end = (f_t == ea[k_t][:, None]) | (f_t == eb[k_t][:, None])
    survives = is_end.sum(1) == 1  # triangles holding both endpoints vanish
    k_s, end_s = k_t[survives], is_end[survives]
    old_tri = verts[f_t[survives]]
    new_tri = np.where(end_s[:, :, None], new[k_s][:, None, :], old_tri)
    n_old, n_new = _normals(old_tri), _normals(new_tri)
    area_old, area_new = norm(n_old), norm(n_new)
    tiny = 1e-3 * goal[k_s] ** 2
    cos = (n_old * n_new).sum(-1) / np.maximum(area_old * area_new, 1e-30)
    # a sliver's normal means nothing, and a sliver that stays one is no worse
    flipped = (cos < 0.5) & (area_old > tiny)
    degenerate = (area_new < tiny) & (area_new < area_old)
    # new edges may not exceed 1.6 targets, unless the old ones were already that long
    longest = np.max(np.where(end_s, 0.0, norm(new_tri - new[k_s][:, None, :])), axis=1)
    old_end = np.where(end_s[:, :, None], old_tri, 0.0).sum(1)
    old_longest = np.max(np.where(end_s, 0.0, norm(old_tri - old_end[:, None, :])), axis=1)
    limit = np.maximum(1.6 * goal[k_s], 1.05 * old_longest)
    bad = flipped | degenerate | (longest > limit)
    ok &= np.bincount(k_s[bad], minlength=ea.size) == 0
    return ok


def collapse_round(verts: np.ndarray, faces: np.ndarray, goal_v: np.ndarray, target: Field,
                   ratio: float, refused: set, passes: int = 6) -> tuple[np.ndarray, np.ndarray, int]:
    """One round of independent edge collapses. Returns new verts, faces and the count done.

    goal_v [V] holds the target length at each vertex and is updated in place.

    Within a round, a few passes each pick the locally shortest candidates among edges
    whose endpoints are not next to an already accepted collapse, and validate them.
    `refused` holds the edges (keys a * V + b) refused before; they are not retried, so
    they cannot keep blocking their neighbourhood.
    """
    n = len(verts)
    edges = unique_edges(faces)
    a, b = edges[:, 0], edges[:, 1]
    length = norm(verts[a] - verts[b])
    goal = 0.5 * (goal_v[a] + goal_v[b])
    keys = a * n + b
    cand = length < ratio * goal
    if refused:
        cand &= ~np.isin(keys, np.fromiter(refused, dtype=np.int64))
    if not cand.any():
        return verts, faces, 0
    # unique priorities: shortest relative length first, ties broken by edge index
    prio = length / goal + np.arange(len(edges)) * (1e-9 / len(edges))
    A = _adjacency(n, edges)
    degree = np.asarray(A.sum(1)).ravel()
    blocked = np.zeros(n, dtype=bool)  # accepted endpoints and their neighbours
    acc_a, acc_b = [], []
    for _ in range(passes):
        active = cand & ~blocked[a] & ~blocked[b]
        if not active.any():
            break
        p_act = np.where(active, prio, np.inf)
        m1 = np.full(n, np.inf)
        np.minimum.at(m1, a, p_act)
        np.minimum.at(m1, b, p_act)
        m2 = m1.copy()  # smallest active priority within one ring of each vertex
        np.minimum.at(m2, a, m1[b])
        np.minimum.at(m2, b, m1[a])
        sel = np.flatnonzero(active & (prio == m2[a]) & (prio == m2[b]))
        ok = _validate(verts, faces, A, degree, a[sel], b[sel], goal[sel])
        cand[sel] = False  # decided either way for this round
        refused.update(keys[sel[~ok]].tolist())
        sel = sel[ok]
        acc_a.append(a[sel])
        acc_b.append(b[sel])
        ends = np.zeros(n, dtype=bool)
        ends[a[sel]] = ends[b[sel]] = True
        blocked |= ends
        blocked[b[ends[a]]] = True
        blocked[a[ends[b]]] = True
    ea, eb = np.concatenate(acc_a), np.concatenate(acc_b)
    if ea.size == 0:
        return verts, faces, 0
    verts = verts.copy()
    # midpoints stay within ~curvature * length^2 / 8 of the surface: the caller projects at the end
    verts[ea] = 0.5 * (verts[ea] + verts[eb])
    goal_v[ea] = target(verts[ea])
    remap = np.arange(n)
    remap[eb] = ea
    faces = remap[faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    return verts, faces[keep], int(ea.size)


def compact(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices and renumber."""
    used = np.unique(faces)
    remap = np.full(len(verts), -1)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]


def decimate(verts: np.ndarray, faces: np.ndarray, target: Field,
             ratio: float = 0.8, max_rounds: int = 40, min_rate: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges shorter than ratio * target(midpoint) until (almost) none can be.

    Stops when a round removes fewer than min_rate of the vertices: the last few
    candidates cost many rounds and barely change the mesh.

    verts [V, 3], faces [F, 3] of a closed manifold mesh. Collapsed vertices sit at edge
    midpoints, slightly off a curved surface: project them back afterwards. Returns the
    decimated (compacted) mesh.
    """
    refused: set = set()
    goal_v = target(verts)
    for _ in range(max_rounds):
        verts, faces, done = collapse_round(verts, faces, goal_v, target, ratio, refused)
        if done <= min_rate * len(faces) / 2:  # a closed mesh has about F / 2 vertices
            break
    return compact(verts, faces)
