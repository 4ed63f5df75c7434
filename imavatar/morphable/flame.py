"""Reader for a user's own FLAME model (generic_model.pkl of FLAME 2020/2023, or a converted .npz).

FLAME ships as a Python-2 pickle whose arrays are partly chumpy objects and a
scipy sparse matrix. We never import chumpy or run pickled code: a restricted
unpickler resolves only numpy's array reconstruction and maps chumpy/scipy
classes to inert stand-ins that merely record their state; anything else is refused.
"""
from __future__ import annotations

import io
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from .spec import N_EXPR, PARENTS, HeadSpec

N_SHAPE_FLAME = 300  # FLAME's shapedirs hold 300 shape then 100 expression components

_NUMPY_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor"),
    ("__builtin__", "object"), ("builtins", "object"),
    ("_codecs", "encode"),  # protocol-2 pickles written by Python 3 encode bytes this way
}


class _Recorded:
    """Stand-in for a chumpy or scipy object: keeps the pickled state, runs nothing."""

    kind = "object"

    def __init__(self, *args, **kwargs):
        self.args = args

    def __setstate__(self, state):
        self.state = state


class _ChumpyStandIn(_Recorded):
    kind = "chumpy"


class _SparseStandIn(_Recorded):
    kind = "sparse"


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that only knows numpy arrays and inert chumpy/scipy stand-ins."""

    def find_class(self, module: str, name: str):
        if (module, name) in _NUMPY_GLOBALS:
            if name == "_reconstructor":
                return _safe_reconstructor
            return super().find_class(module, name)
        if module.split(".")[0] == "chumpy":
            return _ChumpyStandIn
        if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix", "coo_matrix"):
            return _SparseStandIn
        raise pickle.UnpicklingError(f"refusing to load global '{module}.{name}'")


def _safe_reconstructor(cls, base, state):
    # copyreg._reconstructor, limited to the classes find_class handed out
    if isinstance(cls, type) and issubclass(cls, _Recorded):
        return cls()
    if cls is np.ndarray:
        return np.ndarray.__new__(cls, (0,))
    raise pickle.UnpicklingError(f"refusing to reconstruct {cls!r}")


def restricted_load(data: bytes, source: str = "pickle"):
    """Unpickle `data` with the restricted unpickler; any refusal is an ImavatarError."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except ImavatarError:
        raise
    except Exception as err:  # a fuzzed or hostile file can fail in many ways
        raise ImavatarError(f"{source}: not a loadable FLAME pickle ({type(err).__name__}: {err})") from None


def _to_array(value, key: str, source: str) -> np.ndarray:
    """Plain array from a numpy array, chumpy stand-in or sparse stand-in."""
    if isinstance(value, _ChumpyStandIn):
        state = getattr(value, "state", None)
        if isinstance(state, dict) and "x" in state:
            return _to_array(state["x"], key, source)
        raise ImavatarError(f"{source}: field '{key}' is a chumpy object without an array ('x')")
    if isinstance(value, _SparseStandIn):
        return _sparse_to_dense(value, key, source)
    try:
        arr = np.asarray(value)
    except Exception:
        raise ImavatarError(f"{source}: field '{key}' is not an array") from None
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise ImavatarError(f"{source}: field '{key}' is not a numeric array")
    return arr


def _sparse_to_dense(value: _SparseStandIn, key: str, source: str) -> np.ndarray:
    state = getattr(value, "state", None)
    try:
        shape = tuple(int(s) for s in state["_shape"])
        data, indices, indptr = (np.asarray(state[k]) for k in ("data", "indices", "indptr"))
        dense = np.zeros(shape, dtype=np.float64)
        if state.get("format", "csc") == "csr":
            for r in range(shape[0]):
                dense[r, indices[indptr[r]:indptr[r + 1]]] = data[indptr[r]:indptr[r + 1]]
        else:
            for c in range(shape[1]):
                dense[indices[indptr[c]:indptr[c + 1]], c] = data[indptr[c]:indptr[c + 1]]
        return dense
    except Exception:
        raise ImavatarError(f"{source}: field '{key}' is a sparse matrix in an unknown layout") from None


_REQUIRED = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table")


