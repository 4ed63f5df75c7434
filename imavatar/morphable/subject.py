"""Resolve a subject spec ("builtin:K" or a FLAME model file) to a HeadSpec."""
from __future__ import annotations

from pathlib import Path

from ..errors import ImavatarError
from .spec import HeadSpec

DEFAULT_SUBJECT = "builtin:0"


def resolve_subject(subject: str | None = None, flame: str | None = None) -> HeadSpec:
    """`builtin:K` -> the procedural head K; a .pkl/.npz path (or `flame=`) -> the user's FLAME."""
    if flame is not None:
        from .flame import load_flame
        return load_flame(flame)
    subject = subject or DEFAULT_SUBJECT
    if subject.startswith("builtin"):
        _, _, k = subject.partition(":")
        k = k or "0"
        if not k.isdigit():
            raise ImavatarError(f"subject '{subject}': expected builtin:K with K a non-negative integer")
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
    import numpy as np
    try:
        with np.load(path, allow_pickle=False) as z:
            return "expr_dirs" in z.files
    except Exception:
        return False
