"""The caliscope Holistic import (handgraph.estimators.io.caliscope): a small file and the real
recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handgraph.estimators.io import FormatError, read_caliscope_holistic
from handgraph.estimators.types import HandSlot

CALISCOPE = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "caliscope-4cam"


def test_caliscope_small_file(tmp_path):
    header = "sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y,obj_loc_x,obj_loc_y\n"
    rows = [
        "5,0,10,100.000,0,1,1,,",  # body point only: the frame exists, no hand
        "5,1,11,100.002,0,1,1,,",
        "6,1,12,100.035,100,300,400,,",  # left wrist in cam_1
        "6,1,12,100.035,220,310,410,,",  # right pinky tip in cam_1
        "6,0,11,100.033,500,1,1,,",  # face point ignored
        "7,0,13,100.066,105,50,60,,",
    ]
    path = tmp_path / "detections_holistic.csv"
    path.write_text(header + "\n".join(rows) + "\n")
    det = read_caliscope_holistic(path, ["cam_1", "cam_0"])
    assert det.cameras == ("cam_1", "cam_0") and det.hands == (HandSlot("left"), HandSlot("right"))
    np.testing.assert_array_equal(det.frames, [5, 6, 7])
    np.testing.assert_allclose(det.times, [0.0, 0.033, 0.065], atol=1e-9)
    assert np.all(np.isnan(det.keypoints[0]))
    assert det.keypoints[1, 0, 0, 0].tolist() == [300, 400] and det.confidence[1, 0, 0, 0] == 1.0
    assert det.keypoints[1, 0, 1, 20].tolist() == [310, 410]
    assert det.keypoints[2, 1, 0, 5].tolist() == [50, 60]
    assert int(np.isfinite(det.keypoints[..., 0]).sum()) == 3 and det.confidence.sum() == 3.0

    path.write_text(header + "\n".join(rows) + "\n8,7,1,100.1,100,1,1,,\n")
    with pytest.raises(FormatError, match=r"line 8: port: port 7 is camera 'cam_7', which is not in the rig"):
        read_caliscope_holistic(path, ["cam_0", "cam_1"])
    path.write_text(header + "5,0,10,abc,0,1,1,,\n")
    with pytest.raises(FormatError, match=r"line 2: frame_time: expected a finite number, got \"abc\""):
        read_caliscope_holistic(path, ["cam_0"])
    path.write_text("sync_index,port,point_id\n")
    with pytest.raises(FormatError, match=r"line 1: header: .*missing frame_time, img_loc_x, img_loc_y"):
        read_caliscope_holistic(path, ["cam_0"])


def test_caliscope_recording():
    csv_path = CALISCOPE / "detections_holistic.csv"
    if not csv_path.exists():
        pytest.skip(f"caliscope recording not found at {CALISCOPE} (shared data absent)")
    cameras = tuple(f"cam_{p}" for p in range(4))
    det = read_caliscope_holistic(csv_path, cameras)
    assert len(det) == 267 and det.cameras == cameras
    assert det.hands == (HandSlot("left"), HandSlot("right"))
    np.testing.assert_array_equal(det.frames, np.arange(267))
    assert det.times[0] == 0.0 and np.all(np.diff(det.times) > 0)
    step = float(np.median(np.diff(det.times)))
    assert 1 / 30 - 0.003 <= step <= 1 / 24 + 0.003
    seen = np.isfinite(det.keypoints[..., 0]).any(axis=-1)  # [T, C, H]
    assert (seen[:, :, 0].sum(axis=1) >= 3).sum() > 100  # README: about 200 frames, left hand, >= 3 cameras
    observed = np.isfinite(det.keypoints[..., 0])
    assert np.all(det.confidence[observed] == 1.0) and np.all(det.confidence[~observed] == 0.0)
    px = det.keypoints[observed]
    assert px.min() >= 0 and px[:, 0].max() <= 1280 and px[:, 1].max() <= 720  # 1280x720 sensor pixels
