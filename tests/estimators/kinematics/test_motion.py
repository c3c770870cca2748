"""Motion metrics against analytic trajectories with known answers (issue 14's tests)."""

from __future__ import annotations

import numpy as np
import pytest
from kinematic_scenes import circle, from_speed, hand_poses, minimum_jerk, reaches, still

from handgraph.estimators.kinematics import KinematicsConfig, kinematics, motion
from handgraph.estimators.kinematics.trajectory import equivalent_duration, movement_jerk, movement_window, point_track

NO_CI = KinematicsConfig(resamples=0)
FIXED_WINDOW = KinematicsConfig(resamples=0, movement_jerk_fraction=0.0)  # every movement's jerk through the 0.5 s window
MINIMUM_JERK_LDLJ = -np.log(720 / 1.875**2)  # -ln(204.8): integral of the jerk^2, 720 D^2/T^5; peak speed 1.875 D/T


def value(result, metric, point="wrist", hand="right", whole=True):
    """The metric's value over the whole recording (or the list of window values)."""
    found = [r.value for r in result.rows if r.metric == metric and r.point == point and r.hand == hand]
    return found[0] if whole else found[1:]


def test_a_circles_path_length_is_its_circumference():
    fps, radius, period = 30.0, 0.1, 4.0
    result = kinematics(hand_poses(circle(301, fps, radius, period)), NO_CI)
    duration = 301 / fps
    assert value(result, "path_length") == pytest.approx(2 * np.pi * radius * duration / period, rel=1e-3)
    assert value(result, "mean_speed") == pytest.approx(2 * np.pi * radius / period, rel=1e-3)
    # Centripetal acceleration v^2 / r, constant round the circle (the 0.5 s cubic smoothing takes 1% off
    # at 0.25 Hz, 4% at 0.5 Hz: docs/kinematics.md).
    assert value(result, "rms_acceleration") == pytest.approx((2 * np.pi / period) ** 2 * radius, rel=2e-2)
    assert value(result, "depth_range") == pytest.approx(0.0, abs=1e-12)  # a horizontal circle
    assert value(result, "duration") == pytest.approx(duration)


def test_ldlj_of_a_minimum_jerk_reach_is_its_closed_form():
    fps, duration = 1000.0, 1.0
    x = minimum_jerk(0.3, duration, fps)
    tau = np.linspace(0, 1, len(x))
    speed = 0.3 / duration * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)
    jerk = 0.3 / duration**3 * (60 - 360 * tau + 360 * tau**2)
    assert motion.ldlj(np.stack([jerk, 0 * jerk, 0 * jerk], 1), speed, 1 / fps) == pytest.approx(MINIMUM_JERK_LDLJ, abs=0.01)


def test_sparc_of_a_minimum_jerk_reach_is_the_published_value():
    # Balasubramanian et al. 2015 (J NeuroEng Rehabil 12:112): about -1.40 for a minimum-jerk reach,
    # whatever its duration and amplitude (SPARC is dimensionless).
    for duration, distance in ((1.0, 0.3), (2.5, 0.05)):
        tau = np.linspace(0, 1, int(duration * 1000) + 1)
        speed = distance / duration * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)
        assert motion.sparc(speed, 1e-3, KinematicsConfig()) == pytest.approx(-1.40, abs=0.01)


def test_a_smoothed_reach_keeps_its_smoothness_figures():
    """From 30 fps samples, through segmentation and Savitzky-Golay derivatives: close to the
    closed forms (the issue's targets: LDLJ within 0.5, SPARC within 0.1)."""
    result = kinematics(hand_poses(reaches(1, 30.0)), NO_CI)
    assert value(result, "movement_count") == 1
    assert value(result, "ldlj_movement_mean") == pytest.approx(MINIMUM_JERK_LDLJ, abs=0.5)
    assert value(result, "sparc_movement_mean") == pytest.approx(-1.40, abs=0.1)


