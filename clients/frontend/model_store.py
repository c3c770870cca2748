"""The offline default models: MediaPipe's Apache-2.0 .tflite files, converted to ONNX and cached.

Where they come from: the mediapipe 0.10.21 wheel on PyPI carries the models inside it (later
wheels do not). `install` runs ``pip download`` of that one pinned wheel (no dependencies, no
installation: installing mediapipe would pin numpy < 2), opens it as a zip, checks the wheel's
and every extracted file's sha256 against the constants below, converts each model to ONNX with
the project's own converter (:mod:`.tflite_onnx`) and writes everything into the user cache:

    <cache root>/models/mediapipe-0.10.21/{name}.tflite, {name}.onnx

where the cache root is $HANDGRAPH_CACHE_DIR, else $XDG_CACHE_HOME/handgraph, else
~/.cache/handgraph (:func:`.runtime.cache_root`, shared with the paper models under ``paper/``).

Each file is written to a temporary name and renamed into place, so an install that is killed
never leaves half a file, and a lock file keeps two processes from installing at once.
`ensure_models` is what the front end calls: it returns the ONNX paths, installing on first use
with one line on stderr.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from handgraph.estimators.io.atomic import atomic_write

from .downloads import PipDownloadError, pip_download, sha256_file
from .runtime import cache_root

__all__ = [
    "MEDIAPIPE_VERSION",
    "MODELS",
    "ModelFile",
    "ModelStatus",
    "ModelStoreError",
    "default_cache_dir",
    "ensure_models",
    "install",
    "model_dir",
    "model_paths",
    "status",
]

MEDIAPIPE_VERSION = "0.10.21"  # the last mediapipe wheel that still carries the .tflite files
WHEEL_NAME = f"mediapipe-{MEDIAPIPE_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
WHEEL_SHA256 = "05dc4a9e593655a79558d05d6227d31018c2537a4bd3362b51e230cf22aecfe3"
WHEEL_SIZE_MB = 36
PIP_ARGS = (
    "--no-deps",
    "--only-binary=:all:",
    "--python-version",
    "3.11",
    "--platform",
    "manylinux_2_28_x86_64",
    f"mediapipe=={MEDIAPIPE_VERSION}",
)
PIP_TIMEOUT_S = 1800
# Bump when the converter's output changes, so cached .onnx files are rebuilt from the .tflite.
CONVERTER_REVISION = 1
MANIFEST = "manifest.json"


class ModelStoreError(RuntimeError):
    """The models could not be obtained or checked; the message says what failed and what to do."""


@dataclasses.dataclass(frozen=True)
class ModelFile:
    """One file taken out of the wheel. ``convert``: whether an ONNX copy is made of it."""

    name: str
    member: str  # path inside the wheel
    sha256: str
    convert: bool = True

    @property
    def filename(self) -> str:
        return Path(self.member).name


MODELS: dict[str, ModelFile] = {
    m.name: m
    for m in (
        ModelFile(
            "pose_detection",
            "mediapipe/modules/pose_detection/pose_detection.tflite",
            "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c",
        ),
        ModelFile(
            "pose_landmark_full",
            "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
            "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f",
        ),
        ModelFile(
            "palm_detection_full",
            "mediapipe/modules/palm_detection/palm_detection_full.tflite",
            "1b14e9422c6ad006cde6581a46c8b90dd573c07ab7f3934b5589e7cea3f89a54",
        ),
        ModelFile(
            "hand_landmark_full",
            "mediapipe/modules/hand_landmark/hand_landmark_full.tflite",
            "11c272b891e1a99ab034208e23937a8008388cf11ed2a9d776ed3d01d0ba00e3",
        ),
    )
}
# The wheel's Apache-2.0 licence travels with the models it covers.
LICENSE_FILE = ModelFile(
    "LICENSE",
    f"mediapipe-{MEDIAPIPE_VERSION}.dist-info/LICENSE",
    "8707eef0533987efc5b155d64761eeb6e20793f50b9bd1a68dad1cf4719d0ed8",
    convert=False,
)

Progress = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class ModelStatus:
    """What the cache holds for one model."""

    name: str
    tflite: Path
    onnx: Path
    tflite_ok: bool  # present with the pinned sha256
    onnx_ok: bool  # present and converted by the current converter revision
    size_bytes: int  # of the .onnx file, 0 if missing

    @property
    def installed(self) -> bool:
        return self.tflite_ok and self.onnx_ok


# --------------------------------------------------------------------------------------------
# Where


def default_cache_dir() -> Path:
    """Where the MediaPipe models are cached by default: ``<cache root>/models``."""
    return cache_root() / "models"


def model_dir(cache_dir: str | Path | None = None) -> Path:
    """The folder holding this MediaPipe version's files."""
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return root / f"mediapipe-{MEDIAPIPE_VERSION}"


