"""Paths and atomic writes: a reader never sees a half-written file.

Every writer of dvr writes a temporary file next to the target and renames it onto the
target only after the whole file has been written and flushed to disk, so a reader never
sees a half-written file and a failed write leaves nothing behind ([`atomic_path`][dvr.io.files.atomic_path],
[`atomic_write_bytes`][dvr.io.files.atomic_write_bytes]).
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path

from ..errors import bad

__all__ = ["atomic_path", "atomic_write_bytes", "as_path", "existing_file", "fsync_dir",
           "read_text_file"]


# ---------------------------------------------------------------------------------------
# paths and atomic writes
# ---------------------------------------------------------------------------------------
def as_path(func: str, path, param: str = "path") -> Path:
    if isinstance(path, (str, os.PathLike)) and not isinstance(path, bytes):
        p = Path(path)
        if str(p) not in ("", "."):
            return p
    raise bad(func, param, path, "a file path (str or os.PathLike)", TypeError)


def existing_file(func: str, path) -> Path:
    p = as_path(func, path)
    if not p.is_file():
        raise bad(func, "path", str(path), "an existing file", FileNotFoundError)
    return p


def read_text_file(func: str, path, what: str) -> tuple[Path, str]:
    """``(path, its text)`` of an existing UTF-8 text file; else a one-line error naming
    ``func``'s parameter ``path``: ``FileNotFoundError`` ("an existing ``what``") or
    ``ValueError`` (not UTF-8 text)."""
    p = Path(path)
    if not p.is_file():
        raise bad(func, "path", str(path), f"an existing {what}", FileNotFoundError)
    try:
        return p, p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise bad(func, "path", str(path), f"a UTF-8 text file ({e})") from None


def fsync_dir(directory: Path) -> None:
    """Flush a directory entry (the rename) to disk; best effort (not on every OS)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path):
    """Context manager for writing ``path`` atomically with any library.

    Yields a temporary path (``str``) in the same directory as ``path``, with the same
    suffix (libraries that choose the format by extension still work). The temporary file
    exists (empty, created with the usual umask permissions); the body writes or overwrites
    it. When the body returns, the file is fsynced and ``os.replace``d onto ``path``
    (atomic on POSIX and Windows); when the body raises (any exception, including
    ``KeyboardInterrupt``) the temporary file is deleted and the exception re-raised, so
    ``path`` is either the complete new file or untouched. Parent directories are created.

    >>> with atomic_path("out/image.png") as tmp:
    ...     Image.fromarray(pixels).save(tmp)
    """
    p = as_path("atomic_path", path)
    p = p.parent.resolve() / p.name
    if p.is_dir():
        raise bad("atomic_path", "path", str(path), "a file path, not a directory", IsADirectoryError)
    p.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = p.with_name(f".{p.stem}.tmp-{secrets.token_hex(6)}{p.suffix}")
        try:
            os.close(os.open(tmp, flags, 0o666))  # mode 0o666 & ~umask, like open()
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 48 random bits
        raise FileExistsError(f"atomic_path(): could not create a temporary file next to {p}")
    try:
        yield str(tmp)
        if not tmp.is_file():
            raise bad("atomic_path", "path", str(path),
                      "a body that leaves the temporary file in place (it was removed or renamed)",
                      FileNotFoundError)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(p.parent)


def atomic_write_bytes(path, data) -> None:
    """Write ``data`` (``bytes``, ``bytearray`` or ``memoryview``) to ``path`` atomically
    (see [`atomic_path`][dvr.io.files.atomic_path]); parent directories are created."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise bad("atomic_write_bytes", "data", data, "bytes, bytearray or memoryview", TypeError)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
