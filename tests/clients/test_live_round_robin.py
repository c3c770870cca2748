"""`live --views-per-set N`: the causal front end runs its models on N views of a set, in turn.

On the sample clip (the man by the bus filmed by four cameras), with 2 views a set: each set has
hands in the two views it took and none in the others, the views alternate, the views left out
keep their tracks (no body run when they come back), and the option's bad values are refused.
"""

from __future__ import annotations

import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend import sample_clip
from handgraph.clients.live.causal import CausalFrontEnd
from handgraph.estimators.io import write_rig_toml


@pytest.fixture(scope="module")
def clip(bus_photo_path):
    rig = sample_clip.scene_rig()
    views = sample_clip.render_views(sample_clip.load_photo(), rig, frames=6)  # [C][T] images
    return rig, [[views[c][t] for c in range(len(rig))] for t in range(6)]


def test_two_views_a_set_are_taken_in_turn_and_keep_their_tracks(front, clip):
    rig, sets = clip
    every = CausalFrontEnd(front, rig)
    turns = CausalFrontEnd(front, rig, views_per_set=2)
    for t, images in enumerate(sets):
        times = [t / 10.0] * len(images)
        full, _ = every.step(images, times)
        keypoints, confidence = turns.step(images, times)
        found = np.isfinite(keypoints).all(axis=-1).any(axis=(1, 2))  # [C] views with a hand
        taken = [0, 1] if t % 2 == 0 else [2, 3]
        assert found.tolist() == [c in taken for c in range(4)], (t, found)
        assert np.isfinite(full[taken]).any()
    assert turns.counts["views_left_out"] == 2 * len(sets)
    assert turns.counts["body_runs"] == every.counts["body_runs"] == 4  # each view's first set only
    assert turns.counts["tracks_ended"] == 0


def test_an_absent_camera_leaves_its_turn_to_the_others(front, clip):
    rig, sets = clip
    turns = CausalFrontEnd(front, rig, views_per_set=2)
    images = list(sets[0])
    images[1] = None
    keypoints, _ = turns.step(images, [0.0] * 4)
    assert np.isfinite(keypoints).all(axis=-1).any(axis=(1, 2)).tolist() == [True, False, True, False]
    assert turns.counts["views_left_out"] == 1


def test_views_per_set_out_of_range_is_refused(front, clip, tmp_path, capsys):
    rig, _ = clip
    for bad in (0, 5):
        with pytest.raises(ValueError, match=f"views_per_set must be from 1 to the rig's 4 cameras, or None \\(every view\\), got {bad}"):
            CausalFrontEnd(front, rig, views_per_set=bad)
    rig_file = tmp_path / "rig.toml"
    write_rig_toml(rig, rig_file)
    frames = [np.full((800, 600, 3), 90, dtype=np.uint8)] * 2
    sources = [str(sample_clip.write_video(tmp_path / f"cam{c}.mp4", frames, fps=10.0)) for c in range(4)]
    base = ["live", "--rig", str(rig_file), "--cameras", *sources, "--report-every", "0"]
    for argv, expected in (
        ([*base, "--views-per-set", "5"], "--views-per-set must be from 1 to the rig's 4 cameras, got 5"),
        ([*base, "--views-per-set", "2", "--people", "2"], "--views-per-set applies to the one-person front end"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"handgraph live: error: {expected}") and err.count("\n") == 1, err
