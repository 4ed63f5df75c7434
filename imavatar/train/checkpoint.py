"""Crash-safe training checkpoints.

A checkpoint is `torch.save({"format": "imavatar-ckpt", "version": 1, "state": state})`.
Saving writes a temporary file in the target's folder, flushes and fsyncs it and
renames it over the target (`os.replace` is atomic on POSIX and Windows), so
`ckpt.pt` is always either the previous or the new complete checkpoint, even when
the process is killed mid-write. Periodic copies are hard links to that file.

Avatars are files people share, so opening one must not run code from it. A
checkpoint is read with `torch.load(weights_only=True)`, torch's unpickler that
rebuilds tensors and plain containers and calls nothing else; the state is saved as
such a tree (plain_state.py: configs as dicts, numpy arrays as tagged tensors).
Before unpickling anything we check that the file is a complete torch archive whose
pickle starts with our format marker. Version-1 checkpoints were full pickles
(dataclass objects inside), which only a full unpickler reads, and a full unpickler
runs whatever the file says: those open only with `trust=True`
(`--trust-checkpoint`), for files whose origin the user vouches for.
"""
from __future__ import annotations

import os
import pickle
import pickletools
import re
import shutil
import tempfile
import zipfile
from pathlib import Path

import torch

from ..errors import ImavatarError
from .plain_state import from_plain, to_plain

FORMAT = "imavatar-ckpt"
VERSION = 2  # bump when the layout of `state` changes incompatibly
FIRST_SAFE_VERSION = 2  # version 1 was a full pickle: opened only when trusted
TRUST_HINT = ("pass --trust-checkpoint to open it anyway, only if you trust where the file came from "
              "(a full unpickler runs any code the file holds)")


def _fsync_dir(folder: Path) -> None:
    """Persist a rename (POSIX; directories cannot be opened this way on Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _temp_prefix(path: Path) -> str:
    return f".{path.name}."


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale_temp_files(path) -> list[Path]:
    """Delete temp files left by saves of `path` whose writing process no longer exists."""
    path = Path(path)
    removed = []
    pattern = re.compile(re.escape(_temp_prefix(path)) + r"(\d+)\..*\.tmp$")
    for candidate in path.parent.glob(_temp_prefix(path) + "*.tmp"):
        m = pattern.match(candidate.name)
        if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            candidate.unlink(missing_ok=True)
            removed.append(candidate)
    return removed


def save_checkpoint(path, state: dict, *, format: str = FORMAT, version: int = VERSION) -> Path:
    """Atomically write `state` (tensors, numpy arrays, plain values and containers) to path; returns the path."""
    if not isinstance(state, dict):
        raise ImavatarError(f"{path}: checkpoint state must be a dict, got {type(state).__name__}")
    path = Path(path)
    state = to_plain(state, f"{path}: state")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temp_files(path)
        # the pid in the name tells a later save whether the writer of a leftover file is gone
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{_temp_prefix(path)}{os.getpid()}.", suffix=".tmp")
    except OSError as err:  # read-only or missing folder, no permission
        raise _write_error(path, err) from None
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": format, "version": int(version), "state": state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):  # e.g. a full disk: the old file was never touched
            raise _write_error(path, err) from None
        raise
    _fsync_dir(path.parent)
    return path


def _write_error(path: Path, err: OSError) -> ImavatarError:
    kept = " (the previous checkpoint is unchanged)" if path.is_file() else ""
    return ImavatarError(f"{path}: cannot write the checkpoint: {err.strerror or err}{kept}")


_STRING_OPS = {"BINUNICODE", "SHORT_BINUNICODE", "UNICODE", "BINUNICODE8"}
_INT_OPS = {"BININT", "BININT1", "BININT2", "INT", "LONG", "LONG1"}


def _pickle_header(data: bytes) -> list:
    """The first string/int literals of a pickle, read with pickletools (nothing is executed)."""
    literals = []
    for n, (op, arg, _) in enumerate(pickletools.genops(data)):
        if op.name in _STRING_OPS or op.name in _INT_OPS:
            literals.append(arg)
        if len(literals) == 4 or n > 40:
            break
    return literals


def checkpoint_info(path, expect_format: str = FORMAT) -> dict:
    """{"format", "version"} of a checkpoint after checking, without unpickling, that it is one of ours.

    Raises ImavatarError for a missing file, a truncated or corrupt archive, or a file
    that is not a checkpoint of the expected format.
    """
    path = Path(path)
    if not path.is_file():
        raise ImavatarError(f"{path}: checkpoint not found")
    try:
        with zipfile.ZipFile(path) as zf:
            pkl = [n for n in zf.namelist() if n.endswith("/data.pkl") or n == "data.pkl"]
            if len(pkl) != 1:
                raise ImavatarError(f"{path}: not an imavatar checkpoint (a zip archive, but not one written by torch.save)")
            bad = zf.testzip()  # CRC of every record: catches bit rot and partial overwrites
            if bad is not None:
                raise ImavatarError(f"{path}: corrupt checkpoint (record {bad} fails its checksum)")
            data = zf.read(pkl[0])
    except zipfile.BadZipFile:
        raise ImavatarError(f"{path}: truncated or corrupt checkpoint (not a complete archive; "
                            "was the writer interrupted or is it another kind of file?)") from None
    except (OSError, EOFError, zipfile.LargeZipFile, RuntimeError) as err:
        raise ImavatarError(f"{path}: unreadable checkpoint ({type(err).__name__}: {err})") from None
    try:
        head = _pickle_header(data)
    except Exception:
        raise ImavatarError(f"{path}: corrupt checkpoint (its pickle cannot be parsed)") from None
    if len(head) < 4 or head[0] != "format" or head[2] != "version" or not isinstance(head[3], int):
        raise ImavatarError(f"{path}: not an imavatar checkpoint (no '{expect_format}' format marker)")
    if head[1] != expect_format:
        raise ImavatarError(f"{path}: expected a '{expect_format}' checkpoint, got format '{head[1]}'")
    return {"format": head[1], "version": head[3]}


def load_checkpoint(path, expect_format: str = FORMAT, *, max_version: int = VERSION,
                    map_location="cpu", trust: bool = False) -> dict:
    """The state dict saved by save_checkpoint; clear ImavatarError for anything else.

    trust: also open version-1 checkpoints and anything else torch can unpickle, with
    the full unpickler (runs code a hostile file holds; see the module docstring)."""
    path = Path(path)
    info = checkpoint_info(path, expect_format)
    if info["version"] > max_version:
        raise ImavatarError(f"{path}: checkpoint version {info['version']} is newer than this imavatar reads "
                            f"(<= {max_version}); update imavatar")
    if info["version"] < FIRST_SAFE_VERSION and not trust:
        raise ImavatarError(f"{path}: checkpoint version {info['version']} was written by an older imavatar as a full "
                            f"pickle, which can run code when opened; {TRUST_HINT}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=not trust)
    except pickle.UnpicklingError as err:  # the weights-only unpickler met something that could call code
        raise ImavatarError(f"{path}: refusing to open: the checkpoint holds more than tensors and plain values "
                            f"({_refused_global(err)}), which a checkpoint of ours never does; {TRUST_HINT}") from None
    except Exception as err:
        raise ImavatarError(f"{path}: corrupt checkpoint ({type(err).__name__}: {str(err).splitlines()[0]})") from None
    if not isinstance(payload, dict) or payload.get("format") != expect_format or not isinstance(payload.get("state"), dict):
        raise ImavatarError(f"{path}: not an imavatar checkpoint (unexpected content)")
    return from_plain(payload["state"])


def _refused_global(err: Exception) -> str:
    """What torch's weights-only unpickler refused, in a few words (e.g. 'GLOBAL posix.system')."""
    m = re.search(r"GLOBAL [\w.]+", str(err))
    return m.group(0) if m else type(err).__name__


