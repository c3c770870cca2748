"""Does each camera's video fit its calibration? A check of the detections against the rig.

Videos given in the wrong order, or one camera's detections displaced, are accepted by every
estimator: the solvers explain the misfit as best they can (swapping two same-size videos of
the sample clip moved the 3D hands by a median 21 mm and raised the reprojection error from
0.5 to 5.2 px, with no error). This module measures, per camera, how well its detections agree
with the other cameras' through the rig's geometry, and names a camera that does not fit.

Two figures per camera, both in *hand sizes* (each residual divided by the diagonal of the
hand's joints in that view and frame), so that one scale fits a webcam and a 4K camera, a far
camera and a near one, and noise that grows with the hand's size in pixels:

- the *transfer* residual: the median over the camera's joints of the distance between its
  detection and the joint triangulated from the OTHER cameras (the robust weighted DLT,
  leave-one-out) and projected into it. It sees any displacement, but needs three cameras,
  and its leave-one-out points are only right while most of the others are;
- the *partner* residual: the median epipolar distance between the camera's joints and the
  same joints in its best-agreeing other camera. Two cameras are enough and half of a rig
  may be wrong, but it is blind to a displacement along the epipolar lines.

The thresholds come from the data's own spread, never from pixel constants (defaults chosen
on a simulator do not transfer). The rig's *agreement* is the lower quartile over cameras of
the partner residuals (so half of a 4-camera rig may be wrong and still leave it right); a
camera's partner ratio is its partner residual over the agreement, its transfer ratio its
transfer residual over TRANSFER_SPREAD x the agreement, and its ratio the larger of the two:
up to FIT_RATIO it fits, beyond it does not fit (a warning), beyond OFF_RATIO it is far off
(the command line refuses).

A wrong camera drags the others' figures while it is in (their leave-one-out points, the
agreement), so the worst camera is taken out and the rest measured again without it, until
the worst fits or 2 cameras are left; a camera its partners disown goes before one named by
its transfer ratio alone (the partner figure is the one a wrong camera drags least). So:

- 2 cameras: nothing to compare with; the report says the check needs 3 and decides nothing;
- 3 cameras: a camera whose two partners agree with each other and not with it is named; one
  named by its transfer ratio alone is named with a note that which camera it is cannot be
  told for sure (a displaced camera drags the other two's leave-one-out points as much);
- two cameras in mirror-symmetric places swapped (opposite each other at one height) fit a
  mirrored scene nearly as well: they may go unnoticed or the wrong cameras be named.

Measured (tests/estimators/test_consistency.py): on the real 4-camera recording every
camera's ratio is under 3.2 (under 3.4 in its 3-camera parts); on the simulated operating room
(L0-L2, 90 frames, 12 cameras and 4) clean cameras reach 3.8 (far cameras see small hands,
whose noise is larger in hand sizes), two swapped cameras 8-41, a camera shifted by three
quarters of a hand 16-30 (by half a hand: 11-17 with 12 cameras); the sample clip with its
first two videos swapped (the finding above): 19 and 10.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .camera import Rig
from .config import EstimatorConfig
from .prepare import undistorted_observations
from .triangulation import triangulate_robust
from .types import Detections

# Fewer shared joints than this say nothing about a camera or a pair.
MIN_JOINTS = 20
# A hand's size is measured on at least this many of its joints in a view and frame.
MIN_HAND_JOINTS = 5
# At most this many frames are checked (evenly spaced): medians settle long before.
MAX_FRAMES = 100
# On clean data a camera's transfer residual is 1.3-6 x the rig's agreement (it carries every
# other camera's noise in both image directions, the epipolar distance one direction of two
# cameras' noise): it is measured against TRANSFER_SPREAD x the agreement.
TRANSFER_SPREAD = 2.0
# How far above its reference a camera's figure may be: up to FIT_RATIO it fits; up to
# OFF_RATIO it does not fit (a warning); beyond, it is far off (the command line refuses).
FIT_RATIO = 5.0
OFF_RATIO = 10.0


def _fundamental(rig: Rig, i: int, j: int) -> np.ndarray:
    """[3, 3] F with x_j^T F x_i = 0 for undistorted pixels of cameras i and j."""
    a, b = rig[i], rig[j]
    R = b.R @ a.R.T
    t = b.t - R @ a.t
    cross = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return np.linalg.inv(b.K).T @ cross @ R @ np.linalg.inv(a.K)


def _line_distance(lines: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """[N, 3] lines, [N, 2] pixels -> [N] distances in px."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(lines[:, 0] * pixels[:, 0] + lines[:, 1] * pixels[:, 1] + lines[:, 2]) / np.hypot(lines[:, 0], lines[:, 1])


