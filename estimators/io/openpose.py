"""Import OpenPose JSON (one folder per camera, one file per frame) as 2D hand detections.

OpenPose writes, for each camera, one file per frame named ``<video>_<frame>_keypoints.json``;
Pose2Sim and other rtmlib-based tools write the same layout as ``<video>_<frame>.json``::

    {"people": [{"pose_keypoints_2d": [x, y, c, ...],
                 "hand_left_keypoints_2d": [x, y, c] * 21,
                 "hand_right_keypoints_2d": [x, y, c] * 21, ...}, ...]}

Every person of a view is kept: the detections have no identity (``assigned`` False, docs/formats.md
"Several people"), each hand carrying its person's index in that view's ``people`` list as its
``body`` hint, so that the association (estimators/multiperson.py) finds who is who. The rules are
in docs/formats.md, "OpenPose JSON import".
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import FAR_OUTSIDE_IMAGE, MAX_IMAGE_SIDE, far_outside_image
from ..skeleton import NUM_JOINTS
from ..types import HAND_SIDES, Detections, HandSlot
from .records import MISSING, FormatError, Where, camera_names, finite, is_number, strict_json

HAND_KEYS = {"left": "hand_left_keypoints_2d", "right": "hand_right_keypoints_2d"}
POSE_KEY = "pose_keypoints_2d"
# Pose2Sim's rtmlib Wholebody writes COCO-WholeBody's 133 points in "pose_keypoints_2d" and
# leaves the hand keys empty: its hands are points 91-111 (left) and 112-132 (right).
WHOLE_BODY_POINTS = 133
WHOLE_BODY_HANDS = {"left": 91, "right": 112}

# The frame number ends the file name, before OpenPose's "_keypoints" and ".json".
_FRAME_NAME = re.compile(r".*?(\d+)(?:_keypoints)?\.json", re.IGNORECASE)
_POINTS_EXPECTED = f"{3 * NUM_JOINTS} numbers ({NUM_JOINTS} x, y, c triples), or [] for no hand"
# As detections files are held (docs/formats.md), so that the written file reads back.
_FAR_EXPECTED = f"pixel coordinates within {FAR_OUTSIDE_IMAGE} image sizes of an image ({MAX_IMAGE_SIDE} px at most) from its centre"


@dataclass(frozen=True)
class OpenPoseImport:
    """What :func:`read_openpose` read.

    detections: [T] frames (the frame numbers any camera has a file for) of the output cameras.
    missing_files: per camera given a folder, the frame numbers it has no file for (that camera
    saw nothing there). most_people: the most people with a hand in one view and frame.
    """

    detections: Detections
    missing_files: dict[str, tuple[int, ...]]
    most_people: int


def openpose_files(folder: str | os.PathLike) -> dict[int, Path]:
    """frame number -> file for the OpenPose JSON files (``*.json``) of one camera's folder, in
    frame order. Other files are ignored; a JSON file without a frame number ending its name,
    a frame number given twice, or a folder without JSON files raise FormatError."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: {'not a folder' if folder.exists() else 'no such folder'} (expected a folder of OpenPose JSON files)")
    try:
        listed = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".json" and p.is_file())
    except OSError as error:
        raise FormatError(f"{folder}: cannot be listed ({error.strerror or error})") from None
    files: dict[int, Path] = {}
    for path in listed:
        match = _FRAME_NAME.fullmatch(path.name)
        if match is None:
            raise FormatError(
                f"{path}: file name: expected a frame number ending the name, as in cam01_000000000012_keypoints.json "
                "or cam01_000012.json"
            )
        frame = int(match.group(1))
        if frame in files:
            raise FormatError(f"{path}: file name: frame {frame} is also {files[frame].name}; give each frame one file")
        files[frame] = path
    if not files:
        raise FormatError(f"{folder}: no OpenPose JSON files (*.json) in the folder")
    return dict(sorted(files.items()))