def _copy_pattern(path: Path) -> re.Pattern:
    return re.compile(re.escape(path.stem) + r"_(\d+)" + re.escape(path.suffix) + "$")


def periodic_copies(path) -> list[tuple[int, Path]]:
    """(step, path) of the periodic copies of `path` (e.g. ckpt_00001000.pt), oldest first."""
    path = Path(path)
    pattern = _copy_pattern(path)
    found = [(int(m.group(1)), p) for p in path.parent.glob(f"{path.stem}_*{path.suffix}")
             if (m := pattern.match(p.name))]
    return sorted(found)


def keep_periodic_copy(path, step: int, keep: int | None = 5) -> Path:
    """Snapshot `path` as <stem>_<step:08d><suffix> beside it, keeping the newest `keep` copies.

    keep=None keeps all. The snapshot is a hard link (free, and safe because
    save_checkpoint replaces the file instead of rewriting it), or a copy where the
    file system has no hard links.
    """
    path = Path(path)
    if not path.is_file():
        raise ImavatarError(f"{path}: checkpoint not found, cannot keep a copy of it")
    if int(step) < 0:
        raise ImavatarError(f"{path}: periodic copy step must be >= 0, got {step}")
    if keep is not None and int(keep) < 1:
        raise ImavatarError(f"{path}: keep must be at least 1 (or None for all), got {keep}")
    dst = path.with_name(f"{path.stem}_{int(step):08d}{path.suffix}")
    tmp = path.with_name(f"{_temp_prefix(dst)}{os.getpid()}.link.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        shutil.copy2(path, tmp)
    os.replace(tmp, dst)
    if keep is not None:
        for _, old in periodic_copies(path)[:-int(keep)]:
            old.unlink(missing_ok=True)
    return dst
