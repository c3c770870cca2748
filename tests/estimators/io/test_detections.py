"""Detections files (handgraph.estimators.io.detections): JSON Lines and NPZ round trips, the
error messages, and the JSON Lines reading all text readers share."""

from __future__ import annotations

import json

import numpy as np
import pytest
from jsonl_files import write_lines

from handgraph.estimators.io import DETECTIONS_FORMAT, POSES_FORMAT, FormatError, read_detections, write_detections
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import Detections, HandSlot

CAMERAS = ("cam_0", "cam_1", "cam_2")
SLOTS = (HandSlot("left"), HandSlot("left", 1), HandSlot("right"))


def make_detections(T=5, cameras=CAMERAS, hands=SLOTS, seed=0) -> Detections:
    rng = np.random.default_rng(seed)
    C, H = len(cameras), len(hands)
    keypoints = rng.uniform(0, 1280, size=(T, C, H, NUM_JOINTS, 2))
    confidence = rng.uniform(0.05, 1.0, size=(T, C, H, NUM_JOINTS))
    drop = rng.random((T, C, H, NUM_JOINTS)) < 0.2
    keypoints[drop] = np.nan
    keypoints[1, 0, 1] = np.nan  # a hand not seen at all in one view
    keypoints[2, -1] = np.nan  # a camera that sees nothing in one frame
    frames = np.array([3, 4, 6, 7, 10][:T]) if T <= 5 else np.arange(T) * 2
    return Detections(keypoints, confidence, frames, frames / 30.0, cameras, hands)


def assert_detections_close(a: Detections, b: Detections, pixel_tol=0.0, conf_tol=0.0):
    assert a.cameras == b.cameras
    assert a.hands == b.hands
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_allclose(a.times, b.times, atol=1e-6)
    np.testing.assert_array_equal(np.isnan(a.keypoints), np.isnan(b.keypoints))
    np.testing.assert_allclose(a.keypoints, b.keypoints, atol=pixel_tol, equal_nan=True)
    np.testing.assert_allclose(a.confidence, b.confidence, atol=conf_tol)


def kp(n=NUM_JOINTS, value=(10.0, 20.0, 0.9)):
    return [list(value) for _ in range(n)]


def test_detections_jsonl_round_trip(tmp_path):
    det = make_detections()
    path = tmp_path / "det.jsonl"
    write_detections(det, path)
    back = read_detections(path)
    assert_detections_close(det, back, pixel_tol=5e-4 + 1e-9, conf_tol=5e-5 + 1e-9)
    # Missing joints read back as NaN pixels with confidence 0.
    assert np.all(back.confidence[np.isnan(back.keypoints[..., 0])] == 0)


def test_detections_jsonl_layout(tmp_path):
    det = make_detections()
    path = tmp_path / "det.jsonl"
    write_detections(det, path)
    lines = path.read_text().splitlines()
    assert len(lines) == len(det)
    first = json.loads(lines[0])
    assert set(first) == {"frame", "time", "views"}
    assert list(first["views"]) == list(CAMERAS)  # every camera, in order, on every line
    hand = first["views"]["cam_0"][0]
    assert set(hand) == {"hand", "track", "keypoints"} and len(hand["keypoints"]) == NUM_JOINTS
    for point in hand["keypoints"]:
        assert point is None or (len(point) == 3 and all(len(str(x).split(".")[-1]) <= 4 for x in point))
    second = json.loads(lines[1])
    # The hand with no observed joint in cam_0 is omitted from that view.
    assert {(h["hand"], h["track"]) for h in second["views"]["cam_0"]} == {("left", 0), ("right", 0)}
    assert json.loads(lines[2])["views"]["cam_2"] == []


def test_detections_npz_round_trip_is_exact(tmp_path):
    hands = (HandSlot("right"), HandSlot("left", 3))  # NPZ keeps the stored slot order
    det = make_detections(hands=hands)
    path = tmp_path / "det.npz"
    write_detections(det, path)
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {
            "format", "keypoints", "confidence", "frames", "times", "cameras", "hand_sides", "hand_tracks",
        }  # fmt: skip
        assert str(z["format"]) == DETECTIONS_FORMAT
        assert z["keypoints"].shape == (5, 3, 2, 21, 2) and z["frames"].dtype == np.int64
        assert z["cameras"].tolist() == list(CAMERAS) and z["hand_tracks"].tolist() == [0, 3]
    assert_detections_close(det, read_detections(path))


