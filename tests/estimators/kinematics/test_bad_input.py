"""Poses that motion metrics cannot use, or only in part: each a clear message."""

from __future__ import annotations

import numpy as np
import pytest
from kinematic_scenes import circle, hand_poses, still

from handgraph.estimators.kinematics import KinematicsConfig, KinematicsError, kinematics, motion

NO_CI = KinematicsConfig(resamples=0)


def test_too_few_frames():
    with pytest.raises(KinematicsError, match=r"too few frames for motion metrics: 5, at least 15"):
        kinematics(hand_poses(still(5)), NO_CI)


def test_times_off_one_frame_rate():
    poses = hand_poses(still(60))
    poses.times[30:] += 0.5 / 30
    with pytest.raises(KinematicsError, match="do not follow one frame rate"):
        kinematics(poses, NO_CI)


def test_a_hand_with_only_short_stretches_says_so():
    wrist = circle(90, 30.0, 0.1, 2.0)
    wrist[::6] = np.nan  # every sixth frame missing: bridged, one segment
    assert not kinematics(hand_poses(wrist), NO_CI).notes
    broken = circle(90, 30.0, 0.1, 2.0)
    for start in range(0, 90, 12):
        broken[start + 6 : start + 12] = np.nan  # 6 frames seen, 6 missing: never a 15-frame stretch
    result = kinematics(hand_poses(broken), NO_CI)
    assert result.notes == ["right: no stretch of 15 frames without a gap longer than 0.1 s; its trajectory metrics are left out"]
    assert not [r for r in result.rows if r.metric == "path_length"]


def test_a_frame_rate_too_low_for_tremor():
    with pytest.raises(KinematicsError, match=r"the frame rate \(20 fps\) is too low for tremor: the 8-12 Hz band needs more than 24 fps"):
        motion.check_tremor_rate(1 / 20.0, KinematicsConfig())
    result = kinematics(hand_poses(circle(100, 20.0, 0.1, 2.0), fps=20.0), NO_CI)
    assert not [r for r in result.rows if r.metric == "tremor_band_power"]
    assert result.notes == ["tremor_band_power left out: the frame rate (20 fps) is too low for tremor: the 8-12 Hz band needs more than 24 fps"]


def test_bad_configuration():
    with pytest.raises(KinematicsError, match="polyorder must be at least 3"):
        KinematicsConfig(polyorder=2)
    with pytest.raises(KinematicsError, match="movement_off_speed must not exceed"):
        KinematicsConfig(movement_on_speed=0.01, movement_off_speed=0.02)
    with pytest.raises(KinematicsError, match="movement_jerk_fraction must be >= 0"):
        KinematicsConfig(movement_jerk_fraction=-0.1)
    with pytest.raises(KinematicsError, match=r"movement_minimum_prominence must be in \[0, 1\), got 1.5"):
        KinematicsConfig(movement_minimum_prominence=1.5)