def hand_sizes(pixels: np.ndarray) -> np.ndarray:
    """[..., 21, 2] pixels (NaN = missing) -> [...] the diagonal of the joints' bounding box in
    px (NaN with fewer than MIN_HAND_JOINTS joints)."""
    observed = np.isfinite(pixels).all(axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN hands: missing, expected
        extent = np.nanmax(pixels, axis=-2) - np.nanmin(pixels, axis=-2)
    size = np.hypot(extent[..., 0], extent[..., 1])
    return np.where((observed.sum(axis=-1) >= MIN_HAND_JOINTS) & (size > 0), size, np.nan)


def _observations(rig: Rig, detections: Detections, config: EstimatorConfig):
    """Undistorted pixels [C, N, 2], confidences [C, N] and hand sizes [C, N] (N = frames x
    hands x joints, at most MAX_FRAMES frames), unused joints NaN / 0."""
    if tuple(detections.cameras) != rig.names:
        detections = detections.select_cameras(rig.names)
    T = len(detections)
    frames = np.unique(np.linspace(0, T - 1, min(T, MAX_FRAMES)).round().astype(int)) if T else np.zeros(0, int)
    pixels, confidence = undistorted_observations(rig, detections.keypoints[frames], detections.confidence[frames], config)
    sizes = np.broadcast_to(hand_sizes(pixels)[..., None], confidence.shape)  # [T, C, H, 21]
    usable = (confidence > 0) & np.isfinite(sizes)
    C = len(rig)
    pixels = np.moveaxis(np.where(usable[..., None], pixels, np.nan), 1, 0).reshape(C, -1, 2)
    confidence = np.moveaxis(np.where(usable, confidence, 0.0), 1, 0).reshape(C, -1)
    sizes = np.moveaxis(np.where(usable, sizes, np.nan), 1, 0).reshape(C, -1)
    return pixels, confidence, sizes


def pair_residuals(rig: Rig, pixels: np.ndarray, confidence: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """[C, C] median symmetric epipolar distance in hand sizes over the joints both cameras see
    (NaN on the diagonal and for pairs sharing fewer than MIN_JOINTS joints)."""
    C = len(rig)
    residuals = np.full((C, C), np.nan)
    for i in range(C):
        for j in range(i + 1, C):
            both = (confidence[i] > 0) & (confidence[j] > 0)
            if both.sum() < MIN_JOINTS:
                continue
            F = _fundamental(rig, i, j)
            xi = np.c_[pixels[i, both], np.ones(both.sum())]
            xj = np.c_[pixels[j, both], np.ones(both.sum())]
            in_j = _line_distance(xi @ F.T, pixels[j, both]) / sizes[j, both]
            in_i = _line_distance(xj @ F, pixels[i, both]) / sizes[i, both]
            residuals[i, j] = residuals[j, i] = float(np.median(0.5 * (in_i + in_j)))
    return residuals


def transfer_residuals(rig: Rig, pixels: np.ndarray, confidence: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """[C] per camera, the median distance in hand sizes between its joints and the joints the
    other cameras triangulate (robust DLT) projected into it; NaN with fewer than 3 cameras or
    MIN_JOINTS joints. A joint triangulated behind the camera counts as infinitely far."""
    C = len(rig)
    residuals = np.full(C, np.nan)
    if C < 3:
        return residuals
    for c in range(C):
        others = [k for k in range(C) if k != c]
        # Only the joints this camera sees and two others could triangulate: the rest cost time.
        wanted = (confidence[c] > 0) & ((confidence[others] > 0).sum(axis=0) >= 2)
        if wanted.sum() < MIN_JOINTS:
            continue
        rest = rig.subset(rig.names[k] for k in others)
        tri = triangulate_robust(rest, pixels[others][:, wanted], confidence[others][:, wanted], min_confidence=1e-12)
        if tri.valid.sum() < MIN_JOINTS:
            continue
        projected = rig[c].project_undistorted(tri.points[tri.valid])
        distance = np.linalg.norm(projected - pixels[c, wanted][tri.valid], axis=-1) / sizes[c, wanted][tri.valid]
        residuals[c] = float(np.median(np.where(np.isfinite(distance), distance, np.inf)))
    return residuals


@dataclass(frozen=True)
class CameraFit:
    """One camera's figures: partner and transfer residuals in hand sizes (NaN: not measured),
    their ratios to the rig's agreement, ``ratio`` the larger and ``verdict`` "fits", "does not
    fit" or "far off" ("not measured" when neither could be measured)."""

    name: str
    partner: float
    transfer: float
    partner_ratio: float
    transfer_ratio: float

    @property
    def ratio(self) -> float:
        return float(np.nanmax([self.partner_ratio, self.transfer_ratio, -np.inf]))

    @property
    def verdict(self) -> str:
        if not np.isfinite(self.ratio):
            return "not measured"
        if self.ratio > OFF_RATIO:
            return "far off"
        return "does not fit" if self.ratio > FIT_RATIO else "fits"

    @property
    def by_partner(self) -> bool:
        """Whether the partner ratio is the larger (the camera is named by its partners)."""
        return bool(np.nan_to_num(self.partner_ratio, nan=-1.0) >= np.nan_to_num(self.transfer_ratio, nan=-1.0))

    def describe(self) -> str:
        """"camera 'cam2' is far off: ..." with the figure that says so."""
        figure = (
            f"its best-agreeing other camera misses it by {self.partner:.3g} hand sizes (epipolar)"
            if self.by_partner
            else f"the other cameras place its joints {self.transfer:.3g} hand sizes away"
        )
        verb = "is far off" if self.verdict == "far off" else self.verdict
        return f"camera {self.name!r} {verb}: {figure}, {self.ratio:.1f} x the rig's own agreement"


@dataclass(frozen=True)
class ConsistencyReport:
    """Every camera's :class:`CameraFit` in rig order; ``pairs`` [C, C] the pair residuals in
    hand sizes; ``reference`` the rig's agreement (all cameras) in hand sizes; ``note`` what the
    check could not decide (2 cameras, 3 cameras), or None."""

    cameras: tuple[CameraFit, ...]
    pairs: np.ndarray
    reference: float
    note: str | None = None

    @property
    def misfits(self) -> tuple[CameraFit, ...]:
        """The cameras that do not fit or are far off, worst first."""
        bad = [c for c in self.cameras if c.verdict in ("does not fit", "far off")]
        return tuple(sorted(bad, key=lambda c: -c.ratio))

    @property
    def far_off(self) -> bool:
        return any(c.verdict == "far off" for c in self.cameras)

    def messages(self) -> list[str]:
        """One line per misfit (worst first), then the note where it applies to them."""
        lines = [c.describe() for c in self.misfits]
        if lines and self.note:
            lines.append(self.note)
        return lines


def _fits(rig: Rig, observations, pairs: np.ndarray, active: list[int]) -> tuple[dict[int, CameraFit], float]:
    """The active cameras' figures among themselves, and the rig's agreement they are measured by."""
    among = pairs[np.ix_(active, active)]
    partner = np.min(np.where(np.isnan(among), np.inf, among), axis=1)
    partner = np.where(np.isfinite(partner), partner, np.nan)
    measured = partner[np.isfinite(partner)]
    reference = float(np.percentile(measured, 25)) if measured.size else float("nan")
    pixels, confidence, sizes = (a[active] for a in observations)
    transfer = transfer_residuals(rig.subset(rig.names[c] for c in active), pixels, confidence, sizes)
    scale = reference if reference > 0 else np.nan
    partner_ratio, transfer_ratio = partner / scale, transfer / (TRANSFER_SPREAD * scale)
    fits = {
        c: CameraFit(rig.names[c], float(partner[k]), float(transfer[k]), float(partner_ratio[k]), float(transfer_ratio[k]))
        for k, c in enumerate(active)
    }
    return fits, reference


def check_consistency(rig: Rig, detections: Detections, config: EstimatorConfig | None = None) -> ConsistencyReport:
    """How well each camera's detections fit the other cameras' through the rig (module
    docstring). Detections' cameras are matched to the rig by name. ``config``: its
    ``min_confidence`` and ``wrist_confidence`` pick the joints used (default EstimatorConfig())."""
    observations = _observations(rig, detections, config or EstimatorConfig())
    pairs = pair_residuals(rig, *observations)
    C = len(rig)
    if C < 3:
        nan = float("nan")
        fits = tuple(CameraFit(name, nan, nan, nan, nan) for name in rig.names)
        note = "the check needs 3 cameras or more: with 2, either camera could be the one that does not fit"
        return ConsistencyReport(fits, pairs, nan, note)
    active = list(range(C))
    latest, reference = _fits(rig, observations, pairs, active)
    found: dict[int, CameraFit] = {}
    note = None
    # The worst camera out, then the others measured again without it: a wrong camera drags
    # the others' figures (their leave-one-out points, the rig's agreement) while it is in.
    # Cameras its partners disown go first: that figure is the one a wrong camera drags least.
    while len(active) >= 3:
        disowned = [c for c in active if latest[c].partner_ratio > FIT_RATIO]
        worst = max(disowned or active, key=lambda c: np.nan_to_num(latest[c].ratio, nan=-np.inf))
        if latest[worst].verdict not in ("does not fit", "far off"):
            break
        found[worst] = latest[worst]
        if len(active) == 3 and not latest[worst].partner_ratio > FIT_RATIO:
            note = (
                f"camera {rig.names[worst]!r} was named among 3 cameras by how far the others place its joints, but a camera "
                "that does not fit drags the others' figures too: which one it is cannot be told for sure"
            )
        active.remove(worst)
        latest.update(_fits(rig, observations, pairs, active)[0])
    fits = tuple(found.get(c, latest[c]) for c in range(C))
    return ConsistencyReport(fits, pairs, reference, note)
