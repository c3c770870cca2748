"""Import caliscope's MediaPipe Holistic ``detections_holistic.csv`` as 2D hand detections."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..skeleton import NUM_JOINTS
from ..types import Detections, HandSlot
from .records import FormatError, Where, camera_names

# caliscope Holistic point ids: 100-120 left hand joints 0-20, 200-220 right hand.
_HAND_BASE = {100: 0, 200: 1}
_SLOTS = (HandSlot("left"), HandSlot("right"))
_COLUMNS = ("sync_index", "port", "frame_time", "point_id", "img_loc_x", "img_loc_y")


def read_caliscope_holistic(csv_path: str | os.PathLike, cameras: Sequence[str]) -> Detections:
    """Import caliscope's MediaPipe Holistic ``detections_holistic.csv`` as 2D hand detections.

    cameras: the rig's camera names in rig order (or a Rig); port p is camera ``cam_{p}``.
    point_id 100-120 -> left hand joints 0-20, 200-220 -> right hand; other ids are ignored.
    Detected joints get confidence 1 (Holistic gives none). Frames are the sync indices present in
    the file (any point id); a frame's time is the mean ``frame_time`` over the ports that have a
    row at that sync index, minus the first frame's.
    """
    path = Path(csv_path)
    rig = camera_names(cameras)
    frame_times, hand_rows = _read_rows(path, rig)
    syncs = np.array(sorted(frame_times), dtype=np.int64)
    T, C, H = len(syncs), len(rig), len(_SLOTS)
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
    return Detections(keypoints, confidence, syncs, times, rig, _SLOTS)


def _read_rows(
    path: Path, rig: tuple[str, ...]
) -> tuple[dict[int, dict[int, float]], list[tuple[int, int, int, int, float, float]]]:
    """The file's rows: frame_time per sync index and camera index (every point id counts), and
    (sync, camera, hand, joint, x, y) for each detected hand joint."""
    camera_index = {n: i for i, n in enumerate(rig)}
    frame_times: dict[int, dict[int, float]] = {}
    hand_rows: list[tuple[int, int, int, int, float, float]] = []
    seen: dict[tuple[int, int, int], int] = {}  # (sync, camera, point id) -> line
    with open(path, "r", encoding="utf-8-sig", newline="") as f:
        reader = csv.reader(f)
        col = _header_columns(path, reader)
        needed = max(col.values()) + 1
        for row in reader:
            lineno = reader.line_num
            if not any(cell.strip() for cell in row):
                continue
            where = Where(path, lineno)
            if len(row) < needed:
                raise where.error("", f"expected at least {needed} columns, got {len(row)}")
            sync = _integer(where, row, col, "sync_index")
            port = _integer(where, row, col, "port")
            camera = f"cam_{port}"
            if camera not in camera_index:
                raise where.error(
                    "port", f"port {port} is camera {camera!r}, which is not in the rig (cameras: {', '.join(rig)})"
                )
            c = camera_index[camera]
            point = _integer(where, row, col, "point_id")
            frame_times.setdefault(sync, {}).setdefault(c, _number(where, row, col, "frame_time"))
            base = point - point % 100
            joint = point % 100
            if base not in _HAND_BASE or joint >= NUM_JOINTS:
                continue
            key = (sync, c, point)
            if key in seen:
                raise where.error(
                    "point_id", f"point {point} of sync_index {sync}, port {port} appears twice (also line {seen[key]})"
                )
            seen[key] = lineno
            x = _number(where, row, col, "img_loc_x", allow_empty=True)
            y = _number(where, row, col, "img_loc_y", allow_empty=True)
            if math.isnan(x) or math.isnan(y):
                continue  # no image location: not detected
            hand_rows.append((sync, c, _HAND_BASE[base], joint, x, y))
    return frame_times, hand_rows


def _header_columns(path: Path, reader) -> dict[str, int]:
    """Column index of each of _COLUMNS, from the first non-blank line."""
    header = next(reader, None)
    while header is not None and not any(cell.strip() for cell in header):
        header = next(reader, None)
    if header is None:
        raise FormatError(f"{path}: empty file (expected a header line and one row per point)")
    columns = [cell.strip() for cell in header]
    missing = [c for c in _COLUMNS if c not in columns]
    if missing:
        raise FormatError(
            f"{path} line {reader.line_num}: header: expected columns {', '.join(_COLUMNS)}; "
            f"missing {', '.join(missing)}"
        )
    return {c: columns.index(c) for c in _COLUMNS}


def _integer(where: Where, row: list[str], col: dict[str, int], name: str) -> int:
    text = row[col[name]].strip()
    try:
        return int(text)
    except ValueError:
        raise where.expected(name, "an integer", text) from None


def _number(where: Where, row: list[str], col: dict[str, int], name: str, allow_empty: bool = False) -> float:
    """A finite number; NaN for an empty cell where allow_empty."""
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
