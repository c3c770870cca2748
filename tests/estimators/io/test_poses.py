"""Poses files (handgraph.estimators.io.poses): JSON Lines and NPZ round trips, CSV and TRC
output, and the error messages."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
from jsonl_files import write_lines

from handgraph.estimators.io import (
    POSES_CSV_COLUMNS,
    POSES_FORMAT,
    FormatError,
    read_poses,
    trc_marker_names,
    write_poses,
)
from handgraph.estimators.skeleton import JOINT_NAMES, NUM_JOINTS
from handgraph.estimators.types import HandSlot, Poses


def make_poses(T=4, hands=(HandSlot("left"), HandSlot("right"), HandSlot("right", 2)), covariance=True, seed=1):
    rng = np.random.default_rng(seed)
    H = len(hands)
    joints = rng.normal(0, 0.3, size=(T, H, NUM_JOINTS, 3))
    valid = rng.random((T, H, NUM_JOINTS)) > 0.15
    valid[1, 0] = False  # a hand absent from one frame
    valid[2] = False  # a frame with no hands at all
    views = rng.integers(0, 5, size=(T, H, NUM_JOINTS))
    reproj = rng.uniform(0, 20, size=(T, H, NUM_JOINTS))
    reproj[0, 0, 3] = np.nan
    cov = None
    if covariance:
        a = rng.normal(0, 1e-3, size=(T, H, NUM_JOINTS, 3, 3))
        cov = a @ np.swapaxes(a, -1, -2) + 1e-7 * np.eye(3)
    frames = np.array([0, 1, 2, 5, 6, 7][:T])
    return Poses(frames, frames / 25.0 + 0.5, joints, valid, views, reproj, hands, cov)


def assert_poses_close(a: Poses, b: Poses, tol=0.0):
    assert a.hands == b.hands
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_allclose(a.times, b.times, atol=1e-6)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.joints, b.joints, atol=tol, equal_nan=True)
    v = a.valid
    np.testing.assert_array_equal(a.views[v], b.views[v])
    np.testing.assert_allclose(a.reprojection_error[v], b.reprojection_error[v], atol=max(tol, 5e-4), equal_nan=True)
    assert (a.covariance is None) == (b.covariance is None)
    if a.covariance is not None:
        np.testing.assert_allclose(a.covariance[v], b.covariance[v], rtol=1e-7, atol=1e-15)


@pytest.mark.parametrize("covariance", [True, False], ids=["covariance", "no-covariance"])
def test_poses_jsonl_round_trip(tmp_path, covariance):
    poses = make_poses(covariance=covariance)
    path = tmp_path / "poses.jsonl"
    write_poses(poses, path)
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["frame"] for r in lines] == poses.frames.tolist()
    assert lines[2]["hands"] == []  # the frame with no hands is still there
    assert [(h["hand"], h["track"]) for h in lines[1]["hands"]] == [("right", 0), ("right", 2)]
    hand = lines[0]["hands"][0]
    assert set(hand) == {"hand", "track", "joints", "views", "reprojection_error_px"} | (
        {"covariance"} if covariance else set()
    )
    assert hand["reprojection_error_px"][3] is None
    back = read_poses(path)
    assert_poses_close(poses, back, tol=5e-7 + 1e-12)


@pytest.mark.parametrize("covariance", [True, False], ids=["covariance", "no-covariance"])
def test_poses_npz_round_trip(tmp_path, covariance):
    poses = make_poses(covariance=covariance)
    path = tmp_path / "poses.npz"
    write_poses(poses, path)
    with np.load(path, allow_pickle=False) as z:
        keys = {"format", "frames", "times", "joints", "valid", "views", "reprojection_error", "hand_sides", "hand_tracks"}
        assert set(z.files) == keys | ({"covariance"} if covariance else set())
        assert str(z["format"]) == POSES_FORMAT and z["valid"].dtype == bool
    assert_poses_close(poses, read_poses(path))


def test_poses_jsonl_minimal_ground_truth(tmp_path):
    joints = [[0.1, 0.2, 0.3]] + [None] * 20
    records = [
        {"frame": 0, "time": 0.0, "hands": [{"hand": "right", "joints": joints}]},
        {"frame": 1, "time": 0.04, "hands": []},
    ]
    poses = read_poses(write_lines(tmp_path / "gt.jsonl", records))
    assert poses.hands == (HandSlot("right"),) and poses.covariance is None
    assert poses.valid[0, 0].sum() == 1 and not poses.valid[1].any()
    assert poses.views[0, 0, 0] == 0 and np.isnan(poses.reprojection_error[0, 0, 0])
    np.testing.assert_allclose(poses.joints[0, 0, 0], [0.1, 0.2, 0.3])


def _pose_frame(**hand_overrides):
    hand = {"hand": "left", "track": 0, "joints": [[0.0, 0.0, 0.5]] * 21, "views": [2] * 21,
            "reprojection_error_px": [1.0] * 21}  # fmt: skip
    hand.update(hand_overrides)
    return {"frame": 1, "time": 0.1, "hands": [hand]}


POSE_CASES = [
    ("joint 2 numbers", _pose_frame(joints=[[0.0, 0.0, 0.5]] * 5 + [[1, 2]] + [None] * 15), "line 2: hands[0].joints[5]: expected [x, y, z]"),
    ("joints short", _pose_frame(joints=[None] * 3), "line 2: hands[0].joints: expected a list of 21 joints"),
    ("views float", _pose_frame(views=[2] * 20 + [2.5]), "line 2: hands[0].views[20]: expected a non-negative integer"),
    ("reprojection string", _pose_frame(reprojection_error_px=["x"] + [None] * 20), "line 2: hands[0].reprojection_error_px[0]: expected a non-negative number"),
    ("covariance 2x2", _pose_frame(covariance=[None] * 9 + [[[1, 0], [0, 1]]] + [None] * 11), "line 2: hands[0].covariance[9]: expected a 3x3 nested list"),
    ("lag covariance 2x2", _pose_frame(lag_covariance=[None] * 9 + [[None, [[1, 0], [0, 1]]]] + [None] * 11), "line 2: hands[0].lag_covariance[9][1]: expected a 3x3 nested list"),
    ("lag covariance one lag", _pose_frame(lag_covariance=[None] * 9 + [[[[1, 0, 0]] * 3]] + [None] * 11), "line 2: hands[0].lag_covariance[9]: expected a list of 2 3x3 matrices"),
    ("lag covariance short", _pose_frame(lag_covariance=[None] * 20), "line 2: hands[0].lag_covariance: expected a list of 21 lists of 2 3x3 matrices"),
    ("bad side", _pose_frame(hand="up"), 'line 2: hands[0].hand: expected "left" or "right", got "up"'),
    ("time missing", {"frame": 1, "hands": []}, "line 2: time: expected a time in seconds"),
    ("hands missing", {"frame": 1, "time": 0.1}, "line 2: hands: expected a list of hand objects"),
]  # fmt: skip


@pytest.mark.parametrize("record, expected", [c[1:] for c in POSE_CASES], ids=[c[0] for c in POSE_CASES])
def test_pose_errors_name_line_and_field(tmp_path, record, expected):
    _assert_refused_on_line_2(tmp_path, record, expected)


def _assert_refused_on_line_2(tmp_path, record, expected):
    """A poses file whose second line is ``record`` is refused with a one-line message that
    names line 2 and says ``expected``."""
    good = {"frame": 0, "time": 0.0, "hands": []}
    path = write_lines(tmp_path / "poses.jsonl", [good, record])
    with pytest.raises(FormatError) as info:
        read_poses(path)
    message = str(info.value)
    assert message.startswith(f"{path} line 2: ") and expected in message and "\n" not in message


def test_poses_duplicate_hand_error(tmp_path):
    record = _pose_frame()
    record["hands"] = record["hands"] * 2
    path = write_lines(tmp_path / "poses.jsonl", [record])
    with pytest.raises(FormatError, match=r'line 1: hands\[1\]: hand "left" track 0 appears twice.*distinct "track"'):
        read_poses(path)


def test_poses_csv(tmp_path):
    poses = make_poses()
    path = tmp_path / "poses.csv"
    write_poses(poses, path)
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == POSES_CSV_COLUMNS
        assert ",".join(reader.fieldnames) == "frame,time,hand,track,joint,joint_name,x,y,z,views,reprojection_error_px"
        rows = list(reader)
    assert len(rows) == int(poses.valid.sum())
    slot_index = {(s.side, s.track): i for i, s in enumerate(poses.hands)}
    frame_index = {int(f): i for i, f in enumerate(poses.frames)}
    for row in rows[:: max(1, len(rows) // 25)]:
        t, h, j = frame_index[int(row["frame"])], slot_index[(row["hand"], int(row["track"]))], int(row["joint"])
        assert poses.valid[t, h, j] and row["joint_name"] == JOINT_NAMES[j]
        assert float(row["time"]) == pytest.approx(poses.times[t], abs=1e-6)
        np.testing.assert_allclose([float(row[k]) for k in "xyz"], poses.joints[t, h, j], atol=5e-7 + 1e-12)
        assert len(row["x"].split(".")[1]) == 6
        assert int(row["views"]) == poses.views[t, h, j]
    (missing,) = [r for r in rows if (r["frame"], r["hand"], r["track"], r["joint"]) == ("0", "left", "0", "3")]
    assert missing["reprojection_error_px"] == ""


def test_poses_trc(tmp_path):
    poses = make_poses()
    path = tmp_path / "poses.trc"
    write_poses(poses, path)
    lines = path.read_text().split("\n")
    assert lines[-1] == ""
    lines = lines[:-1]
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tposes.trc"
    assert lines[1].split("\t") == [
        "DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames",
    ]  # fmt: skip
    values = lines[2].split("\t")
    H = len(poses.hands)
    assert float(values[0]) == pytest.approx(25.0)  # median interval per frame number = 0.04 s
    assert values[2:5] == [str(len(poses)), str(H * NUM_JOINTS), "m"]
    markers = [m for m in lines[3].split("\t")[2:] if m]
    assert markers == trc_marker_names(poses.hands)
    assert markers[0] == "left_wrist" and markers[21 + 8] == "right_index_tip" and markers[42] == "right_track2_wrist"
    assert lines[3].split("\t")[2:5] == ["left_wrist", "", ""]  # each marker name spans three columns
    assert lines[4].split("\t")[:5] == ["", "", "X1", "Y1", "Z1"] and lines[4].split("\t")[-1] == f"Z{H * NUM_JOINTS}"
    data = [line.split("\t") for line in lines[5:]]
    assert len(data) == len(poses)
    for t, cells in enumerate(data):
        assert len(cells) == 2 + 3 * H * NUM_JOINTS
        assert int(cells[0]) == poses.frames[t] and float(cells[1]) == pytest.approx(poses.times[t])
        for h in range(H):
            for j in (0, 3, 20):
                xyz = cells[2 + 3 * (h * NUM_JOINTS + j) : 5 + 3 * (h * NUM_JOINTS + j)]
                if poses.valid[t, h, j]:
                    np.testing.assert_allclose([float(c) for c in xyz], poses.joints[t, h, j], atol=5e-7 + 1e-12)
                else:
                    assert xyz == ["", "", ""]


def test_trc_rate_ignores_frame_gaps(tmp_path):
    poses = make_poses(T=6)  # frames 0, 1, 2, 5, 6, 7 at 25 fps
    write_poses(poses, tmp_path / "gaps.trc")
    rate = (tmp_path / "gaps.trc").read_text().split("\n")[2].split("\t")[0]
    assert float(rate) == pytest.approx(25.0)


def test_unsupported_pose_extensions(tmp_path):
    with pytest.raises(FormatError, match=r"\.jsonl, \.npz, \.csv, \.trc"):
        write_poses(make_poses(), tmp_path / "poses.bvh")
    with pytest.raises(FormatError, match=r"\.jsonl, \.npz"):
        read_poses(tmp_path / "poses.csv")


def test_poses_with_persons_round_trip(tmp_path):
    slots = (HandSlot("left", 0, person=0), HandSlot("left", 1, person=1), HandSlot("right", 0, person=0))
    poses = make_poses(hands=slots, covariance=False)
    for name in ("p.jsonl", "p.npz"):
        write_poses(poses, tmp_path / name)
        back = read_poses(tmp_path / name)
        assert back.hands == tuple(sorted(slots))
    assert '"person":1' in (tmp_path / "p.jsonl").read_text()
    write_poses(make_poses(covariance=False), tmp_path / "today.jsonl")
    write_poses(make_poses(covariance=False), tmp_path / "today.npz")
    assert "person" not in (tmp_path / "today.jsonl").read_text()
    assert "hand_persons" not in np.load(tmp_path / "today.npz").files


def test_a_hand_keeps_its_person(tmp_path):
    frame = lambda t, person: {"frame": t, "time": t / 30, "hands": [{"hand": "left", "person": person, "joints": [[0.0, 0.0, 1.0]] * NUM_JOINTS}]}  # noqa: E731
    with pytest.raises(FormatError, match="line 2: hands\\[0\\].person: .*belongs to person 0 at line 1, got 1"):
        read_poses(write_lines(tmp_path / "p.jsonl", [frame(0, 0), frame(1, 1)]))
    with pytest.raises(FormatError, match="person: expected a non-negative integer person id"):
        read_poses(write_lines(tmp_path / "q.jsonl", [frame(0, -2)]))


def _with_lag_covariance(poses: Poses, seed=2, count=2) -> Poses:
    """The poses with random lag covariances of lags 1 to ``count``, NaN where their earlier row
    is before the first or lacks the hand (as batch writes them)."""
    rng = np.random.default_rng(seed)
    T, H = poses.valid.shape[:2]
    lags = rng.normal(0, 1e-6, size=(T, H, NUM_JOINTS, count, 3, 3))
    present = poses.valid.any(axis=-1)
    for index, lag in enumerate(range(1, count + 1)):
        lags[:lag, :, :, index] = np.nan
        lags[lag:, :, :, index][~present[:-lag]] = np.nan
    poses.lag_covariance = lags
    return poses


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_poses_lag_covariance_round_trip(tmp_path, suffix):
    """Lag covariances come back from both files: exactly from NPZ, to 8 significant digits from
    JSON Lines (on valid joints, the only ones it writes), NaN where there is none."""
    poses = _with_lag_covariance(make_poses())
    assert np.isnan(poses.lag_covariance).any() and np.isfinite(poses.lag_covariance).any()
    path = tmp_path / f"poses{suffix}"
    write_poses(poses, path)
    back = read_poses(path)
    assert_poses_close(poses, back, tol=5e-7 + 1e-12)
    v = poses.valid
    if suffix == ".npz":
        np.testing.assert_array_equal(back.lag_covariance, poses.lag_covariance)
    else:
        np.testing.assert_allclose(back.lag_covariance[v], poses.lag_covariance[v], rtol=1e-7, atol=1e-15, equal_nan=True)
        assert np.isnan(back.lag_covariance[~v]).all()
        hand = json.loads(path.read_text().splitlines()[0])["hands"][0]
        j = int(np.flatnonzero(v[0, 0])[0])
        assert hand["lag_covariance"][j] is None  # the first frame has no earlier one
    write_poses(make_poses(), path)
    assert read_poses(path).lag_covariance is None  # absent: None, as before


def test_poses_npz_lag_covariance_of_a_wrong_shape_is_refused(tmp_path):
    poses = make_poses()
    path = tmp_path / "poses.npz"
    write_poses(poses, path)
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    arrays["lag_covariance"] = np.zeros(poses.joints.shape[:3] + (3, 3))  # one lag's shape, not two
    np.savez(path, **arrays)
    with pytest.raises(FormatError, match=r"'lag_covariance'.*expected shape \(4, 3, 21, 2, 3, 3\), got \(4, 3, 21, 3, 3\)"):
        read_poses(path)


def test_poses_refuse_lag_covariance_of_a_wrong_shape():
    poses = make_poses()
    with pytest.raises(ValueError, match=r"lag_covariance must have shape \[T, H, 21, 2, 3, 3\] = \(4, 3, 21, 2, 3, 3\)"):
        Poses(poses.frames, poses.times, poses.joints, poses.valid, poses.views, poses.reprojection_error, poses.hands,
              lag_covariance=np.zeros((4, 3, 21, 3, 3)))  # fmt: skip


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_poses_of_four_lags_round_trip(tmp_path, suffix):
    """A lag covariance of 4 lags (batch's debiased kind) comes back with its 4 lags from both
    files, NaN where it was NaN (lag 4 of the first 4 rows, and wherever the earlier row lacks the
    hand), and a file of one frame (every lag NaN) still reads as 4 lags."""
    poses = _with_lag_covariance(make_poses(T=6), count=4)
    lags = poses.lag_covariance
    assert np.isfinite(lags[:, :, :, 3]).any() and np.isnan(lags[:, :, :, 3]).any()
    path = tmp_path / f"poses{suffix}"
    write_poses(poses, path)
    back = read_poses(path)
    assert back.lag_covariance.shape == (6, 3, NUM_JOINTS, 4, 3, 3)
    v = poses.valid
    if suffix == ".npz":
        np.testing.assert_array_equal(back.lag_covariance, lags)
    else:
        np.testing.assert_allclose(back.lag_covariance[v], lags[v], rtol=1e-7, atol=1e-15, equal_nan=True)
        assert np.array_equal(np.isnan(back.lag_covariance[v]), np.isnan(lags[v]))
        assert np.isnan(back.lag_covariance[~v]).all()
        hands = [json.loads(line)["hands"] for line in path.read_text().splitlines()]
        j = int(np.flatnonzero(v[0, 0])[0])
        assert hands[0][0]["lag_covariance"][j] == [None] * 4  # no earlier row: 4 nulls, so that L reads back
    first = Poses.from_frames([poses.frame(0)])
    write_poses(first, path)
    assert np.isnan(read_poses(path).lag_covariance).all() and read_poses(path).lag_covariance.shape[3] == 4


def test_poses_lag_covariance_of_mixed_lags_is_refused(tmp_path):
    """A file's lines give one number of lags: a later line with 4 where the first had 2 is
    refused, the message naming the line, the joint and the lags expected."""
    two, four = ([[[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, 1e-6]]] * n for n in (2, 4))
    first = _pose_frame(lag_covariance=[None] * 3 + [two] + [None] * 17)
    first["frame"], first["time"] = 0, 0.0
    path = write_lines(tmp_path / "poses.jsonl", [first, _pose_frame(lag_covariance=[None] * 5 + [four] + [None] * 15)])
    with pytest.raises(FormatError) as info:
        read_poses(path)
    message = str(info.value)
    assert message.startswith(f"{path} line 2: hands[0].lag_covariance[5]: expected a list of 2 3x3 matrices or nulls")
    assert "as at line 1" in message and message.endswith("got 4") and "\n" not in message
    # Within a line too, and the other way round.
    path = write_lines(tmp_path / "poses.jsonl", [{"frame": 0, "time": 0.0, "hands": []}, _pose_frame(lag_covariance=[four] + [two] + [None] * 19)])
    with pytest.raises(FormatError, match=r"line 2: hands\[0\]\.lag_covariance\[1\]: expected a list of 4 3x3 matrices .*as at line 2.*got 2$"):
        read_poses(path)
    path = write_lines(tmp_path / "poses.jsonl", [first, _pose_frame(lag_covariance=[None] * 5 + [two] + [None] * 15)])
    assert read_poses(path).lag_covariance.shape[3] == 2  # the same lags: read


@pytest.mark.parametrize("count", [1, 9])
def test_lag_counts_outside_2_to_8_are_refused(tmp_path, count):
    """Poses, FramePoses' stacking and both readers take 2 to 8 lags, no fewer, no more."""
    poses = make_poses()
    with pytest.raises(ValueError, match=rf"lag_covariance must have 2 to 8 lags: shape \[T, H, 21, L, 3, 3\] with 2 <= L <= 8, got \(4, 3, 21, {count}, 3, 3\)"):
        dataclasses.replace(poses, lag_covariance=np.zeros((4, 3, 21, count, 3, 3)))
    matrix = [[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, 1e-6]]
    record = _pose_frame(lag_covariance=[None] * 2 + [[matrix] * count] + [None] * 18)
    _assert_refused_on_line_2(tmp_path, record, "hands[0].lag_covariance[2]: expected a list of 2 3x3 matrices or nulls")
    path = tmp_path / "poses.npz"
    write_poses(poses, path)
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    arrays["lag_covariance"] = np.zeros((4, 3, 21, count, 3, 3))
    np.savez(path, **arrays)
    with pytest.raises(FormatError, match=rf"'lag_covariance': expected shape \(4, 3, 21, 2, 3, 3\), got \(4, 3, 21, {count}, 3, 3\) \(\[T, H, 21, L, 3, 3\]: L lags, 2 <= L <= 8\)"):
        read_poses(path)


def test_frames_of_different_lags_do_not_stack():
    """Poses.frame gives each frame its L lags and from_frames stacks them back; frames of
    different L (rows of different sequences) are refused, naming the counts."""
    poses = _with_lag_covariance(make_poses(), count=4)
    poses = dataclasses.replace(poses)  # checked: 4 lags are a Poses' own
    frames = list(poses)
    assert frames[1].lag_covariance.shape == (3, NUM_JOINTS, 4, 3, 3)
    np.testing.assert_array_equal(Poses.from_frames(frames).lag_covariance, poses.lag_covariance)
    frames[2] = dataclasses.replace(frames[2], lag_covariance=frames[2].lag_covariance[:, :, :2])
    with pytest.raises(ValueError, match=r"lag_covariance have different numbers of lags L: \[2, 4\]"):
        Poses.from_frames(frames)


def _with_smoothing_bias(poses: Poses, seed=3) -> Poses:
    """The poses with a random smoothing bias of a few millimetres on their valid joints."""
    bias = np.random.default_rng(seed).normal(0, 3e-3, size=poses.joints.shape)
    return dataclasses.replace(poses, smoothing_bias=bias)  # __post_init__ writes NaN where not valid


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_poses_smoothing_bias_round_trip(tmp_path, suffix):
    """The smoothing bias comes back from both files: exactly from NPZ, to the joints' micrometres
    from JSON Lines (per joint as joints are, null where the joint is); a file without it reads
    as None."""
    poses = _with_smoothing_bias(make_poses())
    assert np.isnan(poses.smoothing_bias[~poses.valid]).all() and np.isfinite(poses.smoothing_bias[poses.valid]).all()
    path = tmp_path / f"poses{suffix}"
    write_poses(poses, path)
    back = read_poses(path)
    assert_poses_close(poses, back, tol=5e-7 + 1e-12)
    if suffix == ".npz":
        np.testing.assert_array_equal(back.smoothing_bias, poses.smoothing_bias)
    else:
        np.testing.assert_allclose(back.smoothing_bias, poses.smoothing_bias, atol=5e-7 + 1e-12, equal_nan=True)
        hand = json.loads(path.read_text().splitlines()[0])["hands"][0]
        assert [b is None for b in hand["smoothing_bias"]] == [p is None for p in hand["joints"]]
        assert any(p is None for p in hand["joints"])
    write_poses(make_poses(), path)
    assert read_poses(path).smoothing_bias is None


_BIAS = [[0.001, -0.002, 0.0005]] * NUM_JOINTS
SMOOTHING_BIAS_CASES = [
    ("short", _pose_frame(smoothing_bias=_BIAS[:20]), "line 2: hands[0].smoothing_bias: expected a list of 21 biases"),
    ("a string", _pose_frame(smoothing_bias="0.001"), 'line 2: hands[0].smoothing_bias: expected a list of 21 biases ([x, y, z] where the joint is given, else null), got "0.001"'),
    ("2 numbers", _pose_frame(smoothing_bias=_BIAS[:4] + [[0.001, 0.0]] + _BIAS[5:]), "line 2: hands[0].smoothing_bias[4]: expected [x, y, z] (finite numbers, metres; the joint is given), got [0.001, 0.0]"),
    ("a string component", _pose_frame(smoothing_bias=_BIAS[:4] + [[0.001, "x", 0.0]] + _BIAS[5:]), "line 2: hands[0].smoothing_bias[4]: expected [x, y, z]"),
    ("null for a given joint", _pose_frame(smoothing_bias=_BIAS[:7] + [None] + _BIAS[8:]), "line 2: hands[0].smoothing_bias[7]: expected [x, y, z] (finite numbers, metres; the joint is given), got null"),
    ("a bias for a null joint", _pose_frame(joints=[[0.0, 0.0, 0.5]] * 20 + [None], smoothing_bias=_BIAS), "line 2: hands[0].smoothing_bias[20]: expected null (the joint is null)"),
]  # fmt: skip


@pytest.mark.parametrize("record, expected", [c[1:] for c in SMOOTHING_BIAS_CASES], ids=[c[0] for c in SMOOTHING_BIAS_CASES])
def test_poses_jsonl_smoothing_bias_errors(tmp_path, record, expected):
    _assert_refused_on_line_2(tmp_path, record, expected)


def test_poses_jsonl_smoothing_bias_on_some_hands_only_is_refused(tmp_path):
    """A bias on some hands only would leave valid joints without a debiased estimate."""
    with_bias, without = _pose_frame(smoothing_bias=_BIAS), _pose_frame()
    without["frame"], without["time"] = 2, 0.2
    path = write_lines(tmp_path / "poses.jsonl", [with_bias, without])
    with pytest.raises(FormatError, match=r"line 2: hands\[0\].smoothing_bias: missing here but present at line 1: a file gives every hand one or none"):
        read_poses(path)
    path = write_lines(tmp_path / "poses.jsonl", [without, {**with_bias, "frame": 3, "time": 0.3}])
    with pytest.raises(FormatError, match=r"line 2: hands\[0\].smoothing_bias: present here but missing at line 1"):
        read_poses(path)


@pytest.mark.parametrize(
    "bad, expected",
    [
        (lambda bias: bias[..., :2], r"'smoothing_bias'.*expected shape \(4, 3, 21, 3\), got \(4, 3, 21, 2\)"),
        (lambda bias: np.where(np.isnan(bias), 0.0, np.inf), r"'smoothing_bias': expected finite biases \(m\) wherever 'valid' is true"),
        (lambda bias: np.full(bias.shape, "x"), r"'smoothing_bias': expected a numeric array, got dtype <U1"),
    ],
    ids=["wrong shape", "not finite where valid", "strings"],
)
def test_poses_npz_bad_smoothing_bias_is_refused(tmp_path, bad, expected):
    poses = _with_smoothing_bias(make_poses())
    path = tmp_path / "poses.npz"
    write_poses(poses, path)
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    arrays["smoothing_bias"] = bad(arrays["smoothing_bias"])
    np.savez(path, **arrays)
    with pytest.raises(FormatError, match=expected):
        read_poses(path)
