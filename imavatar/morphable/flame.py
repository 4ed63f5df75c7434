"""Reader for a user's own FLAME model (generic_model.pkl of FLAME 2020/2023, or a converted .npz).

FLAME ships as a Python-2 pickle whose arrays are partly chumpy objects and a
scipy sparse matrix, and DECA's 68-point landmark embedding is a pickled dict.
Both are read with the restricted unpickler of safe_pickle.py: chumpy is never
imported and no pickled code runs. Posing needs no landmarks; a head without an
embedding says which files were looked for when something needs them.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from .safe_pickle import ChumpyStandIn, SparseStandIn, read_untrusted, restricted_load
from .spec import N_EXPR, PARENTS, HeadSpec

__all__ = ["load_flame", "load_flame_shape_space", "load_landmark_embedding", "restricted_load", "with_shape"]

N_SHAPE_FLAME = 300  # FLAME's shapedirs hold 300 shape then 100 expression components


def _to_array(value, key: str, source: str) -> np.ndarray:
    """Plain array from a numpy array, chumpy stand-in or sparse stand-in."""
    if isinstance(value, ChumpyStandIn):
        state = getattr(value, "state", None)
        if isinstance(state, dict) and "x" in state:
            return _to_array(state["x"], key, source)
        raise ImavatarError(f"{source}: field '{key}' is a chumpy object without an array ('x')")
    if isinstance(value, SparseStandIn):
        return _sparse_to_dense(value, key, source)
    try:
        arr = np.asarray(value)
    except Exception:
        raise ImavatarError(f"{source}: field '{key}' is not an array") from None
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise ImavatarError(f"{source}: field '{key}' is not a numeric array")
    return arr


def _sparse_to_dense(value: SparseStandIn, key: str, source: str) -> np.ndarray:
    state = getattr(value, "state", None)
    fmt = getattr(value, "format", "csc")
    try:
        shape = tuple(int(s) for s in state["_shape"])
        dense = np.zeros(shape, dtype=np.float64)
        data = np.asarray(state["data"])
        if fmt == "coo":
            np.add.at(dense, (np.asarray(state["row"]), np.asarray(state["col"])), data)
            return dense
        indices, indptr = np.asarray(state["indices"]), np.asarray(state["indptr"])
        for k in range(len(indptr) - 1):
            sl = slice(indptr[k], indptr[k + 1])
            if fmt == "csr":
                dense[k, indices[sl]] = data[sl]
            else:
                dense[indices[sl], k] = data[sl]
        return dense
    except Exception:
        raise ImavatarError(f"{source}: field '{key}' is a sparse {fmt} matrix in an unknown layout") from None


_REQUIRED = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table")


def flame_to_spec(raw: dict, source: str, shape_params: np.ndarray | None = None,
                  landmarks: dict | None = None, landmark_note: str = "") -> HeadSpec:
    """Turn FLAME's raw arrays into a HeadSpec: shape baked into the template, 50 expressions."""
    if not isinstance(raw, dict):
        raise ImavatarError(f"{source}: expected a dict of FLAME arrays, got {type(raw).__name__}")
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise ImavatarError(f"{source}: missing FLAME field(s) {missing}")
    a = {k: _to_array(raw[k], k, source) for k in _REQUIRED}
    V = a["v_template"].shape[0]
    _expect(a["v_template"], (V, 3), "v_template", source)
    sd = a["shapedirs"]
    if sd.ndim != 3 or sd.shape[:2] != (V, 3) or sd.shape[2] < N_SHAPE_FLAME + N_EXPR:
        raise ImavatarError(f"{source}: field 'shapedirs' must be [{V}, 3, >= {N_SHAPE_FLAME + N_EXPR}], "
                            f"got {list(sd.shape)}")
    _expect(a["posedirs"], (V, 3, 36), "posedirs", source)
    _expect(a["J_regressor"], (5, V), "J_regressor", source)
    _expect(a["weights"], (V, 5), "weights", source)
    parents = np.asarray(a["kintree_table"])[0].astype(np.int64)
    parents[0] = -1  # FLAME stores the root's parent as uint32 max
    if list(parents) != list(PARENTS):
        raise ImavatarError(f"{source}: field 'kintree_table' parents {list(parents)} differ from FLAME's {list(PARENTS)}")

    template = a["v_template"].astype(np.float64)
    if shape_params is not None:
        betas = np.asarray(shape_params, dtype=np.float64).reshape(-1)[:N_SHAPE_FLAME]
        template = template + sd[:, :, :len(betas)] @ betas
    # posing needs no landmarks; keypoint metrics, tracking and training say so when they need them
    lmk = landmarks if landmarks is not None else {}
    note = "" if "lmk_faces" in lmk else (landmark_note or f"{source} has no 68-point landmark embedding")
    return HeadSpec(
        v_template=template.astype(np.float32),
        faces=a["f"].astype(np.int64),
        expr_dirs=np.ascontiguousarray(sd[:, :, N_SHAPE_FLAME:N_SHAPE_FLAME + N_EXPR].transpose(0, 2, 1)).astype(np.float32),
        pose_dirs=np.ascontiguousarray(a["posedirs"].transpose(0, 2, 1)).astype(np.float32),
        weights=a["weights"].astype(np.float32),
        j_regressor=a["J_regressor"].astype(np.float32),
        lmk_faces=np.asarray(lmk["lmk_faces"], dtype=np.int64).reshape(68) if not note else None,
        lmk_bary=np.asarray(lmk["lmk_bary"], dtype=np.float32).reshape(68, 3) if not note else None,
        name=Path(source).stem,
        landmark_note=note,
    )


