"""A test-side operating room with several people, and how well an association did on it.

Independently simulated surgeons (estimators.simulation.surgeon_hands) are placed around the
table (turned about the vertical through the site, then moved), filmed by the 12-camera rig
through the detector model, and handed over as each view's list of 2D hands in shuffled
order, with the truth of every 2D hand kept beside it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from handgraph.estimators.association import AssociatedHand, FrameObservations, ViewHands
from handgraph.estimators.camera import Rig
from handgraph.estimators.geometry import axis_angle_to_matrix
from handgraph.estimators.simulation import SITE, DetectorModel, HandsTruth, SceneModel, occlusion, operating_room_rig, surgeon_hands
from handgraph.estimators.simulation.detector import simulate_detections

SIDES = ("left", "right")
# Labels of 2D hands that are no person's hand: a duplicate detection, a bystander.
DUPLICATE, BYSTANDER = -2, -3
# A detector that makes no mistake (the confidences still jitter).
NOISE_FREE = DetectorModel(noise_px=0.0, tail_dof=0.0, gross_rate=0.0)


@dataclass
class Person:
    """A surgeon: its own random motion (seed), turned ``yaw_deg`` about the vertical through
    the site and moved by ``offset`` (x, y) m; present in frames [enter, leave)."""

    seed: int
    yaw_deg: float = 0.0
    offset: tuple[float, float] = (0.0, 0.0)
    enter: int = 0
    leave: int | None = None


# Three people around the table: two facing each other across it, one at its end.
THREE_PEOPLE = (Person(1, 0.0, (-0.2, -0.05)), Person(2, 180.0, (0.2, 0.05)), Person(3, 90.0, (0.45, 0.0)))


def surgeons(people, frames: int, scene: SceneModel = SceneModel(), fps: float = 30.0) -> np.ndarray:
    """[T, P, 2, 21, 3] the people's hands (NaN while a person is away)."""
    joints = np.full((frames, len(people), 2, 21, 3), np.nan)
    for p, person in enumerate(people):
        hands = surgeon_hands(frames, scene, fps=fps, seed=person.seed).joints
        turn = axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(person.yaw_deg)]))
        placed = (hands - SITE) @ turn.T + SITE + np.array([*person.offset, 0.0])
        present = slice(person.enter, person.leave)
        joints[present, p] = placed[present]
    return joints


@dataclass
class Scene:
    """frames: what the associator gets. truth: [T, P, 2, 21, 3]. labels: per frame and view,
    [N] the truth of each 2D hand: person * 2 + hand (0 left, 1 right), or DUPLICATE /
    BYSTANDER."""

    rig: Rig
    frames: list[FrameObservations]
    truth: np.ndarray
    labels: list[list[np.ndarray]] = field(default_factory=list)

    def edit_view(self, t: int, c: int, keypoints=None, confidence=None, sides=None, label=None) -> None:
        """Add one 2D hand to view c of frame t (keypoints given), or relabel its sides."""
        view = self.frames[t].views[c]
        if keypoints is not None:
            view = ViewHands(
                np.concatenate([view.keypoints, keypoints[None]]),
                np.concatenate([view.confidence, confidence[None]]),
                view.sides + (sides,),
            )
            self.labels[t][c] = np.append(self.labels[t][c], label)
        else:
            view = ViewHands(view.keypoints, view.confidence, sides)
        self._replace_view(t, c, view)

    def hide(self, t: int, label: int) -> None:
        """The 2D hands with this truth label gone from every view of frame t."""
        for c, view in enumerate(self.frames[t].views):
            keep = self.labels[t][c] != label
            self.labels[t][c] = self.labels[t][c][keep]
            sides = tuple(side for side, kept in zip(view.sides, keep) if kept)
            self._replace_view(t, c, ViewHands(view.keypoints[keep], view.confidence[keep], sides))

    def _replace_view(self, t: int, c: int, view: ViewHands) -> None:
        views = list(self.frames[t].views)
        views[c] = view
        self.frames[t] = FrameObservations(self.frames[t].frame, self.frames[t].time, tuple(views))

    def hand(self, t: int, c: int, label: int) -> int:
        """The index of the 2D hand with this truth label in view c of frame t (-1: none)."""
        found = np.flatnonzero(self.labels[t][c] == label)
        return int(found[0]) if found.size else -1


