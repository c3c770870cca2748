"""The motion metrics themselves, each on arrays of one point (or one hand) and one stretch of
time; docs/kinematics.md defines each with its unit. Samples are on a uniform grid of period
``dt`` s; a ``mask`` [N] selects the samples of the window that lie in a segment.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import find_peaks, welch
from scipy.spatial import ConvexHull, QhullError
from scipy.stats import chi2

from ..skeleton import FINGERS
from .config import KinematicsConfig, KinematicsError
from .trajectory import runs


def _flexion_joints() -> dict[str, tuple[int, int, int]]:
    """Each finger joint's (proximal, joint, distal) indices: MCP, PIP and DIP (the thumb's MCP and
    IP), the MCPs between the wrist-to-MCP bone and the proximal phalanx."""
    joints = {}
    for finger, chain in FINGERS.items():
        names = ("mcp", "ip") if finger == "thumb" else ("mcp", "pip", "dip")
        chain = chain if finger == "thumb" else (0, *chain)
        for k, name in enumerate(names):
            joints[f"{finger}_{name}"] = chain[k : k + 3]
    return joints


# Flexion is measured at these joints, each between the bone into it and the bone out of it.
FLEXION_JOINTS = _flexion_joints()
THUMB_TIP, INDEX_TIP = 4, 8


def path_length(speed: np.ndarray, mask: np.ndarray, dt: float) -> float:
    """Distance travelled, m: the integral of the smoothed speed (Oropesa et al., Surg Innov 2013;
    from the speed rather than summed raw displacements, which noise inflates)."""
    return float(np.sum(speed[mask]) * dt)


def economy_of_motion(length: float, position: np.ndarray, mask: np.ndarray) -> float:
    """Path length over the net displacement from the first to the last sample (>= 1; ICSAD's
    economy of motion). NaN where the net displacement is under 1 mm (a return to the start)."""
    idx = np.flatnonzero(mask)
    if len(idx) < 2:
        return float("nan")
    net = float(np.linalg.norm(position[idx[-1]] - position[idx[0]]))
    return length / net if net >= 1e-3 else float("nan")


def hull_volume(points: np.ndarray) -> float:
    """Volume of the convex hull of [K, 3] points, m^3 (0 for fewer than 4 or coplanar points)."""
    if len(points) < 4:
        return 0.0
    try:
        return float(ConvexHull(points).volume)
    except QhullError:  # coplanar or collinear: no volume
        return 0.0


def ellipsoid_volume(points: np.ndarray, level: float = 0.95) -> float:
    """Volume of the ellipsoid holding ``level`` of a Gaussian fitted to [K, 3] points, m^3:
    4/3 pi sqrt(det S) chi2_3(level)^(3/2)."""
    if len(points) < 4:
        return 0.0
    det = max(float(np.linalg.det(np.cov(points, rowvar=False))), 0.0)
    return float(4.0 / 3.0 * np.pi * np.sqrt(det) * chi2.ppf(level, 3) ** 1.5)


def depth_range(points: np.ndarray) -> float:
    """Extent of [K, 3] points along the world z axis, m (Oropesa et al. 2013's depth)."""
    return float(np.ptp(points[:, 2])) if len(points) else float("nan")


def rms(vectors: np.ndarray, mask: np.ndarray) -> float:
    """Root mean square norm of [N, 3] vectors over the masked samples."""
    return float(np.sqrt(np.mean(np.sum(vectors[mask] ** 2, axis=-1)))) if np.any(mask) else float("nan")


def movements(speed: np.ndarray, mask: np.ndarray, dt: float, config: KinematicsConfig) -> list[tuple[int, int]]:
    """Sub-movements, [(start, stop)] sample ranges within one run of mask each: a movement starts
    when the speed rises above movement_on_speed and lasts until it falls below
    movement_off_speed (hysteresis, so noise around one threshold does not split a movement), and
    counts if that lasts at least min_movement_s (the minimum duration of a detected movement,
    judged before its ends move: a blip of noise, or the first frames of a movement that the
    recording's end cuts off, is not one however slow its flanks); then its ends are moved out to
    the prominent speed minima on either side (``boundary_minimum``), so that it holds the whole
    bell of the speed (onset and offset at the minima, as in Rohrer et al., J Neurosci 2002):
    smoothness measures change a lot when a movement's ends are cut."""
    found = []
    min_len = max(int(round(config.min_movement_s / dt)), 1)
    for a, b in runs(mask):
        crossings, moving, start = [], False, a
        for i in range(a, b):
            if not moving and speed[i] > config.movement_on_speed:
                moving, start = True, i
            elif moving and speed[i] < config.movement_off_speed:
                moving = False
                crossings.append((start, i))
        if moving:
            crossings.append((start, b))
        crossings = [(start, stop) for start, stop in crossings if stop - start >= min_len]
        floor = a
        for k, (start, stop) in enumerate(crossings):
            ceiling = crossings[k + 1][0] if k + 1 < len(crossings) else b
            margin = config.movement_minimum_prominence * float(np.max(speed[start:stop]))
            start -= boundary_minimum(speed[floor : start + 1][::-1], margin, config.idle_speed)
            stop += boundary_minimum(speed[stop - 1 : ceiling], margin, config.idle_speed)
            found.append((start, stop))
            floor = stop
    return found


def boundary_minimum(outward: np.ndarray, margin: float, idle_speed: float) -> int:
    """Where a movement ends, as an offset into ``outward`` [K], the speeds from its last detected
    sample outwards (towards the neighbouring movement or the segment's end; reversed for its
    start): the first speed minimum that is under ``idle_speed`` (the hand is idle there) or that
    the speed does not fall below by more than ``margin`` m/s before it rises above it by more than
    ``margin`` (the peak-valley criterion with a dead band: a valley counts once the speed moves
    away from it by more than the band, upwards). A wobble within the band on the falling side is
    passed; a pause, a slow drift, or the next movement rising out of the valley ends the movement
    there, and so does a rest, whose noise would otherwise lead the end on to its lowest sample."""
    k = 0
    while True:
        while k + 1 < len(outward) and outward[k + 1] < outward[k]:
            k += 1  # down to the next minimum
        if outward[k] < idle_speed:
            return k
        beyond = np.flatnonzero(np.abs(outward[k + 1 :] - outward[k]) > margin)
        if len(beyond) == 0 or outward[k + 1 + beyond[0]] > outward[k]:
            return k  # the speed rises out of this valley (or stays in the band): a boundary
        k += 1 + int(beyond[0])  # it falls further: the minimum was a wobble


def idle_time(speed: np.ndarray, mask: np.ndarray, dt: float, config: KinematicsConfig) -> float:
    """Time with the speed under idle_speed, s."""
    return float(np.sum(speed[mask] < config.idle_speed) * dt)


def ldlj(jerk: np.ndarray, speed: np.ndarray, dt: float) -> float:
    """Log dimensionless jerk of one movement: -ln( T^3 / v_peak^2 * integral |d3x/dt3|^2 dt ),
    T its duration (Hogan & Sternad, J Mot Behav 2009; the velocity-peak form recommended by
    Balasubramanian et al., J NeuroEng Rehabil 2015, eq. 3). jerk [K, 3] m/s^3, speed [K] m/s.
    A minimum-jerk reach gives -ln(204.8) = -5.32; less smooth movements are more negative."""
    duration = len(speed) * dt
    peak = float(np.max(speed))
    integral = float(np.sum(jerk**2) * dt)
    if peak <= 0 or integral <= 0:
        return float("nan")
    return float(-np.log(duration**3 / peak**2 * integral))


def sparc(speed: np.ndarray, dt: float, config: KinematicsConfig) -> float:
    """Spectral arc length of one speed profile [K] (Balasubramanian et al., IEEE TBME 2012 and
    J NeuroEng Rehabil 2015, after their reference code): the length of the curve of the
    peak-normalised Fourier magnitude over frequency normalised to the adaptive cut-off (the
    highest frequency up to sparc_cutoff_hz where the magnitude is still above sparc_amplitude).
    Dimensionless and negative; smoother movements are closer to 0 (a minimum-jerk reach: -1.40)."""
    nfft = int(2 ** (np.ceil(np.log2(len(speed))) + config.sparc_padding))
    freq = np.arange(nfft) / (nfft * dt)
    magnitude = np.abs(np.fft.fft(speed, nfft))
    if magnitude.max() <= 0:
        return float("nan")
    magnitude = magnitude / magnitude.max()
    keep = freq <= config.sparc_cutoff_hz
    freq, magnitude = freq[keep], magnitude[keep]
    above = np.flatnonzero(magnitude >= config.sparc_amplitude)
    freq, magnitude = freq[above[0] : above[-1] + 1], magnitude[above[0] : above[-1] + 1]
    if len(freq) < 2:
        return float("nan")
    return float(-np.sum(np.sqrt((np.diff(freq) / (freq[-1] - freq[0])) ** 2 + np.diff(magnitude) ** 2)))


def check_tremor_rate(dt: float, config: KinematicsConfig) -> None:
    """Refuse a frame rate whose Nyquist frequency does not reach above the tremor band."""
    if 0.5 / dt <= config.tremor_band_hz[1]:
        raise KinematicsError(
            f"the frame rate ({1 / dt:.3g} fps) is too low for tremor: the {config.tremor_band_hz[0]:g}-"
            f"{config.tremor_band_hz[1]:g} Hz band needs more than {2 * config.tremor_band_hz[1]:g} fps"
        )


def tremor_band_power(position: np.ndarray, mask: np.ndarray, dt: float, config: KinematicsConfig) -> float:
    """Share of the position spectrum's power (the mean removed, each axis summed) that lies in
    the tremor band, over the runs of ``mask`` at least min_tremor_s long (Welch's periodogram,
    2 s segments; after the band-power ratio used for physiological tremor, Elble, Mov Disord
    1998). position: [N, 3] m as estimated, not smoothed (smoothing removes tremor). NaN when no
    run is long enough."""
    check_tremor_rate(dt, config)
    low, high = config.tremor_band_hz
    band = total = 0.0
    for a, b in runs(mask):
        if (b - a) * dt < config.min_tremor_s:
            continue
        freq, power = welch(position[a:b], fs=1.0 / dt, nperseg=min(b - a, int(round(2.0 / dt))), axis=0, detrend="linear")
        power = power.sum(axis=-1)
        band += float(np.sum(power[(freq >= low) & (freq <= high)])) * (b - a)
        total += float(np.sum(power[1:])) * (b - a)  # DC (the mean) excluded
    return band / total if total > 0 else float("nan")


def flexion_angles(joints: np.ndarray) -> dict[str, np.ndarray]:
    """Flexion at each finger's MCP, PIP and DIP (thumb: MCP and IP), rad: the angle between the
    bone into the joint and the bone out of it (0 straight). joints: [N, 21, 3]; each [N]."""
    angles = {}
    for name, (a, b, c) in FLEXION_JOINTS.items():
        u, v = joints[:, b] - joints[:, a], joints[:, c] - joints[:, b]
        cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        angles[name] = np.arccos(np.clip(cos, -1.0, 1.0))
    return angles


def grip_aperture(joints: np.ndarray) -> np.ndarray:
    """[N] distance from the thumb tip to the index tip, m. joints: [N, 21, 3]."""
    return np.linalg.norm(joints[:, THUMB_TIP] - joints[:, INDEX_TIP], axis=-1)


def aperture_cycles(aperture: np.ndarray, mask: np.ndarray, config: KinematicsConfig) -> int:
    """Open/close cycles of the grip: aperture peaks at least aperture_prominence above the
    closings on both sides, counted within each run of mask."""
    count = 0
    for a, b in runs(mask & np.isfinite(aperture)):
        peaks, _ = find_peaks(aperture[a:b], prominence=config.aperture_prominence)
        count += len(peaks)
    return count
