"""Each metric in a sentence a surgeon-educator can read (docs/kinematics.md has the exact
definitions and references); the units are the kinematics table's (``UNITS``); a test checks that every metric has one."""

from __future__ import annotations

DEFINITIONS = {
    "duration": "Time the wrist was tracked.",
    "path_length": "Distance travelled.",
    "economy_of_motion": "Path length over the straight-line distance from start to end (1 = straight; higher = more wandering).",
    "working_volume_hull": "Volume of the space the wrist moved through (convex hull).",
    "working_volume_ellipsoid": "Volume of the ellipsoid that holds 95% of the wrist's positions.",
    "depth_range": "Extent of the wrist's motion along the world's z axis.",
    "mean_speed": "Average speed.",
    "peak_speed": "Highest speed.",
    "rms_acceleration": "Root mean square acceleration: how hard the motion speeds up and slows down.",
    "rms_jerk": "Root mean square jerk (change of acceleration): abruptness of the motion.",
    "movement_count": "Number of separate movements (speed above 5 cm/s, ending under 3 cm/s), as marked on the timeline.",
    "idle_time": "Time the wrist was still (speed under 2 cm/s), shaded grey on the timeline.",
    "ldlj": "Log dimensionless jerk of the movements (rests left out), weighted by duration: smoothness; closer to 0 is smoother (an ideal reach: -5.3).",
    "sparc": "Spectral arc length of the movements' speed (rests left out), weighted by duration: smoothness; closer to 0 is smoother (an ideal reach: -1.4).",
    "ldlj_movement_mean": "Log dimensionless jerk of each movement, averaged over the movements.",
    "sparc_movement_mean": "Spectral arc length of each movement, averaged over the movements.",
    "tremor_band_power": "Share of the wrist's motion spectrum in the 8-12 Hz band of physiological tremor.",
    "grip_aperture_mean": "Average distance between the thumb tip and the index tip.",
    "grip_aperture_range": "Widest minus narrowest thumb-to-index distance.",
    "grip_cycles": "Number of open/close cycles of the grip (changes of at least 1 cm).",
    "flexion_mean": "Average bend of the joint (0 = straight).",
    "flexion_range": "Range of the joint's bend (5th to 95th percentile).",
    "speed_correlation": "Correlation of the two wrists' speeds (1: they move together).",
    "both_moving_time": "Time both hands moved at once.",
    "inter_hand_distance_mean": "Average distance between the wrists.",
    "path_length_ratio": "Left wrist's path length over the right's.",
}
