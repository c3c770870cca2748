"""File formats: 2D detections in, 3D poses out, and the caliscope Holistic import.

The formats are specified in docs/formats.md; other tools rely on them exactly. In short:

* Detections: JSON Lines (one frame per line) or NPZ ("handgraph.detections.v1").
* Poses: JSON Lines or NPZ ("handgraph.poses.v1") to read and write; long CSV and OpenSim TRC
  (as Pose2Sim writes it) to write only.
* :func:`read_caliscope_holistic`: caliscope's ``detections_holistic.csv``.

Every problem with a file's content raises :class:`FormatError`, whose message is one line that
names the file, the line number (text formats) or the key (NPZ), the field path and what was
expected, e.g. ``det.jsonl line 12: views.cam_0[1].keypoints[4]: expected [u, v, conf]
(numbers) or null, got [1, 2]``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from .camera import FAR_OUTSIDE_IMAGE, MAX_IMAGE_SIDE, far_outside_image
from .skeleton import JOINT_NAMES, NUM_JOINTS
from .types import HAND_SIDES, Detections, HandSlot, Poses

__all__ = [
    "FormatError",
    "DETECTIONS_FORMAT",
    "POSES_FORMAT",
    "POSES_CSV_COLUMNS",
    "read_detections",
    "write_detections",
    "read_poses",
    "write_poses",
    "read_caliscope_holistic",
    "trc_marker_names",
]

DETECTIONS_FORMAT = "handgraph.detections.v1"
POSES_FORMAT = "handgraph.poses.v1"
DETECTIONS_EXTENSIONS = (".jsonl", ".npz")
POSES_READ_EXTENSIONS = (".jsonl", ".npz")
POSES_WRITE_EXTENSIONS = (".jsonl", ".npz", ".csv", ".trc")
POSES_CSV_COLUMNS = (
    "frame", "time", "hand", "track", "joint", "joint_name", "x", "y", "z", "views", "reprojection_error_px",
)  # fmt: skip

# Decimals written to text formats.
_PIXEL_DECIMALS = 3
_CONF_DECIMALS = 4
_TIME_DECIMALS = 6  # microseconds
_JOINT_DECIMALS = 6  # micrometres
_REPROJ_DECIMALS = 3
_COV_SIGNIFICANT = 8  # covariance entries are tiny (m^2): significant digits, not decimals

_TRC_FALLBACK_RATE = 30.0  # DataRate written for a sequence with fewer than two frames

# caliscope Holistic point ids: 100-120 left hand joints 0-20, 200-220 right hand.
_CALISCOPE_HAND_BASE = {100: 0, 200: 1}
_CALISCOPE_SLOTS = (HandSlot("left"), HandSlot("right"))
_CALISCOPE_COLUMNS = ("sync_index", "port", "frame_time", "point_id", "img_loc_x", "img_loc_y")


class FormatError(ValueError):
    """A file does not follow its format; the one-line message says where and what was expected."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


# --------------------------------------------------------------------------------------------
# Small helpers


_MISSING = object()


def _show(value: Any, limit: int = 60) -> str:
    """A short, one-line rendering of a (JSON) value for error messages."""
    if value is _MISSING:
        return "nothing (the field is missing)"
    try:
        text = json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_number(value: Any) -> bool:
    # JSON gives int or float; bool is an int subclass and is not a number here.
    return type(value) is float or type(value) is int


def _is_int(value: Any) -> bool:
    return type(value) is int


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        return False


def _extension(path: Path) -> str:
    return path.suffix.lower()


def _unsupported(path: Path, what: str, supported: Sequence[str]) -> FormatError:
    return FormatError(
        f"{path}: unsupported extension {path.suffix or '(none)'!r} for {what}; supported: {', '.join(supported)}"
    )


def _camera_names(cameras: Any, argument: str = "cameras") -> tuple[str, ...]:
    """A rig (anything with ``.names``) or a sequence of camera names -> tuple of unique names."""
    names = getattr(cameras, "names", cameras)
    if isinstance(names, str):
        raise ValueError(f"{argument} must be a sequence of camera names, not the string {names!r}")
    names = tuple(names)
    bad = [n for n in names if not isinstance(n, str)]
    if bad:
        raise ValueError(f"{argument} must be camera names (strings), got {bad[:3]!r}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{argument} must be unique; repeated: {duplicates}")
    return names


class _DuplicateKey(Exception):
    pass


class _BadConstant(Exception):
    pass


def _pairs_hook(pairs):
    result = {}
    for key, value in pairs:
        if key in result:
            raise _DuplicateKey(key)
        result[key] = value
    return result


def _reject_constant(name):
    raise _BadConstant(name)


class _Where:
    """Error context: one line of one file."""

    __slots__ = ("path", "lineno")

    def __init__(self, path: Path, lineno: int):
        self.path = path
        self.lineno = lineno

    def error(self, field: str, message: str) -> FormatError:
        prefix = f"{self.path} line {self.lineno}"
        return FormatError(f"{prefix}: {field}: {message}" if field else f"{prefix}: {message}")

    def expected(self, field: str, expected: str, got: Any) -> FormatError:
        return self.error(field, f"expected {expected}, got {_show(got)}")


