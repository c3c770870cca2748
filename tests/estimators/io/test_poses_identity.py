"""Each hand's identity (side, track, person) in every poses format, and single-person output
byte for byte as before persons reached it.

expected/poses_single_person.{jsonl,csv,trc} were written from :func:`fixed_poses` by the
writer at revision 1521af7, before CSV and TRC carried persons.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from handgraph.estimators.io import (
    POSES_CSV_COLUMNS,
    POSES_CSV_PERSON_COLUMN,
    FormatError,
    read_poses,
    trc_hand_slots,
    trc_marker_names,
    write_poses,
)
from handgraph.estimators.skeleton import JOINT_NAMES, NUM_JOINTS
from handgraph.estimators.types import HandSlot, Poses

EXPECTED = Path(__file__).parent / "expected"
SINGLE_PERSON = (HandSlot("left"), HandSlot("right"), HandSlot("right", 2))
# Two people, and one hand whose person is unknown.
PEOPLE = (
    HandSlot("left", 0, 0), HandSlot("right", 0, 0), HandSlot("left", 1, 1), HandSlot("right", 1, 1), HandSlot("right", 2),
)  # fmt: skip


def fixed_poses(hands=SINGLE_PERSON) -> Poses:
    """Three frames of made-up hands, every value a closed form (no random generator whose
    stream could change): some joints invalid, one hand absent from a frame, one error unknown."""
    T, H = 3, len(hands)
    t, h, j = np.meshgrid(np.arange(T), np.arange(H), np.arange(NUM_JOINTS), indexing="ij")
    joints = np.stack([0.1 * h + j / 300.0, -0.02 * t + j / 7000.0, 0.8 + (t + h + j) / 3.0e4], axis=-1)
    valid = (t + h + j) % 5 != 0
    valid[1, 0] = False
    reproj = (1.0 + t + 2 * h + j) / 7.0
    reproj[0, 1, 2] = np.nan
    cov = np.zeros((T, H, NUM_JOINTS, 3, 3))
    cov[..., [0, 1, 2], [0, 1, 2]] = 1e-6 * (1.0 + j[..., None] / 3.0) * np.array([1.0, 2.0, 3.0])
    frames = np.array([3, 4, 6])
    return Poses(frames, frames / 30.0, joints, valid, (t + j) % 4, reproj, hands, cov)


def trc_markers(path: Path) -> list[str]:
    """The marker names of a TRC file: its fourth line, one name per three columns."""
    return path.read_text().split("\n")[3].split("\t")[2::3]


@pytest.mark.parametrize("ext", ["jsonl", "csv", "trc"])
def test_single_person_output_is_byte_for_byte_as_before(tmp_path, ext):
    path = tmp_path / f"poses_single_person.{ext}"  # the name TRC writes in its header
    write_poses(fixed_poses(), path)
    assert path.read_bytes() == (EXPECTED / path.name).read_bytes()


def test_single_person_npz_has_no_persons(tmp_path):
    write_poses(fixed_poses(), tmp_path / "p.npz")
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        assert "hand_persons" not in z.files
    assert read_poses(tmp_path / "p.npz").hands == SINGLE_PERSON


def test_old_files_read_as_before():
    old = read_poses(EXPECTED / "poses_single_person.jsonl")
    assert old.hands == SINGLE_PERSON and all(slot.person is None for slot in old.hands)
    poses = fixed_poses()
    np.testing.assert_array_equal(old.valid, poses.valid)
    np.testing.assert_allclose(old.joints, poses.joints, atol=5e-7 + 1e-12, equal_nan=True)
    assert trc_hand_slots(trc_markers(EXPECTED / "poses_single_person.trc")) == SINGLE_PERSON


def test_jsonl_and_npz_round_trip_persons(tmp_path):
    poses = fixed_poses(PEOPLE)
    for name, hands in (("p.jsonl", tuple(sorted(PEOPLE))), ("p.npz", PEOPLE)):  # JSON Lines reads slots sorted
        write_poses(poses, tmp_path / name)
        back = read_poses(tmp_path / name)
        assert back.hands == hands
        order = [PEOPLE.index(slot) for slot in hands]
        np.testing.assert_array_equal(back.valid, poses.valid[:, order])
        np.testing.assert_allclose(back.joints, poses.joints[:, order], atol=5e-7 + 1e-12, equal_nan=True)


def test_csv_carries_persons(tmp_path):
    write_poses(fixed_poses(PEOPLE), tmp_path / "people.csv")
    with open(tmp_path / "people.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == POSES_CSV_COLUMNS + (POSES_CSV_PERSON_COLUMN,)
        rows = list(reader)
    read = {HandSlot(r["hand"], int(r["track"]), int(r["person"]) if r["person"] else None) for r in rows}
    assert read == set(PEOPLE)
    # The person is an appended column; every other cell is what the file without persons has.
    write_poses(fixed_poses(tuple(HandSlot(s.side, s.track) for s in PEOPLE)), tmp_path / "anonymous.csv")
    with_persons = (tmp_path / "people.csv").read_text().splitlines()
    assert [line.rsplit(",", 1)[0] for line in with_persons] == (tmp_path / "anonymous.csv").read_text().splitlines()


def test_trc_carries_persons(tmp_path):
    (tmp_path / "people").mkdir()
    (tmp_path / "anonymous").mkdir()
    write_poses(fixed_poses(PEOPLE), tmp_path / "people" / "poses.trc")
    write_poses(fixed_poses(tuple(HandSlot(s.side, s.track) for s in PEOPLE)), tmp_path / "anonymous" / "poses.trc")
    markers = trc_markers(tmp_path / "people" / "poses.trc")
    assert markers == trc_marker_names(PEOPLE) and trc_hand_slots(markers) == PEOPLE
    assert [markers[k * NUM_JOINTS] for k in range(len(PEOPLE))] == [
        "p0_left_wrist", "p0_right_wrist", "p1_left_track1_wrist", "p1_right_track1_wrist", "right_track2_wrist",
    ]  # fmt: skip
    assert markers[NUM_JOINTS + 8] == "p0_right_index_tip"
    # Only the marker names differ from the file without persons.
    lines = (tmp_path / "people" / "poses.trc").read_text().split("\n")
    anonymous = (tmp_path / "anonymous" / "poses.trc").read_text().split("\n")
    assert [k for k, (a, b) in enumerate(zip(lines, anonymous)) if a != b] == [3] and len(lines) == len(anonymous)


def test_trc_hand_slots_read_today_names():
    slots = (HandSlot("left"), HandSlot("left", 3), HandSlot("right", 12))
    assert trc_hand_slots(trc_marker_names(slots)) == slots
    assert trc_hand_slots([]) == ()


def _names(*prefixes: str) -> list[str]:
    return [f"{prefix}_{joint}" for prefix in prefixes for joint in JOINT_NAMES]


TRC_CASES = [
    ("count", _names("left")[:-1], "TRC markers: expected 21 per hand, got 20 markers"),
    ("side", _names("up"), "TRC marker 1: expected [p<person>_]<side>[_track<k>]_wrist, got 'up_wrist'"),
    ("joint order", _names("left")[1:] + ["left_wrist"], "TRC marker 1: expected [p<person>_]<side>[_track<k>]_wrist, got 'left_thumb_cmc'"),
    ("mixed prefix", _names("p1_left")[:5] + _names("p2_left")[5:21], "TRC marker 6: expected [p<person>_]<side>[_track<k>]_index_mcp with the prefix of 'p1_left_wrist', got 'p2_left_index_mcp'"),
    ("twice", _names("p0_left", "p1_left"), "TRC marker 22: hand 'left' track 0 appears twice"),
    ("Pose2Sim body", ["Nose"] * 21, "TRC marker 1: expected"),
]  # fmt: skip


@pytest.mark.parametrize("markers, message", [c[1:] for c in TRC_CASES], ids=[c[0] for c in TRC_CASES])
def test_trc_hand_slots_errors(markers, message):
    with pytest.raises(FormatError) as info:
        trc_hand_slots(markers)
    assert str(info.value).startswith(message)