def test_the_equivalent_duration_of_a_minimum_jerk_reach_is_its_duration():
    for duration in (0.8, 3.0):
        tau = np.linspace(0, 1, int(duration * 1000) + 1)
        speed = 0.2 / duration * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)
        acceleration = 0.2 / duration**2 * (60 * tau - 180 * tau**2 + 120 * tau**3)
        zero = np.zeros_like(tau)
        assert equivalent_duration(np.stack([speed, zero, zero], 1), np.stack([acceleration, zero, zero], 1)) == pytest.approx(duration, rel=1e-3)


@pytest.mark.parametrize("duration_s", [1.0, 2.0, 4.0])
def test_a_clean_slow_reach_is_not_over_smoothed(duration_s):
    """A movement's jerk window follows its time scale (trajectory.movement_jerk): a clean reach of
    any duration keeps its LDLJ within 0.5 of the closed form; a 1 s reach keeps the 0.5 s window."""
    result = kinematics(hand_poses(reaches(1, 30.0, duration_s=duration_s, rest_s=1.0)), NO_CI)
    assert value(result, "movement_count") == 1
    assert value(result, "ldlj") == pytest.approx(MINIMUM_JERK_LDLJ, abs=0.5)
    assert value(result, "sparc") == pytest.approx(-1.40, abs=0.1)
    if duration_s == 1.0:
        assert value(result, "ldlj") == value(kinematics(hand_poses(reaches(1, 30.0, rest_s=1.0)), FIXED_WINDOW), "ldlj")


def test_the_jerk_of_a_slow_noisy_reach_is_the_reachs_not_the_noises():
    """A 4 s minimum-jerk reach with 0.3 mm white noise, over the reach's own samples: through the
    window on the movement's time scale its LDLJ stays within 0.1 of the clean reach's and 0.5 of
    the closed form; through the fixed 0.5 s window the noise's jerk puts it 2 below."""
    reach, dt = reaches(1, 30.0, duration_s=4.0, rest_s=1.0), 1 / 30.0
    start, stop = 30, 151  # the reach, rest to rest
    measured = np.ones(len(reach), dtype=bool)

    def ldlj(wrist, config):
        track = point_track(wrist, measured, dt, config)
        return motion.ldlj(movement_jerk(track, start, stop, dt, config), track.speed[start:stop], dt)

    clean = ldlj(reach, NO_CI)
    assert clean == pytest.approx(MINIMUM_JERK_LDLJ, abs=0.5)
    for seed in range(3):
        noisy = reach + np.random.default_rng(seed).normal(0.0, 0.0003, reach.shape)
        assert ldlj(noisy, NO_CI) == pytest.approx(clean, abs=0.1)
        assert ldlj(noisy, FIXED_WINDOW) < MINIMUM_JERK_LDLJ - 1.5


def test_a_slow_noisy_reach_through_the_whole_pipeline():
    """The same through segmentation: the noise moves the movement's ends to nearby speed minima
    (a shorter T reads smoother), so the tolerance is wider, but the fixed window is far off."""
    reach = reaches(1, 30.0, duration_s=4.0, rest_s=1.0)
    noisy = hand_poses(reach + np.random.default_rng(5).normal(0.0, 0.0003, reach.shape))
    assert value(kinematics(noisy, NO_CI), "movement_count") == 1
    assert value(kinematics(noisy, NO_CI), "ldlj") == pytest.approx(MINIMUM_JERK_LDLJ, abs=1.0)
    assert value(kinematics(noisy, FIXED_WINDOW), "ldlj") < MINIMUM_JERK_LDLJ - 1.5


def test_a_movements_jerk_is_the_whole_segments_fit():
    """movement_jerk fits only the movement and half a window either side: the same jerk as the
    Savitzky-Golay fit of the whole segment with that window, also for a movement at either end of
    its segment and one shorter than half the window."""
    from scipy.signal import savgol_filter

    reach, dt = reaches(2, 30.0, duration_s=3.0, rest_s=0.5), 1 / 30.0
    wrist = reach + np.random.default_rng(1).normal(0.0, 0.0002, reach.shape)
    n = len(wrist)
    # Fractions that give these stretches windows longer than the smoothing window and shorter than the segment.
    for fraction, start, stop in ((1.0, 15, 106), (1.0, 3, 60), (3.0, 0, 10), (3.0, n - 8, n), (3.0, 100, 104)):
        config = KinematicsConfig(resamples=0, movement_jerk_fraction=fraction)
        track = point_track(wrist, np.ones(n, dtype=bool), dt, config)
        window = movement_window(track, start, stop, dt, config)
        assert 15 < window < n
        whole = savgol_filter(track.position, window, 3, deriv=3, delta=dt, axis=0, mode="interp")
        np.testing.assert_allclose(movement_jerk(track, start, stop, dt, config), whole[start:stop], rtol=1e-9, atol=1e-12)


