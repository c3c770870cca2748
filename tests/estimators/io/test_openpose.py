"""The OpenPose JSON import, on folders of files written here in OpenPose's layout."""

import json

import numpy as np
import pytest

from handgraph.estimators.io import FormatError, read_detections, read_openpose, write_detections
from handgraph.estimators.io.openpose import WHOLE_BODY_HANDS, WHOLE_BODY_POINTS
from handgraph.estimators.types import HandSlot

CAMERAS = ("cam_a", "cam_b", "cam_c")


def hand(u0: float, c: float = 0.9) -> np.ndarray:
    """[21, 3] a hand's (x, y, c): x = u0 + j, y = 2 u0 + j for joint j."""
    j = np.arange(21, dtype=float)
    return np.stack([u0 + j, 2 * u0 + j, np.full(21, c)], axis=-1)


def person(left=None, right=None, pose_points: int = 25) -> dict:
    """An OpenPose person: a body of pose_points points and the given hands ([21, 3] or None:
    OpenPose's 63 zeros for a hand it did not find)."""
    zeros = [0.0] * 63
    return {
        "person_id": [-1],
        "pose_keypoints_2d": [1.0, 2.0, 0.5] * pose_points,
        "face_keypoints_2d": [],
        "hand_left_keypoints_2d": zeros if left is None else left.reshape(-1).tolist(),
        "hand_right_keypoints_2d": zeros if right is None else right.reshape(-1).tolist(),
    }


def write_frame(folder, name: str, people) -> None:
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(json.dumps({"version": 1.3, "people": people}))


@pytest.fixture
def recording(tmp_path):
    """cam_a: two people with hands and one without in frame 0; cam_b: one person, frame 1
    without a file; cam_c: no folder. Frames 0 and 1 (OpenPose names) and 2 (only in cam_a,
    a Pose2Sim name)."""
    a, b = tmp_path / "cam_a_json", tmp_path / "cam_b_json"
    write_frame(a, "cam_a_000000000000_keypoints.json", [person(hand(100), hand(200)), person(), person(right=hand(300))])
    write_frame(a, "cam_a_000000000001_keypoints.json", [person(right=hand(110))])
    write_frame(a, "cam_a_000002.json", [])
    write_frame(b, "cam_b_000000000000_keypoints.json", [person(hand(400), hand(500))])
    return {"cam_a": a, "cam_b": b}


def test_every_person_is_kept_without_identity_with_its_index_as_body(recording):
    imported = read_openpose(recording, CAMERAS, fps=25.0)
    det = imported.detections
    assert not det.assigned and det.cameras == CAMERAS
    assert det.hands == (HandSlot("left", 0), HandSlot("right", 0), HandSlot("right", 1))
    assert det.frames.tolist() == [0, 1, 2] and np.allclose(det.times, [0.0, 0.04, 0.08])
    # cam_a frame 0: person 0's left and right, person 2's right (person 1 has no hand points)
    np.testing.assert_array_equal(det.keypoints[0, 0, 0], hand(100)[:, :2])
    np.testing.assert_array_equal(det.keypoints[0, 0, 1], hand(200)[:, :2])
    np.testing.assert_array_equal(det.keypoints[0, 0, 2], hand(300)[:, :2])
    assert det.body[0, 0].tolist() == [0, 0, 2]
    np.testing.assert_array_equal(det.keypoints[0, 1, :2], np.stack([hand(400), hand(500)])[..., :2])
    assert det.body[0, 1].tolist() == [0, 0, -1]
    # cam_a frame 1: a lone right hand is (right, 0); cam_b frame 1 has no file; cam_c no folder
    assert det.body[1, 0].tolist() == [-1, 0, -1] and np.all(np.isnan(det.keypoints[1, 1:]))
    assert np.all(det.confidence[:, 2] == 0) and np.all(det.confidence[2] == 0)
    assert imported.missing_files == {"cam_a": (), "cam_b": (1, 2)} and imported.most_people == 2


def test_zero_confidence_points_are_missing_and_scores_above_one_are_one(tmp_path):
    points = hand(100, c=1.25)
    points[3] = 0.0  # OpenPose's missing point
    points[4, 2] = 0.0  # pixels with no confidence
    write_frame(tmp_path / "a", "a_000000000007_keypoints.json", [person(left=points)])
    det = read_openpose({"cam_a": tmp_path / "a"}, ["cam_a"], fps=30.0).detections
    assert det.frames.tolist() == [7] and det.hands == (HandSlot("left", 0),)
    assert np.all(np.isnan(det.keypoints[0, 0, 0, [3, 4]])) and np.all(det.confidence[0, 0, 0, [3, 4]] == 0)
    assert np.all(det.confidence[0, 0, 0, [0, 1, 2, 5]] == 1.0)


