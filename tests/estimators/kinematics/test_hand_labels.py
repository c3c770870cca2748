"""Hand labels and names: an associated track is named within its person ("person 0 left"),
"#k" only for a further track of that person's side; hands without people keep their track id."""

from __future__ import annotations

import numpy as np
from kinematic_scenes import hand_poses, reaches

from handgraph.estimators.kinematics import KinematicsConfig, frame_table, kinematics
from handgraph.estimators.types import HandSlot, hand_labels, hand_names

CREW = (HandSlot("left", 5, person=0), HandSlot("right", 6, person=0), HandSlot("left", 9, person=1), HandSlot("left", 12, person=0))


def test_tracks_are_counted_within_their_person_and_side():
    assert hand_labels(CREW) == ["left", "right", "left", "left#1"]
    assert hand_names(CREW) == ["person 0 left", "person 0 right", "person 1 left", "person 0 left#1"]


def test_hands_without_people_keep_their_track_ids():
    hands = (HandSlot("right"), HandSlot("right", 3), HandSlot("left"))
    assert hand_labels(hands) == ["right", "right#3", "left"] == [slot.label for slot in hands]
    assert hand_names(hands) == hand_labels(hands)


def test_the_metrics_and_frames_tables_name_hands_within_their_person():
    path = reaches(1, 30.0)
    wrists = np.stack([path, path + 0.3, path - 0.3, path + 0.6], axis=1)  # [T, 4, 3]
    poses = hand_poses(wrists, hands=CREW)
    rows = kinematics(poses, KinematicsConfig(resamples=0)).rows
    assert {(r.person, r.hand) for r in rows} == {(0, "left"), (0, "right"), (1, "left"), (0, "left#1")}
    assert {(r.person, r.hand) for r in rows if r.metric == "speed_correlation"} == set()  # person 0 has two left hands
    table = frame_table(poses, KinematicsConfig(resamples=0))
    assert set(zip(table["person"], table["hand"])) == {(0, "left"), (0, "right"), (1, "left"), (0, "left#1")}
