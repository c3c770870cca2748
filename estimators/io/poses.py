"""3D poses files: JSON Lines and NPZ ("handgraph.poses.v1") to read and write; long CSV,
OpenSim TRC (as Pose2Sim writes it) and C3D (through ezc3d, the optional extra "c3d") to write.
Every format carries each hand's identity (side, track and, where known, person);
:func:`trc_hand_slots` reads it back from TRC and C3D marker names, and :func:`read_poses_c3d`
reads back a C3D file that :func:`write_poses` wrote.

The layouts are specified in docs/formats.md; other tools rely on them exactly.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..skeleton import JOINT_NAMES, NUM_JOINTS
from ..types import COVARIANCE_LAGS, MAX_COVARIANCE_LAGS, FramePoses, HandSlot, Poses, lag_shape_error
from .atomic import atomic_open, atomic_path
from .npz import NpzArrays
from .records import (
    MISSING,
    TIME_DECIMALS,
    FormatError,
    Where,
    check_times_increasing,
    finite,
    finite_numbers,
    frame_number,
    hand_slot,
    is_int,
    is_number,
    json_lines,
    per_joint,
    unsupported_extension,
)

POSES_FORMAT = "handgraph.poses.v1"
POSES_READ_EXTENSIONS = (".jsonl", ".npz")
POSES_WRITE_EXTENSIONS = (".jsonl", ".npz", ".csv", ".trc", ".c3d")
POSES_CSV_COLUMNS = (
    "frame", "time", "hand", "track", "joint", "joint_name", "x", "y", "z", "views", "reprojection_error_px",
)  # fmt: skip
# Appended to POSES_CSV_COLUMNS where any hand has a person (last, so that the columns of a
# single-person file keep their positions).
POSES_CSV_PERSON_COLUMN = "person"

# Decimals written to text formats.
_JOINT_DECIMALS = 6  # micrometres
_REPROJ_DECIMALS = 3
_COV_SIGNIFICANT = 8  # covariance entries are tiny (m^2): significant digits, not decimals
# A hand-frame's validity class (Poses.single_view): a file names only the lower one.
MULTI_VIEW, SINGLE_VIEW = "multi_view", "single_view"
VALIDITY_CLASSES = (MULTI_VIEW, SINGLE_VIEW)

_FALLBACK_RATE = 30.0  # frame rate written (TRC, C3D) for a sequence with fewer than two frames

C3D_UNITS = "mm"  # what C3D files and their readers expect (POINT:UNITS); handgraph's others are m
C3D_FORMAT = "handgraph.poses.c3d.v1"  # HANDGRAPH:FORMAT, the version of the group below
C3D_GROUP = "HANDGRAPH"  # the parameter group naming the hand slots
_C3D_SCALES = {"mm": 1e-3, "m": 1.0}  # POINT:UNITS read -> metres
_C3D_MAX_HEADER_FRAME = 65534  # the header's first frame is a 16-bit word (1-based)


def write_poses(poses: Poses, path: str | os.PathLike) -> None:
    """Write poses by extension: ``.jsonl``, ``.npz``, ``.csv`` (long), ``.trc`` (OpenSim) or
    ``.c3d`` (needs ezc3d: :func:`require_ezc3d`)."""
    path = Path(path)
    writers = {
        ".jsonl": _write_jsonl,
        ".npz": _write_npz,
        ".csv": _write_csv,
        ".trc": _write_trc,
        ".c3d": _write_c3d,
    }
    ext = path.suffix.lower()
    if ext not in writers:
        raise unsupported_extension(path, "poses", POSES_WRITE_EXTENSIONS)
    writers[ext](poses, path)


def read_poses(path: str | os.PathLike) -> Poses:
    """Read poses written by :func:`write_poses` (or any tool following docs/formats.md).

    Supports ``.jsonl`` and ``.npz``.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".jsonl":
        return _read_jsonl(path)
    if ext == ".npz":
        return _read_npz(path)
    raise unsupported_extension(path, "reading poses", POSES_READ_EXTENSIONS)