def _expect(arr: np.ndarray, shape: tuple, key: str, source: str) -> None:
    if tuple(arr.shape) != shape:
        raise ImavatarError(f"{source}: field '{key}' must have shape {list(shape)}, got {list(arr.shape)}")


LANDMARK_FILES = ("landmark_embedding.npy", "landmark_embedding.npz")  # looked for next to the model


def load_landmark_embedding(path: str | Path) -> dict:
    """DECA's landmark_embedding.npy (a pickled dict: full_lmk_faces_idx [1, 68],
    full_lmk_bary_coords [1, 68, 3]), read through the restricted unpickler, or our
    .npz (lmk_faces [68], lmk_bary [68, 3]) -> {lmk_faces, lmk_bary}."""
    path = Path(path)
    obj = read_untrusted(path, "landmark embedding")
    if not isinstance(obj, dict):
        raise ImavatarError(f"{path}: expected a dict of landmark arrays, got {type(obj).__name__}")
    if "full_lmk_faces_idx" in obj:
        faces, bary = obj["full_lmk_faces_idx"], obj.get("full_lmk_bary_coords")
    elif "lmk_faces" in obj:
        faces, bary = obj["lmk_faces"], obj.get("lmk_bary")
    elif "lmk_face_idx" in obj:  # FLAME's flame_static_embedding.pkl: 51 contour-free points
        raise ImavatarError(f"{path}: FLAME's static embedding has {np.asarray(obj['lmk_face_idx']).size} landmarks "
                            "without the jaw contour; the 68-point embedding is DECA's landmark_embedding.npy")
    else:
        raise ImavatarError(f"{path}: no landmark arrays (expected 'full_lmk_faces_idx' and 'full_lmk_bary_coords' "
                            f"as in DECA's file, or 'lmk_faces' and 'lmk_bary'); keys: {sorted(map(str, obj))[:8]}")
    faces = _to_array(faces, "landmark faces", str(path)).reshape(-1)
    bary = _to_array(bary, "landmark barycentric coordinates", str(path))
    if len(faces) < 68 or bary.size < 68 * 3 or bary.shape[-1] != 3:
        raise ImavatarError(f"{path}: expected 68 landmark faces and [68, 3] barycentric coordinates, "
                            f"got {len(faces)} faces and shape {list(bary.shape)}")
    bary = bary.reshape(-1, 3)[:68]
    if not (np.isfinite(bary).all() and (faces[:68] >= 0).all()):
        raise ImavatarError(f"{path}: landmark faces must be >= 0 and barycentric coordinates finite")
    return dict(lmk_faces=faces[:68].astype(np.int64), lmk_bary=bary.astype(np.float32))