def test_jerkier_movement_scores_less_smooth():
    smooth = kinematics(hand_poses(reaches(1, 30.0)), NO_CI)
    wobble = reaches(1, 30.0)
    wobble[:, 1] = 0.01 * np.sin(2 * np.pi * 3 * np.arange(len(wobble)) / 30.0)  # 3 Hz sub-movements
    jerky = kinematics(hand_poses(wobble), NO_CI)
    assert value(jerky, "ldlj") < value(smooth, "ldlj") - 1
    assert value(jerky, "sparc") < value(smooth, "sparc")


def test_smoothness_is_the_movements_not_the_rests():
    """SPARC and LDLJ are defined per movement (Balasubramanian et al. 2015): rests between the
    reaches add duration but no movement, and do not make the recording score less smooth."""
    result = kinematics(hand_poses(reaches(3, 30.0, rest_s=1.5)), NO_CI)
    assert value(result, "movement_count") == 3
    assert value(result, "ldlj") == pytest.approx(value(result, "ldlj_movement_mean"), abs=0.05)  # three equal reaches
    assert value(result, "ldlj") == pytest.approx(MINIMUM_JERK_LDLJ, abs=0.5)
    assert value(result, "sparc") == pytest.approx(-1.40, abs=0.1)


def test_a_still_hand_has_no_smoothness_figures():
    """The sub-millimetre jitter of a still hand is no movement: no ldlj or sparc, and a note says why."""
    wrist = still(150) + np.random.default_rng(3).normal(0.0, 0.0005, (150, 3))
    result = kinematics(hand_poses(wrist), NO_CI)
    assert value(result, "movement_count") == 0
    assert not [r for r in result.rows if r.metric in ("ldlj", "sparc")]
    assert result.notes == ["right: no movement (the wrist never above 0.05 m/s for 0.15 s); ldlj and sparc, defined per movement, are left out"]


@pytest.mark.parametrize("count", [1, 3, 6])
def test_separated_reaches_are_as_many_movements(count):
    result = kinematics(hand_poses(reaches(count, 30.0)), NO_CI)
    assert value(result, "movement_count") == count
    assert value(result, "economy_of_motion") == pytest.approx(count if count % 2 else float("nan"), rel=0.02, nan_ok=True)


def test_a_movement_lasts_the_minimum_duration_before_its_ends_move():
    """min_movement_s is judged on the detected movement (above the start speed until below the
    end speed), not on its bell after the ends move out to the speed minima: a reach that the
    recording's end cuts 0.1 s after it passes the start speed is no movement, though its slow
    start lasts long; cut 0.3 s later, it is one."""
    reach = reaches(1, 30.0)  # 0.7 s rest (21 frames), then the reach passes 0.05 m/s at about frame 23
    assert value(kinematics(hand_poses(reach[:26]), NO_CI), "movement_count") == 0
    assert value(kinematics(hand_poses(reach[:32]), NO_CI), "movement_count") == 1


def wrist_movements(wrist, config=NO_CI):
    """The wrist's speed [N] and its movements [(start, stop)], as movement_count segments them."""
    dt = 1 / 30.0
    track = point_track(wrist, np.ones(len(wrist), dtype=bool), dt, config)
    return track.speed, motion.movements(track.speed, track.in_segment, dt, config)


