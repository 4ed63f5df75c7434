"""Find the sequence of a split inside a dataset folder."""
from __future__ import annotations

from pathlib import Path

from ..errors import ImavatarError
from .format import JSON_NAME
from .splits import Split, load_split


def open_split(root: str | Path, name: str = "train", subsample=1) -> Split:
    """root/<name>/flame_params.json, or root itself when it is a single sequence folder."""
    root = Path(root)
    if not root.exists():
        raise ImavatarError(f"{root}: dataset folder not found")
    if (root / name / JSON_NAME).is_file():
        return load_split(root, [name], subsample)
    if (root / JSON_NAME).is_file():
        return load_split(root.parent, [root.name], subsample)
    raise ImavatarError(f"{root}: no '{name}' sequence (expected {root / name / JSON_NAME} or {root / JSON_NAME})")


def subject_of(split: Split) -> str | None:
    """The head a dataset was rendered from or tracked with ('builtin:K' or 'flame:PATH'), when it records one."""
    extra = split.sequences[0].extra
    for key in ("synthetic", "preprocess"):
        meta = extra.get(key)
        subject = meta.get("subject") if isinstance(meta, dict) else None
        if isinstance(subject, str) and subject.startswith(("builtin:", "flame:")):
            return subject
    return None