def model_paths(cache_dir: str | Path | None = None) -> dict[str, dict[str, Path]]:
    """{name: {"tflite": path, "onnx": path}} for the four models, whether installed or not."""
    folder = model_dir(cache_dir)
    return {name: {"tflite": folder / m.filename, "onnx": folder / f"{name}.onnx"} for name, m in MODELS.items()}


# --------------------------------------------------------------------------------------------
# Checks


def _read_manifest(folder: Path) -> dict:
    try:
        return json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}


def status(cache_dir: str | Path | None = None, *, verify: bool = True) -> list[ModelStatus]:
    """One :class:`ModelStatus` per model. ``verify`` re-hashes each .tflite and .onnx file
    against its pinned or recorded sha256 (tens of ms in all)."""
    folder = model_dir(cache_dir)
    manifest = _read_manifest(folder)
    converted = manifest.get("onnx", {}) if manifest.get("converter_revision") == CONVERTER_REVISION else {}
    result = []
    for name, paths in model_paths(cache_dir).items():
        tflite, onnx_path = paths["tflite"], paths["onnx"]
        tflite_ok = tflite.is_file() and (not verify or sha256_file(tflite) == MODELS[name].sha256)
        onnx_ok = onnx_path.is_file() and name in converted
        if onnx_ok and verify:
            onnx_ok = sha256_file(onnx_path) == converted[name]
        size = onnx_path.stat().st_size if onnx_path.is_file() else 0
        result.append(ModelStatus(name, tflite, onnx_path, tflite_ok, onnx_ok, size))
    return result


# --------------------------------------------------------------------------------------------
# Install


