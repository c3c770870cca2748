"""Writing JSON Lines test files, for the detections and poses reader tests."""

from __future__ import annotations

import json
from pathlib import Path


def write_lines(path: Path, records) -> Path:
    path.write_text("".join((r if isinstance(r, str) else json.dumps(r)) + "\n" for r in records))
    return path
