"""2D detections files: JSON Lines (one frame per line) or NPZ ("handgraph.detections.v1").

The layout is specified in docs/formats.md; other tools rely on it exactly.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..camera import FAR_OUTSIDE_IMAGE, MAX_IMAGE_SIDE, far_outside_image
from ..skeleton import NUM_JOINTS
from ..types import Detections, HandSlot
from .atomic import atomic_open
from .npz import NpzArrays
from .records import (
    MISSING,
    TIME_DECIMALS,
    Where,
    camera_names,
    check_times_increasing,
    finite,
    frame_number,
    hand_side,
    hand_slot,
    is_number,
    json_lines,
    optional_id,
    per_joint,
    show,
    unsupported_extension,
)

DETECTIONS_FORMAT = "handgraph.detections.v1"
DETECTIONS_EXTENSIONS = (".jsonl", ".npz")

# Decimals written to JSON Lines.
_PIXEL_DECIMALS = 3
_CONF_DECIMALS = 4

_KEYPOINT_EXPECTED = "[u, v, conf] (numbers) or null"
# Without image sizes, a file's pixels are held to the largest image a camera may have.
_FAR_EXPECTED = f"pixel coordinates within {FAR_OUTSIDE_IMAGE} image sizes of an image ({MAX_IMAGE_SIDE} px at most) from its centre"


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
    names = None if cameras is None else camera_names(cameras)
    if fps is not None:
        numeric = is_number(fps) or isinstance(fps, (np.integer, np.floating))
        if not (numeric and finite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        fps = float(fps)
    ext = path.suffix.lower()
    if ext == ".jsonl":
        return _read_jsonl(path, names, fps)
    if ext == ".npz":
        return _read_npz(path, names)
    raise unsupported_extension(path, "detections", DETECTIONS_EXTENSIONS)


def write_detections(detections: Detections, path: str | os.PathLike) -> None:
    """Write detections as JSON Lines (``.jsonl``) or NPZ (``.npz``), by extension."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".jsonl":
        _write_jsonl(detections, path)
    elif ext == ".npz":
        _write_npz(detections, path)
    else:
        raise unsupported_extension(path, "detections", DETECTIONS_EXTENSIONS)


# -- JSON Lines ---------------------------------------------------------------------------------


def _check_keypoint(where: Where, field: str, point: Any) -> None:
    if type(point) is not list or len(point) != 3 or not all(is_number(c) for c in point):
        raise where.expected(field, _KEYPOINT_EXPECTED, point)
    u, v, conf = point
    if not (finite(u) and finite(v)):
        raise where.expected(field, "finite pixel coordinates", point)
    if far_outside_image([u, v]):
        raise where.expected(field, _FAR_EXPECTED, point)
    if not (finite(conf) and 0.0 <= conf <= 1.0):
        raise where.expected(f"{field}[2]", "a confidence in [0, 1]", conf)


_HINTS = ("view_track", "body")


# How a hand in a file names its identity: a track id, "track": null, or no "track" at all.
GIVEN, NULL, ABSENT = "given", "null", "absent"


def _view_hands(where: Where, field: str, camera: str, hands: Any) -> list[tuple[HandSlot, str, dict, list, Exception | None, int]]:
    """(slot, identity, hints, 21 keypoints [u, v, conf] or None, duplicate, k) for each hand
    one camera saw in one frame, k being its place among the view's hands of its side. identity: GIVEN (a track id: slot (side, track)), NULL ("track":
    null, no global identity: slot (side, k) for the k-th hand of that side in this view) or
    ABSENT (no "track": slot (side, 0) if the file turns out to give identities, else (side,
    k) as for NULL; see _read_jsonl). hints: the "view_track" and "body" it gives. duplicate:
    for an ABSENT hand, the error to raise if the file gives identities and this hand's slot
    (side, 0) is taken twice in the view (else None)."""
    if type(hands) is not list:
        raise where.expected(field, 'a list of hands [{"hand": ..., "keypoints": [...]}]', hands)
    seen: dict[HandSlot, int] = {}
    of_side = {"left": 0, "right": 0}
    out = []
    for k, entry in enumerate(hands):
        hfield = f"{field}[{k}]"
        if type(entry) is not dict:
            raise where.expected(hfield, 'a hand object {"hand": ..., "track": ..., "keypoints": [...]}', entry)
        identity = ABSENT if "track" not in entry else NULL if entry["track"] is None else GIVEN
        duplicate = None
        if identity == NULL:
            side = hand_side(where, hfield, entry)
            slot = HandSlot(side, of_side[side])
        else:
            slot = hand_slot(where, hfield, entry)
            side = slot.side
            if slot in seen:
                message = where.error(
                    hfield,
                    f'hand "{slot.side}" track {slot.track} appears twice in camera {show(camera)} '
                    f"(also at {field}[{seen[slot]}]); give each hand of a side a distinct \"track\" id",
                )
                if identity == GIVEN:
                    raise message
                duplicate = message
            seen.setdefault(slot, k)
        hints = {key: optional_id(where, hfield, entry, key) for key in _HINTS if entry.get(key) is not None}
        points = per_joint(
            where,
            f"{hfield}.keypoints",
            entry.get("keypoints", MISSING),
            f"a list of {NUM_JOINTS} keypoints ([u, v, conf] or null)",
            _check_keypoint,
        )
        out.append((slot, identity, hints, points, duplicate, of_side[side]))
        of_side[side] += 1
    return out