def _json_lines(path: Path) -> Iterator[tuple[_Where, dict]]:
    """(context, object) for each non-blank line; malformed JSON raises FormatError."""
    empty = True
    with open(path, "rb") as f:
        for lineno, raw in enumerate(f, start=1):
            where = _Where(path, lineno)
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise where.error("", "not UTF-8 text") from None
            if lineno == 1:
                text = text.removeprefix("\ufeff")
            if not text.strip():
                continue
            empty = False
            try:
                obj = json.loads(text, object_pairs_hook=_pairs_hook, parse_constant=_reject_constant)
            except json.JSONDecodeError as e:
                raise where.error("", f"invalid JSON: {e.msg} at column {e.colno}") from None
            except _DuplicateKey as e:
                raise where.error("", f"invalid JSON: duplicate key {_show(e.args[0])} in an object") from None
            except _BadConstant as e:
                message = f"invalid JSON: {e.args[0]} is not allowed (use null for a missing value)"
                raise where.error("", message) from None
            except RecursionError:
                raise where.error("", "invalid JSON: nested too deeply") from None
            if not isinstance(obj, dict):
                raise where.expected("", "a JSON object", obj)
            yield where, obj
    if empty:
        raise FormatError(f"{path}: empty file (expected one JSON object per line)")


def _frame_number(where: _Where, obj: dict, previous: tuple[int, int] | None) -> int:
    frame = obj.get("frame", _MISSING)
    if not _is_int(frame):
        raise where.expected("frame", "an integer frame number", frame)
    if previous is not None and frame <= previous[0]:
        raise where.error(
            "frame",
            f"expected a frame number greater than {previous[0]} (line {previous[1]}): frames must be "
            f"strictly increasing, got {frame}",
        )
    return frame


def _hand_slot(where: _Where, field: str, entry: dict, track_required: bool = False) -> HandSlot:
    side = entry.get("hand", _MISSING)
    if side not in HAND_SIDES:
        raise where.expected(f"{field}.hand", '"left" or "right"', side)
    track = entry.get("track", _MISSING)
    if track is _MISSING and not track_required:
        track = 0
    if not _is_int(track) or track < 0:
        raise where.expected(f"{field}.track", "a non-negative integer track id", track)
    return HandSlot(side, track)


