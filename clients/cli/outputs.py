"""Where a command writes, checked before it does any work.

Every command calls :func:`check_output` on each of its outputs first, so that an output that
cannot be written is one line and exit status 2 in a second, not a traceback after minutes of
work (and, for ``handgraph run``, not the loss of the detections too). The writes themselves are
atomic (:mod:`handgraph.estimators.io.atomic`): an interrupted command leaves no partial file.

A missing output folder is created when the command writes (every command does so, as its help
says); here, its nearest existing parent must be a writable folder.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from handgraph.estimators.io import require_ezc3d
from handgraph.estimators.io.poses import POSES_WRITE_EXTENSIONS

from .errors import UsageError

POSES_OUT_HELP = "3D output: .jsonl, .npz, .csv, .trc or .c3d (its folder is created)"

KINDS = ("file", "folder")


def check_output(
    path: str | os.PathLike,
    inputs: Iterable[str | os.PathLike | None] = (),
    kind: str = "file",
    option: str = "--out",
    outputs: Mapping[str, str | os.PathLike] | None = None,
) -> Path:
    """``path`` as a Path, once it is known that the command can write it; else UsageError.

    kind: "file" (``path`` must not be a folder) or "folder" (``path`` must not be a file).
    inputs: the paths the command reads (None for an option not given): ``path`` must be none
    of them (written over, an input would be lost). option: the flag named in the message.
    outputs: the command's other outputs, by option: ``path`` must be none of them either.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    path = Path(path)
    where = f"{option} {path}"
    for given in inputs:
        if given is not None and _same_path(path, Path(given)):
            raise UsageError(f"{where}: is also an input of this command; write the output elsewhere")
    for other, given in (outputs or {}).items():
        if _same_path(path, Path(given)):
            raise UsageError(f"{where}: is also {other}; give each output its own name")
    if kind == "file" and path.is_dir():
        raise UsageError(f"{where}: is a folder; give a file name")
    if kind == "folder" and path.exists() and not path.is_dir():
        raise UsageError(f"{where}: exists and is not a folder")
    folder = path if kind == "folder" else path.parent
    existing = next(p for p in (folder, *folder.parents) if p.exists())  # "/" or "." at the latest
    if not existing.is_dir():
        raise UsageError(f"{where}: {existing} is not a folder")
    _check_writable(existing, where)
    return path


def check_poses_format(path: Path) -> None:
    """UsageError unless ``path`` names a poses format that can be written here: a known
    extension, and for .c3d the optional ezc3d installed (before the estimate, not after)."""
    suffix = path.suffix.lower()
    if suffix not in POSES_WRITE_EXTENSIONS:
        *others, last = POSES_WRITE_EXTENSIONS
        raise UsageError(f"--out must end in {', '.join(others)} or {last}, got {path.name!r}")
    if suffix == ".c3d":
        try:
            require_ezc3d()
        except ImportError as error:
            raise UsageError(f"--out {path}: {error}") from None


def _same_path(a: Path, b: Path) -> bool:
    """The same file or folder: by name once links are resolved, or by inode (hard links)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _check_writable(folder: Path, where: str) -> None:
    """Create and remove a file in ``folder``: the one test that answers for root, read-only
    file systems and ACLs alike (os.access does not)."""
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".handgraph-check-"):
            pass
    except OSError as error:
        raise UsageError(f"{where}: cannot write to {folder} ({error.strerror or error})") from None