def _read_model(path: str | Path, landmark_path: str | Path | None) -> tuple[dict, dict | None, Path, str]:
    """The raw FLAME arrays of a .pkl or .npz, its landmark embedding (None when there is none)
    and, without one, a note naming the files looked for."""
    path = Path(path)
    raw = read_untrusted(path, "FLAME model")
    if isinstance(raw, dict) and raw.get("lmk_faces") is not None:
        return raw, dict(lmk_faces=raw["lmk_faces"], lmk_bary=raw["lmk_bary"]), path, ""
    if landmark_path is not None:
        return raw, load_landmark_embedding(landmark_path), path, ""
    candidates = [path.parent / name for name in LANDMARK_FILES]
    for cand in candidates:
        if cand.is_file():
            return raw, load_landmark_embedding(cand), path, ""
    note = f"no landmark embedding was found (looked for {' and '.join(str(c) for c in candidates)}; DECA's file)"
    return raw, None, path, note


def load_flame(path: str | Path, shape_params: np.ndarray | None = None,
               landmark_path: str | Path | None = None) -> HeadSpec:
    """Load generic_model.pkl (FLAME 2020/2023) or a converted .npz into a HeadSpec."""
    raw, landmarks, path, note = _read_model(path, landmark_path)
    return flame_to_spec(raw, str(path), shape_params=shape_params, landmarks=landmarks, landmark_note=note)


def load_flame_shape_space(path: str | Path, n_shape: int = 100,
                           landmark_path: str | Path | None = None) -> tuple[HeadSpec, np.ndarray]:
    """The FLAME head with zero shape and its first `n_shape` (<= 300) identity components.

    -> (spec, shape_dirs [V, n_shape, 3], metres per unit coefficient). The head of
    coefficients beta is `with_shape(spec, shape_dirs, beta)`, the same head as
    `load_flame(path, shape_params=beta)`; HeadSpec itself carries no shape space, so
    checkpoints stay the size they were.
    """
    if not 0 <= int(n_shape) <= N_SHAPE_FLAME:
        raise ImavatarError(f"{path}: number of shape components must be in [0, {N_SHAPE_FLAME}], got {n_shape}")
    raw, landmarks, path, note = _read_model(path, landmark_path)
    spec = flame_to_spec(raw, str(path), landmarks=landmarks, landmark_note=note)  # validates shapedirs
    sd = _to_array(raw["shapedirs"], "shapedirs", str(path))[:, :, :int(n_shape)]  # [V, 3, S]
    return spec, np.ascontiguousarray(sd.transpose(0, 2, 1), dtype=np.float32)


def with_shape(spec: HeadSpec, shape_dirs: np.ndarray, shape_params: np.ndarray) -> HeadSpec:
    """spec with `shape_params` [S] along `shape_dirs` [V, S, 3] baked into its template.

    Joints follow, as MorphableHead regresses them from the template.
    """
    beta = np.asarray(shape_params, dtype=np.float64).reshape(-1)
    if shape_dirs.ndim != 3 or shape_dirs.shape[0] != spec.num_vertices or shape_dirs.shape[2] != 3 \
            or len(beta) != shape_dirs.shape[1]:
        raise ImavatarError(f"head '{spec.name}': shape_dirs must be [{spec.num_vertices}, S, 3] with S = "
                            f"{len(beta)} shape parameters, got {list(shape_dirs.shape)}")
    template = spec.v_template.astype(np.float64) + np.einsum("vsd,s->vd", shape_dirs.astype(np.float64), beta)
    return replace(spec, v_template=template.astype(np.float32))
