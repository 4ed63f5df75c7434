"""Faults of the checkpoint writer, shared by the checkpoint and trainer tests."""
import errno
import os

from imavatar.train import checkpoint as ck


def fill_disk(monkeypatch) -> None:
    """Checkpoint writes go to /dev/full: the kernel answers ENOSPC, as on a full disk."""
    real_fdopen = os.fdopen

    def fdopen(fd, mode="r", *args, **kwargs):
        os.close(fd)
        return real_fdopen(os.open("/dev/full", os.O_WRONLY), mode, *args, **kwargs)

    monkeypatch.setattr(ck.os, "fdopen", fdopen)


def make_folder_read_only(monkeypatch, path) -> None:
    """Creating the temporary file fails as on a read-only mount (root ignores chmod, so EROFS is raised)."""
    def mkstemp(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    monkeypatch.setattr(ck.tempfile, "mkstemp", mkstemp)
