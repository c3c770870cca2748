"""Which 2D hand is which: hands associated across views and over time, for several people.

Each frame, every view reports a variable number of 2D hands in no particular order, each with
the detector's side label (often wrong: 2D models swap sides). :class:`HandAssociator` keeps 3D
hand tracks and, per frame:

1. predicts each track's joints (constant velocity of the hand as a whole) and matches each
   view's 2D hands to the tracks by reprojection distance, one Hungarian assignment per view
   (the cross-view tracking of Chen et al., CVPR 2020: 2D detections against tracked 3D);
   the distance is the confidence-weighted mean joint distance measured in metres at the
   track's depth, gated by ``association_gate_m``; the side label and the view's own 2D track
   id only break near-ties, as small extra costs;
2. leaves out a view's second 2D hand that fits a track already matched there (a duplicate
   detection of one hand), triangulates each matched track from its views and drops a view
   that then disagrees with the others;
3. clusters the 2D hands still unmatched across views by the distance between their joints'
   rays (confidence-weighted, all pairs at once; as Pose2Sim and EasyMocap associate people),
   grows each cluster by reprojection into the other views, and starts a tentative track
   from each cluster that triangulates into a plausible hand;
4. confirms a tentative track after ``track_confirm_frames`` consecutive triangulated frames
   (a one-frame phantom, or a bystander seen by one view, never gets there), and retires a
   track unseen for longer than ``max_gap_s``;
5. decides each track's side by the confidence-weighted vote of its views over time (a view
   whose model swapped the label still gives its keypoints to the right track) and pairs left
   and right tracks into people (see :meth:`HandAssociator._pair_people`).

Pure numpy/scipy geometry; everything per joint is vectorised, the Python loops run over views
and tracks. :func:`associate_recording` runs it over a whole recording, forward and then
backward in time, and :func:`stitch_fragments` joins what the two passes saw.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from .camera import Rig
from .config import EstimatorConfig
from .prepare import MIN_TRIANGULATED_JOINTS, effective_confidence
from .skeleton import DEFAULT_BONE_LENGTHS, NUM_JOINTS, bone_lengths
from .types import HAND_SIDES, FrameDetections

# A 2D hand is compared with a track only on at least this many joints both have (a hand cut
# by the image's edge still goes to its track); two views' hands start one only on more.
MIN_MATCH_JOINTS = MIN_TRIANGULATED_JOINTS
MIN_BIRTH_JOINTS = 5
# One joint's distance counts at most this many gates: a grossly wrong joint must not push a
# right match out of the gate on its own.
JOINT_DISTANCE_CAP = 2.0
# The gate follows the data: at least association_gate_m, and GATE_PER_SPREAD times the median
# matching distance of the last SPREAD_SAMPLES 2D hands matched to confirmed tracks (once
# MIN_SPREAD_SAMPLES are in), at most MAX_GATE_M. Measured: on the simulator's detector the
# median is a few millimetres, so the configured gate holds; on the real caliscope recording
# (720p webcams, MediaPipe Holistic) the 2D hands lie a median 22 mm from their batch estimate
# (90th percentile 80 mm), and a 5 cm gate broke one person's two hands into seven tracks.
GATE_PER_SPREAD = 5.0
SPREAD_SAMPLES = 512
MIN_SPREAD_SAMPLES = 50
MAX_GATE_M = 0.25
# While a track is unseen its prediction drifts from the hand: its gate widens this much per
# second unseen, and it is extrapolated at its last velocity for at most this long.
GATE_GROWTH_MPS = 0.3
MAX_EXTRAPOLATION_S = 0.2
# Weight of a new velocity sample (the rest is the previous estimate): smooths detector noise.
VELOCITY_SMOOTHING = 0.5
# Soft cues, in metres of matching cost: a 2D hand whose side label disagrees with the track's
# (times the probability that it does), a tentative track (confirmed ones win ties), and a bonus
# for the 2D track id this view gave the track last time.
SIDE_MISMATCH_COST_M = 0.01
TENTATIVE_COST_M = 0.005
VIEW_TRACK_BONUS_M = 0.005
# A view's side label is taken to be right 9 times in 10; the side belief is bounded so that a
# track born with the wrong side turns within a few frames of consistent votes.
SIDE_EVIDENCE = float(np.log(0.9 / 0.1))
SIDE_LOG_ODDS_LIMIT = 20.0
# A new hand's bones must be within these ratios of the adult defaults (median over bones):
# two views' stray hands meeting by chance rarely triangulate into a hand-sized hand.
PLAUSIBLE_BONE_RATIO = (0.6, 1.6)
# People: the two hands of one person have their forearms close. A hand's arm anchor is this
# far back from its wrist, against the direction of its fingers (wrist -> middle MCP).
ARM_ANCHOR_M = 0.25
# Left and right tracks are paired when their arm anchors are on average within this...
PERSON_MAX_ANCHOR_DISTANCE_M = 0.8
# ...preferring the pairing they already have by this much (people change slowly), and each
# view that saw both hands with one body detection (or with two) moves them closer (apart) by
# up to this much.
PERSON_KEEP_BONUS_M = 0.1
BODY_HINT_M = 0.5

_SIDE_SIGN = {"left": -1.0, "right": 1.0, None: 0.0}
# The identity as the 6 distinct entries (00, 01, 02, 11, 12, 22) of a symmetric 3x3 matrix.
_IDENTITY6 = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0])
# Those entries' products: rays' r r^T (each r_i r_j); a symmetric matrix's cofactors (each
# p q - r s of its entries); and its adjugate's rows.
_OUTER = np.array([[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]])
_COFACTOR_TERMS = np.array([[3, 2, 1, 0, 1, 0], [5, 4, 4, 5, 2, 3], [4, 1, 2, 2, 0, 1], [4, 5, 3, 2, 4, 1]])
_ADJUGATE = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[2 or 3, ...] x [2 or 3, ...] -> [...] dot products of vectors held as planes (their
    components first), written out: numpy reduces a 2- or 3-long axis some 50 times slower
    than it multiplies (measured: 280 us against 5 us for [72, 6, 21, 2]), and this is the
    association's inner loop."""
    total = a[0] * b[0]
    for i in range(1, len(a)):
        total = total + a[i] * b[i]
    return total


