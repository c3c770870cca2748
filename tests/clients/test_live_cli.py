"""`handgraph live` refuses bad input in one line with exit status 2, naming the option or source."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend.sample_clip import scene_rig, write_video
from handgraph.estimators.io import write_rig_toml


@pytest.fixture
def rig_file(tmp_path):
    path = tmp_path / "rig.toml"
    write_rig_toml(scene_rig(), path)  # four cameras, 600x800
    return str(path)


def videos(folder, size, count=4):
    """``count`` short videos of ``size`` (width, height), mp4 at 10 fps, in ``folder`` (made)."""
    folder.mkdir(parents=True, exist_ok=True)
    frames = [np.full((size[1], size[0], 3), 40 * k, dtype=np.uint8) for k in range(3)]
    return [str(write_video(folder / f"cam{c}.mp4", frames, fps=10.0)) for c in range(count)]


def fails(argv, capsys, *expected: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("handgraph live: error: ") and err.count("\n") == 1, err
    for text in expected:
        assert text in err, err


def test_bad_options_and_sources_are_one_line_errors(rig_file, tmp_path, capsys):
    sources = videos(tmp_path, (600, 800))
    base = ["live", "--rig", rig_file]
    fails([*base, "--cameras", *sources[:3]], capsys, "--cameras: 3 sources for a rig of 4 cameras (cam0, cam1, cam2, cam3)")
    fails([*base, "--cameras", *sources[:3], str(tmp_path / "gone.mp4")], capsys, "gone.mp4: no such video file")
    fails([*base, "--cameras", *sources, "--out", str(tmp_path / "poses.npz")], capsys, "--out must end in .jsonl")
    fails([*base, "--cameras", *sources, "--out", sources[0][:-4] + ".jsonl", "--max-frames", "0"], capsys, "--max-frames must be 1 or more")
    (tmp_path / "folder.jsonl").mkdir()
    fails([*base, "--cameras", *sources, "--out", str(tmp_path / "folder.jsonl")], capsys, "folder.jsonl: is a folder")
    fails([*base, "--cameras", *sources, "--server", "host:99999"], capsys, "--server", "port must be a number from 1 to 65535")
    fails([*base, "--cameras", *sources, "--view-port", "70000"], capsys, "--view-port must be a port number")
    with socket.socket() as taken:  # a busy port, refused before any model loads
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        fails([*base, "--cameras", *sources, "--view-port", str(port)], capsys, f"--view-port {port}", "Address already in use")


def test_a_camera_whose_frames_do_not_fit_its_calibration_is_refused_by_name(models, rig_file, tmp_path, capsys):
    good = videos(tmp_path / "good", (600, 800))
    odd = videos(tmp_path / "odd", (500, 500), count=1)
    fails(
        ["live", "--rig", rig_file, "--cameras", *good[:3], odd[0], "--report-every", "0"],
        capsys,
        "cam0.mp4: frames are 500x500, but camera 'cam3' of the rig is calibrated at 600x800",
    )