def read_openpose_people(path: str | os.PathLike) -> list[dict[str, np.ndarray]]:
    """The hands of each person of one OpenPose file, in ``people`` order: {side: [21, 3] (x, y,
    c)} with NaN x, y and c 0 for a missing point; a person without hand points is {}.

    A point with c = 0 (OpenPose writes 0, 0, 0 for a point it did not find) is missing; c above
    1 (some RTMPose-based tools give such scores) is read as 1. Hands come from the hand keys, or
    where those are absent or empty from a COCO-WholeBody "pose_keypoints_2d" of 133 points.
    """
    path = Path(path)
    where = Where(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError:
        raise where.error("", "not UTF-8 text") from None
    except OSError as error:
        raise where.error("", f"cannot be read ({error.strerror or error})") from None
    document = strict_json(where, text)
    if type(document) is not dict:
        raise where.expected("", 'a JSON object {"people": [...]}', document)
    people = document.get("people", MISSING)
    if type(people) is not list:
        raise where.expected("people", 'a list of people [{"hand_left_keypoints_2d": [...], ...}]', people)
    out = []
    for p, person in enumerate(people):
        field = f"people[{p}]"
        if type(person) is not dict:
            raise where.expected(field, 'a person {"hand_left_keypoints_2d": [...], ...}', person)
        hands = {}
        for side in HAND_SIDES:
            points = _hand_points(where, field, person, side)
            if points is not None and np.any(points[:, 2] > 0):
                hands[side] = points
        out.append(hands)
    return out


def read_openpose(
    folders: Mapping[str, str | os.PathLike],
    cameras: Sequence[str],
    fps: float,
    single_person: bool = False,
    progress: Callable[[int, int], Any] | None = None,
) -> OpenPoseImport:
    """Read one OpenPose JSON folder per camera as detections of ``cameras``.

    folders: camera name -> its folder, for some or all of ``cameras`` (the output's cameras in
    order, e.g. the rig's names); a camera without a folder is all-missing. Frames are matched
    across cameras by the number ending each file name. Times are frame / fps.
    single_person: every view and frame must have at most one person with hand points; the
    output then has the assigned slots (left, 0) and (right, 0) (the association is given),
    instead of hands without identities with their ``body`` hint.
    progress: called after each file with (files read, files in all).
    """
    names = camera_names(cameras)
    unknown = [camera for camera in folders if camera not in names]
    if unknown:
        raise ValueError(f"folders name cameras that are not among the cameras {list(names)}: {unknown}")
    if not (is_number(fps) or isinstance(fps, (np.integer, np.floating))) or not (finite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    listed = {camera: openpose_files(folder) for camera, folder in folders.items()}
    frames = np.array(sorted(set().union(*(files.keys() for files in listed.values()))), dtype=np.int64)
    frame_index = {int(f): t for t, f in enumerate(frames)}
    total = sum(len(files) for files in listed.values())
    # (frame index, camera index, person index, side, [21, 3]) for each hand seen
    hands: list[tuple[int, int, int, str, np.ndarray]] = []
    most_people = done = 0
    for camera, files in listed.items():
        c = names.index(camera)
        for frame, path in files.items():
            people = read_openpose_people(path)
            with_hands = [p for p, person in enumerate(people) if person]
            if single_person and len(with_hands) > 1:
                raise FormatError(
                    f"{path}: people: {len(with_hands)} people have hand points ({', '.join(f'people[{p}]' for p in with_hands)}); "
                    "single-person import takes at most one per view and frame (import without it to keep every person)"
                )
            most_people = max(most_people, len(with_hands))
            hands.extend((frame_index[frame], c, p, side, points) for p in with_hands for side, points in people[p].items())
            done += 1
            if progress is not None:
                progress(done, total)
    missing = {camera: tuple(int(f) for f in frames if int(f) not in files) for camera, files in listed.items()}
    detections = _single_person(hands, frames, names, fps) if single_person else _unassigned(hands, frames, names, fps)
    return OpenPoseImport(detections, missing, most_people)


def _hand_points(where: Where, field: str, person: dict, side: str) -> np.ndarray | None:
    """[21, 3] (x, y, c) of one side's hand of a person (NaN x, y and c 0 where missing), or None
    for no hand."""
    key, value, offset = HAND_KEYS[side], person.get(HAND_KEYS[side]), 0
    if value is None or value == []:
        pose = person.get(POSE_KEY)
        if type(pose) is not list or len(pose) != 3 * WHOLE_BODY_POINTS:
            return None
        key, offset = POSE_KEY, 3 * WHOLE_BODY_HANDS[side]
        value = pose[offset : offset + 3 * NUM_JOINTS]
    elif type(value) is not list or len(value) != 3 * NUM_JOINTS:
        raise where.expected(f"{field}.{key}", _POINTS_EXPECTED, value)

    def at(i: int) -> str:  # the field of value[i], indexed as in the file
        return f"{field}.{key}[{offset + i}]"

    for i, number in enumerate(value):
        if not (is_number(number) and finite(number)):
            raise where.expected(at(i), "a finite number", number)
    points = np.array(value, dtype=np.float64).reshape(NUM_JOINTS, 3)
    negative = np.flatnonzero(points[:, 2] < 0)
    if negative.size:
        i = 3 * int(negative[0]) + 2
        raise where.expected(at(i), "a confidence >= 0", value[i])
    seen = points[:, 2] > 0
    far = np.flatnonzero(seen & far_outside_image(points[:, :2]))
    if far.size:
        i = 3 * int(far[0])
        raise where.expected(f"{field}.{key}[{offset + i}:{offset + i + 2}]", _FAR_EXPECTED, value[i : i + 2])
    points[~seen] = (np.nan, np.nan, 0.0)
    points[:, 2] = np.minimum(points[:, 2], 1.0)
    return points


def _unassigned(hands, frames: np.ndarray, cameras: tuple[str, ...], fps: float) -> Detections:
    """Hands without identities: slot (side, k) is the k-th hand of that side in its view and
    frame, in ``people`` order; body is the person's index."""
    k_of: dict[tuple[int, int, int, str], int] = {}
    counts: dict[tuple[int, int, str], int] = {}
    for t, c, p, side, _ in hands:  # people order within each view and frame
        k_of[t, c, p, side] = counts.get((t, c, side), 0)
        counts[t, c, side] = k_of[t, c, p, side] + 1
    slots = tuple(sorted({HandSlot(side, k) for (_, _, _, side), k in k_of.items()}))
    keypoints, confidence = _arrays(len(frames), len(cameras), len(slots))
    body = np.full(keypoints.shape[:3], -1, dtype=np.int64)
    index = {slot: h for h, slot in enumerate(slots)}
    for t, c, p, side, points in hands:
        h = index[HandSlot(side, k_of[t, c, p, side])]
        keypoints[t, c, h], confidence[t, c, h], body[t, c, h] = points[:, :2], points[:, 2], p
    return Detections(keypoints, confidence, frames, frames / fps, cameras, slots, assigned=False, body=body)


def _single_person(hands, frames: np.ndarray, cameras: tuple[str, ...], fps: float) -> Detections:
    """One person's hands: the assigned slots (left, 0) and (right, 0)."""
    slots = tuple(HandSlot(side) for side in HAND_SIDES)
    keypoints, confidence = _arrays(len(frames), len(cameras), len(slots))
    for t, c, _, side, points in hands:
        h = HAND_SIDES.index(side)
        keypoints[t, c, h], confidence[t, c, h] = points[:, :2], points[:, 2]
    return Detections(keypoints, confidence, frames, frames / fps, cameras, slots)


def _arrays(T: int, C: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """keypoints [T, C, H, 21, 2] all NaN and confidence [T, C, H, 21] all 0."""
    return np.full((T, C, H, NUM_JOINTS, 2), np.nan), np.zeros((T, C, H, NUM_JOINTS))
