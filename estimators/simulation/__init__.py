"""Simulated recordings with known truth, deterministic from a seed.

Two simulators: :mod:`.basic` (a ring of cameras, smoothly moving hands, Gaussian pixel noise;
for tests and benchmarks of the estimators) and :mod:`.operating_room` (a surgeon's hands, or a
crew's (:mod:`.crew`), filmed by 12 GoPro-class cameras at the published complexity levels, with
occlusion and a realistic detector error model; docs/simulation.md).
"""

from .basic import SimulatedSequence, hand_motion, observe, ring_rig, simulate
from .crew import CrewModel, CrewTruth, crew_hands
from .detector import DetectorModel, simulate_crew_detections, simulate_detections, simulate_oracle_detections
from .occlusion import ensure_min_views, occlusion
from .operating_room import (
    CREW_LEVELS,
    LEVELS,
    SURGEON_LEVELS,
    Level,
    OperatingRoomSequence,
    level,
    simulate_operating_room,
    write_sequence,
)
from .room import GOPRO_DISTORTION, GOPRO_FOCAL_PX, GOPRO_SIZE, SITE, operating_room_rig
from .surgeon import HandsTruth, SceneModel, surgeon_hands

__all__ = [
    "SimulatedSequence",
    "hand_motion",
    "observe",
    "ring_rig",
    "simulate",
    "CrewModel",
    "CrewTruth",
    "crew_hands",
    "DetectorModel",
    "simulate_crew_detections",
    "simulate_detections",
    "simulate_oracle_detections",
    "ensure_min_views",
    "occlusion",
    "LEVELS",
    "SURGEON_LEVELS",
    "CREW_LEVELS",
    "Level",
    "OperatingRoomSequence",
    "level",
    "simulate_operating_room",
    "write_sequence",
    "GOPRO_DISTORTION",
    "GOPRO_FOCAL_PX",
    "GOPRO_SIZE",
    "SITE",
    "operating_room_rig",
    "HandsTruth",
    "SceneModel",
    "surgeon_hands",
]
