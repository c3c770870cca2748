"""What every model of the front end shares: where model files are cached, and onnxruntime sessions.

One cache root holds all model files:

    $HANDGRAPH_CACHE_DIR, else $XDG_CACHE_HOME/handgraph, else ~/.cache/handgraph
        models/   the MediaPipe models (:mod:`.model_store`)
        paper/    the published pipeline's models when fetched (:mod:`.paper_fetch`)

Sessions: ``providers`` is ``None`` / ``"cpu"`` (CPU only, the default), ``"cuda"`` (CUDA, then
the CPU) or a list of onnxruntime provider names; CUDA asked for where this onnxruntime has none
falls back to the CPU with a warning, so that a GPU is never required.

Telemetry: onnxruntime (1.29 and later) writes a device id and usage events under
``~/.cache/Microsoft/DeveloperTools/.onnxruntime/`` and may upload them. In an operating room
nothing may be collected, so the project imports onnxruntime only through
:func:`import_onnxruntime`, which turns that off.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path

from .errors import ModelFileError

__all__ = ["CPU", "CUDA", "cache_root", "import_onnxruntime", "open_session", "resolve_providers"]

CPU = "CPUExecutionProvider"
CUDA = "CUDAExecutionProvider"


def cache_root() -> Path:
    """The root of the model cache (see the module docstring for the order of the variables)."""
    if os.environ.get("HANDGRAPH_CACHE_DIR"):
        return Path(os.environ["HANDGRAPH_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base).expanduser() / "handgraph"


def import_onnxruntime():
    """The onnxruntime module, with its telemetry off.

    ORT_DISABLE_TELEMETRY=1 is what stops it: onnxruntime reads it once, when it is first
    imported, and then neither writes the device id nor logs events (measured with 1.32:
    ``disable_telemetry_events()`` alone still writes both files). The call is kept for
    versions that honour only it. So onnxruntime must not be imported anywhere before this.
    """
    os.environ["ORT_DISABLE_TELEMETRY"] = "1"
    import onnxruntime

    onnxruntime.disable_telemetry_events()
    return onnxruntime


def resolve_providers(providers: str | Sequence[str] | None) -> list[str]:
    """onnxruntime providers from ``None`` / "cpu" (CPU only), "cuda" (CUDA, then CPU), or a list."""
    shorthands = {"cpu": [CPU], "cuda": [CUDA, CPU]}
    if providers is None:
        return [CPU]
    if isinstance(providers, str) and providers not in shorthands:
        raise ValueError(f"providers must be 'cpu', 'cuda' or a list of onnxruntime providers, got {providers!r}")
    providers = shorthands[providers] if isinstance(providers, str) else list(providers)
    if providers == [CPU]:
        return providers
    ort = import_onnxruntime()
    available = set(ort.get_available_providers())
    chosen = [p for p in providers if p in available]
    missing = [p for p in providers if p not in available]
    if missing:
        warnings.warn(
            f"onnxruntime providers {missing} are not available here (have {sorted(available)}); using {chosen or [CPU]}",
            RuntimeWarning,
            stacklevel=3,
        )
    return chosen or [CPU]


def open_session(model_path: str | Path, providers: str | Sequence[str] | None = None, threads: int | None = None):
    """An onnxruntime InferenceSession on ``model_path``; ModelFileError for a file it cannot load.

    threads: onnxruntime's intra-op threads (None: its default, one per core).
    """
    ort = import_onnxruntime()
    path = Path(model_path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = int(threads)
    try:
        return ort.InferenceSession(str(path), sess_options=options, providers=resolve_providers(providers))
    except Exception as error:  # onnxruntime raises its own exception types for unreadable models
        raise ModelFileError(f"model file {str(path)!r} could not be loaded by onnxruntime: {error}") from error
