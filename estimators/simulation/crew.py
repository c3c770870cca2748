"""Several people at the table: a surgical crew's hands, bodies and comings and goings.

Each person is one simulated surgeon (:func:`.surgeon.surgeon_hands`, their own seed) turned to
stand at their own place around the site; optionally each has a body (a capsule that hides what
is behind it) and, in the dynamic level, people enter and leave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import axis_angle_to_matrix
from ..skeleton import BONES, NUM_JOINTS
from .room import SITE
from .surgeon import HandsTruth, SceneModel, surgeon_hands

# A person's seed is the recording's seed plus this stride times their index.
_PERSON_SEED_STRIDE = 1_009


@dataclass
class CrewModel:
    """Who stands around the table, and what the multi-person 2D detector tells of identity."""

    people: int = 2
    """Number of people (at most len(azimuths_deg))."""
    azimuths_deg: tuple[float, ...] = (0.0, 180.0, 90.0)
    """Where each person stands, degrees about the vertical through the site: 0 = the surgeon's
    side of the table (-y), 180 = across the table (+y), 90 = its foot (+x)."""
    working_distances: tuple[float, ...] = (0.12, 0.12, 0.25)
    """How far each person's working spot is pulled back from the site towards them, m (one per
    azimuth); small values bring the crew's hands together (they interact)."""
    body_radius: float = 0.0
    """Radius of each person's torso and head, one capsule from hip to head height, m; it hides
    what lies behind it in a view (0 = bodies not modelled)."""
    body_distance: float = 0.45
    """Distance from the person's working spot back to the axis of their body, m."""
    enter_leave: bool = False
    """Everyone but the first person enters and leaves: each is present for one stretch."""
    presence_share: tuple[float, float] = (0.3, 0.7)
    """With enter_leave: the share of the recording each such person is present, drawn uniformly."""
    approach_s: float = 1.5
    """With enter_leave: seconds over which a person's hands and body come in (or go out)."""
    approach_m: float = 0.5
    """With enter_leave: how far out the hands start when coming in (and end when going out), m."""
    view_tracks: bool = False
    """The 2D detector runs a per-camera tracker: each detection carries a "view_track" id that
    stays while the hand is seen in consecutive frames of that view and is new after a gap."""
    body_labels: bool = False
    """The 2D detector is whole-body: each detection carries a "body" label, the same for both
    hands of one person within a view and frame (the number itself means nothing across views
    or frames)."""

    def __post_init__(self):
        places = min(len(self.azimuths_deg), len(self.working_distances))
        if not 1 <= self.people <= places:
            raise ValueError(
                f"crew: people must be between 1 and {places} (one azimuth and working distance each), got {self.people}"
            )


@dataclass
class CrewTruth:
    """The crew's hands (2 per person: person p's left is hand 2p, right 2p + 1), NaN where
    the person is absent, and who is present when."""

    hands: HandsTruth
    present: np.ndarray  # [T, P] bool
    bodies: np.ndarray  # [T, P, 2, 3] each body's axis (hip, head), NaN when absent or not modelled


def _minimum_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _presence(rng, n_frames: int, fps: float, crew: CrewModel) -> tuple[np.ndarray, np.ndarray]:
    """present [T, P] and away [T, P]: how far out (0 at work, 1 at approach_m) each person is."""
    present = np.ones((n_frames, crew.people), dtype=bool)
    away = np.zeros((n_frames, crew.people))
    if not crew.enter_leave:
        return present, away
    frame = np.arange(n_frames)
    ramp = max(crew.approach_s * fps, 1.0)
    for p in range(1, crew.people):
        length = int(round(rng.uniform(*crew.presence_share) * n_frames))
        start = int(rng.integers(0, max(n_frames - length, 0) + 1))
        stop = start + length
        present[:, p] = (frame >= start) & (frame < stop)
        coming = 1.0 - _minimum_jerk((frame - start) / ramp)
        going = _minimum_jerk((frame - (stop - ramp)) / ramp)
        away[:, p] = np.maximum(coming, going)
    return present, away


def _place(points: np.ndarray, shift: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """points [T, ..., 3] moved by shift [T, 3] and turned by ``turn`` about the site."""
    return (points - SITE + shift.reshape(shift.shape[:1] + (1,) * (points.ndim - 2) + (3,))) @ turn.T + SITE


def crew_hands(n_frames: int, scene: SceneModel, crew: CrewModel, fps: float = 30.0, seed: int = 0) -> CrewTruth:
    """The hands of ``crew.people`` people working around the site, each placed at their
    azimuth: person p's left hand is hand 2p, their right 2p + 1."""
    rng = np.random.default_rng(seed + 104_729)
    present, away = _presence(rng, n_frames, fps, crew)
    H = 2 * crew.people
    joints = np.full((n_frames, H, NUM_JOINTS, 3), np.nan)
    tools = np.full((n_frames, H, 2, 3), np.nan)
    lengths = np.zeros((H, len(BONES)))
    bodies = np.full((n_frames, crew.people, 2, 3), np.nan)
    for p in range(crew.people):
        person = surgeon_hands(n_frames, scene, fps=fps, seed=seed + _PERSON_SEED_STRIDE * p)
        turn = axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(crew.azimuths_deg[p])]))
        # The surgeon model works at the -y side of the site; pull back, come in, then turn.
        back = np.array([0.0, -1.0, 0.0])
        shift = (crew.working_distances[p] + crew.approach_m * away[:, p])[:, None] * back  # [T, 3]
        here = present[:, p]
        hands = slice(2 * p, 2 * p + 2)
        joints[here, hands] = _place(person.joints, shift, turn)[here]
        tools[here, hands] = _place(person.tools, shift, turn)[here]
        lengths[hands] = person.bone_lengths
        if crew.body_radius > 0:
            axis = back * crew.body_distance + np.array([[0.0, 0.0, -0.15], [0.0, 0.0, 0.6]])  # hip to head
            body = np.broadcast_to(axis + SITE, (n_frames, 2, 3))
            bodies[here, p] = _place(body, shift, turn)[here]
    return CrewTruth(HandsTruth(joints, tools, lengths), present, bodies)
