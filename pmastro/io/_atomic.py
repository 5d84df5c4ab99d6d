"""Atomic file output: a reader sees the old file or the complete new one, never a partial one.

Everything is written to a temporary file in the target's own directory (so that the final
``os.replace`` is a rename within one file system, which POSIX and Windows make atomic), flushed
to disk with ``fsync``, and only then moved onto the target. If the block raises, the temporary
file is deleted and the target, if it existed, is left exactly as it was.

The final file gets the permissions of the file it replaces, or ``0o666 & ~umask`` for a new file,
as if it had been created with ``open``; a temporary file alone would be private (``0o600``).
Symbolic links are followed: the file the link points to is replaced, the link stays.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

__all__ = ["atomic_path", "atomic_save_npy", "atomic_write"]

_WRITE_MODES = ("w", "wt", "wb")


def _umask() -> int:
    # Linux reports the umask without changing it; elsewhere set-and-restore is the only way.
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _final_mode(target: str) -> int:
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        return 0o666 & ~_umask()


def _fsync_file(path: str) -> None:
    # fsync flushes the inode's dirty pages whichever descriptor asks, so a fresh one is enough
    # after a library has written and closed the file by name.
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: str) -> None:
    # Makes the rename itself durable. Directories cannot be opened on Windows; skip there.
    if os.name == "nt":  # pragma: no cover - not exercised on the POSIX CI
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _discard(tmp: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def _resolve(path: str | os.PathLike[str]) -> tuple[str, str, str]:
    """Return ``(target, directory, basename)`` with symlinks resolved."""
    target = os.path.realpath(os.fspath(path))
    directory, name = os.path.split(target)
    if not name:
        raise ValueError(f"path={os.fspath(path)!r} names a directory, not a file.")
    return target, directory, name


@contextlib.contextmanager
def _temp_then_replace(path: str | os.PathLike[str], suffix_for) -> Iterator[str]:
    target, directory, name = _resolve(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=suffix_for(name), dir=directory)
    os.close(fd)
    try:
        yield tmp
        _fsync_file(tmp)
        os.chmod(tmp, _final_mode(target))
        os.replace(tmp, target)
        _fsync_dir(directory)
    except BaseException:
        _discard(tmp)  # already gone if os.replace succeeded and only the directory fsync failed
        raise


def atomic_path(path: str | os.PathLike[str]):
    """Context manager yielding a temporary path to write by name; replaces ``path`` on success.

    For libraries that insist on a file name rather than a file object (OpenEXR). The temporary
    file lies in the same directory as ``path``, is named ``.<name>.<random>.tmp<ext>`` and keeps
    the extension ``<ext>`` of ``path``, so that libraries choosing a format by extension pick the
    right one. It already exists (empty) when the block starts; the library may overwrite it.

    If the block exits normally the file is fsynced and moved onto ``path`` with ``os.replace``;
    if it raises, the temporary file is removed and ``path`` is untouched.

    >>> with atomic_path("image.exr") as tmp:      # doctest: +SKIP
    ...     exr_file.write(tmp)
    """
    return _temp_then_replace(path, lambda name: ".tmp" + os.path.splitext(name)[1])


@contextlib.contextmanager
def atomic_write(
    path: str | os.PathLike[str],
    mode: str = "wb",
    *,
    encoding: str | None = None,
    newline: str | None = None,
) -> Iterator[IO[Any]]:
    """Context manager yielding an open file whose content replaces ``path`` only on success.

    ``mode`` is ``"wb"`` (default), ``"w"`` or ``"wt"``; text mode defaults to UTF-8 rather than
    the locale's encoding. The data go to ``.<name>.<random>.tmp`` in the same directory, are
    fsynced, and are moved onto ``path`` with ``os.replace`` when the block exits without an
    exception. On an exception the temporary file is deleted and ``path`` keeps its old content
    (or stays absent).

    >>> with atomic_write("chain.csv", "w") as f:   # doctest: +SKIP
    ...     f.write("step,logp\\n")
    """
    if mode not in _WRITE_MODES:
        raise ValueError(
            f"atomic_write mode={mode!r} is not allowed: use one of {_WRITE_MODES}. "
            "(Appending or reading cannot be made atomic by a rename.)"
        )
    binary = "b" in mode
    if binary and (encoding is not None or newline is not None):
        raise ValueError(
            f"atomic_write: encoding and newline apply to text modes only, got mode={mode!r}."
        )
    with _temp_then_replace(path, lambda name: ".tmp") as tmp:
        if binary:
            f = open(tmp, mode)  # closed by `with f` below, before the replace
        else:
            f = open(tmp, mode, encoding=encoding or "utf-8", newline=newline)
        with f:
            yield f


def atomic_save_npy(path: str | os.PathLike[str], array) -> None:
    """Save ``array`` (NumPy or JAX) in ``.npy`` format to exactly ``path``, atomically.

    Unlike ``np.save`` no ``.npy`` is appended to the name. Object arrays are refused
    (``TypeError``): loading them would need pickle.
    """
    a = np.asarray(array)
    if a.dtype.hasobject:
        raise TypeError(
            f"atomic_save_npy: array has dtype {a.dtype}; object arrays need pickle and are "
            "not saved. Convert to a numeric dtype first."
        )
    with atomic_write(path, "wb") as f:
        np.save(f, a, allow_pickle=False)
