"""Download the published pipeline's models from their official locations (needs internet).

OpenMMLab publishes RTMPose / RTMW / DWPose, RTMDet and YOLOX as "ONNX SDK" zips (an mmdeploy
end2end.onnx with its pipeline.json) under download.openmmlab.com, the addresses rtmlib uses.
Ultralytics publishes YOLO11 as PyTorch .pt files only (no ONNX release asset), so YOLO11 is
exported by the user: ``pip install ultralytics`` then ``yolo export model=yolo11x.pt
format=onnx`` (Ultralytics' licence is AGPL-3.0), and the resulting file given to
:class:`~handgraph.clients.frontend.paper_models.YOLO11PersonDetector`.

Nothing here is checked against pinned hashes (they could not be verified where this was
written); each extracted file's sha256 goes into ``paper_models.json`` beside it instead, so a
later download can be compared with it. The tests never call :func:`fetch_paper_models`.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import urllib.error
import urllib.request
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from handgraph.estimators.io.atomic import atomic_open, atomic_write

from .downloads import sha256_file
from .runtime import cache_root

OPENMMLAB = "https://download.openmmlab.com/mmpose/v1/projects/"
MANIFEST = "paper_models.json"
DOWNLOAD_TIMEOUT_S = 30

YOLO11_EXPORT_HINT = (
    "YOLO11 has no published ONNX file: run `pip install ultralytics` and "
    "`yolo export model=yolo11x.pt format=onnx` (any size n/s/m/l/x), then pass the .onnx file"
)

Progress = Callable[[str, int, int | None], None]  # (model name, bytes so far, total or None)


class PaperFetchError(RuntimeError):
    """A model could not be downloaded or unpacked; the message is one line for the user."""


@dataclass(frozen=True)
class PaperModel:
    """One downloadable model: the file stem it is saved as, where it comes from, its adapter."""

    name: str
    url: str
    adapter: str  # the class in paper_models that runs it
    description: str


PAPER_MODELS: tuple[PaperModel, ...] = (
    PaperModel(
        "rtmw-x-wholebody-384x288",
        OPENMMLAB + "rtmw/onnx_sdk/rtmw-x_simcc-cocktail13_pt-ucoco_270e-384x288-0949e3a9_20230925.zip",
        "RTMPoseWholeBody",
        "RTMW-x whole-body, 133 keypoints, 288x384 input (rtmlib's 'performance' whole-body model)",
    ),
    PaperModel(
        "rtmpose-l-wholebody-384x288",
        OPENMMLAB + "rtmposev1/onnx_sdk/rtmpose-l_simcc-ucoco_dw-ucoco_270e-384x288-2438fd99_20230728.zip",
        "RTMPoseWholeBody",
        "RTMPose-l whole-body distilled by DWPose, 133 keypoints, 288x384 input",
    ),
    PaperModel(
        "rtmpose-m-hand-256x256",
        OPENMMLAB + "rtmposev1/onnx_sdk/rtmpose-m_simcc-hand5_pt-aic-coco_210e-256x256-74fb594_20230320.zip",
        "RTMPoseHand",
        "RTMPose-m hand (5 hand datasets), 21 keypoints, 256x256 input",
    ),
    PaperModel(
        "yolox-m-humanart-640",
        OPENMMLAB + "rtmposev1/onnx_sdk/yolox_m_8xb8-300e_humanart-c2c7a14a.zip",
        "YOLOXPersonDetector",
        "YOLOX-m person detector (Human-Art), 640x640 input (rtmlib's 'balanced' detector)",
    ),
    PaperModel(
        "rtmdet-m-person-640",
        OPENMMLAB + "rtmposev1/onnx_sdk/rtmdet_m_8xb32-100e_coco-obj365-person-235e8209.zip",
        "RTMDetPersonDetector",
        "RTMDet-m person detector (COCO + Objects365), 640x640 input",
    ),
)
DEFAULT_PAPER_SET = ("rtmw-x-wholebody-384x288", "rtmpose-m-hand-256x256", "yolox-m-humanart-640")


def default_paper_dir() -> Path:
    """Where fetched paper models go: ``<cache root>/paper`` (:func:`.runtime.cache_root`)."""
    return cache_root() / "paper"


def _select(names: Sequence[str] | None) -> list[PaperModel]:
    by_name = {m.name: m for m in PAPER_MODELS}
    wanted = list(DEFAULT_PAPER_SET if names is None else names)
    unknown = [n for n in wanted if n not in by_name]
    if unknown:
        raise ValueError(f"unknown paper model(s) {unknown}; choose from {sorted(by_name)}")
    return [by_name[n] for n in wanted]


def _download(model: PaperModel, target: Path, progress: Progress | None) -> None:
    try:
        with urllib.request.urlopen(model.url, timeout=DOWNLOAD_TIMEOUT_S) as response, target.open("wb") as out:
            length = response.headers.get("Content-Length")
            total = int(length) if length and length.isdigit() else None
            done = 0
            while chunk := response.read(1 << 20):
                out.write(chunk)
                done += len(chunk)
                if progress is not None:
                    progress(model.name, done, total)
    except OSError as error:  # urllib's URLError is one
        reason = getattr(error, "reason", error)
        raise PaperFetchError(
            f"could not download {model.name} from {model.url}: {reason} "
            "(no internet here? download it on another machine and pass the .onnx file)"
        ) from error


def extract_onnx(archive: Path, target: Path) -> None:
    """Copy the one ``.onnx`` member of an ONNX SDK zip to ``target`` (and its pipeline.json
    beside it as ``<target stem>.pipeline.json``), reading members rather than extracting
    paths from the archive."""
    try:
        with zipfile.ZipFile(archive) as zipped:
            members = [n for n in zipped.namelist() if n.endswith(".onnx")]
            if len(members) != 1:
                raise PaperFetchError(f"{archive.name} holds {len(members)} .onnx files {members}, expected one")
            with zipped.open(members[0]) as source, atomic_open(target, "wb") as out:
                shutil.copyfileobj(source, out, 1 << 20)
            pipelines = [n for n in zipped.namelist() if n.endswith("pipeline.json")]
            if pipelines:
                atomic_write(target.with_name(target.stem + ".pipeline.json"), zipped.read(pipelines[0]))
    except zipfile.BadZipFile as error:
        raise PaperFetchError(f"{archive.name} is not a zip archive: {error}") from error


def _read_manifest(dest: Path) -> dict:
    path = dest / MANIFEST
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}  # rewritten below


def fetch_paper_models(
    dest: str | Path | None = None,
    progress: Progress | None = None,
    names: Sequence[str] | None = None,
    force: bool = False,
) -> dict[str, Path]:
    """Download the paper models (``names``, default :data:`DEFAULT_PAPER_SET`) into ``dest``.

    Each becomes ``dest/<name>.onnx``; a file already there is kept unless ``force``. Returns
    {name: path}. Raises :class:`PaperFetchError` with a one-line reason when a download fails
    (no internet, for example) and ValueError for an unknown name.
    """
    models = _select(names)
    dest = Path(dest) if dest is not None else default_paper_dir()
    dest.mkdir(parents=True, exist_ok=True)
    manifest = _read_manifest(dest)
    paths = {}
    for model in models:
        target = dest / f"{model.name}.onnx"
        if force or not target.is_file():
            with tempfile.TemporaryDirectory(dir=dest) as scratch:
                archive = Path(scratch) / "download.zip"
                _download(model, archive, progress)
                extract_onnx(archive, target)
        manifest[model.name] = {
            "file": target.name,
            "url": model.url,
            "adapter": model.adapter,
            "description": model.description,
            "sha256": sha256_file(target),
        }
        paths[model.name] = target
    atomic_write(dest / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return paths
