"""Resolve a subject spec ("builtin:K" or a FLAME model file) to a HeadSpec."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from .spec import SPACE_SUBJECT, HeadSpec

DEFAULT_SUBJECT = "builtin:0"


def resolve_subject(subject: str | None = None, flame: str | None = None,
                    shape_params: np.ndarray | None = None) -> HeadSpec:
    """`builtin:K` -> the procedural head K; `builtin:space` -> the built-in identity space's head
    of `shape_params` (None: its mean head); a .pkl/.npz path (or `flame=`) -> the user's FLAME.

    shape_params shape only builtin:space: builtin:K is a fixed person, and a dataset of the
    authors' format carries FLAME shape_params that mean nothing to the built-in heads.
    """
    if flame is not None:
        from .flame import load_flame
        return load_flame(flame)
    subject = subject or DEFAULT_SUBJECT
    if subject.startswith("builtin"):
        _, _, k = subject.partition(":")
        k = k or "0"
        if subject == SPACE_SUBJECT:
            from .builtin.shape_space import builtin_shape_space
            return builtin_shape_space().shaped(shape_params)
        if not k.isdigit():
            raise ImavatarError(f"subject '{subject}': expected builtin:K with K a non-negative integer, "
                                f"or {SPACE_SUBJECT}")
        from .builtin import build_builtin_head
        return build_builtin_head(int(k))
    path = Path(subject)
    if path.suffix in (".pkl", ".npz"):
        if path.suffix == ".npz" and _is_headspec_npz(path):
            return HeadSpec.load_npz(path)
        from .flame import load_flame
        return load_flame(path)
    raise ImavatarError(f"subject '{subject}': expected builtin:K or a FLAME model (.pkl or .npz)")


def _is_headspec_npz(path: Path) -> bool:
    try:
        with np.load(path, allow_pickle=False) as z:
            return "expr_dirs" in z.files
    except Exception:
        return False
