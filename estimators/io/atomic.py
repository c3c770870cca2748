"""Atomic file writes: a file is either wholly written or not there (an older version stays).

Every writer of this package and of the front end goes through :func:`atomic_path`: the data
goes to a temporary file beside the target (the same folder, so the final rename never crosses
file systems), is flushed to disk, and is renamed onto the target only once complete. An
interrupted or failing write (Ctrl-C, a full disk, a value the format cannot encode) removes the
temporary file and leaves the target as it was.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

__all__ = ["atomic_path", "atomic_open", "atomic_write"]

PART_SUFFIX = ".part"  # temporary files are ".<name>.<random>.part<suffix>"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (OpenCV, numpy,
    matplotlib); renamed onto ``path`` when the block ends without an exception, else removed.

    The temporary name ends in ``path``'s suffix, so writers that choose the format by the
    extension choose the same one. The folder must exist.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}{PART_SUFFIX}{path.suffix}")
    # Created here (O_EXCL: never someone else's file), with the umask's permissions, as open() would.
    os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield temporary
        with open(temporary, "rb+") as written:  # the writer may have closed its own handle
            os.fsync(written.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **open_arguments) -> Iterator[IO]:
    """``open(path, mode)`` for writing ("w" or "wb"), through :func:`atomic_path`."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as temporary, open(temporary, mode, **open_arguments) as stream:
        yield stream


def atomic_write(path: str | os.PathLike, data: bytes | str | Iterable[bytes] | Iterable[str], encoding: str = "utf-8") -> None:
    """Write ``data`` to ``path`` atomically: bytes, text (UTF-8 unless ``encoding``), or an
    iterable of chunks of either kind, consumed while writing (a generator that raises leaves
    no file)."""
    chunks = [data] if isinstance(data, (bytes, str)) else data
    with atomic_open(path, "wb") as stream:
        for chunk in chunks:
            stream.write(chunk.encode(encoding) if isinstance(chunk, str) else chunk)
