"""The built-in identity space: a FLAME-style linear shape basis over registered subjects.

Subjects BUILD_SUBJECTS are registered to subject 0's topology (registration.py)
and their rest templates reduced by PCA: the mean template plus `shape_dirs`
[V, S, 3], scaled so that the coefficients of the subjects are about N(0, 1), as
FLAME's betas. The space's head carries subject 0's rig, expressions, landmark
embedding and colours on the mean template; like FLAME, a shape only moves the
template, and MorphableHead regresses the joints from the shaped template.

Subjects outside BUILD_SUBJECTS (builtin:K for K >= 1000, say) are people the
space has never seen. The space is cached on disk (cache.py), keyed by the
generator's code version, so a process loads it in milliseconds instead of
registering a few hundred heads.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from ...errors import ImavatarError
from ..flame import with_shape
from ..spec import SPACE_SUBJECT, HeadSpec
from .assemble import build_builtin_head
from .cache import load_or_build
from .registration import registered_surface

BUILD_SUBJECTS = range(1, 201)  # the people the space is made of
N_COMPONENTS = 30
# prior weight on sum beta^2 when preprocess fits the space to detected landmarks (mapped to the
# head's convention by preprocess/builtin_landmarks.npz). Chosen on training-range subjects 3, 101
# and 199 (not used by that calibration), mean template error 1e-3: 2.87, 3e-3: 2.72, 1e-2: 2.70,
# 3e-2: 2.76, 1e-1: 2.82 mm (no shape: 2.86 mm); the face mesh's remaining per-subject error
# (1.8 px RMS against 3.5 px of identity) keeps a weak prior from paying off
FIT_PRIOR = 1e-2
GENERATOR_VERSION = 1  # with a hash of this package's sources: any change to the generator rebuilds the cache


@dataclass(frozen=True)
class ShapeSpace:
    head: HeadSpec  # the mean head (shape 0)
    shape_dirs: np.ndarray  # [V, S, 3] metres per unit coefficient
    explained: np.ndarray  # [S] fraction of the subjects' shape variance each component explains

    @property
    def n_shape(self) -> int:
        return int(self.shape_dirs.shape[1])

    def shaped(self, shape_params: np.ndarray | None = None) -> HeadSpec:
        """The head of coefficients shape_params [n] (n may exceed S when the extra values are zero,
        as in a dataset's 100 shape_params; None: the mean head)."""
        beta = self.coefficients_from(shape_params)
        return with_shape(self.head, self.shape_dirs, beta)

    def coefficients_from(self, shape_params: np.ndarray | None) -> np.ndarray:
        """shape_params [n] -> [S]: truncated or zero-padded; nonzero values beyond S are an error."""
        beta = np.zeros(self.n_shape)
        if shape_params is None:
            return beta
        values = np.asarray(shape_params, dtype=np.float64).reshape(-1)
        if not np.isfinite(values).all():
            raise ImavatarError(f"{SPACE_SUBJECT}: shape_params contain NaN or inf")
        if np.abs(values[self.n_shape:]).max(initial=0.0) > 0:
            raise ImavatarError(f"{SPACE_SUBJECT}: shape_params has nonzero values beyond the space's "
                                f"{self.n_shape} components")
        beta[:min(len(values), self.n_shape)] = values[:self.n_shape]
        return beta

    def fit(self, verts: np.ndarray) -> np.ndarray:
        """Least-squares coefficients [S] of a template [V, 3] in correspondence with the space."""
        A = self.shape_dirs.transpose(0, 2, 1).reshape(-1, self.n_shape).astype(np.float64)  # [V*3, S]
        b = (np.asarray(verts, np.float64) - self.head.v_template).reshape(-1)
        return np.linalg.lstsq(A, b, rcond=None)[0]


def registered_head(k: int) -> HeadSpec:
    """Subject k on subject 0's topology, with subject 0's rig (joints follow the template)."""
    base = build_builtin_head(0)
    return replace(base, v_template=registered_surface(k).verts.astype(np.float32), name=f"builtin:{k}:registered")


def pca(X: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows X [N, D] -> mean [D], components [n, D] scaled by their standard deviation, explained [n].

    Each component's sign puts its largest entry positive, so the basis is deterministic.
    """
    mean = X.mean(0)
    _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
    n = min(n, len(s))
    sign = np.sign(vt[np.arange(n), np.abs(vt[:n]).argmax(1)])
    comps = vt[:n] * (sign * s[:n] / np.sqrt(max(len(X) - 1, 1)))[:, None]
    return mean, comps, (s[:n] ** 2) / max((s ** 2).sum(), 1e-30)


def build_shape_space(subjects=None, n_components: int | None = None) -> ShapeSpace:
    """Register `subjects` (default BUILD_SUBJECTS) and reduce them to a ShapeSpace (no cache)."""
    subjects = BUILD_SUBJECTS if subjects is None else subjects
    n_components = N_COMPONENTS if n_components is None else n_components
    base = build_builtin_head(0)
    from tqdm import tqdm  # a cold build takes minutes; later processes read the disk cache

    X = np.stack([registered_surface(int(k)).verts.reshape(-1)  # [N, V*3]
                  for k in tqdm(subjects, desc="identity space (built once, then cached)", unit="head",
                                leave=False, disable=len(subjects) < 20)])
    mean, comps, explained = pca(X, n_components)
    V = base.num_vertices
    head = replace(base, v_template=mean.reshape(V, 3).astype(np.float32), name=SPACE_SUBJECT)
    dirs = comps.reshape(len(comps), V, 3).transpose(1, 0, 2)
    return ShapeSpace(head, np.ascontiguousarray(dirs, dtype=np.float32), explained)


def generator_version() -> str:
    """GENERATOR_VERSION and a digest of the sources that make the heads and the space."""
    h = hashlib.sha256(str(GENERATOR_VERSION).encode())
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + path.read_bytes())
    return f"{GENERATOR_VERSION}-{h.hexdigest()[:12]}"


def builtin_shape_space(subjects=None, n_components: int | None = None) -> ShapeSpace:
    """The shape space, from the disk cache when it holds this code version's (else built and cached)."""
    subjects = tuple(BUILD_SUBJECTS if subjects is None else subjects)
    n_components = N_COMPONENTS if n_components is None else n_components
    return _cached_space(subjects, n_components, generator_version())


@lru_cache(maxsize=2)
def _cached_space(subjects: tuple, n_components: int, version: str) -> ShapeSpace:
    def build() -> dict:
        space = build_shape_space(subjects, n_components)
        return dict(space.head.to_arrays(), shape_dirs=space.shape_dirs, explained=space.explained,
                    subjects=np.asarray(subjects, np.int64))

    span = f"{subjects[0]}-{subjects[-1]}x{len(subjects)}" if subjects else "none"
    arrays = load_or_build(f"builtin-shape-space-{span}-c{n_components}", version, build)
    head = HeadSpec.from_arrays(arrays, source=SPACE_SUBJECT)
    return ShapeSpace(head, arrays["shape_dirs"].astype(np.float32), arrays["explained"])
