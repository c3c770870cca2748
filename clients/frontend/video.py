"""Several synchronised cameras read together: video files or folders of images.

Frame numbers. Camera c's source frame for the synchronised frame number ``n`` is
``offsets[c] + n``; the front end visits ``n = 0, stride, 2 * stride, ...``, and its index
``t`` (0, 1, 2, ...) is the position in that list. A clip ends where the shortest camera ends,
with a :class:`~.errors.FrontEndWarning` naming that camera and the others' lengths.

Memory. The front end reads every frame once in order (person and body pose), then again while
it tracks both hands forward *and backward* from their keyframes (side by side, sharing what is
decoded: :mod:`.pipeline`), so a clip longer than the cache is decoded up to about twice.
Holding a whole 4K clip is out of the question (25 MB a frame and camera), and decoding from the
start for every backward step is quadratic, so each camera keeps a small cache of decoded
*blocks* of consecutive frames (least recently used first out) within a memory budget: a miss
decodes the whole block after one seek (``CAP_PROP_POS_FRAMES``, verified, and re-decoding from
the start where a container does not seek exactly). Walking backward then costs one seek per
block, not one per frame. Folders of images are random access anyway and use the same cache.
"""

from __future__ import annotations

import math
import re
import warnings
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import cv2
import numpy as np

from .errors import FrontEndInputError, FrontEndWarning

