"""Output folders of the dataset writers: never clobber what another tool wrote."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from ..errors import ImavatarError


def replace_own_folder(path: Path, overwrite: bool, json_path: Path, marker: str, writer: str) -> None:
    """Create `path`; replace it only with `overwrite` and only when `json_path` carries our
    top-level `marker` key (a folder written by `writer`)."""
    if path.exists() and not path.is_dir():
        raise ImavatarError(f"{path}: exists and is not a folder")
    if path.exists() and any(path.iterdir()):
        if not overwrite:
            raise ImavatarError(f"{path}: folder exists and is not empty (pass --overwrite to replace it)")
        try:
            ours = marker in json.loads(json_path.read_text())
        except (OSError, ValueError):
            ours = False
        if not ours:
            raise ImavatarError(f"{path}: refusing to overwrite a folder that {writer} did not write")
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
