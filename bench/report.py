"""Shared by the bench scripts: each owns one marked section of docs/benchmarks.md."""

from __future__ import annotations

import platform
import re
import sys
import time
from pathlib import Path

REPORT = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEADER = "# Benchmarks\n\nEvery figure below comes from the command printed beside it, run on the machine named there.\n"


def machine() -> str:
    return f"{platform.machine()}, Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}"


def command_line() -> str:
    """How this script was started, without the flags that only suppress writing."""
    return " ".join(["python", sys.argv[0]] + [a for a in sys.argv[1:] if a != "--no-write"])


def write_section(name: str, body: str) -> str:
    """Replace (or append) the section called ``name`` in docs/benchmarks.md; returns it."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    section = f"{start}\n{body.strip()}\n{end}"
    text = REPORT.read_text() if REPORT.exists() else HEADER
    if start in text:
        text = re.sub(re.escape(start) + ".*?" + re.escape(end), lambda _: section, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    REPORT.parent.mkdir(parents=True, exist_ok=True)
    REPORT.write_text(text)
    return section
