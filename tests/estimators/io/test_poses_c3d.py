"""C3D poses files (handgraph.estimators.io.poses, through ezc3d): what a C3D reader finds in
them (markers, POINT:UNITS and RATE, invalid points, the HANDGRAPH group), read back with ezc3d
itself and with read_poses_c3d, and the error messages."""

from __future__ import annotations

import sys

import ezc3d
import numpy as np
import pytest
from test_poses import make_poses

from handgraph.estimators.io import FormatError, read_poses_c3d, require_ezc3d, trc_marker_names, write_poses
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import HandSlot, Poses

FLOAT32 = dict(rtol=2e-7, atol=1e-9)  # metres: C3D stores float32 millimetres


def poses_without_hands(frames=(3, 4)) -> Poses:
    T = len(frames)
    return Poses(
        frames=frames, times=np.asarray(frames) / 30.0, joints=np.zeros((T, 0, NUM_JOINTS, 3)),
        valid=np.zeros((T, 0, NUM_JOINTS), bool), views=np.zeros((T, 0, NUM_JOINTS)),
        reprojection_error=np.zeros((T, 0, NUM_JOINTS)), hands=(),
    )  # fmt: skip


def test_c3d_as_ezc3d_reads_it(tmp_path):
    poses = make_poses(T=6)  # frames 0, 1, 2, 5, 6, 7 at 25 fps: 3 and 4 are a gap
    path = tmp_path / "poses.c3d"
    write_poses(poses, path)
    c3d = ezc3d.c3d(str(path))
    point = c3d["parameters"]["POINT"]
    markers = trc_marker_names(poses.hands)
    assert point["LABELS"]["value"] == markers and point["UNITS"]["value"] == ["mm"]
    assert point["RATE"]["value"][0] == pytest.approx(25.0)
    assert c3d["header"]["points"]["first_frame"] == 0 and c3d["header"]["points"]["last_frame"] == 7
    points = c3d["data"]["points"]  # [4, M, 8]: every frame number from the first to the last
    residuals = c3d["data"]["meta_points"]["residuals"][0]  # [M, 8]
    assert points.shape == (4, len(markers), 8)
    rows = poses.frames - poses.frames[0]
    valid = poses.valid.reshape(len(poses), -1).T  # [M, T]
    np.testing.assert_array_equal(residuals[:, rows] < 0, ~valid)
    assert np.all(residuals[:, [3, 4]] == -1)  # the gap's frames: every point invalid
    assert np.all(residuals[residuals >= 0] == 0)
    xyz = points[:3][:, :, rows].transpose(2, 1, 0).reshape(poses.joints.shape)  # millimetres
    np.testing.assert_allclose(xyz[poses.valid], poses.joints[poses.valid] * 1000, rtol=2e-7, atol=1e-6)
    assert np.all(np.isnan(xyz[~poses.valid]))  # ezc3d gives an invalid point as NaN
    group = c3d["parameters"]["HANDGRAPH"]
    assert group["FORMAT"]["value"] == ["handgraph.poses.c3d.v1"]
    assert group["SIDES"]["value"] == ["left", "right", "right"]
    assert group["TRACKS"]["value"].tolist() == [0, 0, 2] and group["PERSONS"]["value"].tolist() == [-1, -1, -1]
    assert group["FIRST_FRAME"]["value"].tolist() == [0]


def test_c3d_round_trip(tmp_path):
    poses = make_poses(T=6)
    write_poses(poses, tmp_path / "poses.c3d")
    back = read_poses_c3d(tmp_path / "poses.c3d")
    assert back.hands == poses.hands and back.frames.tolist() == list(range(8))
    rows = poses.frames - poses.frames[0]
    np.testing.assert_array_equal(back.valid[rows], poses.valid)
    assert not back.valid[[3, 4]].any()
    np.testing.assert_allclose(back.joints[rows][poses.valid], poses.joints[poses.valid], **FLOAT32)
    np.testing.assert_allclose(back.times, back.frames / 25.0)  # C3D has no times: frame / POINT:RATE
    assert back.covariance is None and not back.views.any() and np.isnan(back.reprojection_error).all()


def test_c3d_carries_persons_and_tracks(tmp_path):
    slots = (HandSlot("left", 0, person=1), HandSlot("right", 3, person=1), HandSlot("left", 2))
    poses = make_poses(T=3, hands=slots, covariance=False)
    write_poses(poses, tmp_path / "people.c3d")
    labels = ezc3d.c3d(str(tmp_path / "people.c3d"))["parameters"]["POINT"]["LABELS"]["value"]
    assert labels[0] == "p1_left_wrist" and labels[21] == "p1_right_track3_wrist" and labels[42] == "left_track2_wrist"
    back = read_poses_c3d(tmp_path / "people.c3d")
    assert back.hands == slots
    np.testing.assert_allclose(back.joints[poses.valid], poses.joints[poses.valid], **FLOAT32)


def test_c3d_with_more_than_255_markers(tmp_path):
    slots = tuple(HandSlot(side, track) for side in ("left", "right") for track in range(7))  # 294 markers
    poses = make_poses(T=3, hands=slots, covariance=False)
    write_poses(poses, tmp_path / "many.c3d")
    back = read_poses_c3d(tmp_path / "many.c3d")  # C3D lists the labels past 255 in POINT:LABELS2
    assert back.hands == slots
    np.testing.assert_array_equal(back.valid, poses.valid)
    np.testing.assert_allclose(back.joints[poses.valid], poses.joints[poses.valid], **FLOAT32)