# A bell to 0.2 m/s, after which the speed falls slowly through 2.8-2.4 cm/s (between the idle and
# the end speed) before the hand stops; WOBBLE rises by about 0.1 cm/s on the way.
BELL = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.2), (1.5, 0.028), (2.0, 0.025)]
TAIL = [(2.7, 0.024), (3.4, 0.0), (4.5, 0.0)]
WOBBLE, FLAT = BELL + [(2.35, 0.0272)] + TAIL, BELL + [(2.35, 0.0245)] + TAIL


def test_a_small_wobble_on_the_falling_side_does_not_end_the_movement():
    """A speed minimum is a movement's end only where the speed rises out of it by more than
    movement_minimum_prominence of the peak speed (1 cm/s here): a 0.1 cm/s wobble in the falling
    speed leaves the movement as it is without it; were every minimum an end, it would cut it there."""
    speed, found = wrist_movements(from_speed(WOBBLE, 30.0))
    low = 45 + int(np.argmin(speed[45:75]))  # the wobble's valley, and the rise after it
    rise = speed[low : low + 20].max() - speed[low]
    assert speed[low] > NO_CI.idle_speed and 0.0008 < rise < 0.0015
    assert found == wrist_movements(from_speed(FLAT, 30.0))[1]
    assert len(found) == 1 and found[0][1] > low + 20  # on to where the hand stops
    every_minimum = KinematicsConfig(resamples=0, movement_minimum_prominence=0.0)
    assert wrist_movements(from_speed(WOBBLE, 30.0), every_minimum)[1] == [(found[0][0], low + 1)]


@pytest.mark.parametrize("drift_speed, valley_speed", [(0.04, 0.023), (0.015, 0.005)])
def test_a_reach_followed_by_a_slow_drift_ends_where_the_drift_begins(drift_speed, valley_speed):
    """After a bell to 0.2 m/s the hand slows to a valley and drifts on, under the start speed:
    faster than the idle speed (the speed rises out of the valley by 1.7 cm/s, more than the 1 cm/s
    margin) or slower (the valley is idle). The movement ends at the valley: the drift is not part
    of the reach's bell."""
    knots = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.2), (1.6, valley_speed), (2.2, drift_speed), (4.0, drift_speed), (4.5, 0.0), (5.5, 0.0)]
    speed, found = wrist_movements(from_speed(knots, 30.0))
    valley = 30 + int(np.argmin(speed[30:66]))
    assert found == [(found[0][0], valley + 1)]
    assert speed[valley + 1 :].max() > speed[valley] + 0.005  # the drift is there, and it is left out


@pytest.mark.parametrize("pause_speed", [0.0, 0.025])
def test_two_reaches_separated_by_a_pause_are_two_movements(pause_speed):
    """Two bells to 0.2 m/s with a 0.5 s pause between them, the hand still or slowed to 2.5 cm/s
    (above the idle speed): two movements, the pause's valley between them."""
    knots = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.2), (1.5, pause_speed), (2.0, pause_speed), (2.5, 0.2), (3.0, 0.0), (4.0, 0.0)]
    speed, found = wrist_movements(from_speed(knots, 30.0))
    assert len(found) == 2
    (_, first_stop), (second_start, _) = found
    assert first_stop <= second_start and 45 <= first_stop - 1 and second_start <= 60  # both ends in the pause
    if pause_speed > 0:  # one valley between the bells: the first ends at it, the second starts after it
        assert first_stop == second_start == 46 + int(np.argmin(speed[46:60])) + 1


def test_a_still_hand_is_idle_all_the_time():
    result = kinematics(hand_poses(still(150)), NO_CI)
    assert value(result, "idle_time") == pytest.approx(150 / 30.0)
    assert value(result, "movement_count") == 0
    assert value(result, "path_length") == pytest.approx(0.0, abs=1e-12)
    assert value(result, "working_volume_hull") == 0.0


def test_idle_time_of_reaches_is_the_rests():
    fps = 30.0
    result = kinematics(hand_poses(reaches(2, fps, rest_s=1.0)), NO_CI)
    rests = 3 * 1.0  # before, between and after
    assert value(result, "idle_time") == pytest.approx(rests, rel=0.15)  # the reaches' slow ends are idle too