__all__ = [
    "IMAGE_SUFFIXES",
    "CameraStream",
    "FrameSource",
    "MultiVideo",
    "VideoError",
    "open_source",
    "open_videos",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_CACHE_MB = 2048  # decoded frames held for all cameras together
DEFAULT_FOLDER_FPS = 30.0
_MAX_BLOCK = 32


class VideoError(FrontEndInputError):
    """A video or image folder cannot be used, or an option of :func:`open_videos` is out of range;
    the message names the file or the parameter and what is wrong."""


def _natural_key(path: Path) -> list:
    """'frame_10.png' after 'frame_9.png': numbers compare as numbers."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


class FrameSource:
    """The frames of one camera as recorded: a video file or a folder of images.

    ``count``: the number of frames (a video's header count; a video that turns out shorter
    ends earlier, see :meth:`read`). ``fps``: None for a folder. ``size``: (width, height).
    """

    path: Path
    count: int
    fps: float | None
    size: tuple[int, int]

    def read(self, start: int, count: int, step: int = 1) -> list[np.ndarray]:
        """Frames ``start, start + step, ...`` (``count`` of them, fewer at the end): [H, W, 3] uint8 BGR."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the decoder (a no-op for folders)."""


class _VideoFile(FrameSource):
    def __init__(self, path: Path):
        self.path = path
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise VideoError(f"{path}: cannot be opened as a video (not a video file, or OpenCV has no decoder for it)")
        self.count = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.fps = fps if math.isfinite(fps) and fps > 0 else None
        self.size = (int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if self.count <= 0 or min(self.size) <= 0:
            raise VideoError(f"{path}: OpenCV reads no frames from it (frame count {self.count}, size {self.size})")
        self._position = 0  # the index of the frame the next read() returns

    def _seek(self, index: int) -> None:
        if index == self._position:
            return
        self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        if int(self._capture.get(cv2.CAP_PROP_POS_FRAMES)) != index:
            # This container does not seek exactly: decode from the start instead.
            self._capture.release()
            self._capture = cv2.VideoCapture(str(self.path))
            for _ in range(index):
                if not self._capture.grab():
                    break
        self._position = index

    def read(self, start: int, count: int, step: int = 1) -> list[np.ndarray]:
        self._seek(start)
        frames = []
        for k in range((count - 1) * step + 1 if count > 0 else 0):
            wanted = k % step == 0
            if wanted:
                ok, image = self._capture.read()
            else:
                ok, image = self._capture.grab(), None  # skipped: decoded, not converted to BGR
            if not ok:
                self._position = -1  # unknown: seek next time
                break
            self._position += 1
            if wanted:
                frames.append(image)
        return frames

    def close(self) -> None:
        self._capture.release()


class _ImageFolder(FrameSource):
    def __init__(self, path: Path):
        self.path = path
        self.files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
        if not self.files:
            raise VideoError(f"{path}: the folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        first = self._load(self.files[0])
        self.size = (first.shape[1], first.shape[0])
        self.count = len(self.files)
        self.fps = None

    def _load(self, file: Path) -> np.ndarray:
        image = cv2.imread(str(file), cv2.IMREAD_COLOR)
        if image is None:
            raise VideoError(f"{file}: cannot be read as an image")
        if hasattr(self, "size") and (image.shape[1], image.shape[0]) != self.size:
            raise VideoError(f"{file}: is {image.shape[1]}x{image.shape[0]}, the folder's first image {self.size[0]}x{self.size[1]}")
        return image

    def read(self, start: int, count: int, step: int = 1) -> list[np.ndarray]:
        indices = range(start, min(start + count * step, self.count), step)
        return [self._load(self.files[i]) for i in indices]


def open_source(path: str | Path) -> FrameSource:
    """A video file or a folder of images; VideoError naming the path if it is neither."""
    path = Path(path)
    if path.is_dir():
        return _ImageFolder(path)
    if not path.exists():
        raise VideoError(f"{path}: no such video file or image folder")
    return _VideoFile(path)


class CameraStream:
    """One camera in synchronised frame indices: ``frame(t)`` is source frame ``offset + t * stride``.

    Decoded frames are cached in blocks of ``block`` consecutive indices, at most ``blocks`` of
    them (least recently used dropped first): see the module docstring.
    """

    def __init__(self, source: FrameSource, offset: int, stride: int, length: int, block: int, blocks: int):
        self.source, self.offset, self.stride, self.length = source, offset, stride, length
        self.block, self.blocks = max(1, int(block)), max(1, int(blocks))
        self._cache: OrderedDict[int, list[np.ndarray]] = OrderedDict()
        self.decoded_blocks = 0  # how many blocks were decoded (a figure for the benchmarks)
        self.decoded_frames = 0  # how many frames those blocks held (frames decoded, seeks aside)

    @property
    def path(self) -> Path:
        return self.source.path

    def frame(self, t: int) -> np.ndarray:
        """[H, W, 3] uint8 BGR of index ``t``; VideoError when the file ends before it."""
        if not 0 <= t < self.length:
            raise IndexError(f"frame index {t} is outside 0..{self.length - 1}")
        number, within = divmod(t, self.block)
        frames = self._cache.get(number)
        if frames is None:
            start = number * self.block
            count = min(self.block, self.length - start)
            frames = self.source.read(self.offset + start * self.stride, count, self.stride)
            self.decoded_blocks += 1
            self.decoded_frames += len(frames)
            self._cache[number] = frames
            while len(self._cache) > self.blocks:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(number)
        if within >= len(frames):
            source_index = self.offset + t * self.stride
            raise VideoError(
                f"{self.source.path}: frame {source_index} could not be decoded (its header says {self.source.count} frames)"
            )
        return frames[within]

    def cached(self, t: int) -> bool:
        """Whether :meth:`frame` has index ``t`` without decoding."""
        return t // self.block in self._cache

    def close(self) -> None:
        self._cache.clear()
        self.source.close()


@dataclass(eq=False)
class MultiVideo:
    """Synchronised cameras, read together.

    cameras: one :class:`CameraStream` each, in the order given. length: T frame indices.
    stride: source frames between indices. fps: the recordings' frame rate.
    frame_numbers: [T] synchronised frame numbers ``t * stride``; times: [T] seconds.
    """

    cameras: list[CameraStream]
    length: int
    stride: int
    fps: float

    @property
    def frame_numbers(self) -> np.ndarray:
        return np.arange(self.length, dtype=np.int64) * self.stride

    @property
    def times(self) -> np.ndarray:
        return self.frame_numbers / self.fps

    def __len__(self) -> int:
        return self.length

    def frames(self, t: int) -> list[np.ndarray]:
        """Every camera's image at index ``t``: C x [H, W, 3] uint8 BGR."""
        return [camera.frame(t) for camera in self.cameras]

    def __iter__(self) -> Iterator[tuple[int, list[np.ndarray]]]:
        """(t, images) in order. A video shorter than its header says ends the clip there:
        ``length`` shrinks to the frames every camera delivered."""
        t = 0
        while t < self.length:
            try:
                images = self.frames(t)
            except VideoError as error:
                if t == 0:
                    raise
                warnings.warn(f"{error}: every camera is cut to its {t} frames", FrontEndWarning, stacklevel=2)
                self.truncate(t)
                return
            yield t, images
            t += 1

    def truncate(self, length: int) -> None:
        self.length = min(self.length, int(length))
        for camera in self.cameras:
            camera.length = self.length

    def close(self) -> None:
        for camera in self.cameras:
            camera.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _warn_short(sources: Sequence[FrameSource], lengths: Sequence[int], length: int, stride: int) -> None:
    """A FrontEndWarning naming each camera that ends before the others where that cuts the clip
    (lengths: [C] frame indices each camera has after its offset)."""
    if length < min(lengths) or min(lengths) == max(lengths):
        return
    used = f" (one frame in {stride})" if stride > 1 else ""
    for c, (source, count) in enumerate(zip(sources, lengths)):
        if count == length:
            others = ", ".join(str(n) for k, n in enumerate(lengths) if k != c)
            warnings.warn(
                f"{source.path}: ends after {count} frames{used}, the other videos have {others}: every camera is cut to {count}",
                FrontEndWarning,
                stacklevel=3,
            )


def open_videos(
    paths: Sequence[str | Path],
    offsets: Sequence[int] | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float | None = None,
    cache_mb: float = DEFAULT_CACHE_MB,
) -> MultiVideo:
    """Open one video file or image folder per camera.

    offsets: [C] source frames to skip at the start of each camera so that they are in step
    (default all 0; the earliest camera has 0). stride: use every ``stride``-th frame.
    max_frames: at most this many indices. fps: the frame rate (default: the videos'; they
    must agree within 1 %; folders of images: 30). cache_mb: decoded frames kept, all cameras
    together. Raises VideoError naming the file or the parameter at fault.
    """
    if not paths:
        raise VideoError("no videos given")
    offsets = [0] * len(paths) if offsets is None else [int(o) for o in offsets]
    if len(offsets) != len(paths):
        raise VideoError(f"offsets has {len(offsets)} values for {len(paths)} videos; give one per video", "offsets")
    if any(o < 0 for o in offsets):
        raise VideoError(f"offsets {offsets}: the frames skipped at the start of each video must be >= 0", "offsets")
    if int(stride) < 1:
        raise VideoError(f"stride must be at least 1, got {stride}", "stride")
    stride = int(stride)
    if max_frames is not None and int(max_frames) < 1:
        raise VideoError(f"max_frames must be at least 1, got {max_frames}", "max_frames")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise VideoError(f"fps must be a positive number, got {fps}", "fps")
    sources: list[FrameSource] = []
    try:
        for path in paths:
            sources.append(open_source(path))
        rates = {s.path: s.fps for s in sources if s.fps is not None}
        if fps is None:
            if rates:
                first = next(iter(rates.values()))
                if any(abs(r - first) > 0.01 * first for r in rates.values()):
                    raise VideoError(
                        f"fps not given, and the videos' frame rates differ ({', '.join(f'{p.name} {r:g}' for p, r in rates.items())}); "
                        "they must be one synchronised recording, or the rate to use be given",
                        "fps",
                    )
                fps = first
            else:
                fps = DEFAULT_FOLDER_FPS
        lengths = []
        for source, offset in zip(sources, offsets):
            if offset >= source.count:
                raise VideoError(f"{source.path}: offset {offset} is beyond its {source.count} frames")
            lengths.append((source.count - offset - 1) // stride + 1)
        length = min(lengths)
        if max_frames is not None:
            length = min(length, int(max_frames))
        _warn_short(sources, lengths, length, stride)
        per_camera = cache_mb * 1e6 / len(sources)
        cameras = []
        for source, offset in zip(sources, offsets):
            frame_bytes = source.size[0] * source.size[1] * 3
            # three blocks per camera: the one being walked, its neighbour, and one spare
            block = int(np.clip(per_camera // (3 * frame_bytes), 1, _MAX_BLOCK))
            cameras.append(CameraStream(source, offset, stride, length, block, 3))
    except BaseException:
        for source in sources:
            source.close()
        raise
    return MultiVideo(cameras, length, stride, float(fps))