def trc_marker_names(hands: Sequence[HandSlot]) -> list[str]:
    """TRC and C3D marker names, 21 per hand slot: ``<side>_<joint_name>``, with ``_track<k>``
    after the side for track k > 0 and ``p<person>_`` in front where the hand has a person, e.g.
    ``left_wrist``, ``right_track2_index_tip``, ``p1_left_track1_wrist``."""
    names = []
    for slot in hands:
        prefix = slot.side if slot.track == 0 else f"{slot.side}_track{slot.track}"
        if slot.person is not None:
            prefix = f"p{slot.person}_{prefix}"
        names.extend(f"{prefix}_{joint}" for joint in JOINT_NAMES)
    return names


_TRC_MARKER = re.compile(r"(?:p(?P<person>\d+)_)?(?P<side>left|right)(?:_track(?P<track>\d+))?_(?P<joint>.+)")


def trc_hand_slots(markers: Sequence[str]) -> tuple[HandSlot, ...]:
    """The hand slots, in order, that :func:`trc_marker_names` gave ``markers`` (a TRC or C3D
    file's marker names, 21 per slot in joint order); FormatError for names it does not write."""
    if len(markers) % NUM_JOINTS:
        raise FormatError(f"TRC markers: expected {NUM_JOINTS} per hand, got {len(markers)} markers")
    slots: list[HandSlot] = []
    for start in range(0, len(markers), NUM_JOINTS):
        first = None  # (person, side, track) as the slot's first marker writes them
        for j, name in enumerate(markers[start : start + NUM_JOINTS]):
            match = _TRC_MARKER.fullmatch(name)
            hand = None if match is None else match.group("person", "side", "track")
            if match is None or match["joint"] != JOINT_NAMES[j] or (j and hand != first):
                expected = f"[p<person>_]<side>[_track<k>]_{JOINT_NAMES[j]}"
                if j:
                    expected += f" with the prefix of {markers[start]!r}"
                raise FormatError(f"TRC marker {start + j + 1}: expected {expected}, got {name!r}")
            first = first or hand
        person, side, track = first
        slot = HandSlot(side, 0 if track is None else int(track), None if person is None else int(person))
        if any((s.side, s.track) == (slot.side, slot.track) for s in slots):
            raise FormatError(f"TRC marker {start + 1}: hand {slot.side!r} track {slot.track} appears twice")
        slots.append(slot)
    return tuple(slots)


# -- writing --------------------------------------------------------------------------------------


def _valid_joints(poses: Poses) -> np.ndarray:
    return np.asarray(poses.valid, dtype=bool) & np.all(np.isfinite(poses.joints), axis=-1)


def _round_significant(values: list, digits: int) -> list:
    return [float(f"{v:.{digits}g}") for v in values]


def _write_jsonl(poses: Poses, path: Path) -> None:
    with atomic_open(path, "w", encoding="utf-8", newline="\n") as f:
        for frame in poses:
            f.write(poses_jsonl_line(frame))