@contextlib.contextmanager
def _install_lock(folder: Path) -> Iterator[None]:
    """Serialise installs of one cache between processes (POSIX advisory lock)."""
    folder.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # Windows: no lock; the atomic renames still keep files whole
        yield
        return
    with (folder / ".install.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _download_wheel(target: Path, progress: Progress | None) -> Path:
    """pip download of the pinned wheel into ``target``; a one-line ModelStoreError on failure."""
    if progress:
        progress(f"downloading {WHEEL_NAME} (about {WHEEL_SIZE_MB} MB) with pip")
    try:
        return pip_download(PIP_ARGS, target, "mediapipe-*.whl", PIP_TIMEOUT_S)
    except PipDownloadError as error:
        if error.kind == "timeout":
            raise ModelStoreError(
                f"pip download of mediapipe=={MEDIAPIPE_VERSION} took over {PIP_TIMEOUT_S} s; check the connection to the package "
                f"registry, or download {WHEEL_NAME} elsewhere and pass it with --wheel PATH"
            ) from None
        if error.kind == "no-pip":
            raise ModelStoreError(f"could not run pip ({sys.executable} -m pip): {error.detail}; install pip in this environment") from None
        raise ModelStoreError(
            f"could not download mediapipe=={MEDIAPIPE_VERSION} from the package registry with pip "
            f"(exit {error.returncode}: {error.reason}); check the network and pip's index settings, or pass a downloaded "
            f"{WHEEL_NAME} with --wheel PATH"
        ) from None


def _check_wheel(wheel: Path) -> None:
    if not wheel.is_file():
        raise ModelStoreError(f"wheel {str(wheel)!r} does not exist; pass the path of {WHEEL_NAME}")
    actual = sha256_file(wheel)
    if actual != WHEEL_SHA256:
        raise ModelStoreError(
            f"wheel {wheel.name} has sha256 {actual}, expected {WHEEL_SHA256} ({WHEEL_NAME}); "
            "the file is damaged or not the pinned release: delete it and install again"
        )


def _extract(wheel: Path, files: Iterable[ModelFile]) -> dict[str, bytes]:
    result = {}
    try:
        with zipfile.ZipFile(wheel) as archive:
            for item in files:
                try:
                    data = archive.read(item.member)
                except KeyError as error:
                    raise ModelStoreError(f"{wheel.name} has no {item.member}; it is not the pinned mediapipe wheel") from error
                actual = hashlib.sha256(data).hexdigest()
                if actual != item.sha256:
                    raise ModelStoreError(f"{item.member} in {wheel.name} has sha256 {actual}, expected {item.sha256}")
                result[item.name] = data
    except zipfile.BadZipFile as error:
        raise ModelStoreError(f"{wheel} is not a readable wheel (zip): {error}") from error
    return result


def install(
    cache_dir: str | Path | None = None,
    progress: Progress | None = None,
    *,
    wheel: str | Path | None = None,
    force: bool = False,
) -> dict[str, Path]:
    """Obtain, check, convert and cache the four models; return {name: .onnx path}.

    ``wheel``: a local copy of the pinned wheel (no download). ``force``: redo everything even
    where the cache is complete. ``progress`` receives one short message per step.
    Raises ModelStoreError (one line: what failed and what to do).
    """
    from . import tflite_onnx  # imports onnx; only needed when converting

    folder = model_dir(cache_dir)
    started = time.monotonic()
    with _install_lock(folder):
        current = {s.name: s for s in status(cache_dir)}
        need_tflite = force or not all(s.tflite_ok for s in current.values()) or not (folder / LICENSE_FILE.name).is_file()
        if need_tflite:
            with tempfile.TemporaryDirectory(prefix="handgraph-mediapipe-") as scratch:
                source = Path(wheel) if wheel is not None else _download_wheel(Path(scratch), progress)
                if progress:
                    progress(f"checking {source.name} (sha256)")
                _check_wheel(source)
                extracted = _extract(source, [*MODELS.values(), LICENSE_FILE])
            for name, data in extracted.items():
                target = folder / (LICENSE_FILE.name if name == LICENSE_FILE.name else MODELS[name].filename)
                atomic_write(target, data)
        manifest = _read_manifest(folder)
        if manifest.get("converter_revision") != CONVERTER_REVISION:
            manifest = {"onnx": {}}
        converted = manifest.setdefault("onnx", {})
        for name, paths in model_paths(cache_dir).items():
            if not force and not need_tflite and current[name].onnx_ok:
                continue
            if progress:
                progress(f"converting {paths['tflite'].name} to ONNX")
            model = tflite_onnx.convert(paths["tflite"])
            data = model.SerializeToString()
            atomic_write(paths["onnx"], data)
            converted[name] = hashlib.sha256(data).hexdigest()
        manifest.update(
            mediapipe=MEDIAPIPE_VERSION,
            wheel=WHEEL_NAME,
            wheel_sha256=WHEEL_SHA256,
            converter_revision=CONVERTER_REVISION,
            tflite={name: m.sha256 for name, m in MODELS.items()},
        )
        atomic_write(folder / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True).encode())
    if progress:
        progress(f"models ready in {folder} ({time.monotonic() - started:.1f} s)")
    return {name: paths["onnx"] for name, paths in model_paths(cache_dir).items()}


def progress_to_stderr(message: str) -> None:
    """The progress of an install as a line on stderr (the default of :func:`ensure_models`)."""
    sys.stderr.write(f"handgraph: {message}\n")
    sys.stderr.flush()


def ensure_models(
    names: Iterable[str] | None = None,
    cache_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """{name: .onnx path} of the requested models (default: all four), installing on first use.

    A first use writes one line to stderr (or calls ``progress`` with each step, if given).
    """
    wanted = list(MODELS) if names is None else list(names)
    unknown = [n for n in wanted if n not in MODELS]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown}; choose from {sorted(MODELS)}")
    paths = model_paths(cache_dir)
    current = {s.name: s for s in status(cache_dir, verify=False)}
    if not all(current[n].installed for n in wanted):
        if progress is None:
            progress_to_stderr(
                f"first use: installing the MediaPipe models into {model_dir(cache_dir)} "
                f"(pip download of mediapipe=={MEDIAPIPE_VERSION}, about {WHEEL_SIZE_MB} MB, then conversion to ONNX)"
            )
        install(cache_dir, progress)
    return {n: paths[n]["onnx"] for n in wanted}