def test_detections_npz_float32_is_accepted(tmp_path):
    det = make_detections()
    path = tmp_path / "det32.npz"
    np.savez(
        path,
        format=np.array(DETECTIONS_FORMAT),
        keypoints=det.keypoints.astype(np.float32),
        confidence=det.confidence.astype(np.float32),
        frames=det.frames,
        times=det.times,
        cameras=np.array(det.cameras),
        hand_sides=np.array([h.side for h in det.hands]),
        hand_tracks=np.array([h.track for h in det.hands]),
    )
    assert_detections_close(det, read_detections(path), pixel_tol=1e-3, conf_tol=1e-6)


def test_hand_slots_sorted_and_tracks_default(tmp_path):
    records = [
        {"frame": 0, "time": 0.0, "views": {"b": [{"hand": "right", "keypoints": kp()}]}},
        {"frame": 1, "time": 0.1, "views": {"a": [{"hand": "left", "track": 2, "keypoints": kp()},
                                                  {"hand": "left", "keypoints": kp()}]}},
    ]  # fmt: skip
    det = read_detections(write_lines(tmp_path / "d.jsonl", records))
    assert det.hands == (HandSlot("left", 0), HandSlot("left", 2), HandSlot("right", 0))
    assert det.cameras == ("b", "a")  # order of first appearance
    assert np.all(np.isnan(det.keypoints[0, 1]))  # camera "a" saw nothing in frame 0


def test_missing_times_use_fps(tmp_path):
    records = [{"frame": f, "views": {"cam_0": [{"hand": "left", "keypoints": kp()}]}} for f in (0, 2, 3)]
    path = write_lines(tmp_path / "notime.jsonl", ["", *records, "   "])  # blank lines are skipped
    det = read_detections(path, fps=25)
    np.testing.assert_allclose(det.times, [0.0, 0.08, 0.12])
    with pytest.raises(FormatError, match=r"notime\.jsonl line 2: time: .*pass fps"):
        read_detections(path)
    # Written back, "time" is always present and no fps is needed any more.
    write_detections(det, tmp_path / "withtime.jsonl")
    assert all("time" in json.loads(line) for line in (tmp_path / "withtime.jsonl").read_text().splitlines())
    assert_detections_close(det, read_detections(tmp_path / "withtime.jsonl"))


@pytest.mark.parametrize("ext", ["jsonl", "npz"])
def test_cameras_argument(tmp_path, ext):
    det = make_detections(cameras=("cam_0", "cam_1"))
    path = tmp_path / f"det.{ext}"
    write_detections(det, path)
    rig = ("cam_2", "cam_1", "cam_0")  # reordered, and cam_2 is absent from the file
    back = read_detections(path, cameras=rig)
    assert back.cameras == rig
    assert np.all(np.isnan(back.keypoints[:, 0])) and np.all(back.confidence[:, 0] == 0)
    tol = 5e-4 + 1e-9 if ext == "jsonl" else 0.0
    np.testing.assert_allclose(back.keypoints[:, 1], det.keypoints[:, 1], atol=tol, equal_nan=True)
    np.testing.assert_allclose(back.keypoints[:, 2], det.keypoints[:, 0], atol=tol, equal_nan=True)
    with pytest.raises(FormatError) as info:
        read_detections(path, cameras=("cam_0", "cam_9"))
    message = str(info.value)
    assert "cam_1" in message and "not in the rig" in message and "\n" not in message
    assert ("line 1: views.cam_1" in message) if ext == "jsonl" else ("key 'cameras'" in message)


def test_cameras_argument_accepts_a_rig_like_object(tmp_path):
    class FakeRig:
        names = ("cam_1", "cam_0", "cam_2")

    path = tmp_path / "det.jsonl"
    write_detections(make_detections(), path)
    assert read_detections(path, cameras=FakeRig()).cameras == FakeRig.names


