"""A disk cache of plain arrays (npz, no pickle) for what the built-in head takes seconds to build.

Files live in $IMAVATAR_CACHE_DIR, else $XDG_CACHE_HOME/imavatar, else ~/.cache/imavatar,
named by what they hold and the code version that made them. A file that cannot be
read, or that another code version wrote, is rebuilt with a warning, never used.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

ENV_VAR = "IMAVATAR_CACHE_DIR"
VERSION_KEY = "cache_version"


def cache_dir() -> Path:
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "imavatar"


def array_digest(arrays, settings: str) -> str:
    """24 hex digits of sha256 over the arrays' bytes (in their dtypes, C order) and a settings string: the
    name of an entry built from them."""
    digest = hashlib.sha256()
    for a in arrays:
        digest.update(np.ascontiguousarray(a).tobytes())
    digest.update(settings.encode())
    return digest.hexdigest()[:24]


def cache_path(name: str, version: str) -> Path:
    return cache_dir() / f"{name}-{version}.npz"


def _read(path: Path, version: str) -> tuple[dict | None, str]:
    """(arrays, "") when path holds this version's arrays, else (None, why not)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as err:  # a truncated or foreign file: zip, npy or value errors alike
        return None, f"unreadable ({type(err).__name__}: {err})"
    stored = str(arrays.pop(VERSION_KEY, ""))
    if stored != version:
        return None, f"written by code version '{stored}', expected '{version}'"
    return arrays, ""


def load_or_build(name: str, version: str, build: Callable[[], dict]) -> dict:
    """The arrays cached under (name, version), or build() them and cache them."""
    path = cache_path(name, version)
    if path.is_file():
        arrays, why = _read(path, version)
        if arrays is not None:
            return arrays
        warnings.warn(f"{path}: cache file {why}; rebuilding it", stacklevel=2)
    arrays = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".npz", dir=path.parent)
        with os.fdopen(fd, "wb") as f:  # written aside and renamed: a reader never sees half a file
            np.savez(f, **arrays, **{VERSION_KEY: np.array(version)})
        os.replace(tmp, path)
    except OSError as err:
        warnings.warn(f"{path}: cannot write the cache ({err}); it is rebuilt next time", stacklevel=2)
    return arrays