def test_a_10_hz_tremor_is_in_the_tremor_band():
    fps = 60.0
    t = np.arange(240) / fps
    wrist = still(240) + 0.002 * np.sin(2 * np.pi * 10 * t)[:, None] * np.array([1.0, 0.0, 0.0])
    result = kinematics(hand_poses(wrist, fps=fps), NO_CI)
    assert value(result, "tremor_band_power") > 0.95
    slow = still(240) + 0.02 * np.sin(2 * np.pi * 1 * t)[:, None] * np.array([1.0, 0.0, 0.0])
    assert value(kinematics(hand_poses(slow, fps=fps), NO_CI), "tremor_band_power") < 0.05


def test_grip_and_flexion_of_a_rigid_hand_do_not_change():
    result = kinematics(hand_poses(circle(90, 30.0, 0.1, 2.0)), NO_CI)
    assert value(result, "grip_aperture_range", point="thumb_index") == pytest.approx(0.0, abs=1e-12)
    assert value(result, "grip_cycles", point="thumb_index") == 0
    assert value(result, "flexion_range", point="index_pip") == pytest.approx(0.0, abs=1e-6)


def test_grip_cycles_count_openings():
    from kinematic_scenes import HAND_OFFSETS

    poses = hand_poses(still(150))
    opening = 0.02 * (1 - np.cos(2 * np.pi * np.arange(150) / 30.0)) / 2  # 5 open/close cycles
    direction = (HAND_OFFSETS[8] - HAND_OFFSETS[4]) / np.linalg.norm(HAND_OFFSETS[8] - HAND_OFFSETS[4])
    poses.joints[:, 0, 8] += opening[:, None] * direction
    assert value(kinematics(poses, NO_CI), "grip_cycles", point="thumb_index") in (4, 5)  # a peak at an end is no cycle


def test_bimanual_metrics_of_mirrored_hands():
    fps = 30.0
    right = reaches(2, fps)
    left = right * np.array([-1.0, 1.0, 1.0]) + np.array([-0.4, 0.0, 0.0])
    result = kinematics(hand_poses(np.stack([right, left], axis=1), fps=fps), NO_CI)
    assert value(result, "speed_correlation", hand="both") == pytest.approx(1.0, abs=1e-9)
    assert value(result, "path_length_ratio", hand="both") == pytest.approx(1.0, abs=1e-9)
    assert value(result, "both_moving_time", hand="both") > 1.0
    assert value(result, "inter_hand_distance_mean", hand="both") > 0.4


def test_windows_tile_the_recording():
    result = kinematics(hand_poses(circle(300, 30.0, 0.1, 2.0)), KinematicsConfig(window_s=4.0, resamples=0))
    lengths = value(result, "path_length", whole=False)
    assert len(lengths) == 3  # 4 s, 4 s, 2 s
    assert sum(lengths) == pytest.approx(value(result, "path_length"), rel=1e-9)
    bounds = sorted({(r.window_start_s, r.window_end_s) for r in result.rows})
    assert bounds == [(0.0, 4.0), (0.0, 10.0), (4.0, 8.0), (8.0, 10.0)]


def test_a_short_gap_is_bridged_and_a_long_one_splits():
    wrist = circle(300, 30.0, 0.1, 2.0)
    short, long = wrist.copy(), wrist.copy()
    short[100:102] = np.nan  # 2 frames: bridged
    long[100:130] = np.nan  # 1 s: two segments
    full = value(kinematics(hand_poses(wrist), NO_CI), "path_length")
    assert value(kinematics(hand_poses(short), NO_CI), "path_length") == pytest.approx(full, rel=1e-3)
    split = kinematics(hand_poses(long), NO_CI)
    assert value(split, "path_length") == pytest.approx(full * 270 / 300, rel=1e-2)  # not interpolated across
    assert any("2 segments" in note for note in split.notes), split.notes
    track = point_track(hand_poses(long).joints[:, 0, 0], hand_poses(long).valid[:, 0, 0], 1 / 30.0, KinematicsConfig())
    assert np.all(np.isnan(track.velocity[100:130])) and np.all(track.segment[100:130] == -1)