def test_finite_pixels_with_zero_confidence_survive(tmp_path):
    records = [{"frame": 0, "time": 0.0, "views": {"c": [{"hand": "left", "keypoints": kp(value=(5, 6, 0))}]}}]
    path = write_lines(tmp_path / "zero.jsonl", records)
    det = read_detections(path)
    assert det.keypoints[0, 0, 0, 0].tolist() == [5.0, 6.0] and det.confidence[0, 0, 0, 0] == 0.0
    write_detections(det, tmp_path / "zero2.jsonl")
    assert_detections_close(det, read_detections(tmp_path / "zero2.jsonl"))


def _hand(**overrides):
    entry = {"hand": "left", "track": 0, "keypoints": kp()}
    entry.update(overrides)
    return entry


def _frame(frame=1, views=None, **extra):
    record = {"frame": frame, "time": frame / 10, "views": views if views is not None else {"cam_0": [_hand()]}}
    record.update(extra)
    return record


GOOD = _frame(0)
BAD_KP = kp()
BAD_KP[4] = [1, 2]
BAD_CONF = kp()
BAD_CONF[7] = [1, 2, 1.5]
BAD_TYPE = kp()
BAD_TYPE[0] = [1, "2", 0.5]

DETECTION_CASES = [
    ("short keypoint", _frame(views={"cam_0": [_hand(), _hand(track=1, keypoints=BAD_KP)]}), "line 2: views.cam_0[1].keypoints[4]: expected [u, v, conf] (numbers) or null, got [1, 2]"),
    ("confidence > 1", _frame(views={"cam_0": [_hand(keypoints=BAD_CONF)]}), "line 2: views.cam_0[0].keypoints[7][2]: expected a confidence in [0, 1], got 1.5"),
    ("string pixel", _frame(views={"cam_0": [_hand(keypoints=BAD_TYPE)]}), "line 2: views.cam_0[0].keypoints[0]: expected [u, v, conf]"),
    ("20 keypoints", _frame(views={"cam_0": [_hand(keypoints=kp(20))]}), "line 2: views.cam_0[0].keypoints: expected a list of 21 keypoints"),
    ("no keypoints", _frame(views={"cam_0": [{"hand": "left"}]}), "line 2: views.cam_0[0].keypoints: expected a list of 21"),
    ("bad side", _frame(views={"cam_0": [_hand(hand="both")]}), 'line 2: views.cam_0[0].hand: expected "left" or "right", got "both"'),
    ("bad track", _frame(views={"cam_0": [_hand(track=1.5)]}), "line 2: views.cam_0[0].track: expected a non-negative integer track id, got 1.5"),
    ("duplicate hand", _frame(views={"cam_1": [_hand(), _hand()]}), 'line 2: views.cam_1[1]: hand "left" track 0 appears twice in camera "cam_1"'),
    ("frame missing", {"time": 0.1, "views": {}}, "line 2: frame: expected an integer frame number, got nothing"),
    ("frame float", _frame(frame=1.0), "line 2: frame: expected an integer frame number, got 1.0"),
    ("frame repeats", _frame(frame=0), "line 2: frame: expected a frame number greater than 0 (line 1)"),
    ("time string", _frame(time="0.1"), 'line 2: time: expected a time in seconds (a finite number), got "0.1"'),
    ("time goes back", _frame(time=-1.0), "line 2: time: expected a time greater than the previous frame's"),
    ("views list", _frame(views=[]), "line 2: views: expected an object"),
    ("hands not list", _frame(views={"cam_0": {"hand": "left"}}), "line 2: views.cam_0: expected a list of hands"),
    ("hand not object", _frame(views={"cam_0": [3]}), "line 2: views.cam_0[0]: expected a hand object"),
    ("not an object", "[1, 2, 3]", "line 2: expected a JSON object, got [1, 2, 3]"),
    ("bad json", '{"frame": 1, "views": {', "line 2: invalid JSON:"),
    ("NaN literal", '{"frame": 1, "time": NaN, "views": {}}', "line 2: invalid JSON: NaN is not allowed"),
    ("duplicate key", '{"frame": 1, "frame": 2, "views": {}}', 'line 2: invalid JSON: duplicate key "frame"'),
]  # fmt: skip


@pytest.mark.parametrize("record, expected", [c[1:] for c in DETECTION_CASES], ids=[c[0] for c in DETECTION_CASES])
def test_detection_errors_name_line_and_field(tmp_path, record, expected):
    path = write_lines(tmp_path / "det.jsonl", [GOOD, record])
    with pytest.raises(FormatError) as info:
        read_detections(path)
    message = str(info.value)
    assert message.startswith(f"{path} line 2: ")
    assert expected in message
    assert "\n" not in message