def _check_times_increasing(where_of, times: np.ndarray, source: str):
    if len(times) > 1:
        bad = np.flatnonzero(np.diff(times) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise where_of(i).error(
                "time",
                f"expected a time greater than the previous frame's ({times[i - 1]:.6f} s){source}: times "
                f"must be strictly increasing, got {times[i]:.6f}",
            )


# --------------------------------------------------------------------------------------------
# Detections


def read_detections(
    path: str | os.PathLike, cameras: Sequence[str] | None = None, fps: float | None = None
) -> Detections:
    """Read 2D detections from JSON Lines (``.jsonl``) or NPZ (``.npz``), see docs/formats.md.

    cameras: the rig's camera names in rig order (or a Rig). If given, the result has exactly these
    cameras in this order: a rig camera absent from the file is all-missing, and a camera in the
    file that is not in ``cameras`` is an error. If None: cameras in order of first appearance
    (JSONL) or as stored (NPZ).
    fps: frames per second, used for JSONL frames without "time" (time = frame / fps).
    """
    path = Path(path)
    names = None if cameras is None else _camera_names(cameras)
    if fps is not None:
        numeric = _is_number(fps) or isinstance(fps, (np.integer, np.floating))
        if not (numeric and _finite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        fps = float(fps)
    ext = _extension(path)
    if ext == ".jsonl":
        return _read_detections_jsonl(path, names, fps)
    if ext == ".npz":
        return _read_detections_npz(path, names)
    raise _unsupported(path, "detections", DETECTIONS_EXTENSIONS)


_KEYPOINT_EXPECTED = "[u, v, conf] (numbers) or null"
# Without image sizes, a file's pixels are held to the largest image a camera may have.
_FAR_EXPECTED = f"pixel coordinates within {FAR_OUTSIDE_IMAGE} image sizes of an image ({MAX_IMAGE_SIDE} px at most) from its centre"


def _parse_keypoints(where: _Where, field: str, keypoints: Any) -> list:
    if type(keypoints) is not list or len(keypoints) != NUM_JOINTS:
        raise where.expected(field, f"a list of {NUM_JOINTS} keypoints ([u, v, conf] or null)", keypoints)
    out = []
    for j, point in enumerate(keypoints):
        if point is None:
            out.append(None)
            continue
        if type(point) is not list or len(point) != 3 or not all(_is_number(c) for c in point):
            raise where.expected(f"{field}[{j}]", _KEYPOINT_EXPECTED, point)
        u, v, conf = point
        if not (_finite(u) and _finite(v)):
            raise where.expected(f"{field}[{j}]", "finite pixel coordinates", point)
        if far_outside_image([u, v]):
            raise where.expected(f"{field}[{j}]", _FAR_EXPECTED, point)
        if not (_finite(conf) and 0.0 <= conf <= 1.0):
            raise where.expected(f"{field}[{j}][2]", "a confidence in [0, 1]", conf)
        out.append(point)
    return out


def _read_detections_jsonl(path: Path, rig: tuple[str, ...] | None, fps: float | None) -> Detections:
    frames: list[int] = []
    times: list[float | None] = []
    linenos: list[int] = []
    hands_seen: dict[tuple[str, int], HandSlot] = {}
    camera_index: dict[str, int] = {} if rig is None else {n: i for i, n in enumerate(rig)}
    # (frame index, camera index, slot, 21 points or None)
    observations: list[tuple[int, int, HandSlot, list]] = []
    previous = None
    for where, obj in _json_lines(path):
        frame = _frame_number(where, obj, previous)
        previous = (frame, where.lineno)
        time = obj.get("time", _MISSING)
        if time is _MISSING:
            if fps is None:
                raise where.error(
                    "time",
                    "missing and no fps given: pass fps to read_detections (time = frame / fps) "
                    'or write "time" on every line',
                )
            time = None
        elif not (_is_number(time) and _finite(time)):
            raise where.expected("time", "a time in seconds (a finite number)", time)
        views = obj.get("views", _MISSING)
        if type(views) is not dict:
            raise where.expected("views", 'an object {"<camera name>": [hands]}', views)
        t = len(frames)
        for camera, hands in views.items():
            field = f"views.{camera}"
            if camera not in camera_index:
                if rig is not None:
                    raise where.error(
                        field, f"camera {_show(camera)} is not in the rig (cameras: {', '.join(rig)})"
                    )
                camera_index[camera] = len(camera_index)
            c = camera_index[camera]
            if type(hands) is not list:
                raise where.expected(field, 'a list of hands [{"hand": ..., "keypoints": [...]}]', hands)
            seen_here: dict[HandSlot, int] = {}
            for k, entry in enumerate(hands):
                hfield = f"{field}[{k}]"
                if type(entry) is not dict:
                    raise where.expected(hfield, 'a hand object {"hand": ..., "track": ..., "keypoints": [...]}', entry)
                slot = _hand_slot(where, hfield, entry)
                if slot in seen_here:
                    raise where.error(
                        hfield,
                        f'hand "{slot.side}" track {slot.track} appears twice in camera {_show(camera)} '
                        f"(also at {field}[{seen_here[slot]}]); give each hand of a side a distinct \"track\" id",
                    )
                seen_here[slot] = k
                points = _parse_keypoints(where, f"{hfield}.keypoints", entry.get("keypoints", _MISSING))
                hands_seen.setdefault((slot.side, slot.track), slot)
                observations.append((t, c, slot, points))
        frames.append(frame)
        times.append(time)
        linenos.append(where.lineno)

    cameras = tuple(camera_index) if rig is None else rig
    hands = tuple(sorted(hands_seen.values()))
    T, C, H = len(frames), len(cameras), len(hands)
    slot_index = {s: i for i, s in enumerate(hands)}
    keypoints = np.full((T, C, H, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((T, C, H, NUM_JOINTS))
    for t, c, slot, points in observations:
        h = slot_index[slot]
        for j, point in enumerate(points):
            if point is not None:
                keypoints[t, c, h, j] = point[0], point[1]
                confidence[t, c, h, j] = point[2]
    frames_arr = np.array(frames, dtype=np.int64)
    times_arr = np.array([f / fps if tm is None else tm for f, tm in zip(frames, times)], dtype=np.float64)
    mixed = " (times from frame / fps where a line has no time)" if any(tm is None for tm in times) else ""
    _check_times_increasing(lambda i: _Where(path, linenos[i]), times_arr, mixed)
    return Detections(keypoints, confidence, frames_arr, times_arr, cameras, hands)


def write_detections(detections: Detections, path: str | os.PathLike) -> None:
    """Write detections as JSON Lines (``.jsonl``) or NPZ (``.npz``), by extension."""
    path = Path(path)
    ext = _extension(path)
    if ext == ".jsonl":
        _write_detections_jsonl(detections, path)
    elif ext == ".npz":
        arrays = dict(
            format=np.array(DETECTIONS_FORMAT),
            keypoints=np.asarray(detections.keypoints, dtype=np.float64),
            confidence=np.asarray(detections.confidence, dtype=np.float64),
            frames=np.asarray(detections.frames, dtype=np.int64),
            times=np.asarray(detections.times, dtype=np.float64),
            cameras=np.array(list(detections.cameras), dtype=str),
            hand_sides=np.array([h.side for h in detections.hands], dtype=str),
            hand_tracks=np.array([h.track for h in detections.hands], dtype=np.int64),
        )
        with open(path, "wb") as f:  # a file object: numpy must not append ".npz"
            np.savez(f, **arrays)
    else:
        raise _unsupported(path, "detections", DETECTIONS_EXTENSIONS)


def _write_detections_jsonl(detections: Detections, path: Path) -> None:
    keypoints = np.asarray(detections.keypoints, dtype=np.float64)
    observed = np.all(np.isfinite(keypoints), axis=-1)  # [T, C, H, 21]
    pixels = np.round(keypoints, _PIXEL_DECIMALS)
    conf = np.round(np.nan_to_num(detections.confidence), _CONF_DECIMALS)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        for t in range(len(detections.frames)):
            views = {}
            for c, camera in enumerate(detections.cameras):
                hands = []
                for h, slot in enumerate(detections.hands):
                    seen = observed[t, c, h]
                    if not seen.any():
                        continue
                    points = [
                        [p[0], p[1], q] if ok else None
                        for p, q, ok in zip(pixels[t, c, h].tolist(), conf[t, c, h].tolist(), seen.tolist())
                    ]
                    hands.append({"hand": slot.side, "track": slot.track, "keypoints": points})
                views[camera] = hands
            record = {
                "frame": int(detections.frames[t]),
                "time": round(float(detections.times[t]), _TIME_DECIMALS),
                "views": views,
            }
            f.write(json.dumps(record, separators=(",", ":"), ensure_ascii=False))
            f.write("\n")


# --------------------------------------------------------------------------------------------
# NPZ helpers


class _Npz:
    """Checked access to the arrays of an NPZ file; errors name the file and the key."""

    def __init__(self, path: Path):
        self.path = path
        try:
            loaded = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
            raise FormatError(f"{path}: not a readable NPZ archive ({e})") from None
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise FormatError(f"{path}: expected an NPZ archive of named arrays, got a single .npy array")
        self.arrays: dict[str, np.ndarray] = {}
        with loaded:
            for key in loaded.files:
                try:
                    self.arrays[key] = loaded[key]
                except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
                    raise FormatError(f"{path}: key {key!r}: unreadable array ({e})") from None

    def error(self, key: str, message: str) -> FormatError:
        return FormatError(f"{self.path}: key {key!r}: {message}")

    def get(self, key: str, kinds: str, shape: tuple | None = None, ndim: int | None = None, required=True):
        if key not in self.arrays:
            if not required:
                return None
            raise FormatError(f"{self.path}: key {key!r}: missing (keys present: {', '.join(sorted(self.arrays))})")
        array = self.arrays[key]
        if array.dtype.kind not in kinds:
            raise self.error(key, f"expected a {_KIND_NAMES[kinds]} array, got dtype {array.dtype}")
        if ndim is not None and array.ndim != ndim:
            raise self.error(key, f"expected {ndim} dimensions, got shape {array.shape}")
        if shape is not None and array.shape != shape:
            raise self.error(key, f"expected shape {shape}, got {array.shape}")
        return array

    def check_format(self, expected: str):
        value = self.get("format", "US")
        if value.size != 1 or _as_str(value.reshape(-1)[0]) != expected:
            shown = _as_str(value.reshape(-1)[0]) if value.size == 1 else value.tolist()
            raise self.error("format", f"expected {expected!r}, got {_show(shown)}")

    def strings(self, key: str, length: int | None = None) -> tuple[str, ...]:
        array = self.get(key, "US", ndim=1)
        if length is not None and len(array) != length:
            raise self.error(key, f"expected {length} names, got {len(array)}")
        return tuple(_as_str(v) for v in array)

    def frames_and_times(self) -> tuple[np.ndarray, np.ndarray]:
        frames = self.get("frames", "iu", ndim=1).astype(np.int64)
        T = len(frames)
        times = self.get("times", "fiu", shape=(T,)).astype(np.float64)
        if not np.all(np.isfinite(times)):
            raise self.error("times", "expected finite times in seconds")
        for key, values in (("frames", frames), ("times", times)):
            bad = np.flatnonzero(np.diff(values) <= 0)
            if bad.size:
                i = int(bad[0]) + 1
                raise self.error(
                    key, f"expected strictly increasing values, got {values[i]} after {values[i - 1]} at index {i}"
                )
        return frames, times

    def hands(self) -> tuple[HandSlot, ...]:
        sides = self.strings("hand_sides")
        tracks = self.get("hand_tracks", "iu", shape=(len(sides),))
        slots = []
        for i, (side, track) in enumerate(zip(sides, tracks.tolist())):
            if side not in HAND_SIDES:
                raise self.error("hand_sides", f'expected "left" or "right", got {_show(side)} at index {i}')
            if track < 0:
                raise self.error("hand_tracks", f"expected non-negative track ids, got {track} at index {i}")
            slot = HandSlot(side, int(track))
            if slot in slots:
                raise self.error(
                    "hand_sides", f'hand "{side}" track {track} appears twice (indices {slots.index(slot)} and {i})'
                )
            slots.append(slot)
        return tuple(slots)


_KIND_NAMES = {"US": "string", "iu": "integer", "fiu": "numeric", "b": "boolean"}


def _as_str(value) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _read_detections_npz(path: Path, rig: tuple[str, ...] | None) -> Detections:
    npz = _Npz(path)
    npz.check_format(DETECTIONS_FORMAT)
    frames, times = npz.frames_and_times()
    cameras = npz.strings("cameras")
    duplicates = sorted({n for n in cameras if cameras.count(n) > 1})
    if duplicates:
        raise npz.error("cameras", f"expected unique camera names, repeated: {duplicates}")
    hands = npz.hands()
    T, C, H = len(frames), len(cameras), len(hands)
    keypoints = npz.get("keypoints", "fiu", shape=(T, C, H, NUM_JOINTS, 2)).astype(np.float64)
    confidence = npz.get("confidence", "fiu", shape=(T, C, H, NUM_JOINTS)).astype(np.float64)
    far = far_outside_image(keypoints)  # infinity included
    if far.any():
        bad = keypoints[far][0]
        raise npz.error("keypoints", f"expected NaN (missing) or {_FAR_EXPECTED}, got ({bad[0]:.6g}, {bad[1]:.6g})")
    observed = np.all(np.isfinite(keypoints), axis=-1)
    conf_seen = confidence[observed]
    if not np.all(np.isfinite(conf_seen) & (conf_seen >= 0.0) & (conf_seen <= 1.0)):
        bad = conf_seen[~(np.isfinite(conf_seen) & (conf_seen >= 0.0) & (conf_seen <= 1.0))][0]
        raise npz.error("confidence", f"expected confidences in [0, 1] for observed joints, got {bad}")
    if rig is not None:
        unknown = [n for n in cameras if n not in rig]
        if unknown:
            raise npz.error("cameras", f"camera {_show(unknown[0])} is not in the rig (cameras: {', '.join(rig)})")
        lookup = {n: i for i, n in enumerate(cameras)}
        kp = np.full((T, len(rig), H, NUM_JOINTS, 2), np.nan)
        cf = np.zeros((T, len(rig), H, NUM_JOINTS))
        for r, name in enumerate(rig):
            if name in lookup:
                kp[:, r] = keypoints[:, lookup[name]]
                cf[:, r] = confidence[:, lookup[name]]
        keypoints, confidence, cameras = kp, cf, rig
    return Detections(keypoints, confidence, frames, times, cameras, hands)


# --------------------------------------------------------------------------------------------
# Poses


def write_poses(poses: Poses, path: str | os.PathLike) -> None:
    """Write poses by extension: ``.jsonl``, ``.npz``, ``.csv`` (long) or ``.trc`` (OpenSim)."""
    path = Path(path)
    ext = _extension(path)
    writers = {
        ".jsonl": _write_poses_jsonl,
        ".npz": _write_poses_npz,
        ".csv": _write_poses_csv,
        ".trc": _write_poses_trc,
    }
    if ext not in writers:
        raise _unsupported(path, "poses", POSES_WRITE_EXTENSIONS)
    writers[ext](poses, path)


def read_poses(path: str | os.PathLike) -> Poses:
    """Read poses written by :func:`write_poses` (or any tool following docs/formats.md).

    Supports ``.jsonl`` and ``.npz``.
    """
    path = Path(path)
    ext = _extension(path)
    if ext == ".jsonl":
        return _read_poses_jsonl(path)
    if ext == ".npz":
        return _read_poses_npz(path)
    raise _unsupported(path, "reading poses", POSES_READ_EXTENSIONS)


def _valid_joints(poses: Poses) -> np.ndarray:
    return np.asarray(poses.valid, dtype=bool) & np.all(np.isfinite(poses.joints), axis=-1)


def _round_significant(values: list, digits: int) -> list:
    return [float(f"{v:.{digits}g}") for v in values]


def _write_poses_jsonl(poses: Poses, path: Path) -> None:
    valid = _valid_joints(poses)
    joints = np.round(np.asarray(poses.joints, dtype=np.float64), _JOINT_DECIMALS)
    reproj = np.asarray(poses.reprojection_error, dtype=np.float64)
    reproj_ok = np.isfinite(reproj)
    reproj = np.round(np.where(reproj_ok, reproj, 0.0), _REPROJ_DECIMALS)
    views = np.asarray(poses.views, dtype=np.int64)
    cov = None if poses.covariance is None else np.asarray(poses.covariance, dtype=np.float64)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        for t in range(len(poses.frames)):
            hands = []
            for h, slot in enumerate(poses.hands):
                ok = valid[t, h]
                if not ok.any():
                    continue
                okl = ok.tolist()
                entry = {
                    "hand": slot.side,
                    "track": slot.track,
                    "joints": [p if v else None for p, v in zip(joints[t, h].tolist(), okl)],
                    "views": views[t, h].tolist(),
                    "reprojection_error_px": [
                        e if good else None for e, good in zip(reproj[t, h].tolist(), reproj_ok[t, h].tolist())
                    ],
                }
                if cov is not None:
                    matrices = []
                    for j in range(NUM_JOINTS):
                        m = cov[t, h, j]
                        if okl[j] and np.all(np.isfinite(m)):
                            matrices.append([_round_significant(row, _COV_SIGNIFICANT) for row in m.tolist()])
                        else:
                            matrices.append(None)
                    entry["covariance"] = matrices
                hands.append(entry)
            record = {
                "frame": int(poses.frames[t]),
                "time": round(float(poses.times[t]), _TIME_DECIMALS),
                "hands": hands,
            }
            f.write(json.dumps(record, separators=(",", ":")))
            f.write("\n")


def _write_poses_npz(poses: Poses, path: Path) -> None:
    valid = _valid_joints(poses)
    joints = np.where(valid[..., None], np.asarray(poses.joints, dtype=np.float64), np.nan)
    arrays = dict(
        format=np.array(POSES_FORMAT),
        frames=np.asarray(poses.frames, dtype=np.int64),
        times=np.asarray(poses.times, dtype=np.float64),
        joints=joints,
        valid=valid,
        views=np.asarray(poses.views, dtype=np.int64),
        reprojection_error=np.asarray(poses.reprojection_error, dtype=np.float64),
        hand_sides=np.array([h.side for h in poses.hands], dtype=str),
        hand_tracks=np.array([h.track for h in poses.hands], dtype=np.int64),
    )
    if poses.covariance is not None:
        arrays["covariance"] = np.asarray(poses.covariance, dtype=np.float64)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _fmt(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}" if math.isfinite(value) else ""


def _write_poses_csv(poses: Poses, path: Path) -> None:
    valid = _valid_joints(poses)
    with open(path, "w", encoding="utf-8", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(POSES_CSV_COLUMNS)
        for t, h, j in zip(*np.nonzero(valid)):
            slot = poses.hands[h]
            x, y, z = poses.joints[t, h, j].tolist()
            writer.writerow(
                (
                    int(poses.frames[t]),
                    _fmt(float(poses.times[t]), _TIME_DECIMALS),
                    slot.side,
                    slot.track,
                    int(j),
                    JOINT_NAMES[j],
                    _fmt(x, _JOINT_DECIMALS),
                    _fmt(y, _JOINT_DECIMALS),
                    _fmt(z, _JOINT_DECIMALS),
                    int(poses.views[t, h, j]),
                    _fmt(float(poses.reprojection_error[t, h, j]), _REPROJ_DECIMALS),
                )
            )


def trc_marker_names(hands: Sequence[HandSlot]) -> list[str]:
    """TRC marker names: ``<side>_<joint_name>`` (``<side>_track<k>_<joint_name>`` for track k > 0)."""
    names = []
    for slot in hands:
        prefix = slot.side if slot.track == 0 else f"{slot.side}_track{slot.track}"
        names.extend(f"{prefix}_{joint}" for joint in JOINT_NAMES)
    return names


def _trc_rate(frames: np.ndarray, times: np.ndarray) -> float:
    if len(frames) < 2:
        return _TRC_FALLBACK_RATE
    interval = float(np.median(np.diff(times) / np.diff(frames)))  # seconds per frame number
    return 1.0 / interval if interval > 0 else _TRC_FALLBACK_RATE


def _write_poses_trc(poses: Poses, path: Path) -> None:
    valid = _valid_joints(poses)
    markers = trc_marker_names(poses.hands)
    T = len(poses.frames)
    rate = f"{_trc_rate(poses.frames, poses.times):.6g}"
    start = int(poses.frames[0]) if T else 0
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        "\t".join(map(str, (rate, rate, T, len(markers), "m", rate, start, T))),
        "Frame#\tTime\t" + "\t\t\t".join(markers) + "\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(markers))),
    ]
    joints = np.where(valid[..., None], np.asarray(poses.joints, dtype=np.float64), np.nan)
    flat = joints.reshape(T, len(markers) * 3)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        for line in header:
            f.write(line + "\n")
        for t in range(T):
            cells = [_fmt(v, _JOINT_DECIMALS) for v in flat[t].tolist()]
            f.write("\t".join([str(int(poses.frames[t])), _fmt(float(poses.times[t]), _TIME_DECIMALS), *cells]) + "\n")


def _read_poses_jsonl(path: Path) -> Poses:
    frames: list[int] = []
    times: list[float] = []
    linenos: list[int] = []
    entries: list[tuple[int, HandSlot, list, list, list, list | None]] = []
    slots: set[HandSlot] = set()
    any_covariance = False
    previous = None
    for where, obj in _json_lines(path):
        frame = _frame_number(where, obj, previous)
        previous = (frame, where.lineno)
        time = obj.get("time", _MISSING)
        if not (_is_number(time) and _finite(time)):
            raise where.expected("time", "a time in seconds (a finite number)", time)
        hands = obj.get("hands", _MISSING)
        if type(hands) is not list:
            raise where.expected("hands", "a list of hand objects (possibly empty)", hands)
        seen: dict[HandSlot, int] = {}
        t = len(frames)
        for k, entry in enumerate(hands):
            field = f"hands[{k}]"
            if type(entry) is not dict:
                raise where.expected(field, 'a hand object {"hand": ..., "track": ..., "joints": [...]}', entry)
            slot = _hand_slot(where, field, entry)
            if slot in seen:
                raise where.error(
                    field,
                    f'hand "{slot.side}" track {slot.track} appears twice in this frame (also at hands[{seen[slot]}]); '
                    'give each hand of a side a distinct "track" id',
                )
            seen[slot] = k
            joints = entry.get("joints", _MISSING)
            if type(joints) is not list or len(joints) != NUM_JOINTS:
                raise where.expected(f"{field}.joints", f"a list of {NUM_JOINTS} joints ([x, y, z] or null)", joints)
            for j, p in enumerate(joints):
                if p is not None and (
                    type(p) is not list or len(p) != 3 or not all(_is_number(c) and _finite(c) for c in p)
                ):
                    raise where.expected(f"{field}.joints[{j}]", "[x, y, z] (finite numbers, metres) or null", p)
            views = entry.get("views", _MISSING)
            if views is _MISSING:
                views = [0] * NUM_JOINTS
            elif type(views) is not list or len(views) != NUM_JOINTS:
                raise where.expected(f"{field}.views", f"a list of {NUM_JOINTS} non-negative integers", views)
            for j, v in enumerate(views):
                if not _is_int(v) or v < 0:
                    raise where.expected(f"{field}.views[{j}]", "a non-negative integer (number of views)", v)
            reproj = entry.get("reprojection_error_px", _MISSING)
            if reproj is _MISSING:
                reproj = [None] * NUM_JOINTS
            elif type(reproj) is not list or len(reproj) != NUM_JOINTS:
                raise where.expected(
                    f"{field}.reprojection_error_px", f"a list of {NUM_JOINTS} numbers (pixels) or nulls", reproj
                )
            for j, e in enumerate(reproj):
                if e is not None and not (_is_number(e) and _finite(e) and e >= 0):
                    raise where.expected(
                        f"{field}.reprojection_error_px[{j}]", "a non-negative number (pixels) or null", e
                    )
            cov = entry.get("covariance", _MISSING)
            if cov is _MISSING or cov is None:
                cov = None
            else:
                if type(cov) is not list or len(cov) != NUM_JOINTS:
                    raise where.expected(f"{field}.covariance", f"a list of {NUM_JOINTS} 3x3 matrices or nulls", cov)
                for j, m in enumerate(cov):
                    if m is not None and not (
                        type(m) is list
                        and len(m) == 3
                        and all(
                            type(r) is list and len(r) == 3 and all(_is_number(c) and _finite(c) for c in r) for r in m
                        )
                    ):
                        raise where.expected(
                            f"{field}.covariance[{j}]", "a 3x3 nested list of finite numbers (m^2) or null", m
                        )
                any_covariance = True
            slots.add(slot)
            entries.append((t, slot, joints, views, reproj, cov))
        frames.append(frame)
        times.append(float(time))
        linenos.append(where.lineno)

    hands = tuple(sorted(slots))
    index = {s: i for i, s in enumerate(hands)}
    T, H = len(frames), len(hands)
    joints_arr = np.full((T, H, NUM_JOINTS, 3), np.nan)
    valid = np.zeros((T, H, NUM_JOINTS), dtype=bool)
    views_arr = np.zeros((T, H, NUM_JOINTS), dtype=np.int64)
    reproj_arr = np.full((T, H, NUM_JOINTS), np.nan)
    cov_arr = np.full((T, H, NUM_JOINTS, 3, 3), np.nan) if any_covariance else None
    for t, slot, joints, views, reproj, cov in entries:
        h = index[slot]
        for j in range(NUM_JOINTS):
            if joints[j] is not None:
                joints_arr[t, h, j] = joints[j]
                valid[t, h, j] = True
            if reproj[j] is not None:
                reproj_arr[t, h, j] = reproj[j]
            if cov is not None and cov[j] is not None:
                cov_arr[t, h, j] = cov[j]
        views_arr[t, h] = views
    times_arr = np.array(times, dtype=np.float64)
    _check_times_increasing(lambda i: _Where(path, linenos[i]), times_arr, "")
    return Poses(
        frames=np.array(frames, dtype=np.int64),
        times=times_arr,
        joints=joints_arr,
        valid=valid,
        views=views_arr,
        reprojection_error=reproj_arr,
        hands=hands,
        covariance=cov_arr,
    )


def _read_poses_npz(path: Path) -> Poses:
    npz = _Npz(path)
    npz.check_format(POSES_FORMAT)
    frames, times = npz.frames_and_times()
    hands = npz.hands()
    T, H = len(frames), len(hands)
    joints = npz.get("joints", "fiu", shape=(T, H, NUM_JOINTS, 3)).astype(np.float64)
    valid = npz.get("valid", "b", shape=(T, H, NUM_JOINTS))
    views = npz.get("views", "iu", shape=(T, H, NUM_JOINTS)).astype(np.int64)
    reproj = npz.get("reprojection_error", "fiu", shape=(T, H, NUM_JOINTS)).astype(np.float64)
    cov = npz.get("covariance", "fiu", shape=(T, H, NUM_JOINTS, 3, 3), required=False)
    if not np.all(np.isfinite(joints[valid])):
        raise npz.error("joints", "expected finite coordinates wherever 'valid' is true")
    if np.any(views < 0):
        raise npz.error("views", "expected non-negative view counts")
    return Poses(
        frames=frames,
        times=times,
        joints=joints,
        valid=valid,
        views=views,
        reprojection_error=reproj,
        hands=hands,
        covariance=None if cov is None else cov.astype(np.float64),
    )


# --------------------------------------------------------------------------------------------
# caliscope


def read_caliscope_holistic(csv_path: str | os.PathLike, cameras: Sequence[str]) -> Detections:
    """Import caliscope's MediaPipe Holistic ``detections_holistic.csv`` as 2D hand detections.

    cameras: the rig's camera names in rig order (or a Rig); port p is camera ``cam_{p}``.
    point_id 100-120 -> left hand joints 0-20, 200-220 -> right hand; other ids are ignored.
    Detected joints get confidence 1 (Holistic gives none). Frames are the sync indices present in
    the file (any point id); a frame's time is the mean ``frame_time`` over the ports that have a
    row at that sync index, minus the first frame's.
    """
    path = Path(csv_path)
    rig = _camera_names(cameras)
    camera_index = {n: i for i, n in enumerate(rig)}
    frame_times: dict[int, dict[int, float]] = {}
    hand_rows: list[tuple[int, int, int, int, float, float]] = []  # sync, camera, hand, joint, x, y
    seen: dict[tuple[int, int, int], int] = {}
    with open(path, "r", encoding="utf-8-sig", newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        while header is not None and not any(cell.strip() for cell in header):
            header = next(reader, None)
        if header is None:
            raise FormatError(f"{path}: empty file (expected a header line and one row per point)")
        header_line = reader.line_num
        columns = [cell.strip() for cell in header]
        missing = [c for c in _CALISCOPE_COLUMNS if c not in columns]
        if missing:
            raise FormatError(
                f"{path} line {header_line}: header: expected columns {', '.join(_CALISCOPE_COLUMNS)}; "
                f"missing {', '.join(missing)}"
            )
        col = {c: columns.index(c) for c in _CALISCOPE_COLUMNS}
        needed = max(col.values()) + 1
        for row in reader:
            lineno = reader.line_num
            if not any(cell.strip() for cell in row):
                continue
            where = _Where(path, lineno)
            if len(row) < needed:
                raise where.error("", f"expected at least {needed} columns, got {len(row)}")

            def integer(name):
                text = row[col[name]].strip()
                try:
                    return int(text)
                except ValueError:
                    raise where.expected(name, "an integer", text) from None

            def number(name, allow_empty=False):
                text = row[col[name]].strip()
                if allow_empty and text == "":
                    return math.nan
                try:
                    value = float(text)
                except ValueError:
                    value = math.nan
                if not math.isfinite(value):
                    raise where.expected(name, "a finite number", text)
                return value

            sync = integer("sync_index")
            port = integer("port")
            camera = f"cam_{port}"
            if camera not in camera_index:
                raise where.error(
                    "port", f"port {port} is camera {camera!r}, which is not in the rig (cameras: {', '.join(rig)})"
                )
            c = camera_index[camera]
            point = integer("point_id")
            frame_times.setdefault(sync, {}).setdefault(c, number("frame_time"))
            base = point - point % 100
            joint = point % 100
            if base not in _CALISCOPE_HAND_BASE or joint >= NUM_JOINTS:
                continue
            h = _CALISCOPE_HAND_BASE[base]
            key = (sync, c, point)
            if key in seen:
                raise where.error(
                    "point_id", f"point {point} of sync_index {sync}, port {port} appears twice (also line {seen[key]})"
                )
            seen[key] = lineno
            x = number("img_loc_x", allow_empty=True)
            y = number("img_loc_y", allow_empty=True)
            if math.isnan(x) or math.isnan(y):
                continue  # no image location: not detected
            hand_rows.append((sync, c, h, joint, x, y))

    syncs = np.array(sorted(frame_times), dtype=np.int64)
    T, C, H = len(syncs), len(rig), len(_CALISCOPE_SLOTS)
    if T == 0:
        raise FormatError(f"{path}: no data rows after the header")
    raw_times = np.array([np.mean(list(frame_times[int(s)].values())) for s in syncs])
    times = raw_times - raw_times[0]
    bad = np.flatnonzero(np.diff(times) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise FormatError(
            f"{path}: frame_time: expected the mean frame_time to increase with sync_index, but sync_index "
            f"{syncs[i]} ({raw_times[i]:.6f} s) is not later than sync_index {syncs[i - 1]} ({raw_times[i - 1]:.6f} s)"
        )
    keypoints = np.full((T, C, H, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((T, C, H, NUM_JOINTS))
    if hand_rows:
        rows = np.array(hand_rows, dtype=np.float64)
        t = np.searchsorted(syncs, rows[:, 0].astype(np.int64))
        c, h, j = (rows[:, k].astype(np.int64) for k in (1, 2, 3))
        keypoints[t, c, h, j] = rows[:, 4:6]
        confidence[t, c, h, j] = 1.0
    return Detections(keypoints, confidence, syncs, times, rig, _CALISCOPE_SLOTS)
