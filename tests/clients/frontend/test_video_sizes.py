"""Videos as users record them: a frame size that differs from the calibration.

Codec padding (1080 rows stored as 1088, or a calibration made on the padded frames) keeps the
intrinsics, with a warning; an exact rescale scales them; anything else is refused, naming the
camera, both sizes and what is accepted. ``check_videos`` is the one rule detect and run use.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend.errors import FrontEndWarning
from handgraph.clients.frontend.pipeline import camera_for_video, check_videos
from handgraph.clients.frontend.video import VideoError, open_videos
from handgraph.estimators.camera import Camera, Rig
from handgraph.estimators.io.calibration import write_rig_toml

VIDEO = Path("cam0.mp4")


def _camera(size=(1920, 1080), name="cam0") -> Camera:
    K = np.array([[1400.0, 0.0, 955.5], [0.0, 1410.0, 541.25], [0.0, 0.0, 1.0]])
    return Camera(name, K, np.array([-0.1, 0.02, 0.001, -0.002, 0.0]), np.eye(3), np.array([0.0, 0.0, 2.0]), size)


@pytest.mark.parametrize(
    "calibrated, video",
    [((1920, 1088), (1920, 1080)), ((1920, 1080), (1920, 1088)), ((1916, 1080), (1920, 1080)), ((1920, 1080), (1904, 1080))],
)
def test_codec_padding_either_way_keeps_the_intrinsics_with_a_warning(calibrated, video):
    camera = _camera(calibrated)
    with pytest.warns(FrontEndWarning, match="codec padding") as caught:
        fitted = camera_for_video(camera, video, VIDEO)
    message = str(caught[0].message)
    assert f"{video[0]}x{video[1]}" in message and f"{calibrated[0]}x{calibrated[1]}" in message and "'cam0'" in message
    assert fitted.size == video
    np.testing.assert_array_equal(fitted.K, camera.K)
    np.testing.assert_array_equal(fitted.dist, camera.dist)


def test_an_exact_rescale_scales_the_intrinsics_and_says_so():
    camera = _camera((3840, 2160))
    with pytest.warns(FrontEndWarning, match=r"exact rescale \(x 0.5\).*intrinsics are scaled") as caught:
        fitted = camera_for_video(camera, (1920, 1080), VIDEO)
    assert "fx, fy 1400, 1410 -> 700, 705" in str(caught[0].message)
    assert fitted.size == (1920, 1080)
    # fx, fy by the ratio; the principal point about the image's corner (pixel centres at +0.5)
    np.testing.assert_allclose(fitted.K, [[700.0, 0.0, 477.5], [0.0, 705.0, 270.375], [0.0, 0.0, 1.0]])
    # a point projects where the calibrated camera puts it, rescaled
    point = np.array([[0.3, -0.2, 1.0]])
    np.testing.assert_allclose(fitted.project(point) + 0.5, (camera.project(point) + 0.5) / 2, atol=1e-9)


@pytest.mark.parametrize(
    "video",
    [(1920, 1060), (1920, 1100), (1280, 1080), (1900, 1070), (1440, 1080)],
)
def test_any_other_size_is_refused_naming_the_camera_both_sizes_and_what_is_accepted(video):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(VideoError) as raised:
            camera_for_video(_camera(), video, VIDEO)
    message = str(raised.value)
    assert f"cam0.mp4: frames are {video[0]}x{video[1]}, but camera 'cam0' of the rig is calibrated at 1920x1080" in message
    assert "codec padding" in message and "exact rescale" in message


def _small(name: str, size) -> Camera:
    """A camera of a small image (folders of one image stand for the videos)."""
    K = np.array([[size[0], 0.0, size[0] / 2 - 0.5], [0.0, size[0], size[1] / 2 - 0.5], [0.0, 0.0, 1.0]])
    return Camera(name, K, np.zeros(5), np.eye(3), np.array([0.0, 0.0, 2.0]), size)


def _folder(path: Path, size) -> str:
    path.mkdir()
    cv2.imwrite(str(path / "0.png"), np.zeros((size[1], size[0], 3), np.uint8))
    return str(path)


def test_check_videos_gives_the_rig_that_recorded_the_videos(tmp_path):
    rig = Rig([_small("cam0", (200, 120)), _small("cam1", (400, 240)), _small("cam2", (200, 120))])
    paths = [_folder(tmp_path / "a", (200, 120)), _folder(tmp_path / "b", (200, 120)), _folder(tmp_path / "c", (200, 128))]
    with open_videos(paths) as videos, pytest.warns(FrontEndWarning) as caught:
        fitted = check_videos(videos, rig)
    assert len(caught) == 2, [str(w.message) for w in caught]
    assert fitted[0] is rig[0]
    assert fitted[1].size == (200, 120) and fitted[1].K[0, 0] == pytest.approx(200.0)
    assert fitted[2].size == (200, 128) and np.array_equal(fitted[2].K, rig[2].K)
    with open_videos(paths[:1] * 3) as videos, warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_videos(videos, Rig([_small(f"cam{c}", (200, 120)) for c in range(3)])) is not None


def test_detect_refuses_a_wrong_size_in_one_line(tmp_path, capsys):
    rig_path = tmp_path / "rig.toml"
    write_rig_toml(Rig([_small("cam0", (200, 120)), _small("cam1", (200, 120))]), rig_path)
    videos = [_folder(tmp_path / "a", (200, 120)), _folder(tmp_path / "b", (150, 120))]
    assert main(["detect", "--videos", *videos, "--rig", str(rig_path), "--out", str(tmp_path / "d.jsonl")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "camera 'cam1' of the rig is calibrated at 200x120" in err and "exact rescale" in err, err
