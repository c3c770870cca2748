"""The parameters of the motion metrics (docs/kinematics.md) and the error of bad input."""

from __future__ import annotations

from dataclasses import dataclass


class KinematicsError(ValueError):
    """Poses that motion metrics cannot be computed from; the message says why."""


@dataclass(frozen=True)
class KinematicsConfig:
    window_s: float = 10.0
    """Length of the windows the metrics are also given over, s (the whole recording always is)."""
    window_step_s: float | None = None
    """Start-to-start step of the windows, s; None: the window length (windows that tile)."""
    smoothing_window_s: float = 0.5
    """Savitzky-Golay window for the derivatives, s (15 frames at 30 fps; chosen on the simulator,
    docs/kinematics.md: shorter windows let the estimators' sub-millimetre jitter into jerk)."""
    movement_jerk_fraction: float = 0.35
    """The Savitzky-Golay window for a movement's jerk (its LDLJ), as a fraction of the movement's
    own time scale, its equivalent minimum-jerk duration (trajectory.equivalent_duration); never
    shorter than smoothing_window_s, so it lengthens the window only for movements whose
    equivalent duration exceeds smoothing_window_s / movement_jerk_fraction (1.43 s). 0.35: the largest fraction with which a clean minimum-jerk
    reach of any duration keeps its LDLJ within 0.5 of the closed form (docs/kinematics.md, "The
    jerk of a slow movement"). 0: the smoothing window for every movement."""
    polyorder: int = 3
    """Savitzky-Golay polynomial order (at least 3: jerk is the third derivative)."""
    max_gap_s: float = 0.1
    """Longest gap bridged by linear interpolation, s; longer ones split the trajectory."""
    idle_speed: float = 0.02
    """Speed under which the hand is idle, m/s."""
    movement_on_speed: float = 0.05
    """Speed that starts a movement, m/s (hysteresis: it ends below movement_off_speed)."""
    movement_off_speed: float = 0.03
    """Speed that ends a movement, m/s."""
    movement_minimum_prominence: float = 0.05
    """A speed minimum ends a movement (its onset or offset) only where the hand is idle (under
    idle_speed) or the speed rises out of it by more than this fraction of the movement's peak
    speed before falling below it by as much (motion.boundary_minimum): a wobble within that band
    is passed. 0: every minimum ends it. Chosen on analytic reaches with added noise
    (docs/kinematics.md, "Prominent movement ends"; bench/movement_prominence.py)."""
    min_movement_s: float = 0.15
    """Shortest movement counted, s: from the speed's rise above movement_on_speed to its fall
    below movement_off_speed (or the segment's end), before the movement's ends move out."""
    sparc_cutoff_hz: float = 10.0
    """SPARC's largest cut-off frequency, Hz (Balasubramanian et al. 2015: 10 Hz)."""
    sparc_amplitude: float = 0.05
    """SPARC's adaptive cut-off: the spectrum's level, relative to its peak, where it ends."""
    sparc_padding: int = 4
    """SPARC's zero padding: the FFT length is 2^(ceil(log2 N) + padding)."""
    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    """Physiological tremor band, Hz."""
    min_tremor_s: float = 1.0
    """Shortest segment whose spectrum counts towards tremor, s."""
    aperture_prominence: float = 0.01
    """Grip aperture change that makes one open/close cycle, m."""
    resamples: int = 100
    """Monte Carlo draws of the measurement noise behind each confidence interval (0: no CIs)."""
    confidence: float = 0.95
    """Level of the confidence intervals."""
    seed: int = 0

    def __post_init__(self):
        positive = ("window_s", "smoothing_window_s", "idle_speed", "movement_on_speed", "movement_off_speed",
                    "sparc_cutoff_hz", "sparc_amplitude", "min_tremor_s", "aperture_prominence")  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise KinematicsError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.window_step_s is not None and not self.window_step_s > 0:
            raise KinematicsError(f"window_step_s must be > 0 or None, got {self.window_step_s!r}")
        if self.polyorder < 3:
            raise KinematicsError(f"polyorder must be at least 3 (jerk is a third derivative), got {self.polyorder}")
        if not 0 <= self.movement_minimum_prominence < 1:
            raise KinematicsError(f"movement_minimum_prominence must be in [0, 1), got {self.movement_minimum_prominence!r}")
        if self.max_gap_s < 0 or self.min_movement_s < 0 or self.resamples < 0 or self.movement_jerk_fraction < 0:
            raise KinematicsError("max_gap_s, min_movement_s, resamples and movement_jerk_fraction must be >= 0")
        if self.movement_off_speed > self.movement_on_speed:
            raise KinematicsError("movement_off_speed must not exceed movement_on_speed (hysteresis)")
        low, high = self.tremor_band_hz
        if not 0 < low < high:
            raise KinematicsError(f"tremor_band_hz must be (low, high) with 0 < low < high, got {self.tremor_band_hz!r}")
        if not 0 < self.confidence < 1:
            raise KinematicsError(f"confidence must be in (0, 1), got {self.confidence!r}")
