"""Atomic file writes: a reader (or a crash) never sees a half-written file.

The data goes to a temporary file in the same directory, is flushed and fsynced, then renamed over the
target with :func:`os.replace` (atomic on POSIX), and the directory entry is fsynced too. Writers that
produce the temporary file themselves (an HDF5 episode file) finish with :func:`commit_temp_file`.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text", "commit_temp_file", "fsync_dir", "fsync_file"]


def _fsync(path: str | os.PathLike, flags: int) -> None:
    try:
        fd = os.open(os.fspath(path), flags)
    except OSError:  # some filesystems refuse to open directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_file(path: str | os.PathLike) -> None:
    """Flush a file's data to disk."""
    _fsync(path, os.O_RDONLY)


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a directory's entries to disk (no-op where directories cannot be opened)."""
    _fsync(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))


def commit_temp_file(temp_path: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Make a finished temporary file the real one: fsync it, rename it over ``path``, fsync the directory.

    ``temp_path`` must be in ``path``'s directory (a rename across filesystems is not atomic).
    """
    temp_path, path = Path(temp_path), Path(path)
    if temp_path.parent.resolve() != path.parent.resolve():
        raise ValueError(f"temp_path: expected a file in {path.parent}, got {temp_path}")
    fsync_file(temp_path)
    os.replace(temp_path, path)
    fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, temp_path: str | os.PathLike | None = None) -> Path:
    """Write ``data`` to ``path`` atomically; creates the parent directory; returns the path.

    Args:
        temp_path: the temporary file to write first (in ``path``'s directory, must not exist), for
            callers whose clean-up recognises their own temporary names; default: a fresh
            ``.<name>.*.tmp`` beside ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = os.fspath(temp_path) if temp_path is not None else str(path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    # a new file with the usual permissions (0o666 less the umask; tempfile.mkstemp would make it 0o600)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return commit_temp_file(tmp, path)  # fsyncs the data before the rename
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(
    path: str | os.PathLike, text: str, encoding: str = "utf-8", *, temp_path: str | os.PathLike | None = None
) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode(encoding), temp_path=temp_path)