def poses_jsonl_line(frame: FramePoses) -> str:
    """One frame's record of a poses ``.jsonl`` file (docs/formats.md), with its newline: what
    :func:`write_poses` writes for that frame, for writers that stream frames as they come
    (with the lag covariances and smoothing bias where the frame carries them)."""
    valid = np.asarray(frame.valid, dtype=bool) & np.all(np.isfinite(frame.joints), axis=-1)
    joints = np.round(np.asarray(frame.joints, dtype=np.float64), _JOINT_DECIMALS)
    reproj = np.asarray(frame.reprojection_error, dtype=np.float64)
    reproj_ok = np.isfinite(reproj)
    reproj = np.round(np.where(reproj_ok, reproj, 0.0), _REPROJ_DECIMALS)
    views = np.asarray(frame.views, dtype=np.int64)
    cov = None if frame.covariance is None else np.asarray(frame.covariance, dtype=np.float64)
    lag_covariance = frame.lag_covariance
    bias = None if frame.smoothing_bias is None else np.round(np.asarray(frame.smoothing_bias, dtype=np.float64), _JOINT_DECIMALS)
    hands = []
    for h, slot in enumerate(frame.hands):
        ok = valid[h]
        if not ok.any():
            continue
        okl = ok.tolist()
        entry = {"hand": slot.side, "track": slot.track}
        if slot.person is not None:
            entry["person"] = slot.person
        entry |= {
            "joints": [p if v else None for p, v in zip(joints[h].tolist(), okl)],
            "views": views[h].tolist(),
            "reprojection_error_px": [e if good else None for e, good in zip(reproj[h].tolist(), reproj_ok[h].tolist())],
        }
        if cov is not None:
            matrices = []
            for j in range(NUM_JOINTS):
                m = cov[h, j]
                if okl[j] and np.all(np.isfinite(m)):
                    matrices.append([_round_significant(row, _COV_SIGNIFICANT) for row in m.tolist()])
                else:
                    matrices.append(None)
            entry["covariance"] = matrices
        if lag_covariance is not None:
            entry["lag_covariance"] = [_lag_matrices(lag_covariance[h, j]) if okl[j] else None for j in range(NUM_JOINTS)]
        if bias is not None:  # null where not finite too (JSON has no NaN): reading then names the joint
            entry["smoothing_bias"] = [b if v and np.all(np.isfinite(b)) else None for b, v in zip(bias[h].tolist(), okl)]
        if frame.single_view is not None and frame.single_view[h]:
            entry["validity"] = SINGLE_VIEW
        hands.append(entry)
    record = {"frame": int(frame.frame), "time": round(float(frame.time), TIME_DECIMALS), "hands": hands}
    return json.dumps(record, separators=(",", ":")) + "\n"


def _lag_matrices(lags: np.ndarray) -> list | None:
    """One joint's lag covariances [L, 3, 3] as the JSON file writes them: a 3x3 nested list per
    lag (null where not finite), or, with 2 lags, null where none is (with more, L nulls: a
    reader takes L from the lists)."""
    matrices = [[_round_significant(row, _COV_SIGNIFICANT) for row in m.tolist()] if np.all(np.isfinite(m)) else None for m in lags]
    return None if len(matrices) == len(COVARIANCE_LAGS) and all(m is None for m in matrices) else matrices


def _write_npz(poses: Poses, path: Path) -> None:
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
    if any(h.person is not None for h in poses.hands):
        arrays["hand_persons"] = np.array([-1 if h.person is None else h.person for h in poses.hands], dtype=np.int64)
    if poses.covariance is not None:
        arrays["covariance"] = np.asarray(poses.covariance, dtype=np.float64)
    if poses.lag_covariance is not None:
        arrays["lag_covariance"] = poses.lag_covariance
    if poses.smoothing_bias is not None:
        arrays["smoothing_bias"] = poses.smoothing_bias
    if poses.single_view.any():
        arrays["single_view"] = poses.single_view
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def _fmt(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}" if math.isfinite(value) else ""