def _read_jsonl(path: Path, rig: tuple[str, ...] | None, fps: float | None) -> Detections:
    frames: list[int] = []
    times: list[float | None] = []
    linenos: list[int] = []
    camera_index: dict[str, int] = {} if rig is None else {n: i for i, n in enumerate(rig)}
    # (frame index, camera index, slot, hints, 21 points or None, identity, k-th of its side)
    observations: list[tuple[int, int, HandSlot, dict, list, str, int]] = []
    named: tuple[str, int] | None = None  # (GIVEN or NULL, line) of the file's first hand with a "track"
    first_duplicate = None  # the error for a (side, 0) taken twice by hands without a "track"
    previous = None
    for where, obj in json_lines(path):
        frame = frame_number(where, obj, previous)
        previous = (frame, where.lineno)
        time = obj.get("time", MISSING)
        if time is MISSING:
            if fps is None:
                raise where.error(
                    "time",
                    "missing and no fps given: pass fps to read_detections (time = frame / fps) "
                    'or write "time" on every line',
                )
            time = None
        elif not (is_number(time) and finite(time)):
            raise where.expected("time", "a time in seconds (a finite number)", time)
        views = obj.get("views", MISSING)
        if type(views) is not dict:
            raise where.expected("views", 'an object {"<camera name>": [hands]}', views)
        t = len(frames)
        for camera, hands in views.items():
            field = f"views.{camera}"
            if camera not in camera_index:
                if rig is not None:
                    raise where.error(field, f"camera {show(camera)} is not in the rig (cameras: {', '.join(rig)})")
                camera_index[camera] = len(camera_index)
            c = camera_index[camera]
            for k, (slot, identity, hints, points, duplicate, listed) in enumerate(_view_hands(where, field, camera, hands)):
                if identity != ABSENT:
                    if named is None:
                        named = (identity, where.lineno)
                    elif identity != named[0]:
                        raise where.error(
                            f"{field}[{k}].track",
                            f"{'a track id' if identity == GIVEN else 'null'} here, but the hands from line {named[1]} on have "
                            f"{'a track id' if named[0] == GIVEN else 'null'}: either the hands of a file have track ids "
                            '(the association is given) or none has (then the association finds them)',
                        )
                if duplicate is not None and first_duplicate is None:
                    first_duplicate = duplicate
                observations.append((t, c, slot, hints, points, identity, listed))
        frames.append(frame)
        times.append(time)
        linenos.append(where.lineno)

    # A file whose hands all leave "track" out gives no identities (the association finds
    # them); one where some hand has a track id gives them, a missing track being 0.
    assigned = named[0] == GIVEN if named is not None else not observations  # no hand at all: nothing to find
    if assigned and first_duplicate is not None:
        raise first_duplicate
    if not assigned:
        observations = [(t, c, HandSlot(slot.side, listed), hints, points, i, listed) for t, c, slot, hints, points, i, listed in observations]
    cameras = tuple(camera_index) if rig is None else rig
    hands = tuple(sorted({slot for _, _, slot, *_ in observations}))
    T, C, H = len(frames), len(cameras), len(hands)
    slot_index = {s: i for i, s in enumerate(hands)}
    keypoints = np.full((T, C, H, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((T, C, H, NUM_JOINTS))
    given = {key for *_, hints, _, _, _ in observations for key in hints}
    hint_arrays = {key: np.full((T, C, H), -1, dtype=np.int64) for key in given}
    for t, c, slot, hints, points, _, _ in observations:
        h = slot_index[slot]
        for key, value in hints.items():
            hint_arrays[key][t, c, h] = value
        for j, point in enumerate(points):
            if point is not None:
                keypoints[t, c, h, j] = point[0], point[1]
                confidence[t, c, h, j] = point[2]
    frames_arr = np.array(frames, dtype=np.int64)
    times_arr = np.array([f / fps if tm is None else tm for f, tm in zip(frames, times)], dtype=np.float64)
    mixed = " (times from frame / fps where a line has no time)" if any(tm is None for tm in times) else ""
    check_times_increasing(lambda i: Where(path, linenos[i]), times_arr, mixed)
    return Detections(keypoints, confidence, frames_arr, times_arr, cameras, hands, assigned, **hint_arrays)


def _write_jsonl(detections: Detections, path: Path) -> None:
    keypoints = np.asarray(detections.keypoints, dtype=np.float64)
    observed = np.all(np.isfinite(keypoints), axis=-1)  # [T, C, H, 21]
    pixels = np.round(keypoints, _PIXEL_DECIMALS)
    conf = np.round(np.nan_to_num(detections.confidence), _CONF_DECIMALS)
    hints = {key: getattr(detections, key) for key in _HINTS if getattr(detections, key) is not None}
    with atomic_open(path, "w", encoding="utf-8", newline="\n") as f:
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
                    entry = {"hand": slot.side, "track": slot.track if detections.assigned else None}
                    for key, hint in hints.items():
                        if hint[t, c, h] >= 0:
                            entry[key] = int(hint[t, c, h])
                    hands.append(entry | {"keypoints": points})
                views[camera] = hands
            record = {
                "frame": int(detections.frames[t]),
                "time": round(float(detections.times[t]), TIME_DECIMALS),
                "views": views,
            }
            f.write(json.dumps(record, separators=(",", ":"), ensure_ascii=False))
            f.write("\n")


# -- NPZ ------------------------------------------------------------------------------------------


def _write_npz(detections: Detections, path: Path) -> None:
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
    if not detections.assigned:
        arrays["assigned"] = np.array(False)
    for key in _HINTS:
        if getattr(detections, key) is not None:
            arrays[key] = np.asarray(getattr(detections, key), dtype=np.int64)
    with atomic_open(path, "wb") as f:  # a file object: numpy must not append ".npz"
        np.savez(f, **arrays)


def _read_npz(path: Path, rig: tuple[str, ...] | None) -> Detections:
    npz = NpzArrays(path)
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
    assigned = npz.get("assigned", "b", shape=(), required=False)
    hints = {}
    for key in _HINTS:
        hint = npz.get(key, "iu", shape=(T, C, H), required=False)
        if hint is not None:
            if np.any(hint < -1):
                raise npz.error(key, f"expected ids >= 0 (or -1 for none), got {int(hint.min())}")
            hints[key] = hint.astype(np.int64)
    observed = np.all(np.isfinite(keypoints), axis=-1)
    conf_seen = confidence[observed]
    in_range = np.isfinite(conf_seen) & (conf_seen >= 0.0) & (conf_seen <= 1.0)
    if not np.all(in_range):
        bad = conf_seen[~in_range][0]
        raise npz.error("confidence", f"expected confidences in [0, 1] for observed joints, got {bad}")
    if rig is not None:
        unknown = [n for n in cameras if n not in rig]
        if unknown:
            raise npz.error("cameras", f"camera {show(unknown[0])} is not in the rig (cameras: {', '.join(rig)})")
        lookup = {n: i for i, n in enumerate(cameras)}
        kp = np.full((T, len(rig), H, NUM_JOINTS, 2), np.nan)
        cf = np.zeros((T, len(rig), H, NUM_JOINTS))
        hn = {key: np.full((T, len(rig), H), -1, dtype=np.int64) for key in hints}
        for r, name in enumerate(rig):
            if name in lookup:
                kp[:, r] = keypoints[:, lookup[name]]
                cf[:, r] = confidence[:, lookup[name]]
                for key in hints:
                    hn[key][:, r] = hints[key][:, lookup[name]]
        keypoints, confidence, cameras, hints = kp, cf, rig, hn
    assigned = True if assigned is None else bool(assigned)
    return Detections(keypoints, confidence, frames, times, cameras, hands, assigned, **hints)
