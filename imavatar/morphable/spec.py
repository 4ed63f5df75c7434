"""HeadSpec: the arrays that define a FLAME-structured morphable head.

A spec is plain numpy, in FLAME's own units (metres) and rest pose, unscaled.
`MorphableHead` (head.py) turns it into a torch module; the FLAME reader
(flame.py) and the procedural head (builtin.py) both produce one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ImavatarError, require

JOINT_NAMES = ("global", "neck", "jaw", "eye_l", "eye_r")
PARENTS = np.array([-1, 0, 1, 1, 1], dtype=np.int64)
N_JOINTS = 5
N_EXPR = 50
N_POSE = 15  # 5 joints x axis-angle
N_POSE_FEATURES = 36  # (R_j - I) of the 4 non-root joints, 4 x 9
N_LANDMARKS = 68
SPACE_SUBJECT = "builtin:space"  # the built-in identity space (builtin/shape_space.py)


@dataclass
class HeadSpec:
    """Arrays of a morphable head. V vertices, F faces."""

    v_template: np.ndarray  # [V, 3] float, rest pose, zero expression, metres
    faces: np.ndarray  # [F, 3] int
    expr_dirs: np.ndarray  # [V, 50, 3] expression blendshapes E (per unit coefficient)
    pose_dirs: np.ndarray  # [V, 36, 3] pose correctives P (per pose feature)
    weights: np.ndarray  # [V, 5] skinning weights W, non-negative, rows sum to 1
    j_regressor: np.ndarray  # [5, V] joint regressor, rows sum to 1
    lmk_faces: np.ndarray | None  # [68] int, face index of each landmark (None: no embedding)
    lmk_bary: np.ndarray | None  # [68, 3] barycentric coordinates in that face
    colors: np.ndarray | None = None  # [V, 3] float in [0, 1] vertex colours (albedo)
    parents: np.ndarray = field(default_factory=lambda: PARENTS.copy())  # [5]
    name: str = "head"
    landmark_note: str = ""  # without an embedding: why (which files were looked for)

    @property
    def has_landmarks(self) -> bool:
        return self.lmk_faces is not None

    def missing_landmarks(self, needed_by: str = "this") -> str:
        """One line saying that `needed_by` needs a landmark embedding this head lacks."""
        why = self.landmark_note or "it has no 68-point landmark embedding"
        return f"head '{self.name}': {needed_by} needs 68 landmarks, but {why}"

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    def validate(self) -> None:
        """Check every array's shape and values; raise one clear error otherwise."""
        V = self.v_template.shape[0] if self.v_template.ndim == 2 else -1
        expect = {
            "v_template": (V, 3),
            "expr_dirs": (V, N_EXPR, 3),
            "pose_dirs": (V, N_POSE_FEATURES, 3),
            "weights": (V, N_JOINTS),
            "j_regressor": (N_JOINTS, V),
        }
        require((self.lmk_faces is None) == (self.lmk_bary is None),
                f"head '{self.name}': fields 'lmk_faces' and 'lmk_bary' come together (both or neither)")
        if self.has_landmarks:
            expect["lmk_bary"] = (N_LANDMARKS, 3)
        require(V > 0, f"head '{self.name}': v_template must be [V, 3], got {self.v_template.shape}")
        for key, shape in expect.items():
            arr = getattr(self, key)
            require(
                tuple(arr.shape) == shape,
                f"head '{self.name}': field '{key}' must have shape {list(shape)}, got {list(arr.shape)}",
            )
            require(np.isfinite(arr).all(), f"head '{self.name}': field '{key}' contains NaN or inf")
        require(
            self.faces.ndim == 2 and self.faces.shape[1] == 3,
            f"head '{self.name}': field 'faces' must be [F, 3], got {list(self.faces.shape)}",
        )
        require(
            self.faces.min() >= 0 and self.faces.max() < V,
            f"head '{self.name}': field 'faces' indexes vertices outside [0, {V})",
        )
        if self.has_landmarks:
            require(
                tuple(self.lmk_faces.shape) == (N_LANDMARKS,),
                f"head '{self.name}': field 'lmk_faces' must have shape [68], got {list(self.lmk_faces.shape)}",
            )
            require(
                self.lmk_faces.min() >= 0 and self.lmk_faces.max() < len(self.faces),
                f"head '{self.name}': field 'lmk_faces' indexes faces outside [0, {len(self.faces)})",
            )
        require(
            (self.weights >= -1e-6).all() and np.allclose(self.weights.sum(1), 1.0, atol=1e-4),
            f"head '{self.name}': field 'weights' must be non-negative with rows summing to 1",
        )
        require(
            tuple(self.parents.shape) == (N_JOINTS,) and list(self.parents) == list(PARENTS),
            f"head '{self.name}': field 'parents' must be {list(PARENTS)} (global, neck, jaw, eye_l, eye_r)",
        )
        if self.colors is not None:
            require(
                tuple(self.colors.shape) == (V, 3),
                f"head '{self.name}': field 'colors' must have shape [{V}, 3], got {list(self.colors.shape)}",
            )

    # -- persistence (the checkpoint stores the spec so a run is self-contained) --
    def to_arrays(self) -> dict:
        out = {k: getattr(self, k) for k in (
            "v_template", "faces", "expr_dirs", "pose_dirs", "weights", "j_regressor", "parents")}
        if self.has_landmarks:
            out["lmk_faces"], out["lmk_bary"] = self.lmk_faces, self.lmk_bary
        else:
            out["landmark_note"] = np.array(self.landmark_note)
        if self.colors is not None:
            out["colors"] = self.colors
        out["name"] = np.array(self.name)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict, source: str = "head") -> "HeadSpec":
        keys = ("v_template", "faces", "expr_dirs", "pose_dirs", "weights", "j_regressor")
        if "landmark_note" not in arrays:  # a head without landmarks says so; others must carry them
            keys += ("lmk_faces", "lmk_bary")
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise ImavatarError(f"{source}: head spec is missing field(s) {missing}")
        f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
        return cls(
            v_template=f32(arrays["v_template"]),
            faces=np.asarray(arrays["faces"], dtype=np.int64),
            expr_dirs=f32(arrays["expr_dirs"]),
            pose_dirs=f32(arrays["pose_dirs"]),
            weights=f32(arrays["weights"]),
            j_regressor=f32(arrays["j_regressor"]),
            lmk_faces=np.asarray(arrays["lmk_faces"], dtype=np.int64) if "lmk_faces" in arrays else None,
            lmk_bary=f32(arrays["lmk_bary"]) if "lmk_bary" in arrays else None,
            colors=f32(arrays["colors"]) if arrays.get("colors") is not None else None,
            parents=np.asarray(arrays.get("parents", PARENTS), dtype=np.int64),
            name=str(arrays.get("name", source)),
            landmark_note=str(arrays.get("landmark_note", "")),
        )

    def save_npz(self, path: str | Path) -> None:
        np.savez_compressed(path, **self.to_arrays())

    @classmethod
    def load_npz(cls, path: str | Path) -> "HeadSpec":
        path = Path(path)
        if not path.is_file():
            raise ImavatarError(f"{path}: head spec file not found")
        with np.load(path, allow_pickle=False) as z:
            return cls.from_arrays({k: z[k] for k in z.files}, source=str(path))