def observe_people(
    joints: np.ndarray, detector: DetectorModel = NOISE_FREE, seed: int = 0, occlude: bool = False, fps: float = 30.0, rig: Rig | None = None
) -> Scene:
    """The scene of people's hands [T, P, 2, 21, 3] through the rig and the detector model."""
    rig = rig or operating_room_rig()
    T, P = joints.shape[:2]
    keypoints, confidence = [], []
    for p in range(P):
        hidden = np.zeros((T, len(rig), 2, 21), dtype=bool)
        if occlude:
            safe = np.nan_to_num(joints[:, p], nan=1e3)  # an absent hand hides nothing
            hidden = occlusion(rig, HandsTruth(safe, np.full((T, 2, 2, 3), np.nan), np.zeros((2, 20))), 0.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an absent person's all-NaN frames
            detections, _ = simulate_detections(rig, joints[:, p], hidden, detector, fps, seed + 101 * p)
        keypoints.append(detections.keypoints)
        confidence.append(detections.confidence)
    keypoints = np.concatenate(keypoints, axis=2)  # [T, C, 2P, 21, 2], slots person-major
    confidence = np.concatenate(confidence, axis=2)
    true_pixels = np.moveaxis(rig.project(joints.reshape(T, 2 * P, 21, 3)), 0, 1)  # [T, C, 2P, 21, 2]
    rng = np.random.default_rng(seed)
    scene = Scene(rig, [], joints)
    for t in range(T):
        views, labels = [], []
        for c in range(len(rig)):
            present = rng.permutation(np.flatnonzero((confidence[t, c] > 0).any(axis=-1)))
            # The detector may have swapped two slots: each 2D hand's truth is the true hand
            # it lies on.
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                distance = np.nanmedian(np.linalg.norm(keypoints[t, c, present, None] - true_pixels[t, c, None], axis=-1), axis=-1)
            labels.append(np.argmin(np.nan_to_num(distance, nan=np.inf), axis=1) if present.size else np.zeros(0, int))
            sides = tuple(SIDES[s % 2] for s in present)
            views.append(ViewHands(keypoints[t, c, present], confidence[t, c, present], sides))
        scene.frames.append(FrameObservations(t, t / fps, tuple(views)))
        scene.labels.append(labels)
    return scene


@dataclass
class Score:
    """recall: share of the truth hand-frames seen by 2 views (after the confirmation frames)
    that a reported hand carries. false: share of reported hand-frames that carry no hand, or
    one another reported hand carries too. switches: times a truth hand changed track.
    wrong: 2D hands given to a track that carries another hand. carried: {track: set of truth
    hands it carried}."""

    recall: float
    false: float
    switches: int
    wrong: int
    hand_frames: int
    carried: dict


def score(scene: Scene, results: list[list[AssociatedHand]], settle_frames: int = 3) -> Score:
    T, P = scene.truth.shape[:2]
    seen_by_two = np.zeros((T, 2 * P), dtype=bool)
    for t in range(T):
        counts = np.zeros(2 * P, dtype=int)
        for labels in scene.labels[t]:
            counts[np.unique(labels[labels >= 0])] += 1
        seen_by_two[t] = counts >= 2
    # Each truth hand counts from settle_frames after it is first seen by two views.
    due = np.zeros_like(seen_by_two)
    for h in range(2 * P):
        first = np.flatnonzero(seen_by_two[:, h])
        if first.size:
            due[first[0] + settle_frames - 1 :, h] = seen_by_two[first[0] + settle_frames - 1 :, h]
    found = np.zeros_like(due)
    false = wrong = reported = switches = 0
    last_track = {}
    carried: dict[int, set] = {}
    for t, hands in enumerate(results):
        owners = {}
        for hand in hands:
            views = np.flatnonzero(hand.assignment >= 0)
            labels = np.array([scene.labels[t][c][hand.assignment[c]] for c in views])
            values, counts = np.unique(labels, return_counts=True)
            truth = int(values[np.argmax(counts)])
            wrong += int(np.sum(labels != truth))
            reported += 1
            if truth < 0 or truth in owners:
                false += 1
                continue
            owners[truth] = hand.track
            carried.setdefault(hand.track, set()).add(truth)
            found[t, truth] = True
            if truth in last_track and last_track[truth] != hand.track:
                switches += 1
            last_track[truth] = hand.track
    recall = float(found[due].mean()) if due.any() else 1.0
    return Score(recall, false / max(reported, 1), switches, wrong, reported, carried)