def _write_csv(poses: Poses, path: Path) -> None:
    valid = _valid_joints(poses)
    with_persons = any(slot.person is not None for slot in poses.hands)
    with atomic_open(path, "w", encoding="utf-8", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(POSES_CSV_COLUMNS + ((POSES_CSV_PERSON_COLUMN,) if with_persons else ()))
        for t, h, j in zip(*np.nonzero(valid)):
            slot = poses.hands[h]
            x, y, z = poses.joints[t, h, j].tolist()
            person = (("" if slot.person is None else slot.person),) if with_persons else ()
            writer.writerow(
                (
                    int(poses.frames[t]),
                    _fmt(float(poses.times[t]), TIME_DECIMALS),
                    slot.side,
                    slot.track,
                    int(j),
                    JOINT_NAMES[j],
                    _fmt(x, _JOINT_DECIMALS),
                    _fmt(y, _JOINT_DECIMALS),
                    _fmt(z, _JOINT_DECIMALS),
                    int(poses.views[t, h, j]),
                    _fmt(float(poses.reprojection_error[t, h, j]), _REPROJ_DECIMALS),
                    *person,
                )
            )


def _frame_rate(frames: np.ndarray, times: np.ndarray) -> float:
    """Frames per second of a sequence [T]: 1 / median(Δtime / Δframe), so gaps do not lower it."""
    if len(frames) < 2:
        return _FALLBACK_RATE
    interval = float(np.median(np.diff(times) / np.diff(frames)))  # seconds per frame number
    return 1.0 / interval if interval > 0 else _FALLBACK_RATE


def _write_trc(poses: Poses, path: Path) -> None:
    valid = _valid_joints(poses)
    markers = trc_marker_names(poses.hands)
    T = len(poses.frames)
    rate = f"{_frame_rate(poses.frames, poses.times):.6g}"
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
    with atomic_open(path, "w", encoding="utf-8", newline="\n") as f:
        for line in header:
            f.write(line + "\n")
        for t in range(T):
            cells = [_fmt(v, _JOINT_DECIMALS) for v in flat[t].tolist()]
            f.write("\t".join([str(int(poses.frames[t])), _fmt(float(poses.times[t]), TIME_DECIMALS), *cells]) + "\n")


# -- C3D --------------------------------------------------------------------------------------


def require_ezc3d():
    """The ezc3d module, which C3D files need; an ImportError naming the extra that installs it."""
    try:
        import ezc3d
    except ImportError:
        raise ImportError("C3D files need ezc3d, the optional extra 'c3d': pip install 'handgraph[c3d]'") from None
    return ezc3d


def _write_c3d(poses: Poses, path: Path) -> None:
    ezc3d = require_ezc3d()
    T = len(poses.frames)
    if T == 0:
        raise FormatError(f"{path}: a C3D file needs at least one frame; these poses have none")
    # C3D frames are evenly spaced: one per frame number from the first to the last, the
    # frames of a gap with every point invalid.
    frames = np.asarray(poses.frames, dtype=np.int64)
    first = int(frames[0])
    rows = frames - first
    N = int(rows[-1]) + 1
    markers = trc_marker_names(poses.hands)
    M = len(markers)
    valid = np.zeros((N, M), dtype=bool)
    valid[rows] = _valid_joints(poses).reshape(T, M)
    joints = np.asarray(poses.joints, dtype=np.float64).reshape(T, M, 3) / _C3D_SCALES[C3D_UNITS]
    points = np.zeros((4, M, N))  # ezc3d's layout: [x, y, z, 1] x markers x frames
    points[3] = 1.0
    points[:3, :, rows] = np.where(valid[rows][..., None], joints, 0.0).transpose(2, 1, 0)

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [_frame_rate(frames, poses.times)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = markers
    c3d.add_parameter("POINT", "UNITS", [C3D_UNITS])
    hands = poses.hands
    c3d.add_parameter(C3D_GROUP, "FORMAT", [C3D_FORMAT], "the layout of this group")
    c3d["parameters"][C3D_GROUP]["__METADATA__"]["DESCRIPTION"] = "handgraph's hand slots, in POINT:LABELS order"
    c3d.add_parameter(C3D_GROUP, "SIDES", [h.side for h in hands], "each hand slot's side; 21 markers a slot")
    c3d.add_parameter(C3D_GROUP, "TRACKS", [h.track for h in hands], "each hand slot's track id")
    persons = [-1 if h.person is None else h.person for h in hands]
    c3d.add_parameter(C3D_GROUP, "PERSONS", persons, "each hand slot's person, -1 where unknown")
    c3d.add_parameter(C3D_GROUP, "FIRST_FRAME", float(first), "frame number of the first frame")
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"]["residuals"] = np.where(valid, 0.0, -1.0).T[None]  # -1: C3D's invalid point
    # The header's frame numbers are 16-bit words: a later first frame is in FIRST_FRAME only.
    c3d["header"]["points"]["first_frame"] = first if 0 <= first and first + N - 1 <= _C3D_MAX_HEADER_FRAME else 0
    with atomic_path(path) as temporary:
        written = temporary.with_suffix(".c3d")  # ezc3d appends ".c3d" to any other name ("x.C3D")
        try:
            c3d.write(str(written))
            os.replace(written, temporary)
        except BaseException:
            written.unlink(missing_ok=True)
            raise


# -- reading ----------------------------------------------------------------------------------


def _check_position(where: Where, field: str, p: Any) -> None:
    if not finite_numbers(p, 3):
        raise where.expected(field, "[x, y, z] (finite numbers, metres) or null", p)


def _check_view_count(where: Where, field: str, v: Any) -> None:
    if not is_int(v) or v < 0:
        raise where.expected(field, "a non-negative integer (number of views)", v)


def _check_reprojection_error(where: Where, field: str, e: Any) -> None:
    if not (is_number(e) and finite(e) and e >= 0):
        raise where.expected(field, "a non-negative number (pixels) or null", e)


def _check_covariance(where: Where, field: str, m: Any) -> None:
    if not (type(m) is list and len(m) == 3 and all(finite_numbers(row, 3) for row in m)):
        raise where.expected(field, "a 3x3 nested list of finite numbers (m^2) or null", m)


def _check_lag_covariance(where: Where, field: str, lags: Any) -> None:
    """One joint's lag covariances: a list of L 3x3 matrices or nulls (lags 1 to L), 2 <= L <= 8."""
    if not (type(lags) is list and len(COVARIANCE_LAGS) <= len(lags) <= MAX_COVARIANCE_LAGS):
        expected = (
            f"a list of {len(COVARIANCE_LAGS)} 3x3 matrices or nulls (lags {COVARIANCE_LAGS}), or of L (lags 1 to L, "
            f"L <= {MAX_COVARIANCE_LAGS}), or null"
        )
        raise where.expected(field, expected, lags)
    for k, m in enumerate(lags):
        if m is not None:
            _check_covariance(where, f"{field}[{k}]", m)


def _joint_fields(where: Where, field: str, entry: dict) -> tuple[list, list, list, list | None, list | None, list | None]:
    """(joints, views, reprojection errors, covariance or None, lag covariance or None, smoothing
    bias or None) of one hand object, each a list per joint; absent optional fields get their
    defaults (0 views, null errors)."""
    joints = entry.get("joints", MISSING)
    per_joint(where, f"{field}.joints", joints, f"a list of {NUM_JOINTS} joints ([x, y, z] or null)", _check_position)
    views = entry.get("views", [0] * NUM_JOINTS)
    expected = f"a list of {NUM_JOINTS} non-negative integers"
    per_joint(where, f"{field}.views", views, expected, _check_view_count, nulls=False)
    reproj = entry.get("reprojection_error_px", [None] * NUM_JOINTS)
    expected = f"a list of {NUM_JOINTS} numbers (pixels) or nulls"
    per_joint(where, f"{field}.reprojection_error_px", reproj, expected, _check_reprojection_error)
    cov = entry.get("covariance")
    if cov is not None:
        expected = f"a list of {NUM_JOINTS} 3x3 matrices or nulls"
        per_joint(where, f"{field}.covariance", cov, expected, _check_covariance)
    lags = entry.get("lag_covariance")
    if lags is not None:
        expected = f"a list of {NUM_JOINTS} lists of {len(COVARIANCE_LAGS)} 3x3 matrices (or of L, L <= {MAX_COVARIANCE_LAGS}; or nulls)"
        per_joint(where, f"{field}.lag_covariance", lags, expected, _check_lag_covariance)
    bias = entry.get("smoothing_bias")
    if bias is not None:
        _check_smoothing_bias(where, f"{field}.smoothing_bias", bias, joints)
    return joints, views, reproj, cov, lags, bias


def _check_smoothing_bias(where: Where, field: str, bias: Any, joints: list) -> None:
    """A hand's smoothing bias: the debiased estimate is joints - smoothing_bias, so a finite
    [x, y, z] for each joint given and null for each null one."""
    if type(bias) is not list or len(bias) != NUM_JOINTS:
        raise where.expected(field, f"a list of {NUM_JOINTS} biases ([x, y, z] where the joint is given, else null)", bias)
    for j, (b, p) in enumerate(zip(bias, joints)):
        if p is None and b is not None:
            raise where.expected(f"{field}[{j}]", "null (the joint is null)", b)
        if p is not None and not finite_numbers(b, 3):
            raise where.expected(f"{field}[{j}]", "[x, y, z] (finite numbers, metres; the joint is given)", b)


def _read_jsonl(path: Path) -> Poses:
    frames: list[int] = []
    times: list[float] = []
    linenos: list[int] = []
    entries: list[tuple[int, HandSlot, list, list, list, list | None, list | None, list | None]] = []
    persons: dict[tuple[str, int], tuple[int | None, int]] = {}  # (side, track) -> (person, first line)
    single_view_entries: list[tuple[int, HandSlot]] = []
    bias_line: dict[bool, int] = {}  # with a smoothing bias or not -> the first hand's line
    lag_count: tuple[int, int] | None = None  # (L, line) of the file's first joint with lag covariances
    previous = None
    for where, obj in json_lines(path):
        frame = frame_number(where, obj, previous)
        previous = (frame, where.lineno)
        time = obj.get("time", MISSING)
        if not (is_number(time) and finite(time)):
            raise where.expected("time", "a time in seconds (a finite number)", time)
        hands = obj.get("hands", MISSING)
        if type(hands) is not list:
            raise where.expected("hands", "a list of hand objects (possibly empty)", hands)
        seen: dict[tuple[str, int], int] = {}
        t = len(frames)
        for k, entry in enumerate(hands):
            field = f"hands[{k}]"
            if type(entry) is not dict:
                raise where.expected(field, 'a hand object {"hand": ..., "track": ..., "joints": [...]}', entry)
            slot = hand_slot(where, field, entry, with_person=True)
            key = (slot.side, slot.track)
            if key in seen:
                raise where.error(
                    field,
                    f'hand "{slot.side}" track {slot.track} appears twice in this frame (also at hands[{seen[key]}]); '
                    'give each hand of a side a distinct "track" id',
                )
            seen[key] = k
            first = persons.setdefault(key, (slot.person, where.lineno))
            if first[0] != slot.person:
                raise where.error(
                    f"{field}.person",
                    f'hand "{slot.side}" track {slot.track} belongs to person {first[0]} at line {first[1]}, '
                    f"got {slot.person}: a hand keeps its person throughout the file",
                )
            fields = _joint_fields(where, field, entry)
            lag_count = _same_lag_count(where, f"{field}.lag_covariance", fields[4], lag_count)
            # A bias for some hands only would leave valid joints without one (no debiased estimate).
            with_bias = fields[-1] is not None
            if (not with_bias) in bias_line:
                message = "present here but missing" if with_bias else "missing here but present"
                raise where.error(f"{field}.smoothing_bias", f"{message} at line {bias_line[not with_bias]}: a file gives every hand one or none")
            bias_line.setdefault(with_bias, where.lineno)
            entries.append((t, slot, *fields))
            if _validity(where, field, entry) == SINGLE_VIEW:
                single_view_entries.append((t, slot))
        frames.append(frame)
        times.append(float(time))
        linenos.append(where.lineno)

    hands = tuple(sorted({slot for _, slot, *_ in entries}))
    index = {s: i for i, s in enumerate(hands)}
    T, H = len(frames), len(hands)
    joints_arr = np.full((T, H, NUM_JOINTS, 3), np.nan)
    valid = np.zeros((T, H, NUM_JOINTS), dtype=bool)
    views_arr = np.zeros((T, H, NUM_JOINTS), dtype=np.int64)
    reproj_arr = np.full((T, H, NUM_JOINTS), np.nan)
    any_covariance = any(cov is not None for *_, cov, _, _ in entries)
    cov_arr = np.full((T, H, NUM_JOINTS, 3, 3), np.nan) if any_covariance else None
    any_lags = any(lags is not None for *_, lags, _ in entries)
    L = len(COVARIANCE_LAGS) if lag_count is None else lag_count[0]  # every joint null: 2 lags
    lag_arr = np.full((T, H, NUM_JOINTS, L, 3, 3), np.nan) if any_lags else None
    bias_arr = np.full((T, H, NUM_JOINTS, 3), np.nan) if True in bias_line else None
    for t, slot, joints, views, reproj, cov, lags, bias in entries:
        h = index[slot]
        for j in range(NUM_JOINTS):
            if joints[j] is not None:
                joints_arr[t, h, j] = joints[j]
                valid[t, h, j] = True
            if reproj[j] is not None:
                reproj_arr[t, h, j] = reproj[j]
            if cov is not None and cov[j] is not None:
                cov_arr[t, h, j] = cov[j]
            for k, m in enumerate([] if lags is None or lags[j] is None else lags[j]):
                if m is not None:
                    lag_arr[t, h, j, k] = m
            if bias is not None and bias[j] is not None:
                bias_arr[t, h, j] = bias[j]
        views_arr[t, h] = views
    single_view = np.zeros((T, H), dtype=bool)
    for t, slot in single_view_entries:
        single_view[t, index[slot]] = True
    times_arr = np.array(times, dtype=np.float64)
    check_times_increasing(lambda i: Where(path, linenos[i]), times_arr, "")
    return Poses(
        frames=np.array(frames, dtype=np.int64),
        times=times_arr,
        joints=joints_arr,
        valid=valid,
        views=views_arr,
        reprojection_error=reproj_arr,
        hands=hands,
        covariance=cov_arr,
        single_view=single_view,
        lag_covariance=lag_arr,
        smoothing_bias=bias_arr,
    )


def _same_lag_count(where: Where, field: str, lags: list | None, first: tuple[int, int] | None) -> tuple[int, int] | None:
    """(L, line) of the file's lag covariances: ``first``, or this hand's L if it is the first to
    give one; a joint with another L than the first's is refused (a file has one L)."""
    for j, joint in enumerate(lags or ()):
        if joint is None:
            continue
        if first is None:
            first = (len(joint), where.lineno)
        elif len(joint) != first[0]:
            L, line = first
            raise where.error(
                f"{field}[{j}]",
                f"expected a list of {L} 3x3 matrices or nulls (lags 1 to {L}, as at line {line}: a file's lag covariances "
                f"all have the same lags), got {len(joint)}",
            )
    return first


def _validity(where: Where, field: str, entry: dict) -> str:
    """A hand object's validity class: its optional "validity", MULTI_VIEW where absent."""
    validity = entry.get("validity", MULTI_VIEW)
    if validity not in VALIDITY_CLASSES:
        raise where.expected(f"{field}.validity", " or ".join(f'"{name}"' for name in VALIDITY_CLASSES) + " (or no field)", validity)
    return validity


def _read_npz(path: Path) -> Poses:
    npz = NpzArrays(path)
    npz.check_format(POSES_FORMAT)
    frames, times = npz.frames_and_times()
    hands = npz.hands()
    T, H = len(frames), len(hands)
    joints = npz.get("joints", "fiu", shape=(T, H, NUM_JOINTS, 3)).astype(np.float64)
    valid = npz.get("valid", "b", shape=(T, H, NUM_JOINTS))
    views = npz.get("views", "iu", shape=(T, H, NUM_JOINTS)).astype(np.int64)
    reproj = npz.get("reprojection_error", "fiu", shape=(T, H, NUM_JOINTS)).astype(np.float64)
    cov = npz.get("covariance", "fiu", shape=(T, H, NUM_JOINTS, 3, 3), required=False)
    lags = npz.get("lag_covariance", "fiu", required=False)
    if lags is not None and lag_shape_error(lags.shape, (T, H, NUM_JOINTS)):
        L = lags.shape[3] if lags.ndim == 6 and len(COVARIANCE_LAGS) <= lags.shape[3] <= MAX_COVARIANCE_LAGS else len(COVARIANCE_LAGS)
        message = f"expected shape {(T, H, NUM_JOINTS, L, 3, 3)}, got {lags.shape} ([T, H, 21, L, 3, 3]: L lags, {len(COVARIANCE_LAGS)} <= L <= {MAX_COVARIANCE_LAGS})"
        raise npz.error("lag_covariance", message)
    single_view = npz.get("single_view", "b", shape=(T, H), required=False)
    bias = npz.get("smoothing_bias", "fiu", shape=(T, H, NUM_JOINTS, 3), required=False)
    if not np.all(np.isfinite(joints[valid])):
        raise npz.error("joints", "expected finite coordinates wherever 'valid' is true")
    if bias is not None and not np.all(np.isfinite(bias[valid])):
        raise npz.error("smoothing_bias", "expected finite biases (m) wherever 'valid' is true")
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
        single_view=single_view,
        lag_covariance=None if lags is None else lags.astype(np.float64),
        smoothing_bias=None if bias is None else bias.astype(np.float64),
    )


def read_poses_c3d(path: str | os.PathLike) -> Poses:
    """Read a C3D file that :func:`write_poses` wrote (or any whose markers it names, from
    :func:`trc_marker_names`): points in metres whatever its POINT:UNITS (``mm`` or ``m``), a
    point with a negative residual (C3D's invalid point) not valid.

    A C3D file has no times: frame n reads at time n / POINT:RATE. It has no views or
    reprojection errors either (0 and NaN) and no covariance (None).
    """
    ezc3d = require_ezc3d()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        c3d = ezc3d.c3d(str(path))
    except (OSError, RuntimeError, ValueError, IndexError) as error:  # ezc3d's for a bad file
        raise FormatError(f"{path}: not a readable C3D file ({error})") from None
    parameters = c3d["parameters"]
    point = parameters["POINT"]
    labels = list(point["LABELS"]["value"])
    k = 2
    while f"LABELS{k}" in point:  # C3D lists at most 255 labels a parameter
        labels += point[f"LABELS{k}"]["value"]
        k += 1
    units = point["UNITS"]["value"][0].strip() if point["UNITS"]["value"] else ""
    if units not in _C3D_SCALES:
        raise FormatError(f"{path}: POINT:UNITS: expected one of {', '.join(_C3D_SCALES)}, got {units!r}")
    rate = float(point["RATE"]["value"][0])
    if not rate > 0:
        raise FormatError(f"{path}: POINT:RATE: expected a positive frame rate, got {rate}")
    hands, first = _c3d_hands(path, parameters, labels)
    if first is None:
        first = int(c3d["header"]["points"]["first_frame"])
    points = c3d["data"]["points"][:3].transpose(2, 1, 0) * _C3D_SCALES[units]  # [N, M, 3]
    N, H = points.shape[0], len(hands)
    valid = (c3d["data"]["meta_points"]["residuals"][0].T >= 0) & np.all(np.isfinite(points), axis=-1)
    frames = first + np.arange(N, dtype=np.int64)
    return Poses(
        frames=frames,
        times=frames / rate,
        joints=points.reshape(N, H, NUM_JOINTS, 3),
        valid=valid.reshape(N, H, NUM_JOINTS),
        views=np.zeros((N, H, NUM_JOINTS), dtype=np.int64),
        reprojection_error=np.full((N, H, NUM_JOINTS), np.nan),
        hands=hands,
    )


def _c3d_hands(path: Path, parameters, labels: list[str]) -> tuple[tuple[HandSlot, ...], int | None]:
    """(hand slots, first frame number or None) from a C3D file's HANDGRAPH group, else from its
    marker names."""
    if C3D_GROUP not in parameters:
        try:
            return trc_hand_slots(labels), None
        except FormatError as error:
            raise FormatError(f"{path}: {error}") from None
    group = parameters[C3D_GROUP]
    version = group["FORMAT"]["value"] if "FORMAT" in group else []
    if version != [C3D_FORMAT]:
        raise FormatError(f"{path}: {C3D_GROUP}:FORMAT: expected {C3D_FORMAT!r}, got {version!r}")
    try:
        sides, tracks, persons = (group[name]["value"] for name in ("SIDES", "TRACKS", "PERSONS"))
        hands = tuple(
            HandSlot(side, int(track), None if person < 0 else int(person))
            for side, track, person in zip(sides, tracks, persons, strict=True)
        )
        first = int(group["FIRST_FRAME"]["value"][0])
    except (KeyError, IndexError, ValueError, TypeError):
        expected = "SIDES ('left' or 'right'), TRACKS and PERSONS, one per hand slot, and FIRST_FRAME"
        raise FormatError(f"{path}: {C3D_GROUP}: expected {expected}") from None
    if trc_marker_names(hands) != labels:
        raise FormatError(f"{path}: POINT:LABELS: expected the markers of the {C3D_GROUP} hand slots, {len(hands)} x 21")
    return hands, first
