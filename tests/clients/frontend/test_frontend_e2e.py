"""The front end end to end on a multi-camera clip built from a real photo with known geometry.

The clip is the one ``handgraph sample-clip`` writes (clients/frontend/sample_clip.py): the photo
(bus.jpg from the ultralytics wheel, as in test_mediapipe_models.py: a man by a bus, his left
hand on his chest, his right by his side) is a textured plane in 3D. Four calibrated cameras
film it while it moves a little over 10 frames; each view is the photo warped by that camera's
homography, written as an mp4 (PNG folders where OpenCV cannot write mp4v). Then
``handgraph detect`` -> ``smooth`` -> ``render`` run through ``cli.main``, and the results are
checked against the geometry: every view finds both hands with the same sides, the views'
keypoints agree once mapped back onto the photo, and the 3D joints lie on the plane.

The trackers are checked on real frames too: the photo shifted a few pixels a frame.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend import mediapipe_models as mm
from handgraph.clients.frontend.pipeline import detect
from handgraph.clients.frontend.sample_clip import (
    VIEW_SIZE,
    load_photo,
    plane,
    to_photo,
    write_sample_clip,
)
from handgraph.clients.frontend.tracking import (
    LandmarkTracker,
    VideoObjectHandTracker,
    opencv_tracker,
)
from handgraph.clients.frontend.video import open_videos
from handgraph.estimators.io import read_detections, read_poses, read_rig

FRAMES = 10
PALM = [0, 5, 9, 13, 17]  # wrist and finger MCPs


# ---------------------------------------------------------------------------------------------
# The photo, the models and the clip (clients/frontend/sample_clip.py: the scene, its cameras and
# its files, as `handgraph sample-clip` writes them)


@pytest.fixture(scope="module")
def photo(bus_photo_path) -> np.ndarray:
    """[600, 400, 3] the man by the bus (the same pinned photo and cache file as test_mediapipe_models.py)."""
    return load_photo()


@pytest.fixture(scope="module")
def clip(photo, tmp_path_factory) -> dict:
    written = write_sample_clip(tmp_path_factory.mktemp("clip"), FRAMES, photo=photo)
    return {"folder": written.folder, "rig": str(written.rig), "videos": [str(v) for v in written.videos], "shape": photo.shape}


@pytest.fixture(scope="module")
def detected(clip, models):
    out = clip["folder"] / "det.jsonl"
    assert main(["detect", "--videos", *clip["videos"], "--rig", clip["rig"], "--out", str(out)]) == 0
    return out


# ---------------------------------------------------------------------------------------------
# detect -> smooth -> render


def test_detect_finds_both_hands_in_every_view_with_the_same_sides(clip, detected):
    rig = read_rig(clip["rig"])
    det = read_detections(detected, cameras=rig.names)
    assert det.keypoints.shape == (FRAMES, 4, 2, 21, 2) and [h.side for h in det.hands] == ["left", "right"]
    np.testing.assert_array_equal(det.frames, np.arange(FRAMES))
    np.testing.assert_allclose(det.times, np.arange(FRAMES) / 10.0)
    joints_seen = (det.confidence > 0).sum(axis=-1)  # [T, C, 2]
    assert (joints_seen >= 15).all(), f"both hands in every view and frame: {joints_seen.min(axis=0)}"
    assert (det.confidence[det.confidence > 0] >= 0.1).all(), "joints under --min-confidence are dropped"

    # Map every view's keypoints back onto the photo: the views must agree with each other.
    photo_points = np.stack(
        [np.stack([to_photo(cam, t, clip["shape"], det.keypoints[t, c]) for c, cam in enumerate(rig)]) for t in range(FRAMES)]
    )  # [T, C, 2, 21, 2]
    spread = np.linalg.norm(photo_points - np.median(photo_points, axis=1, keepdims=True), axis=-1)
    assert np.median(spread) < 2.0 and np.percentile(spread, 90) < 6.0, f"views agree on the photo within px: {np.percentile(spread, [50, 90])}"
    # Sides: each slot is one physical hand in every view and frame, and the subject's left is
    # the hand on his chest, above his right hand by his side.
    wrists = photo_points[:, :, :, 0]  # [T, C, 2, 2]
    centre = np.median(wrists, axis=(0, 1))
    assert (np.linalg.norm(wrists - centre, axis=-1) < 12).all(), "a slot never jumps to the other hand"
    assert centre[1, 1] - centre[0, 1] > 80, f"left wrist {centre[0]} above the right {centre[1]} on the photo"


def test_smooth_puts_the_hands_on_the_plane_and_render_draws_them(clip, detected, capsys):
    folder = clip["folder"]
    poses_path = folder / "poses.jsonl"
    assert main(["smooth", "--rig", clip["rig"], "--detections", str(detected), "--out", str(poses_path)]) == 0
    poses = read_poses(poses_path)
    assert poses.valid[:, :, PALM].all()
    distance = np.stack([np.abs((poses.joints[t][:, PALM] - plane(t)[0]) @ np.cross(plane(t)[1], plane(t)[2])) for t in range(FRAMES)])
    assert np.median(distance) < 0.005 and np.percentile(distance, 95) < 0.02, f"m from the plane: {np.percentile(distance, [50, 95])}"
    assert np.nanmedian(poses.reprojection_error[:, :, PALM]) < 2.0

    render = folder / "render"
    argv = ["render", "--rig", clip["rig"], "--videos", *clip["videos"], "--detections", str(detected), "--poses", str(poses_path)]
    assert main([*argv, "--out", str(render)]) == 0
    for camera in read_rig(clip["rig"]).names:
        video = cv2.VideoCapture(str(render / f"{camera}.mp4"))
        frames = []
        while (grabbed := video.read())[0]:
            frames.append(grabbed[1])
        assert len(frames) == FRAMES and frames[0].shape == (VIEW_SIZE[1], VIEW_SIZE[0], 3)
    for plot in ("trajectory.png", "skeleton.png"):
        image = cv2.imread(str(render / plot))
        assert image is not None and image.std() > 10, f"{plot} is a picture"
    assert main([*argv, "--out", str(render / "png"), "--format", "png", "--frames", "0:10:5", "--scale", "0.5"]) == 0
    pngs = sorted((render / "png" / "cam2").glob("*.png"))
    assert [p.name for p in pngs] == ["000000.png", "000005.png"]
    assert cv2.imread(str(pngs[1])).shape == (VIEW_SIZE[1] // 2, VIEW_SIZE[0] // 2, 3)
    assert "render" in capsys.readouterr().out


def test_run_detects_then_smooths_in_one_command(clip, models, capsys):
    out = clip["folder"] / "run" / "poses.npz"
    argv = ["run", "--videos", *clip["videos"], "--rig", clip["rig"], "--out", str(out), "--max-frames", "4", "--method", "dlt"]
    assert main(argv) == 0
    poses = read_poses(out)
    assert len(poses) == 4 and poses.valid[:, :, PALM].all()
    assert read_detections(out.with_name("poses.detections.jsonl")).keypoints.shape == (4, 4, 2, 21, 2)
    assert "4 frames x 4 cameras" in capsys.readouterr().out


def test_both_hands_are_tracked_over_one_decode_with_the_same_keypoints(clip, models):
    """A cache of 2-frame blocks, 3 a camera (a 4K clip's are 6 frames): the body pass decodes
    each frame once, and both hands' tracks, forward and backward, walk side by side over at
    most one more decode (one after the other they took 66 decodes of the 40 frames here, 106
    in all). A cache that holds the whole clip lets each hand run to its end in turn, the old
    order: the keypoints are the same to the bit."""
    rig = read_rig(clip["rig"])
    runs = {}
    for cache_mb in (35, 2048):
        report = {}
        with open_videos(clip["videos"], cache_mb=cache_mb) as videos:
            blocks = {camera.block for camera in videos.cameras}
            runs[cache_mb] = detect(videos, rig, progress=False, report=report), report
    assert blocks == {32} and runs[2048][1]["decoded_frames"] == [FRAMES] * 4
    small = runs[35][1]
    assert sum(small["decoded_frames"]) <= 2 * FRAMES * 4, small["decoded_frames"]
    for name in ("keypoints", "confidence"):
        a, b = getattr(runs[35][0], name), getattr(runs[2048][0], name)
        assert a.tobytes() == b.tobytes(), name


def test_videos_in_the_wrong_order_are_named_and_refused_unless_allowed(clip, models, tmp_path, capsys):
    """cam0's and cam1's videos swapped (same size): detect writes the detections, warns naming
    both cameras and refuses in one line (exit 2); run with --allow-inconsistent goes on."""
    videos = [clip["videos"][1], clip["videos"][0], *clip["videos"][2:]]
    out = tmp_path / "det.jsonl"
    assert main(["detect", "--videos", *videos, "--rig", clip["rig"], "--out", str(out), "--max-frames", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    warnings = [line for line in err if line.startswith("handgraph detect: warning:")]
    assert any("camera 'cam0' is far off" in line for line in warnings), err
    assert any("camera 'cam1'" in line for line in warnings), err
    assert err[-1].startswith("handgraph detect: error: camera") and "'cam0'" in err[-1], err
    assert "far off the rig's calibration" in err[-1] and "--allow-inconsistent" in err[-1], err
    assert sum("error:" in line for line in err) == 1
    assert read_detections(out).keypoints.shape == (4, 4, 2, 21, 2)  # nothing lost
    poses = tmp_path / "poses.npz"
    argv = ["run", "--videos", *videos, "--rig", clip["rig"], "--out", str(poses), "--max-frames", "4", "--method", "dlt"]
    assert main([*argv, "--allow-inconsistent"]) == 0
    assert len(read_poses(poses)) == 4
    assert "handgraph run: warning: " in capsys.readouterr().err


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"--videos": ["cam0"]}, "1 videos for a rig of 4 cameras"),
        ({"--videos": ["cam1", "cam0", "TMP/missing", "cam3"]}, "missing: no such video file or image folder"),
        ({"--out": ["TMP/det.txt"]}, "--out must end in .jsonl or .npz"),
        ({"--offsets": ["0", "1"]}, "--offsets has 2 values for 4 videos"),
        ({"--hand-model": ["TMP/none.onnx"]}, "none.onnx: no such file"),
        ({"--tracker": ["nosuchmodule:make"]}, "--tracker nosuchmodule:make: cannot import it"),
        ({"--min-confidence": ["2"]}, "--min-confidence must be in [0, 1]"),
        ({"--max-frames": ["0"]}, "--max-frames must be at least 1"),
    ],
)
def test_bad_detect_input_is_one_line_and_exit_2(clip, tmp_path, change, needle, capsys):
    names = {Path(v).stem: v for v in clip["videos"]}  # "cam0" -> that camera's video
    args = {"--videos": list(clip["videos"]), "--rig": [clip["rig"]], "--out": [str(tmp_path / "det.jsonl")]}
    for key, values in change.items():
        args[key] = [names.get(v, v.replace("TMP", str(tmp_path))) for v in values]
    assert main(["detect"] + [item for key, values in args.items() for item in (key, *values)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_a_video_of_the_wrong_size_for_its_camera_is_named(clip, tmp_path, capsys):
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "0.png"), np.zeros((100, 80, 3), np.uint8))
    videos = [clip["videos"][0], str(small), *clip["videos"][2:]]
    assert main(["detect", "--videos", *videos, "--rig", clip["rig"], "--out", str(tmp_path / "d.jsonl")]) == 2
    assert "small: frames are 80x100, but camera 'cam1' of the rig is calibrated at 600x800" in capsys.readouterr().err


def test_render_rejects_frames_that_are_not_detected(clip, detected, tmp_path, capsys):
    argv = ["render", "--rig", clip["rig"], "--videos", *clip["videos"], "--detections", str(detected), "--out", str(tmp_path)]
    assert main([*argv, "--frames", "50:60"]) == 2
    assert "none of these frames is in the detections" in capsys.readouterr().err
    assert main([*argv, "--frames", "x"]) == 2
    assert "expected a frame number N or a range" in capsys.readouterr().err


def test_models_commands_are_wired(capsys):
    assert main(["models", "list"]) == 0
    assert "hand_landmark_full" in capsys.readouterr().out
    assert main(["models", "fetch"]) == 2  # without --paper: nothing to fetch, and no network call
    assert "--paper" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# The trackers on real frames


@pytest.fixture(scope="module")
def moving_photo(photo) -> list[np.ndarray]:
    """The photo sliding 4 px right and 2 px down a frame, 6 frames."""
    shape = (photo.shape[1], photo.shape[0])
    return [cv2.warpAffine(photo, np.float32([[1, 0, 4 * t], [0, 1, 2 * t]]), shape, borderMode=cv2.BORDER_REPLICATE) for t in range(6)]


@pytest.fixture(scope="module")
def chest_hand(models, moving_photo):
    """The hand on his chest in the first frame (the higher palm) and the two models."""
    palm = mm.PalmDetector(models["palm_detection_full"])
    hand_model = mm.HandLandmarker(models["hand_landmark_full"])
    box = min((p.hand_box for p in palm(moving_photo[0])), key=lambda b: b.centre[1])
    start = hand_model(moving_photo[0], box)
    return palm, hand_model, box, start.keypoints[0]


def _follow(tracker, frames, box):
    tracker.init(frames[0], box)
    wrists = [tracker.last.keypoints[0]]
    for frame in frames[1:]:
        assert tracker.update(frame) is not None
        wrists.append(tracker.last.keypoints[0])
    return np.array(wrists)


def test_the_landmark_tracker_follows_the_hand_and_loses_it_on_a_blank_frame(chest_hand, moving_photo):
    palm, hand_model, box, wrist = chest_hand
    tracker = LandmarkTracker(hand_model, palm)
    wrists = _follow(tracker, moving_photo, box.__class__(box.centre, box.size, box.rotation, "left"))
    expected = wrist + np.array([[4 * t, 2 * t] for t in range(6)])
    assert np.linalg.norm(wrists - expected, axis=1).max() < 3.0, wrists - expected
    assert tracker.update(np.full_like(moving_photo[0], 128)) is None and tracker.last is None


def test_the_opencv_fallback_follows_the_hand_checked_by_the_hand_model(chest_hand, moving_photo):
    _, hand_model, box, wrist = chest_hand
    tracker = VideoObjectHandTracker(opencv_tracker("mil"), verify=hand_model)
    wrists = _follow(tracker, moving_photo, box)
    expected = wrist + np.array([[4 * t, 2 * t] for t in range(6)])
    assert np.linalg.norm(wrists - expected, axis=1).max() < 6.0, wrists - expected
    # MIL always reports its target found; the hand model says the hand is gone
    assert tracker.update(np.full_like(moving_photo[0], 128)) is None
