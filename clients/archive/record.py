"""What was done for a recording: ``DIR/<name>/done.json``, and the hash that says whether it
still holds.

The key hashes everything a recording's outputs depend on: handgraph's version, the steps, the
options, and the content (SHA-256) of every input file (rig, videos or detections, the config
and model files). Paths are not in it, so an archive moved elsewhere is not redone; a file
changed in place is.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from handgraph.clients import installed_version
from handgraph.estimators.io.atomic import atomic_write

from .manifest import PATH_OPTIONS, Recording

DONE = "done.json"
_CHUNK = 1 << 20


def file_hash(path: Path) -> str:
    """SHA-256 of the file's bytes, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while chunk := stream.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def input_hashes(files: dict[str, Path | tuple[Path, ...]]) -> dict[str, str | list[str]]:
    """field -> SHA-256 of its file (a list for a field of several files, videos)."""
    return {field: [file_hash(p) for p in paths] if isinstance(paths, tuple) else file_hash(paths) for field, paths in files.items()}


def recording_key(recording: Recording, steps: tuple[str, ...], hashes: dict[str, Any]) -> str:
    """The hash of what the outputs of ``steps`` depend on (see the module's docstring)."""
    # A path option's file is in ``hashes``; its path is left out.
    options = {step: {flag: value for flag, value in recording.options[step].items() if flag not in PATH_OPTIONS} for step in steps}
    content = {"version": installed_version(), "steps": list(steps), "options": options, "inputs": hashes}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def is_done(folder: Path, key: str) -> bool:
    """Whether ``folder`` holds a done.json of ``key`` and every output it lists."""
    try:
        done = json.loads((folder / DONE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return done.get("key") == key and all((folder / name).is_file() for name in done.get("outputs", []))


def read_done(folder: Path) -> dict:
    """The done.json of ``folder`` (which is_done accepted)."""
    return json.loads((folder / DONE).read_text(encoding="utf-8"))


def write_done(folder: Path, record: dict) -> None:
    """done.json, atomically: written only once every output is."""
    atomic_write(folder / DONE, json.dumps(record, indent=2, sort_keys=True) + "\n")


def forget_done(folder: Path) -> None:
    """Remove done.json before a recording's outputs are rewritten: no done.json may vouch for a
    mix of old and new outputs."""
    (folder / DONE).unlink(missing_ok=True)