def _mean_distance(distance: np.ndarray, confidence: np.ndarray, cap, min_joints: int) -> np.ndarray:
    """[..., 21] joint distances (m; NaN where not measured) -> [...] their confidence-weighted
    mean, each joint counting at most ``cap`` (broadcast); inf where fewer than ``min_joints``
    joints were measured."""
    weights = confidence * (distance >= 0)  # (NaN compares False)
    # fmin takes the cap where a distance is NaN, where its weight is 0: no NaN reaches the sums.
    mean = (weights * np.fmin(distance, cap)).sum(axis=-1) / np.maximum(weights.sum(axis=-1), 1e-300)
    return np.where((weights > 0).sum(axis=-1) >= min_joints, mean, np.inf)


def _hand_centres(joints: np.ndarray) -> np.ndarray:
    """[K, 21, 3] joints (NaN: missing) -> [K, 3] the mean of each hand's joints (0 where it
    has none; a track always has some)."""
    estimated = np.isfinite(joints[..., 0])
    return np.where(estimated[..., None], joints, 0.0).sum(axis=1) / np.maximum(estimated.sum(axis=1), 1)[:, None]


def _solve_symmetric(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Symmetric 3x3 systems [6, ...] (entries 00, 01, 02, 11, 12, 22 first) with right-hand
    sides [3, ...] -> [3, ...] solutions (NaN where singular, under the caller's errstate), by
    the adjugate: some twenty array operations, cheaper than a batched np.linalg.solve of
    systems this small."""
    p, q, r, s = a[_COFACTOR_TERMS]
    cofactors = p * q - r * s  # [6, ...]
    determinant = _dot(a[:3], cofactors[:3])
    scale = np.where(np.abs(determinant) > 1e-300, 1.0 / determinant, np.nan)
    return _dot(cofactors[_ADJUGATE].swapaxes(0, 1), b[:, None]) * scale


# -- what goes in and comes out ---------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ViewHands:
    """One view's 2D hands in one frame, N of them, in any order.

    keypoints: [N, 21, 2] distorted pixels, NaN = missing. confidence: [N, 21] in [0, 1].
    sides: [N] the detector's side label of each hand ('left', 'right', or None without one):
    a soft cue only. view_tracks: [N] the view's own 2D tracker id of each hand (-1: none), a
    soft cue of continuity. bodies: [N] the view's body detection each hand belongs to (-1:
    unknown): hands of one body are one person's.
    """

    keypoints: np.ndarray
    confidence: np.ndarray
    sides: tuple[str | None, ...] = ()
    view_tracks: np.ndarray | None = None
    bodies: np.ndarray | None = None

    def __post_init__(self):
        keypoints = np.asarray(self.keypoints, dtype=np.float64).reshape(-1, NUM_JOINTS, 2)
        confidence = np.asarray(self.confidence, dtype=np.float64).reshape(-1, NUM_JOINTS)
        n = len(keypoints)
        if len(confidence) != n:
            raise ValueError(f"confidence must have shape [N={n}, 21], got {np.shape(self.confidence)}")
        sides = tuple(self.sides) if len(self.sides) else (None,) * n
        if len(sides) != n or any(s is not None and s not in HAND_SIDES for s in sides):
            raise ValueError(f"sides must be {n} of {HAND_SIDES} or None, got {sides!r}")
        for name in ("view_tracks", "bodies"):
            value = getattr(self, name)
            ids = np.full(n, -1, dtype=np.int64) if value is None else np.asarray(value, dtype=np.int64).reshape(-1)
            if ids.shape != (n,):
                raise ValueError(f"{name} must have shape [N={n}], got {np.shape(value)}")
            object.__setattr__(self, name, ids)
        object.__setattr__(self, "keypoints", keypoints)
        object.__setattr__(self, "confidence", confidence)
        object.__setattr__(self, "sides", sides)

    def __len__(self) -> int:
        return len(self.keypoints)


@dataclass(frozen=True, eq=False)
class FrameObservations:
    """Every view's 2D hands of one frame; views in rig order."""

    frame: int
    time: float
    views: tuple[ViewHands, ...]

    @classmethod
    def from_detections(cls, frame: FrameDetections) -> "FrameObservations":
        """A fixed-slot frame [C, H, 21, 2] as hand lists: a slot with any observed joint is a
        hand, labelled with the slot's side; its view track id is the frame's ``view_track``
        hint where given (else the slot number), its body the ``body`` hint where given."""
        views = []
        for c, present in enumerate(listed_slots(frame)):
            views.append(
                ViewHands(
                    frame.keypoints[c, present],
                    frame.confidence[c, present],
                    tuple(frame.hands[h].side for h in present),
                    view_tracks=present if frame.view_track is None else frame.view_track[c, present],
                    bodies=None if frame.body is None else frame.body[c, present],
                )
            )
        return cls(frame.frame, frame.time, tuple(views))


def listed_slots(frame: FrameDetections) -> list[np.ndarray]:
    """Per view, the slots of ``frame`` that :meth:`FrameObservations.from_detections` lists as
    that view's hands, in its order (a slot with any observed joint)."""
    return [np.flatnonzero((confidence > 0).any(axis=-1)) for confidence in frame.confidence]


class AssociatedHand(NamedTuple):
    """One tracked hand in one frame.

    track: its id, stable over time. person: the id of the person it belongs to (the left and
    right hand of one person share it). side: the side the views have voted for. assignment:
    [C] per view, the index of this hand in that view's :class:`ViewHands` (-1: not seen
    there). joints: [21, 3] triangulated this frame from the assigned views (NaN where not).
    """

    track: int
    person: int
    side: str
    assignment: np.ndarray
    joints: np.ndarray


# -- the associator ---------------------------------------------------------------------------


@dataclass(eq=False)
class _Tracks:
    """The associator's K hand tracks, one row each (arrays, so that a frame's work on all
    tracks is a few array operations).

    joints: [K, 21, 3] last estimate (NaN: never triangulated). velocity: [K, 3] m/s, of the
    hand as a whole. seen: [K] time of the last frame it was triangulated in. inside: [K] time
    of the last frame its wrist was inside the monitored volume (config.monitored_volume; its
    birth without one). hits: [K]
    consecutive triangulated frames (what confirms a tentative track). right_log_odds: [K] side
    belief, log P(right) / P(left). view_tracks: [K, C] the 2D track id each view last gave it
    (-1). id: [K] given on confirmation (-1: tentative). person: [K] (-1: none yet). pairs:
    [K, K, 3] the evidence that rows i (a left hand) and j (a right hand) are one person's,
    gathered over the frames both were seen in: the sum of their arm anchors' distances, the
    number of those frames, and the body hints' votes.
    """

    joints: np.ndarray
    velocity: np.ndarray
    seen: np.ndarray
    inside: np.ndarray
    hits: np.ndarray
    right_log_odds: np.ndarray
    view_tracks: np.ndarray
    id: np.ndarray
    person: np.ndarray
    pairs: np.ndarray

    @classmethod
    def none(cls, cameras: int) -> "_Tracks":
        return cls(
            np.zeros((0, NUM_JOINTS, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int), np.zeros(0),
            np.zeros((0, cameras), dtype=int), np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros((0, 0, 3)),
        )  # fmt: skip

    def __len__(self) -> int:
        return len(self.seen)

    @property
    def confirmed(self) -> np.ndarray:
        return self.id >= 0

    @property
    def right(self) -> np.ndarray:
        return self.right_log_odds >= 0

    def predict(self, time: float) -> np.ndarray:
        """[K, 21, 3] joints expected at ``time``."""
        ahead = np.minimum(time - self.seen, MAX_EXTRAPOLATION_S)
        return self.joints + (self.velocity * ahead[:, None])[:, None]

    def keep(self, rows: np.ndarray) -> None:
        for name, value in list(vars(self).items()):
            setattr(self, name, value[rows])
        self.pairs = self.pairs[:, rows]

    def add(self, joints: np.ndarray, seen: float, right_log_odds: float, view_tracks: np.ndarray) -> None:
        """A new tentative track."""
        new = {
            "joints": joints[None], "velocity": np.zeros((1, 3)), "seen": [seen], "inside": [seen], "hits": [1],
            "right_log_odds": [right_log_odds], "view_tracks": view_tracks[None], "id": [-1], "person": [-1],
        }  # fmt: skip
        for name, value in new.items():
            setattr(self, name, np.concatenate([getattr(self, name), np.asarray(value, dtype=getattr(self, name).dtype)]))
        self.pairs = np.pad(self.pairs, ((0, 1), (0, 1), (0, 0)))


@dataclass(eq=False)
class _Hands:
    """A frame's 2D hands of every view, flattened to M rows.

    view, index: [M] which view and which of its hands. normalised: [2, M, 21] the undistorted
    keypoints in normalised image coordinates, x and y apart (NaN unused): planes, so that
    the matching's arithmetic runs on contiguous arrays. rays: [3, M, 21] unit world
    directions of the joints' lines of sight, as planes too (0 unused). confidence: [M, 21]
    effective (0 unused). side: [M] +1 right, -1 left, 0 none. view_track, body: [M] (-1:
    none).
    """

    view: np.ndarray
    index: np.ndarray
    normalised: np.ndarray
    rays: np.ndarray
    confidence: np.ndarray
    side: np.ndarray
    view_track: np.ndarray
    body: np.ndarray

    def __len__(self) -> int:
        return len(self.view)


class HandAssociator:
    """Streaming association of several people's 2D hands to 3D hand tracks (module docstring).

    ``step(frame)`` takes one :class:`FrameObservations` (times increasing) and returns the
    confirmed tracks seen in it, as :class:`AssociatedHand`.
    """

    def __init__(self, rig: Rig, config: EstimatorConfig | None = None):
        self.rig = rig
        self.config = config or EstimatorConfig()
        cameras = rig.cameras
        self._Rt = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cameras])  # [C, 3, 4]
        self._R = self._Rt[:, :, :3].copy()  # [C, 3, 3]
        # Every camera's R^T side by side [3, C*3], so that projecting into all of them is one
        # matrix product.
        self._R_rows = np.ascontiguousarray(self._Rt[:, :, :3].transpose(2, 0, 1).reshape(3, -1))
        K = np.stack([c.K for c in cameras])  # [C, 3, 3]
        # Pixels to normalised coordinates, per camera: the principal point [2, C] and the
        # inverse of K's upper left 2x2, entries 00, 01, 10, 11 [4, C].
        self._principal = K[:, :2, 2].T.copy()
        self._K2_inv = np.linalg.inv(K[:, :2, :2]).reshape(-1, 4).T.copy()
        self._centres = np.stack([c.center for c in cameras])  # [C, 3]
        self._distorted = [c for c, camera in enumerate(cameras) if camera.has_distortion]
        volume = self.config.monitored_volume
        self._volume = None if volume is None else np.asarray(volume, dtype=np.float64).reshape(3, 2)  # [xyz, (min, max)]
        self._camera_index = np.arange(len(cameras))
        self._tracks = _Tracks.none(len(cameras))
        self._next_track = 0
        self._next_person = 0
        self.gate_m = self.config.association_gate_m  # the gate now (see GATE_PER_SPREAD)
        self._spread = np.zeros(SPREAD_SAMPLES)  # a ring of matching distances (m)
        self._spread_count = 0

    @property
    def tracks(self) -> int:
        """Tracks held now, tentative ones included."""
        return len(self._tracks)

    def step(self, frame: FrameObservations) -> list[AssociatedHand]:
        if len(frame.views) != len(self.rig):
            raise ValueError(f"the frame has {len(frame.views)} views, the rig {len(self.rig)} cameras")
        time = float(frame.time)
        # NaN stands for what is missing throughout (a joint not seen, a track never
        # triangulated), so its warnings are noise; one errstate for the whole frame, as
        # entering one costs microseconds.
        with np.errstate(invalid="ignore", divide="ignore"):
            self._retire(time)
            hands = self._gather(frame)
            assigned, explained, distances = self._match(hands, time)
            joints = self._update(hands, assigned, time)
            free = (assigned < 0) & ~explained
            if np.count_nonzero(free) >= 2 and len(self._tracks) < 2 * self.config.max_people:
                joints = np.concatenate([joints, self._start_tracks(hands, free, assigned, time)])
            self._confirm()
            self._pair_people(hands, assigned, time)
            self._learn_gate(distances)  # for the next frame
            return self._report(hands, assigned, joints)

    # -- 1. observations -------------------------------------------------------------------

    def _gather(self, frame: FrameObservations) -> _Hands:
        views = frame.views
        counts = np.array([len(v.keypoints) for v in views])
        starts = np.cumsum(counts) - counts
        view = np.repeat(self._camera_index, counts)
        pixels = np.concatenate([v.keypoints for v in views])  # [M, 21, 2]
        for c in self._distorted:
            if counts[c]:
                pixels[starts[c] : starts[c] + counts[c]] = self.rig.cameras[c].undistort_points(pixels[starts[c] : starts[c] + counts[c]])
        confidence = effective_confidence(np.concatenate([v.confidence for v in views]), pixels, self.config)
        unused = confidence <= 0
        # x = K^-1 (pixel - principal point), written out per entry: cheaper than a stack of
        # 2x2 matrix products, and the same numbers.
        principal, inverse = self._principal.take(view, axis=1)[..., None], self._K2_inv.take(view, axis=1)[..., None]  # [2 or 4, M, 1]
        du, dv = pixels[..., 0] - principal[0], pixels[..., 1] - principal[1]
        normalised = np.empty((2,) + du.shape)
        x, y = normalised
        np.add(du * inverse[0], dv * inverse[1], out=x)
        np.add(du * inverse[2], dv * inverse[3], out=y)
        length = np.sqrt(1.0 + (x * x + y * y))
        in_camera = np.empty(x.shape + (3,))  # [M, 21, 3] unit directions
        in_camera[..., 0], in_camera[..., 1], in_camera[..., 2] = x / length, y / length, 1.0 / length
        in_camera[unused] = 0.0
        normalised[:, unused] = np.nan
        return _Hands(
            view=view,
            index=np.arange(len(view)) - np.repeat(starts, counts),
            normalised=normalised,
            rays=np.ascontiguousarray((in_camera @ self._R.take(view, axis=0)).transpose(2, 0, 1)),  # R^T d, row by row
            confidence=confidence,
            side=np.array([_SIDE_SIGN[side] for v in views for side in v.sides]),
            view_track=np.concatenate([v.view_tracks for v in views]),
            body=np.concatenate([v.bodies for v in views]),
        )

    # -- 2. matching to the tracks ---------------------------------------------------------

    def _gates(self, time: float) -> np.ndarray:
        """[K] each track's gate (m): wider the longer it has been unseen."""
        return self.gate_m + GATE_GROWTH_MPS * (time - self._tracks.seen)

    def _learn_gate(self, distances: np.ndarray) -> None:
        """Add this frame's matching distances of confirmed tracks (m) and set the gate from
        their spread (GATE_PER_SPREAD)."""
        n = min(len(distances), SPREAD_SAMPLES)
        if n == 0:
            return
        at = (self._spread_count + np.arange(n)) % SPREAD_SAMPLES
        self._spread[at] = distances[:n]
        self._spread_count += n
        if self._spread_count >= MIN_SPREAD_SAMPLES:
            spread = float(np.median(self._spread[: min(self._spread_count, SPREAD_SAMPLES)]))
            self.gate_m = float(np.clip(GATE_PER_SPREAD * spread, self.config.association_gate_m, MAX_GATE_M))

    def _project(self, joints: np.ndarray) -> np.ndarray:
        """[K, 21, 3] joints -> [3, C, K, 21] in every view their normalised image coordinates
        x and y, and their depths (NaN where not in front of the camera, by 1 um)."""
        C = len(self._Rt)
        camera = (joints.reshape(-1, 3) @ self._R_rows).reshape(-1, C, 3).transpose(1, 0, 2) + self._Rt[:, None, :, 3]  # [C, K*21, 3]
        projected = np.empty((3,) + camera.shape[:2])
        depth = camera[..., 2]
        np.divide(camera[..., 0], depth, out=projected[0])
        np.divide(camera[..., 1], depth, out=projected[1])
        projected[2] = np.where(depth > 1e-6, depth, np.nan)
        return projected.reshape((3, C) + joints.shape[:-1])

    def _reprojection_cost(self, joints: np.ndarray, hands: _Hands, rows: np.ndarray, gates: np.ndarray) -> np.ndarray:
        """[M', K] confidence-weighted mean distance (m, at the track's depth) between the 2D
        hands ``rows`` and the projections of the tracks' joints
        [K, 21, 3]; inf where fewer than MIN_MATCH_JOINTS joints compare. Each joint counts at
        most JOINT_DISTANCE_CAP gates [K]."""
        # (take: some times faster than indexing with an array)
        x, y, depth = self._project(joints).take(hands.view.take(rows), axis=1)  # [M', K, 21] each
        normalised = hands.normalised.take(rows, axis=1)[..., None, :]  # [2, M', 1, 21]
        # A normalised-coordinate distance times depth is metres across the line of sight.
        dx, dy = normalised[0] - x, normalised[1] - y
        distance = np.sqrt(dx * dx + dy * dy) * depth
        return _mean_distance(distance, hands.confidence.take(rows, axis=0)[:, None], JOINT_DISTANCE_CAP * gates[None, :, None], MIN_MATCH_JOINTS)

    def _match(self, hands: _Hands, time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """[M] the track each 2D hand is matched to (-1: none), [M] whether an unmatched hand
        fits a track anyway (a duplicate detection of a hand already matched in its view,
        which must start no track of its own), and the matching distances (m) of the hands
        matched to confirmed tracks (what the gate learns from)."""
        M, K = len(hands), len(self._tracks)
        if K == 0 or M == 0:
            return np.full(M, -1), np.zeros(M, dtype=bool), np.zeros(0)
        tracks, gates = self._tracks, self._gates(time)
        geometric = self._reprojection_cost(tracks.predict(time), hands, np.arange(M), gates)
        within = geometric <= gates
        p_right = 1.0 / (1.0 + np.exp(-tracks.right_log_odds))
        mismatch = np.where(hands.side[:, None] > 0, 1.0 - p_right, p_right) * (hands.side[:, None] != 0)
        cost = geometric + SIDE_MISMATCH_COST_M * mismatch
        cost += TENTATIVE_COST_M * ~tracks.confirmed[None]
        if (hands.view_track >= 0).any():
            last_ids = tracks.view_tracks.T[hands.view]  # [M, K]
            cost -= VIEW_TRACK_BONUS_M * ((hands.view_track[:, None] >= 0) & (last_ids == hands.view_track[:, None]))
        cost = np.where(within, cost, 1e9)
        # Where no two hands of a view want the same track, each taking its best is optimal;
        # only the views where some do need the Hungarian assignment.
        best = cost.argmin(axis=1)
        wants = within[np.arange(M), best]
        C = len(self.rig)
        wanted = np.bincount(hands.view[wants] * K + best[wants], minlength=C * K).reshape(C, K)
        contested = (wanted > 1).any(axis=1)  # [C]
        assigned = np.where(wants & ~contested[hands.view], best, -1)
        for view in np.flatnonzero(contested):
            rows = np.flatnonzero(hands.view == view)
            r, k = linear_sum_assignment(cost[rows])
            keep = within[rows[r], k]
            assigned[rows[r[keep]]] = k[keep]
        matched = np.flatnonzero(assigned >= 0)
        matched = matched[tracks.confirmed[assigned[matched]]]
        return assigned, (assigned < 0) & within.any(axis=1), geometric[matched, assigned[matched]]

    # -- 3. triangulation and track updates ------------------------------------------------

    def _intersect(
        self, hands: _Hands, rows: np.ndarray, slots: np.ndarray, n_slots: int, centres: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The 2D hands ``rows`` triangulated into ``n_slots`` hands (row i into slots[i]):
        points [n_slots, 21, 3] (NaN where fewer than 2 views see a joint), valid
        [n_slots, 21], and [R, 21] each row's distance (m) from its joints' points (NaN where
        either is missing).

        Each joint is the point nearest its rays in the weighted least-squares sense, weights
        confidence / depth^2, so that the distances count as angles, as reprojection errors
        do; the depths are those of the hands' expected centres [n_slots, 3] where given, else
        those of a first, unweighted pass. A 3x3 solve per joint: association must stay well
        under a millisecond a frame, and the full DLT (triangulation.py, 2C rows per joint)
        costs most of that on its own at 12 cameras. Vectors are planes here ([3, R, 21]).
        """
        conf = hands.confidence.take(rows, axis=0)
        observed = conf > 0
        rays = hands.rays.take(rows, axis=1)  # [3, R, 21], 0 where not observed
        origins = self._centres.T.take(hands.view.take(rows), axis=1)[..., None]  # [3, R, 1]
        R = len(rows)
        # The normal equations sum_i w_i (I - r_i r_i^T) X = sum_i w_i (o_i - r_i (r_i . o_i)):
        # per row the weight, the 6 distinct entries of r r^T, o and r (r . o), term-major so
        # that each is contiguous, summed per slot by one matrix product.
        terms = np.empty((13, R, NUM_JOINTS))
        terms[0] = 1.0
        np.multiply(*rays[_OUTER], out=terms[1:7])
        terms[7:10] = origins
        np.multiply(rays, _dot(rays, origins), out=terms[10:13])
        member = np.zeros((n_slots, R))
        member[slots, np.arange(R)] = 1.0
        known = centres is not None and np.isfinite(centres[slots]).all()
        if known:
            offset = centres[slots].T[..., None] - origins
            weights = np.where(observed, conf / _dot(offset, offset), 0.0)
        else:
            weights = np.where(observed, conf, 0.0)
        while True:
            sums = member @ (weights * terms)  # [13, S, 21]
            points = _solve_symmetric(sums[0] * _IDENTITY6[:, None, None] - sums[1:7], sums[7:10] - sums[10:13])  # [3, S, 21]
            depth = _dot(points.take(slots, axis=1) - origins, rays)  # [R, 21] along each ray
            ahead = observed & (depth > 1e-6)  # the rays whose point lies in front of their camera
            if known:
                break
            known, weights = True, np.where(ahead, conf / depth**2, 0.0)  # a second pass at the first's depths
        valid = (member @ ahead >= 2) & np.isfinite(points[0])  # [S, 21]
        points = np.where(valid, points, np.nan)
        offset = points.take(slots, axis=1) - origins
        across = offset - rays * _dot(offset, rays)  # from each ray to its point
        # (points contiguous as [S, 21, 3]: the callers' sums over joints then add in the same order)
        return points.transpose(1, 2, 0).copy(), valid, np.where(observed, np.sqrt(_dot(across, across)), np.nan)

    def _update(self, hands: _Hands, assigned: np.ndarray, time: float) -> np.ndarray:
        """Triangulate each matched track, drop views that disagree with it (assigned is
        updated in place), and move the tracks; tentative tracks not triangulated end.
        Returns [K, 21, 3] this frame's joints per track (NaN where not triangulated), in the
        order of the tracks kept."""
        tracks, K = self._tracks, len(self._tracks)
        rows = np.flatnonzero(assigned >= 0)
        if K == 0:
            return np.zeros((0, NUM_JOINTS, 3))
        # The depths that weight the rays: those of the tracks' last centres.
        centres = _hand_centres(tracks.joints)
        slots = assigned[rows]
        points, valid, residuals = self._intersect(hands, rows, slots, K, centres)
        gates = self._gates(time)[slots]
        disagreement = _mean_distance(residuals, hands.confidence.take(rows, axis=0), JOINT_DISTANCE_CAP * gates[:, None], MIN_MATCH_JOINTS)
        wrong = ~(disagreement <= gates)
        if wrong.any():
            assigned[rows[wrong]] = -1
            rows, slots = rows[~wrong], slots[~wrong]
            points, valid, _ = self._intersect(hands, rows, slots, K, centres)
        seen = valid.sum(axis=1) >= MIN_TRIANGULATED_JOINTS
        tracks.view_tracks[slots, hands.view[rows]] = hands.view_track[rows]
        votes = SIDE_EVIDENCE * np.bincount(slots, weights=hands.confidence.take(rows, axis=0).sum(axis=1) / NUM_JOINTS * hands.side[rows], minlength=K)
        # The hand moves as a whole: joints not triangulated this frame follow the others.
        both = valid & np.isfinite(tracks.joints[..., 0])
        common = both.sum(axis=1)
        shift = np.where(both[..., None], points - tracks.joints, 0.0).sum(axis=1) / np.maximum(common, 1)[:, None]  # [K, 3]
        dt = time - tracks.seen
        later = seen & (dt > 0)
        moving = (later & (common > 0))[:, None]
        sample = shift / dt[:, None]
        tracks.velocity = np.where(moving, VELOCITY_SMOOTHING * sample + (1.0 - VELOCITY_SMOOTHING) * tracks.velocity, tracks.velocity)
        tracks.hits = tracks.hits + later
        tracks.joints = np.where(seen[:, None, None], np.where(valid[..., None], points, tracks.joints + shift[:, None]), tracks.joints)
        tracks.seen = np.where(seen, time, tracks.seen)
        if self._volume is not None:
            tracks.inside = np.where(seen & self._inside(tracks.joints), time, tracks.inside)
        tracks.right_log_odds = np.minimum(np.maximum(tracks.right_log_odds + votes * seen, -SIDE_LOG_ODDS_LIMIT), SIDE_LOG_ODDS_LIMIT)
        keep = tracks.confirmed | seen
        if not keep.all():
            remap = np.where(keep, np.cumsum(keep) - 1, -1)
            assigned[:] = np.where(assigned >= 0, remap[assigned], -1)
            tracks.keep(keep)
        return points[keep]

    def _retire(self, time: float) -> None:
        alive = time - self._tracks.seen <= self.config.max_gap_s
        if self._volume is not None:
            alive &= time - self._tracks.inside <= self.config.max_gap_s
        if not alive.all():
            self._tracks.keep(alive)

    def _confirm(self) -> None:
        tracks = self._tracks
        new = np.flatnonzero(~tracks.confirmed & (tracks.hits >= self.config.track_confirm_frames))
        tracks.id[new] = self._next_track + np.arange(len(new))
        self._next_track += len(new)

    # -- 4. new tracks ---------------------------------------------------------------------

    def _ray_affinity(self, hands: _Hands, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All pairs (a, b) of the 2D hands ``rows`` in different views and [P] the
        confidence-weighted mean distance (m) between their joints' rays (inf: too few
        joints in common)."""
        a, b = np.triu_indices(len(rows), 1)
        different = hands.view[rows[a]] != hands.view[rows[b]]
        a, b = a[different], b[different]
        rays = hands.rays[:, rows]
        normal = np.cross(rays[:, a], rays[:, b], axis=0)  # [3, P, 21]
        length = np.sqrt(_dot(normal, normal))
        baseline = (self._centres[hands.view[rows[b]]] - self._centres[hands.view[rows[a]]]).T[..., None]  # [3, P, 1]
        distance = np.where(length > 1e-9, np.abs(_dot(baseline, normal)) / length, np.nan)
        conf = hands.confidence[rows]
        return a, b, _mean_distance(distance, conf[a] * conf[b], JOINT_DISTANCE_CAP * self.gate_m, MIN_BIRTH_JOINTS)

    def _start_tracks(self, hands: _Hands, free: np.ndarray, assigned: np.ndarray, time: float) -> np.ndarray:
        """Tentative tracks from the free 2D hands: the closest pair of rays first, grown by
        reprojection into the other views, kept when it triangulates into a plausible hand.
        Their 2D hands are marked in ``assigned``; returns their joints [new, 21, 3]."""
        rows = np.flatnonzero(free)
        started = []
        a, b, affinity = self._ray_affinity(hands, rows)
        gate = self.gate_m
        claimed = np.zeros(len(rows), dtype=bool)
        for p in np.argsort(affinity):
            if affinity[p] > gate or len(self._tracks) >= 2 * self.config.max_people:
                break
            if claimed[a[p]] or claimed[b[p]]:
                continue
            members = np.array([a[p], b[p]])
            points, valid, _ = self._intersect(hands, rows[members], np.zeros(2, dtype=int), 1)
            if valid.sum() < MIN_TRIANGULATED_JOINTS:
                continue
            others = np.flatnonzero(~claimed & ~np.isin(hands.view[rows], hands.view[rows[members]]))
            if others.size:
                cost = self._reprojection_cost(points, hands, rows[others], np.array([gate]))[:, 0]
                best = {}  # per view, its best-fitting hand within the gate
                for i in np.argsort(cost)[: np.count_nonzero(cost <= gate)]:
                    best.setdefault(hands.view[rows[others[i]]], others[i])
                if best:
                    members = np.concatenate([members, list(best.values())])
                    points, valid, _ = self._intersect(hands, rows[members], np.zeros(len(members), dtype=int), 1)
            if not self._plausible(points[0], valid[0]):
                continue
            claimed[members] = True
            if self._volume is not None and not self._inside(points[:1])[0]:
                continue  # someone outside the monitored volume: its 2D hands start nothing
            # Another hand that fits the new one in a view is its duplicate: it starts nothing.
            # Fitting means within the configured gate, not the learnt one: this frame's own
            # triangulation has no prediction error to allow for, and a wide gate would take
            # the person's other hand, entering beside this one, for a duplicate.
            rest = np.flatnonzero(~claimed)
            if rest.size:
                tight = self.config.association_gate_m
                claimed[rest] = self._reprojection_cost(points, hands, rows[rest], np.array([tight]))[:, 0] <= tight
            view_tracks = np.full(len(self.rig), -1)
            view_tracks[hands.view[rows[members]]] = hands.view_track[rows[members]]
            votes = SIDE_EVIDENCE * np.sum(hands.confidence[rows[members]].mean(axis=1) * hands.side[rows[members]])
            assigned[rows[members]] = len(self._tracks)
            self._tracks.add(points[0], time, float(np.clip(votes, -SIDE_LOG_ODDS_LIMIT, SIDE_LOG_ODDS_LIMIT)), view_tracks)
            started.append(points[0])
        return np.array(started).reshape(-1, NUM_JOINTS, 3)

    def _inside(self, joints: np.ndarray) -> np.ndarray:
        """[K, 21, 3] hands -> [K] whether each one's wrist (the centre of its joints where the
        wrist is missing) is inside the monitored volume."""
        wrist = np.where(np.isfinite(joints[:, :1, 0]), joints[:, 0], _hand_centres(joints))  # [K, 3]
        low, high = self._volume.T
        return np.all((wrist >= low) & (wrist <= high), axis=1)

    @staticmethod
    def _plausible(points: np.ndarray, valid: np.ndarray) -> bool:
        if valid.sum() < MIN_TRIANGULATED_JOINTS:
            return False
        ratios = bone_lengths(points) / DEFAULT_BONE_LENGTHS
        ratios = ratios[np.isfinite(ratios)]
        low, high = PLAUSIBLE_BONE_RATIO
        return ratios.size > 0 and low <= float(np.median(ratios)) <= high

    # -- 5. people -------------------------------------------------------------------------

    def _pair_people(self, hands: _Hands, assigned: np.ndarray, time: float) -> None:
        """Pair confirmed left and right tracks into people.

        Evidence per (left, right) pair, accumulated over the frames both were seen in: the
        distance between their arm anchors (the two hands of one person have their forearms
        close, whereas people facing each other across a table may well have their hands
        closer than their own two), and body hints (views that saw both in one body, or in
        two). The pairing is a minimum-cost assignment over all of it, recomputed each frame
        with a bonus for the pairing already held, so it corrects itself as evidence comes
        in; a person's id stays with the older of its hands' ids.
        """
        tracks = self._tracks
        confirmed, right = tracks.confirmed, tracks.right
        lefts, rights = np.flatnonzero(confirmed & ~right), np.flatnonzero(confirmed & right)
        pairs = []
        if lefts.size and rights.size:
            cost = self._pairing_cost(lefts, rights, hands, assigned, time)
            i, j = linear_sum_assignment(cost)
            kept = cost[i, j] < 1e9
            pairs = list(zip(lefts[i[kept]].tolist(), rights[j[kept]].tolist()))
        person = tracks.person.tolist()  # (Python ints: this loop is all scalars)
        taken = set()
        for left, right in pairs:
            held = [p for p in (person[left], person[right]) if p >= 0 and p not in taken]
            person[left] = person[right] = min(held) if held else self._new_person()
            taken.add(person[left])
        paired = {k for pair in pairs for k in pair}
        for k in np.flatnonzero(confirmed).tolist():
            if k not in paired:
                if person[k] < 0 or person[k] in taken:
                    person[k] = self._new_person()
                taken.add(person[k])
        tracks.person[:] = person

    def _pairing_cost(self, lefts: np.ndarray, rights: np.ndarray, hands: _Hands, assigned: np.ndarray, time: float) -> np.ndarray:
        """[L, R] the cost of pairing each left with each right track (1e9: not allowed), the
        evidence of this frame added to what each pair has gathered."""
        tracks = self._tracks
        wrist, fingers = tracks.joints[:, 0].T, (tracks.joints[:, 9] - tracks.joints[:, 0]).T  # [3, K]
        anchors = wrist - ARM_ANCHOR_M * fingers / np.sqrt(_dot(fingers, fingers))  # [3, K]
        now = (tracks.seen == time) & np.isfinite(anchors[0])
        offset = anchors[:, lefts, None] - anchors[:, None, rights]
        distance = np.sqrt(_dot(offset, offset))  # [L, R]
        measured = now[lefts][:, None] & now[rights][None]
        # Body hints: +1 for each view that saw both hands in one body, -1 for two bodies.
        block = lefts[:, None], rights
        evidence = tracks.pairs[block]  # [L, R, 3]
        evidence[..., 0] += np.where(measured, distance, 0.0)
        evidence[..., 1] += measured
        hinted = (assigned >= 0) & (hands.body >= 0)
        if hinted.any():
            bodies = np.full((len(tracks), len(self.rig)), -1)  # [K, C]
            bodies[assigned[hinted], hands.view[hinted]] = hands.body[hinted]
            left_bodies, right_bodies = bodies[lefts][:, None], bodies[rights][None]
            both = (left_bodies >= 0) & (right_bodies >= 0)
            evidence[..., 2] += (np.where(left_bodies == right_bodies, 1.0, -1.0) * both).sum(axis=-1)
        tracks.pairs[block] = evidence
        frames = np.maximum(evidence[..., 1], 1)
        mean, body = evidence[..., 0] / frames, np.minimum(np.maximum(evidence[..., 2] / frames, -1.0), 1.0)
        held = tracks.person[lefts][:, None]
        paired = (held >= 0) & (held == tracks.person[rights][None])
        allowed = (evidence[..., 1] > 0) & ((mean <= PERSON_MAX_ANCHOR_DISTANCE_M) | (body > 0))
        return np.where(allowed, mean - BODY_HINT_M * body - PERSON_KEEP_BONUS_M * paired, 1e9)

    def _new_person(self) -> int:
        self._next_person += 1
        return self._next_person - 1

    # -- the frame's answer ----------------------------------------------------------------

    def _report(self, hands: _Hands, assigned: np.ndarray, joints: np.ndarray) -> list[AssociatedHand]:
        tracks, matched = self._tracks, assigned >= 0
        table = np.full((len(tracks), len(self.rig)), -1)  # [K, C] each track's 2D hands
        table[assigned[matched], hands.view[matched]] = hands.index[matched]
        shown = np.flatnonzero(tracks.confirmed & (table.max(axis=1) >= 0))
        ids, people, right = tracks.id[shown].tolist(), tracks.person[shown].tolist(), tracks.right[shown].tolist()
        return [AssociatedHand(ids[i], people[i], "right" if right[i] else "left", table[k], joints[k]) for i, k in enumerate(shown)]


def associate_recording(
    rig: Rig, frames: Iterable[FrameObservations], config: EstimatorConfig | None = None, backward: bool = True
) -> list[list[AssociatedHand]]:
    """A whole recording's hands, per frame (times increasing): the forward pass of one
    :class:`HandAssociator`, and unless ``backward`` is False a second pass backward in time,
    which :func:`stitch_fragments` uses to join fragments of one hand and to fill the frames
    the forward pass had not confirmed yet."""
    frames = list(frames)
    forward = _run(rig, frames, config)
    if not backward:
        return forward
    reversed_frames = [FrameObservations(f.frame, -f.time, f.views) for f in reversed(frames)]
    return stitch_fragments(forward, _run(rig, reversed_frames, config)[::-1])


def _run(rig: Rig, frames: list[FrameObservations], config: EstimatorConfig | None) -> list[list[AssociatedHand]]:
    associator = HandAssociator(rig, config)
    return [associator.step(frame) for frame in frames]


def _agrees(a: AssociatedHand, b: AssociatedHand) -> bool:
    """Whether two passes' hands of one frame share most of their 2D hands."""
    shared = np.count_nonzero((a.assignment >= 0) & (a.assignment == b.assignment))
    return 2 * shared > min(np.count_nonzero(a.assignment >= 0), np.count_nonzero(b.assignment >= 0))


def stitch_fragments(forward: list[list[AssociatedHand]], backward: list[list[AssociatedHand]]) -> list[list[AssociatedHand]]:
    """Forward-pass hands per frame, joined and completed with a backward pass over the same
    frames (its hands per frame, in forward time order).

    A backward track that shares its 2D hands with several forward tracks, one after the
    other in time and of one side, shows them to be fragments of one hand: the later take the
    first one's track id, and their person the first one's person id, unless both people
    show a hand of one side in one frame. Then each forward track gets the backward pass's hands of the frames where it is
    missing and its backward track is there with 2D hands no forward hand uses: the frames
    before its confirmation, and those it lost for a while.
    """
    spans, sides, seen = {}, {}, {}  # seen: (person, side) -> frames
    for t, hands in enumerate(forward):
        for hand in hands:
            first, _ = spans.get(hand.track, (t, t))
            spans[hand.track] = (first, t)
            sides[hand.track] = hand.side
            seen.setdefault((hand.person, hand.side), set()).add(t)
    # Which forward tracks each backward track agrees with, and the first such frame.
    links: dict[int, dict[int, int]] = {}
    for t, (ahead, behind) in enumerate(zip(forward, backward)):
        for b in behind:
            for f in ahead:
                if _agrees(f, b):
                    links.setdefault(b.track, {}).setdefault(f.track, t)
    track_of: dict[int, int] = {}
    person_of: dict[int, int] = {}
    for fragments in links.values():
        chain = sorted(fragments, key=lambda f: spans[f][0])
        for earlier, later in zip(chain, chain[1:]):
            root = track_of.get(earlier, earlier)
            if spans[earlier][1] < spans[later][0] and sides[earlier] == sides[later] and later not in track_of:
                track_of[later] = root
    first_person = {}
    for t, hands in enumerate(forward):
        for hand in hands:
            first_person.setdefault(hand.track, hand.person)
    for later, root in track_of.items():
        mine, theirs = first_person[later], first_person[root]
        clash = any(seen.get((mine, side), set()) & seen.get((theirs, side), set()) for side in HAND_SIDES)
        if mine != theirs and not clash:
            person_of[mine] = theirs
    joined = [
        [AssociatedHand(track_of.get(h.track, h.track), person_of.get(h.person, h.person), h.side, h.assignment, h.joints) for h in hands]
        for hands in forward
    ]
    # The backward pass fills the frames a forward track is missing from.
    final_of = {b: track_of.get(f, f) for b, fragments in links.items() for f in sorted(fragments, key=lambda f: spans[f][0])[:1]}
    identity = {h.track: (h.side, h.person) for hands in joined for h in hands}
    for t, behind in enumerate(backward):
        present = {h.track for h in joined[t]}
        taken = {(c, h.assignment[c]) for h in joined[t] for c in np.flatnonzero(h.assignment >= 0)}
        for b in behind:
            track = final_of.get(b.track)
            views = np.flatnonzero(b.assignment >= 0)
            if track is None or track in present or any((c, b.assignment[c]) in taken for c in views):
                continue
            side, person = identity[track]
            joined[t].append(AssociatedHand(track, person, side, b.assignment, b.joints))
            present.add(track)
            taken.update((c, b.assignment[c]) for c in views)
    return joined
