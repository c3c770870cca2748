"""An interrupted or failing write leaves no partial file: the target is whole or as it was."""

import numpy as np
import pytest

from handgraph.estimators.io import read_detections, read_rig, write_detections, write_poses, write_rig_opencv, write_rig_toml
from handgraph.estimators.io.atomic import atomic_open, atomic_write
from handgraph.estimators.simulation import simulate
from handgraph.estimators.types import Detections, Poses


def lines_then_interrupt(n):
    for i in range(n):
        yield f"line {i}\n"
    raise KeyboardInterrupt  # Ctrl-C halfway through the write


def test_a_write_interrupted_halfway_leaves_no_file(tmp_path):
    target = tmp_path / "truth_2d.jsonl"
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, lines_then_interrupt(398))
    assert list(tmp_path.iterdir()) == []  # neither the target nor a temporary file


def test_a_write_interrupted_halfway_keeps_the_previous_file(tmp_path):
    target = tmp_path / "truth_2d.jsonl"
    atomic_write(target, "the complete previous version\n")
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, lines_then_interrupt(398))
    assert target.read_text() == "the complete previous version\n"
    assert list(tmp_path.iterdir()) == [target]


def test_a_complete_write_replaces_the_file(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write(target, b"old")
    atomic_write(target, (chunk for chunk in ["new ", b"and ", "whole"]))
    assert target.read_bytes() == b"new and whole"
    with atomic_open(target, "w", encoding="utf-8") as stream:
        stream.write("text")
    assert target.read_text() == "text" and list(tmp_path.iterdir()) == [target]


def test_a_value_the_format_cannot_encode_leaves_the_detections_as_they_were(tmp_path):
    """A camera name with a lone surrogate cannot be UTF-8: the JSON Lines writer fails on it."""
    seq = simulate(4, 3, noise_px=1.0, seed=1)
    target = tmp_path / "det.jsonl"
    write_detections(seq.detections, target)
    before = target.read_bytes()
    d = seq.detections
    unencodable = Detections(d.keypoints, d.confidence, d.frames, d.times, ("cam_0", "cam\ud800", "cam_2"), d.hands)
    with pytest.raises(UnicodeEncodeError):
        write_detections(unencodable, target)
    assert target.read_bytes() == before and list(tmp_path.iterdir()) == [target]
    assert len(read_detections(target)) == 4


@pytest.mark.parametrize("name", ["rig.toml", "rig.yaml", "rig.json"])
def test_rig_writers_are_atomic_and_round_trip(tmp_path, name):
    rig = simulate(2, 3, seed=1).rig
    write = write_rig_toml if name.endswith(".toml") else write_rig_opencv
    write(rig, tmp_path / name)
    assert read_rig(tmp_path / name).names == rig.names and list(tmp_path.iterdir()) == [tmp_path / name]


def test_a_folder_in_the_way_leaves_nothing_behind(tmp_path):
    seq = simulate(2, 3, seed=1)
    shape = seq.truth.shape[:-1]
    poses = Poses(seq.detections.frames, seq.detections.times, seq.truth, np.ones(shape, bool), np.zeros(shape, int), np.full(shape, np.nan), seq.hands)
    (tmp_path / "poses.jsonl").mkdir()  # os.replace cannot put a file over a folder
    with pytest.raises(OSError):
        write_poses(poses, tmp_path / "poses.jsonl")
    assert [p.name for p in tmp_path.iterdir()] == ["poses.jsonl"]