def flame_to_spec(raw: dict, source: str, shape_params: np.ndarray | None = None,
                  landmarks: dict | None = None) -> HeadSpec:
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
    lmk = landmarks if landmarks is not None else {}
    if "lmk_faces" not in lmk:
        raise ImavatarError(f"{source}: no 68-point landmark embedding; put DECA's 'landmark_embedding.npy' "
                            "next to the model or pass landmarks=")
    return HeadSpec(
        v_template=template.astype(np.float32),
        faces=a["f"].astype(np.int64),
        expr_dirs=np.ascontiguousarray(sd[:, :, N_SHAPE_FLAME:N_SHAPE_FLAME + N_EXPR].transpose(0, 2, 1)).astype(np.float32),
        pose_dirs=np.ascontiguousarray(a["posedirs"].transpose(0, 2, 1)).astype(np.float32),
        weights=a["weights"].astype(np.float32),
        j_regressor=a["J_regressor"].astype(np.float32),
        lmk_faces=np.asarray(lmk["lmk_faces"], dtype=np.int64).reshape(68),
        lmk_bary=np.asarray(lmk["lmk_bary"], dtype=np.float32).reshape(68, 3),
        name=Path(source).stem,
    )


def _expect(arr: np.ndarray, shape: tuple, key: str, source: str) -> None:
    if tuple(arr.shape) != shape:
        raise ImavatarError(f"{source}: field '{key}' must have shape {list(shape)}, got {list(arr.shape)}")


def load_landmark_embedding(path: str | Path) -> dict:
    """DECA-style landmark_embedding.npy (full_lmk_faces_idx [1,68], full_lmk_bary_coords [1,68,3]) or our npz."""
    path = Path(path)
    try:
        obj = np.load(path, allow_pickle=True, encoding="latin1")
        obj = obj.item() if isinstance(obj, np.ndarray) and obj.dtype == object else obj
        if "full_lmk_faces_idx" in obj:
            return dict(lmk_faces=np.asarray(obj["full_lmk_faces_idx"]).reshape(-1)[:68],
                        lmk_bary=np.asarray(obj["full_lmk_bary_coords"]).reshape(-1, 3)[:68])
        return dict(lmk_faces=np.asarray(obj["lmk_faces"]), lmk_bary=np.asarray(obj["lmk_bary"]))
    except ImavatarError:
        raise
    except Exception as err:
        raise ImavatarError(f"{path}: not a landmark embedding ({type(err).__name__}: {err})") from None


def _read_model(path: str | Path, landmark_path: str | Path | None) -> tuple[dict, dict | None, Path]:
    """The raw FLAME arrays of a .pkl or .npz and its landmark embedding (None when there is none)."""
    path = Path(path)
    if not path.is_file():
        raise ImavatarError(f"{path}: FLAME model file not found")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                raw = {k: z[k] for k in z.files}
        except Exception as err:
            raise ImavatarError(f"{path}: not a readable .npz ({type(err).__name__})") from None
    else:
        raw = restricted_load(path.read_bytes(), source=str(path))
    landmarks = None
    if isinstance(raw, dict) and raw.get("lmk_faces") is not None:
        landmarks = dict(lmk_faces=raw["lmk_faces"], lmk_bary=raw["lmk_bary"])
    else:
        candidates = [landmark_path] if landmark_path else [
            path.parent / "landmark_embedding.npy", path.parent / "landmark_embedding.npz"]
        for cand in candidates:
            if cand is not None and Path(cand).is_file():
                landmarks = load_landmark_embedding(cand)
                break
    return raw, landmarks, path


def load_flame(path: str | Path, shape_params: np.ndarray | None = None,
               landmark_path: str | Path | None = None) -> HeadSpec:
    """Load generic_model.pkl (FLAME 2020/2023) or a converted .npz into a HeadSpec."""
    raw, landmarks, path = _read_model(path, landmark_path)
    return flame_to_spec(raw, str(path), shape_params=shape_params, landmarks=landmarks)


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
    raw, landmarks, path = _read_model(path, landmark_path)
    spec = flame_to_spec(raw, str(path), landmarks=landmarks)  # validates shapedirs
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