def test_whole_body_points_give_the_hands_where_the_hand_keys_are_empty(tmp_path):
    """Pose2Sim's rtmlib Wholebody: COCO-WholeBody's 133 points in pose_keypoints_2d."""
    body = np.zeros((WHOLE_BODY_POINTS, 3))
    body[WHOLE_BODY_HANDS["left"] : WHOLE_BODY_HANDS["left"] + 21] = hand(100)
    body[WHOLE_BODY_HANDS["right"] : WHOLE_BODY_HANDS["right"] + 21] = hand(200)
    entry = {"person_id": [-1], "pose_keypoints_2d": body.reshape(-1).tolist(), "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []}
    write_frame(tmp_path / "a", "a_000000.json", [entry])
    det = read_openpose({"cam_a": tmp_path / "a"}, ["cam_a"], fps=30.0).detections
    np.testing.assert_array_equal(det.keypoints[0, 0], np.stack([hand(100), hand(200)])[..., :2])
    entry["pose_keypoints_2d"][3 * WHOLE_BODY_HANDS["right"] + 5] = -1.0  # joint 1's confidence
    write_frame(tmp_path / "a", "a_000000.json", [entry])
    with pytest.raises(FormatError, match=r"people\[0\].pose_keypoints_2d\[341\]: expected a confidence >= 0"):
        read_openpose({"cam_a": tmp_path / "a"}, ["cam_a"], fps=30.0)


def test_single_person_gives_assigned_left_and_right(tmp_path, recording):
    with pytest.raises(FormatError, match=r"cam_a_000000000000_keypoints.json: people: 2 people have hand points \(people\[0\], people\[2\]\)"):
        read_openpose(recording, CAMERAS, fps=30.0, single_person=True)
    det = read_openpose({"cam_b": recording["cam_b"]}, CAMERAS, fps=30.0, single_person=True).detections
    assert det.assigned and det.body is None and det.hands == (HandSlot("left"), HandSlot("right"))
    np.testing.assert_array_equal(det.keypoints[0, 1], np.stack([hand(400), hand(500)])[..., :2])


def test_the_import_round_trips_as_a_detections_file_without_identities(recording, tmp_path):
    det = read_openpose(recording, CAMERAS, fps=30.0).detections
    write_detections(det, tmp_path / "det.jsonl")
    assert '"track":null' in (tmp_path / "det.jsonl").read_text()
    back = read_detections(tmp_path / "det.jsonl", cameras=CAMERAS)
    assert not back.assigned and back.hands == det.hands
    np.testing.assert_array_equal(back.body, det.body)
    np.testing.assert_allclose(back.keypoints, det.keypoints, equal_nan=True)


def test_progress_is_reported_per_file(recording):
    calls = []
    read_openpose(recording, CAMERAS, fps=30.0, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]


GOOD = person(hand(100))


def with_hand(values, key: str = "hand_left_keypoints_2d") -> str:
    """A file whose one person has ``values`` as its hand key."""
    return json.dumps({"people": [GOOD | {key: values}]})


@pytest.mark.parametrize(
    "content, needle",
    [
        ('{"people": [', "invalid JSON: Expecting value at line 1 column 13"),
        ('{"people": [], "people": []}', 'invalid JSON: duplicate key "people"'),
        ('{"version": 1.3}', "people: expected a list of people"),
        ('{"people": {}}', "people: expected a list of people"),
        ('[1, 2]', 'expected a JSON object {"people": [...]}'),
        (json.dumps({"people": [GOOD, 3]}), "people[1]: expected a person"),
        (with_hand([1.0] * 62), "people[0].hand_left_keypoints_2d: expected 63 numbers"),
        (with_hand({"x": 1}, "hand_right_keypoints_2d"), "people[0].hand_right_keypoints_2d: expected 63 numbers"),
        (with_hand([1.0] * 10 + ["a"] + [1.0] * 52), 'hand_left_keypoints_2d[10]: expected a finite number, got "a"'),
        (with_hand([1.0, 1.0, -0.5] + [1.0] * 60), "hand_left_keypoints_2d[2]: expected a confidence >= 0, got -0.5"),
        (with_hand([1e9, 1.0, 0.5] + [1.0] * 60), "hand_left_keypoints_2d[0:2]: expected pixel coordinates within"),
        ('{"people": [{"hand_left_keypoints_2d": [NaN' + ", 1" * 62 + "]}]}", "invalid JSON: NaN is not allowed"),
    ],
)
def test_a_bad_file_is_named_with_its_field(tmp_path, content, needle):
    folder = tmp_path / "cam_a_json"
    write_frame(folder, "cam_a_000000000000_keypoints.json", [GOOD])
    (folder / "cam_a_000000000001_keypoints.json").write_text(content)
    with pytest.raises(FormatError) as error:
        read_openpose({"cam_a": folder}, ["cam_a"], fps=30.0)
    message = str(error.value)
    assert message.startswith(f"{folder / 'cam_a_000000000001_keypoints.json'}: ") and needle in message, message
    assert "\n" not in message


@pytest.mark.parametrize(
    "names, needle",
    [
        (["cam_a_keypoints.json"], "file name: expected a frame number ending the name"),
        (["cam_a_12_copy.json"], "file name: expected a frame number ending the name"),
        (["12.json", "cam_a_13_KEYPOINTS.JSON", "cam_a_12_copy.json"], "cam_a_12_copy.json: file name: expected a frame"),
        (["cam_a_000000000003_keypoints.json", "cam_a_3.json"], "file name: frame 3 is also"),
        (["a_000001.json", "b_1_keypoints.json"], "file name: frame 1 is also a_000001.json"),
        ([], "no OpenPose JSON files (*.json) in the folder"),
    ],
)
def test_bad_file_names_and_empty_folders_are_named(tmp_path, names, needle):
    folder = tmp_path / "cam_a_json"
    folder.mkdir()
    (folder / "notes.txt").write_text("not a frame")  # other files are ignored
    for name in names:
        (folder / name).write_text('{"people": []}')
    with pytest.raises(FormatError, match=f"^{tmp_path}.*") as error:
        read_openpose({"cam_a": folder}, ["cam_a"], fps=30.0)
    assert needle in str(error.value)


def test_a_missing_folder_is_named(tmp_path):
    with pytest.raises(FormatError, match=f"^{tmp_path / 'nowhere'}: no such folder"):
        read_openpose({"cam_a": tmp_path / "nowhere"}, ["cam_a"], fps=30.0)
