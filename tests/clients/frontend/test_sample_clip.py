"""``handgraph sample-clip``: the sample clip's files, written through ``cli.main``.

The photo is the pinned bus.jpg of the ultralytics wheel (clients/frontend/sample_clip.py), from
the cache or fetched with pip; without registry access the tests that need it fail, saying so.
test_frontend_e2e.py runs detect, smooth and render on the same clip.
"""

from __future__ import annotations

import json
import os
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend import sample_clip
from handgraph.estimators.io import read_rig


def _frames(path: Path) -> list[np.ndarray]:
    if path.is_dir():  # the PNG fallback where OpenCV has no mp4v encoder
        return [cv2.imread(str(p)) for p in sorted(path.glob("*.png"))]
    video = cv2.VideoCapture(str(path))
    frames = []
    while (grabbed := video.read())[0]:
        frames.append(grabbed[1])
    video.release()
    return frames


def test_sample_clip_writes_videos_rig_and_truth(bus_photo_path, tmp_path, capsys):
    out = tmp_path / "sample"
    assert main(["sample-clip", "--out", str(out), "--frames", "12"]) == 0
    stdout = capsys.readouterr().out

    rig = read_rig(out / "rig.toml")
    assert rig.names == ("cam0", "cam1", "cam2", "cam3")
    assert all(camera.size == sample_clip.VIEW_SIZE for camera in rig)
    videos = [out / "cam0.mp4", out / "cam1.mp4", out / "cam2.mp4", out / "cam3.mp4"]
    videos = [v if v.is_file() else v.with_suffix("") for v in videos]
    width, height = sample_clip.VIEW_SIZE
    first = []
    for camera, video in zip(rig, videos):
        frames = _frames(video)
        assert len(frames) == 12, video
        assert all(f.shape == (height, width, 3) for f in frames), video
        assert frames[0].std() > 20, f"{video} shows the photo"
        first.append(frames[0].astype(np.float32))
    assert min(np.abs(a - b).mean() for a in first for b in first if a is not b) > 5, "the cameras see different views"

    truth = json.loads((out / "truth.json").read_text())
    assert truth["frames"] == 12 and len(truth["plane"]) == 12 and truth["photo"]["sha256"] == sample_clip.BUS_SHA256
    assert "AGPL-3.0" in truth["photo"]["source"]
    # The truth's homographies are the ones the views were rendered with: the photo's centre
    # pixel lands where the plane's centre projects.
    cam = rig["cam2"]
    H = np.array(truth["homographies"]["cam2"][11])
    photo_w, photo_h = truth["photo"]["size"]
    centre = H @ [(photo_w - 1) / 2, (photo_h - 1) / 2, 1.0]
    np.testing.assert_allclose(centre[:2] / centre[2], cam.project(np.array(truth["plane"][11]["centre_m"])).reshape(2), atol=1e-3)

    # The command to try next names the files written.
    line = next(line for line in stdout.splitlines() if line.startswith("next: "))
    argv = shlex.split(line.removeprefix("next: "))
    assert argv[:3] == ["handgraph", "run", "--videos"] and argv[3:7] == [str(v) for v in videos]
    assert argv[7:] == ["--rig", str(out / "rig.toml"), "--out", str(out / "poses.jsonl")]


def test_the_motion_swings_back_and_stays_in_view():
    rig = sample_clip.scene_rig()
    assert [sample_clip._swing(t) for t in (0, 9, 10, 11, 20, 31)] == [0, 9, 10, 9, 0, 9]
    shape = (600, 400)
    corners = np.array([[0, 0, 1], [399, 0, 1], [0, 599, 1], [399, 599, 1]], float)
    for t in range(2 * sample_clip.SWING):
        for camera in rig:
            mapped = corners @ sample_clip.homography(camera, t, shape).T
            xy = mapped[:, :2] / mapped[:, 2:]
            assert (xy > -60).all() and (xy < np.array(camera.size) + 60).all(), (camera.name, t, xy)


def test_the_scene_filmed_by_other_rigs_keeps_the_plane_in_view_filling_the_height():
    """bench/bench_archive.py --detect: more cameras, landscape HD frames, the focal that makes
    the 1.2 m plane 90 % of the height at 2.5 m (its edges may leave the frame by a few pixels as
    it swings, as in the sample clip)."""
    shape = (600, 400)
    corners = np.array([[0, 0, 1], [399, 0, 1], [0, 599, 1], [399, 599, 1]], float)
    for cameras, (width, height) in ((6, (1920, 1080)), (2, (1280, 720))):
        rig = sample_clip.scene_rig(cameras, (width, height), focal_px=0.9 * height * 2.5 / 1.2)
        assert [camera.name for camera in rig] == [f"cam{i}" for i in range(cameras)]
        assert all(camera.size == (width, height) for camera in rig)
        for t in range(2 * sample_clip.SWING):
            for camera in rig:
                mapped = corners @ sample_clip.homography(camera, t, shape).T
                xy = mapped[:, :2] / mapped[:, 2:]
                assert (xy > -0.05 * height).all() and (xy < np.array(camera.size) + 0.05 * height).all(), (camera.name, t, xy)
                assert np.ptp(xy[:, 1]) > 0.8 * height, (camera.name, t, xy)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--frames", "0"], "--frames must be from 1 to 1000"),
        (["--wheel", "TMP/none.whl"], "--wheel TMP/none.whl: no such file"),
        (["--wheel", "TMP/file"], "cannot read ultralytics/assets/bus.jpg from it"),
        (["--out", "TMP/file"], "exists and is not a folder"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, argv, needle, capsys):
    (tmp_path / "file").write_text("not a wheel")
    argv = [a.replace("TMP", str(tmp_path)) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "clip")]
    assert main(["sample-clip", *argv]) == 2
    err = capsys.readouterr().err
    assert needle.replace("TMP", str(tmp_path)) in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_no_registry_access_is_one_line_exit_1_that_says_what_to_do(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PIP_CONFIG_FILE", os.devnull)  # no pip.conf brings back another index
    monkeypatch.setenv("PIP_INDEX_URL", "http://127.0.0.1:9/simple")  # nothing listens there
    monkeypatch.setenv("PIP_RETRIES", "0")
    monkeypatch.setenv("PIP_TIMEOUT", "2")
    for variable in ("PIP_EXTRA_INDEX_URL", "PIP_FIND_LINKS", "PIP_NO_INDEX"):
        monkeypatch.delenv(variable, raising=False)
    assert main(["sample-clip", "--out", str(tmp_path / "clip"), "--cache-dir", str(tmp_path / "cache")]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("handgraph sample-clip: downloading ultralytics==8.4.190")
    assert len(err) == 2 and "error: could not download ultralytics==8.4.190" in err[1] and "--wheel PATH" in err[1], err
    assert not (tmp_path / "clip").exists()
