"""`handgraph models install | list | fetch`: the front end's models (docs/frontend.md).

A model that cannot be had (no registry or internet access, a wrong file) is one line on stderr
with exit status 1 (EXIT_UNAVAILABLE).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from handgraph.clients.frontend.model_store import (
    MEDIAPIPE_VERSION,
    WHEEL_NAME,
    ModelStoreError,
    default_cache_dir,
    install,
    model_dir,
    progress_to_stderr,
    status,
)
from handgraph.clients.frontend.paper_fetch import (
    DEFAULT_PAPER_SET,
    PAPER_MODELS,
    YOLO11_EXPORT_HINT,
    PaperFetchError,
    default_paper_dir,
    fetch_paper_models,
)

from .errors import EXIT_UNAVAILABLE, UsageError


def add_parser(sub) -> None:
    models = sub.add_parser(
        "models",
        help="install, list or fetch the front end's models",
        description="The front end's models: MediaPipe's (the offline default) and the published pipeline's.",
    )
    actions = models.add_subparsers(dest="models_command", metavar="ACTION")
    actions.required = True
    parser = actions.add_parser(
        "install",
        help="download, check and convert the MediaPipe models",
        description=(
            f"pip download of {WHEEL_NAME} from the package registry, every file checked against a pinned sha256, "
            "converted to ONNX and cached (docs/frontend.md)."
        ),
    )
    parser.add_argument("--cache-dir", type=Path, default=None, help=f"models cache root (default: {default_cache_dir()})")
    parser.add_argument("--wheel", type=Path, default=None, help=f"use a local {WHEEL_NAME} instead of downloading it")
    parser.add_argument("--force", action="store_true", help="download, check and convert again even if the cache is complete")
    parser.set_defaults(func=run_install)

    parser = actions.add_parser("list", help="show what the model cache holds", description="Show what the model cache holds.")
    parser.add_argument("--cache-dir", type=Path, default=None, help=f"models cache root (default: {default_cache_dir()})")
    parser.set_defaults(func=run_list)

    parser = actions.add_parser(
        "fetch",
        help="download the published pipeline's models (needs internet)",
        description="Download the published pipeline's ONNX models from OpenMMLab (needs internet; YOLO11 is exported by you).",
    )
    parser.add_argument("--paper", action="store_true", help="the published pipeline's models (required)")
    parser.add_argument("--dest", type=Path, help=f"folder for the files (default: {default_paper_dir()})")
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        choices=[m.name for m in PAPER_MODELS],
        help=f"these models only (default: {' '.join(DEFAULT_PAPER_SET)}; also {', '.join(m.name for m in PAPER_MODELS if m.name not in DEFAULT_PAPER_SET)})",
    )
    parser.add_argument("--force", action="store_true", help="download again even where the file exists")
    parser.set_defaults(func=run_fetch)


def run_install(args: argparse.Namespace) -> int:
    """``handgraph models install``: 0 when the models are ready, 1 when they could not be had."""
    try:
        paths = install(args.cache_dir, progress_to_stderr, wheel=args.wheel, force=args.force)
    except ModelStoreError as error:
        sys.stderr.write(f"handgraph models install: error: {error}\n")
        return EXIT_UNAVAILABLE
    for name, path in paths.items():
        print(f"{name}\t{path}")
    return 0


def run_list(args: argparse.Namespace) -> int:
    """``handgraph models list``: one line per model (name, state, size, path); always 0."""
    rows = status(args.cache_dir)
    print(f"# MediaPipe {MEDIAPIPE_VERSION} models (Apache-2.0) in {model_dir(args.cache_dir)}")
    for row in rows:
        state = "installed" if row.installed else ("needs conversion" if row.tflite_ok else "missing")
        size = f"{row.size_bytes / 1e6:.1f} MB" if row.size_bytes else "-"
        print(f"{row.name}\t{state}\t{size}\t{row.onnx}")
    if not all(row.installed for row in rows):
        print("# run `handgraph models install` (or any command that needs them) to install")
    return 0


def run_fetch(args: argparse.Namespace) -> int:
    """``handgraph models fetch --paper [--dest DIR] [--only NAME ...] [--force]``.

    Prints one line per model on stdout and the YOLO11 export hint; a failed download is one
    line on stderr with exit status 1.
    """
    if not args.paper:
        raise UsageError("only the published pipeline's models can be fetched: pass --paper")
    bars: dict[str, tqdm] = {}

    def show(name: str, done: int, total: int | None) -> None:
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(total=total, desc=name, unit="B", unit_scale=True, file=sys.stderr, leave=False, disable=None)
        bar.update(done - bar.n)

    try:
        paths = fetch_paper_models(args.dest, show, args.only, args.force)
    except PaperFetchError as error:
        print(f"handgraph models fetch: error: {error}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    finally:
        for bar in bars.values():
            bar.close()
    adapters = {m.name: m.adapter for m in PAPER_MODELS}
    for name, path in paths.items():
        print(f"{name}: {path} (run with {adapters[name]})")
    print(YOLO11_EXPORT_HINT)
    return 0