def test_c3d_edge_cases(tmp_path):
    back = read_poses_c3d(write_and_path(poses_without_hands(), tmp_path / "empty.c3d"))
    assert back.hands == () and back.frames.tolist() == [3, 4]
    late = make_poses(T=3, covariance=False)
    late.frames = late.frames + 70_000  # past the header's 16-bit frame numbers
    path = write_and_path(late, tmp_path / "late.C3D")  # the extension in any case
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.c3d", "late.C3D"]  # no temporary left
    back = read_poses_c3d(path)
    assert back.frames.tolist() == [70_000, 70_001, 70_002]
    np.testing.assert_allclose(back.joints[late.valid], late.joints[late.valid], **FLOAT32)


def write_and_path(poses, path):
    write_poses(poses, path)
    return path


def test_reads_a_c3d_of_another_tool_by_its_marker_names(tmp_path):
    """A file without the HANDGRAPH group, in metres: its hands from the marker names."""
    slots = (HandSlot("right", 1, person=0),)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [50.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = trc_marker_names(slots)
    c3d.add_parameter("POINT", "UNITS", ["m"])
    points = np.ones((4, NUM_JOINTS, 2))
    points[:3] = np.arange(3 * NUM_JOINTS * 2).reshape(3, NUM_JOINTS, 2) / 100
    c3d["data"]["points"] = points
    residuals = np.zeros((1, NUM_JOINTS, 2))
    residuals[0, 4, 1] = -1
    c3d["data"]["meta_points"]["residuals"] = residuals
    c3d["header"]["points"]["first_frame"] = 10
    c3d.write(str(tmp_path / "other.c3d"))
    back = read_poses_c3d(tmp_path / "other.c3d")
    assert back.hands == slots and back.frames.tolist() == [10, 11]
    np.testing.assert_allclose(back.times, [0.2, 0.22])
    assert back.valid.sum() == 2 * NUM_JOINTS - 1 and not back.valid[1, 0, 4]
    np.testing.assert_allclose(back.joints[0, 0, 5], points[:3, 5, 0], **FLOAT32)


def test_c3d_errors(tmp_path):
    with pytest.raises(FormatError, match=r"empty\.c3d: a C3D file needs at least one frame; these poses have none"):
        write_poses(poses_without_hands(frames=()), tmp_path / "empty.c3d")
    (tmp_path / "bad.c3d").write_bytes(b"not a c3d file" * 20)
    with pytest.raises(FormatError, match=r"bad\.c3d: not a readable C3D file"):
        read_poses_c3d(tmp_path / "bad.c3d")
    with pytest.raises(FileNotFoundError, match=r"missing\.c3d: no such file"):
        read_poses_c3d(tmp_path / "missing.c3d")
    with pytest.raises(FormatError, match=r"\.trc, \.c3d"):
        write_poses(make_poses(), tmp_path / "poses.bvh")


def test_other_marker_names_are_refused(tmp_path):
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [30.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ["LASI", "RASI"]
    c3d.add_parameter("POINT", "UNITS", ["mm"])
    c3d["data"]["points"] = np.ones((4, 2, 3))
    c3d.write(str(tmp_path / "gait.c3d"))
    with pytest.raises(FormatError, match=r"gait\.c3d: TRC markers: expected 21 per hand, got 2 markers"):
        read_poses_c3d(tmp_path / "gait.c3d")


def test_without_ezc3d_the_message_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # import ezc3d now raises ImportError
    message = r"C3D files need ezc3d, the optional extra 'c3d': pip install 'handgraph\[c3d\]'"
    with pytest.raises(ImportError, match=message):
        require_ezc3d()
    with pytest.raises(ImportError, match=message):
        write_poses(make_poses(), tmp_path / "poses.c3d")
    assert not list(tmp_path.iterdir())


def test_a_handgraph_group_that_does_not_fit_is_refused(tmp_path):
    path = write_and_path(make_poses(T=3, covariance=False), tmp_path / "poses.c3d")
    cases = [
        ("FORMAT", ["handgraph.poses.c3d.v9"], r"HANDGRAPH:FORMAT: expected 'handgraph.poses.c3d.v1', got \['handgraph.poses.c3d.v9'\]"),
        ("SIDES", ["left", "up", "right"], r"HANDGRAPH: expected SIDES \('left' or 'right'\), TRACKS and PERSONS"),
        ("TRACKS", [0, 0], r"HANDGRAPH: expected SIDES"),
        ("TRACKS", [0, 1, 2], r"POINT:LABELS: expected the markers of the HANDGRAPH hand slots, 3 x 21"),
    ]
    for name, value, message in cases:
        c3d = ezc3d.c3d(str(path))
        c3d.add_parameter("HANDGRAPH", name, value)
        c3d.write(str(tmp_path / "changed.c3d"))
        with pytest.raises(FormatError, match=r"changed\.c3d: " + message):
            read_poses_c3d(tmp_path / "changed.c3d")