def test_detection_error_on_later_line_keeps_line_number(tmp_path):
    path = write_lines(tmp_path / "det.jsonl", [GOOD, "", _frame(1), _frame(2, views={"cam_0": [_hand(hand=None)]})])
    with pytest.raises(FormatError, match=r"det\.jsonl line 4: views\.cam_0\[0\]\.hand: "):
        read_detections(path)


@pytest.mark.parametrize("content", ["", "\n  \n\n"])
def test_empty_detections_file(tmp_path, content):
    path = tmp_path / "empty.jsonl"
    path.write_text(content)
    with pytest.raises(FormatError, match="empty file"):
        read_detections(path)


def test_unsupported_detection_extensions(tmp_path):
    det = make_detections()
    with pytest.raises(FormatError, match=r"\.jsonl, \.npz"):
        write_detections(det, tmp_path / "det.json")
    with pytest.raises(FormatError, match=r"\.jsonl, \.npz"):
        read_detections(tmp_path / "det.txt")


def test_npz_errors(tmp_path):
    det = make_detections()
    path = tmp_path / "det.npz"
    write_detections(det, path)
    with np.load(path) as z:
        arrays = dict(z)
    bad = dict(arrays, format=np.array(POSES_FORMAT))
    np.savez(tmp_path / "wrong_format.npz", **bad)
    with pytest.raises(FormatError, match=r"wrong_format\.npz: key 'format': expected 'handgraph\.detections\.v1'"):
        read_detections(tmp_path / "wrong_format.npz")
    bad = dict(arrays, keypoints=arrays["keypoints"][:, :2])
    np.savez(tmp_path / "shape.npz", **bad)
    with pytest.raises(FormatError, match=r"key 'keypoints': expected shape \(5, 3, 3, 21, 2\)"):
        read_detections(tmp_path / "shape.npz")
    bad = {k: v for k, v in arrays.items() if k != "times"}
    np.savez(tmp_path / "notimes.npz", **bad)
    with pytest.raises(FormatError, match=r"key 'times': missing"):
        read_detections(tmp_path / "notimes.npz")
    bad = dict(arrays, frames=arrays["frames"][::-1].copy())
    np.savez(tmp_path / "order.npz", **bad)
    with pytest.raises(FormatError, match=r"key 'frames': expected strictly increasing"):
        read_detections(tmp_path / "order.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(FormatError, match="not a readable NPZ"):
        read_detections(tmp_path / "junk.npz")

@pytest.mark.parametrize("u", [1e12, -1e12, 2e5 + 1, float("inf")])
def test_pixels_far_outside_any_image_are_refused_as_the_service_does(tmp_path, u):
    # The service's bound (FAR_OUTSIDE_IMAGE image sizes from the centre), for the largest image.
    points = kp()
    points[3] = [u, 20.0, 0.9]
    if np.isfinite(u):  # JSON has no infinity
        path = write_lines(tmp_path / "det.jsonl", [_frame(views={"cam_0": [_hand(keypoints=points)]})])
        with pytest.raises(FormatError, match=r"line 1: views\.cam_0\[0\]\.keypoints\[3\]: expected pixel coordinates within 1\.5 image sizes"):
            read_detections(path)
    det = make_detections()
    det.keypoints[2, 1, 0, 3, 0] = u
    write_detections(det, tmp_path / "det.npz")
    with pytest.raises(FormatError, match=r"key 'keypoints': expected NaN \(missing\) or pixel coordinates within 1\.5"):
        read_detections(tmp_path / "det.npz")
    det.keypoints[2, 1, 0, 3, 0] = 2e5 - 1  # just inside: kept
    write_detections(det, tmp_path / "inside.npz")
    assert read_detections(tmp_path / "inside.npz").keypoints[2, 1, 0, 3, 0] == 2e5 - 1



# -- detections without identities and with hints ---------------------------------------------------


def _crew_hand(side, track="absent", **hints):
    entry = {"hand": side, "keypoints": [[10.0, 20.0, 0.9]] * NUM_JOINTS, **hints}
    return entry if track == "absent" else entry | {"track": track}


def test_unassigned_hands_are_per_view_slots_with_their_hints(tmp_path):
    path = write_lines(
        tmp_path / "crew.jsonl",
        [
            {"frame": 0, "time": 0.0, "views": {"cam_0": [_crew_hand("left", None, body=1), _crew_hand("left", None, view_track=7)],
                                                "cam_1": [_crew_hand("right", None)]}},
            {"frame": 1, "time": 0.1, "views": {"cam_0": [_crew_hand("right", None, view_track=7, body=0)]}},
        ],
    )  # fmt: skip
    det = read_detections(path)
    assert not det.assigned and det.hands == (HandSlot("left"), HandSlot("left", 1), HandSlot("right"))
    assert det.body[0, 0].tolist() == [1, -1, -1] and det.view_track[0, 0].tolist() == [-1, 7, -1]
    assert det.view_track[1, 0].tolist() == [-1, -1, 7] and det.body[1, 0].tolist() == [-1, -1, 0]
    for name in ("again.jsonl", "again.npz"):
        write_detections(det, tmp_path / name)
        back = read_detections(tmp_path / name, cameras=det.cameras)
        assert not back.assigned
        assert_detections_close(back, det, pixel_tol=1e-3, conf_tol=1e-4)
        np.testing.assert_array_equal(back.view_track, det.view_track)
        np.testing.assert_array_equal(back.body, det.body)
    assert '"track":null' in (tmp_path / "again.jsonl").read_text()
    sub = det.select_cameras(("cam_1",)).slice(0, 1)
    assert not sub.assigned and sub.body.shape == (1, 1, 3)


def test_todays_files_stay_assigned_and_write_as_before(tmp_path):
    det = make_detections()
    write_detections(det, tmp_path / "a.jsonl")
    write_detections(det, tmp_path / "a.npz")
    assert "view_track" not in (tmp_path / "a.jsonl").read_text()
    assert set(np.load(tmp_path / "a.npz").files) == {
        "format", "keypoints", "confidence", "frames", "times", "cameras", "hand_sides", "hand_tracks",
    }  # fmt: skip
    for name in ("a.jsonl", "a.npz"):
        back = read_detections(tmp_path / name)
        assert back.assigned and back.view_track is None and back.body is None
    # A file in which no hand has a track gives no identities: its sides are the detector's
    # labels, and the association finds the hands (issue 11); its slots read as before.
    path = write_lines(tmp_path / "b.jsonl", [{"frame": 0, "time": 0.0, "views": {"cam_0": [_crew_hand("left"), _crew_hand("right")]}}])
    assert not read_detections(path).assigned and read_detections(path).hands == (HandSlot("left"), HandSlot("right"))
    # So it may list two hands of one side in a view (several people), which a file with track
    # ids may not.
    two_left = [{"frame": 0, "time": 0.0, "views": {"cam_0": [_crew_hand("left"), _crew_hand("left")]}}]
    back = read_detections(write_lines(tmp_path / "c.jsonl", two_left))
    assert not back.assigned and back.hands == (HandSlot("left"), HandSlot("left", 1))
    with_a_track = [{"frame": 0, "time": 0.0, "views": {"cam_0": [_crew_hand("left"), _crew_hand("left"), _crew_hand("right", 0)]}}]
    with pytest.raises(FormatError, match='hand "left" track 0 appears twice'):
        read_detections(write_lines(tmp_path / "d.jsonl", with_a_track))


@pytest.mark.parametrize(
    "hands, expected",
    [
        ([_crew_hand("left", None), _crew_hand("right", 0)], "either the hands of a file have track ids"),
        ([_crew_hand("left", 0), _crew_hand("right")], None),
        ([_crew_hand("left", None, body=-1)], "body: expected a non-negative integer body id"),
        ([_crew_hand("left", None, view_track="a")], "view_track: expected a non-negative integer view_track id"),
    ],
)
def test_unassigned_errors(tmp_path, hands, expected):
    path = write_lines(tmp_path / "x.jsonl", [{"frame": 0, "time": 0.0, "views": {"cam_0": hands}}])
    if expected is None:
        assert read_detections(path).assigned
    else:
        with pytest.raises(FormatError, match=expected):
            read_detections(path)
