"""A simulated operating room at the published complexity levels, deterministic from a seed.

The published evaluation used a real surgical dataset that is not released; this simulator is
built to be as demanding, and to be fitted to a user's own detector. It has three parts, each in
its own module, the last two with a dataclass of documented parameters (docs/simulation.md lists
them all):

- the rig (:func:`.room.operating_room_rig`): 12 GoPro-class cameras, 4K portrait
  (2160 x 3840), 30 fps; 4 far-field cameras high on the walls about 3 m from the surgical site
  and 8 near-field cameras about 1.2 m from it, around an operating table;
- the scene (:class:`.surgeon.SceneModel`): a surgeon's two articulated hands above the site
  (finger flexion and abduction changing smoothly within anatomical limits, wrist trajectories
  and orientations) and the tools they hold, which occlude (:mod:`.occlusion`);
- the detector (:class:`.detector.DetectorModel`): pixel noise that grows as the hand gets small
  in the image, heavy tails, confidence correlated with the error, occluded joints either
  missing or wrong with low-to-medium confidence, confident gross outliers, left/right swaps,
  tracks lost for stretches, and whole views dropping out.

This module holds the complexity levels and the one call that runs the three parts.

The complexity levels of the published work are presets (:data:`LEVELS`): L0 mostly static with
every joint visible in at least 2 views; L1 slow motion, small tools, moderate occlusion; L2
fast motion up to about 1 m/s, large tools, strong occlusion. The multi-person levels add a
crew (:class:`.crew.CrewModel`) whose detections carry no identity: L3 static multi-person (three
people, limited motion, good observability); L4 partial observability (people interact, hands
and tools partly hidden, bodies hiding whole hands from some views); L5 dynamic multi-person
(people enter and leave, frequent occlusion).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Rig
from ..io import write_detections, write_poses, write_rig_toml
from ..io.atomic import atomic_write
from ..skeleton import NUM_JOINTS
from ..types import Detections, HandSlot, Poses
from .crew import CrewModel, crew_hands
from .detector import DetectorModel, simulate_crew_detections, simulate_detections, simulate_oracle_detections
from .occlusion import ensure_min_views, occlusion
from .room import operating_room_rig
from .surgeon import SceneModel, surgeon_hands


@dataclass
class Level:
    name: str
    description: str
    scene: SceneModel
    detector: DetectorModel
    min_views: int = 0
    """If > 0, joints occluded in too many views are made visible in the best ones, so every
    joint is seen by at least this many views (L0's definition)."""
    crew: CrewModel | None = None
    """Several people (L3-L5); None: one surgeon, whose detections carry their identity."""


LEVELS = {
    "L0": Level(
        "L0",
        "mostly static, no tools, every joint visible in at least 2 views",
        SceneModel(wrist_speed=0.01, wrist_range=0.01, rotation_range_deg=5.0, articulation=0.1, articulation_rate=0.1),
        DetectorModel(gross_rate=0.005),
        min_views=2,
    ),
    "L1": Level(
        "L1",
        "slow motion, small tools, moderate occlusion",
        SceneModel(wrist_speed=0.12, wrist_range=0.06, articulation=0.5, tool_radius=0.005, tool_length=0.14),
        DetectorModel(gross_rate=0.01, swap_rate=0.002, loss_rate=0.002, view_dropout=0.01),
    ),
    "L2": Level(
        "L2",
        "fast motion up to about 1 m/s, large tools, strong occlusion",
        SceneModel(
            wrist_speed=0.2, wrist_range=0.10, reach_rate=0.4, reach_peak_speed=0.6, rotation_range_deg=40.0,
            articulation=0.9, articulation_rate=0.8, tool_radius=0.018, tool_length=0.25,
        ),
        DetectorModel(gross_rate=0.03, occluded_missing=0.4, swap_rate=0.005, loss_rate=0.005, view_dropout=0.03),
    ),
    "L3": Level(
        "L3",
        "static multi-person: three people, limited motion, good observability",
        SceneModel(wrist_speed=0.03, wrist_range=0.02, rotation_range_deg=10.0, articulation=0.3, articulation_rate=0.2),
        DetectorModel(gross_rate=0.005, swap_rate=0.002),
        min_views=2,
        crew=CrewModel(people=3, working_distances=(0.12, 0.12, 0.25)),
    ),
    "L4": Level(
        "L4",
        "partial observability: three people interacting, hands and tools partly hidden, bodies hiding whole hands",
        SceneModel(wrist_speed=0.12, wrist_range=0.06, articulation=0.6, tool_radius=0.01, tool_length=0.18),
        DetectorModel(gross_rate=0.02, swap_rate=0.003, loss_rate=0.005, view_dropout=0.02),
        crew=CrewModel(people=3, working_distances=(0.04, 0.04, 0.16), body_radius=0.17),
    ),
    "L5": Level(
        "L5",
        "dynamic multi-person: people enter and leave, frequent occlusion",
        SceneModel(
            wrist_speed=0.15, wrist_range=0.08, reach_rate=0.2, reach_peak_speed=0.6, rotation_range_deg=30.0,
            articulation=0.7, articulation_rate=0.6, tool_radius=0.012, tool_length=0.2,
        ),
        DetectorModel(gross_rate=0.02, occluded_missing=0.4, swap_rate=0.004, loss_rate=0.005, view_dropout=0.02),
        crew=CrewModel(people=3, working_distances=(0.06, 0.06, 0.18), body_radius=0.17, enter_leave=True),
    ),
}  # fmt: skip
SURGEON_LEVELS = tuple(name for name, spec in LEVELS.items() if spec.crew is None)
"""L0-L2: one surgeon, whose detections carry their identity (what the estimators take today)."""
CREW_LEVELS = tuple(name for name, spec in LEVELS.items() if spec.crew is not None)
"""L3-L5: several people, detections without identities."""


def level(name: str, config_file: str | Path | None = None) -> Level:
    """A level preset, optionally with [scene] / [detector] overrides from a TOML file."""
    try:
        base = LEVELS[name]
    except KeyError:
        raise ValueError(f"level must be one of {sorted(LEVELS)}, got {name!r}") from None
    if config_file is None:
        return base
    overrides = tomllib.loads(Path(config_file).read_text())
    sections = {"scene", "detector"} | ({"crew"} if base.crew is not None else set())
    unknown = sorted(set(overrides) - sections)
    if unknown:
        expected = "[scene], [detector] and/or [crew]" if base.crew is not None else "[scene] and/or [detector]"
        raise ValueError(f"{config_file}: unknown section(s) {unknown}; expected {expected}")
    scene = _override(base.scene, overrides.get("scene", {}), f"{config_file} [scene]")
    detector = _override(base.detector, overrides.get("detector", {}), f"{config_file} [detector]")
    spec = dataclasses.replace(base, scene=scene, detector=detector)
    if base.crew is not None:
        spec = dataclasses.replace(spec, crew=_override(base.crew, overrides.get("crew", {}), f"{config_file} [crew]"))
    return spec


def _override(model, values: dict, where: str):
    known = {f.name for f in dataclasses.fields(model)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
    for key, value in values.items():
        if isinstance(getattr(model, key), tuple):
            values[key] = tuple(value)
    return dataclasses.replace(model, **values)


@dataclass
class OperatingRoomSequence:
    """A simulated recording with its truth. H true hands: 2 for one surgeon (left, right), 2
    per person with a crew (person p's left hand 2p, right 2p + 1), NaN while a person is absent."""

    level: Level
    rig: Rig
    truth: np.ndarray  # [T, H, 21, 3]
    detections: Detections
    truth_2d: Detections
    hidden: np.ndarray  # [T, C, H, 21]
    bone_lengths: np.ndarray  # [H, 20]
    seed: int
    fps: float
    info: dict = field(default_factory=dict)
    truth_hands: tuple[HandSlot, ...] = (HandSlot("left"), HandSlot("right"))
    """[H] the true hands' slots: with a crew (side, p) of person p, carrying ``person`` = p."""

    @property
    def hands(self) -> tuple[HandSlot, ...]:
        """The true hands' slots."""
        return self.truth_hands

    def oracle_detections(self) -> Detections:
        """The detections with the true association (slots :attr:`hands`, ``assigned`` True):
        the same pixels and confidences, swapped views included, each under the hand it truly
        is; recomputed from the seed, so the same every time."""
        return simulate_oracle_detections(
            self.rig, self.truth, self.hidden, self.level.detector, self.fps, self.seed, self.truth_hands
        )

    def truth_poses(self) -> Poses:
        T, H = self.truth.shape[:2]
        return Poses(
            frames=self.detections.frames,
            times=self.detections.times,
            joints=self.truth,
            valid=np.all(np.isfinite(self.truth), axis=-1),  # a crew member's hands are NaN while away
            views=(self.truth_2d.confidence == 1.0).sum(axis=1),
            reprojection_error=np.zeros((T, H, NUM_JOINTS)),
            hands=self.truth_hands,
        )


def simulate_operating_room(
    level_name: str | Level = "L1", frames: int = 300, seed: int = 0, fps: float = 30.0, distortion: bool = False,
    speed: float = 1.0,
) -> OperatingRoomSequence:
    """Simulate ``frames`` frames of a surgeon's hands (L0, L1, L2) or of a crew's (L3, L4, L5)
    at a complexity level. speed: a surgeon's motion runs this many times as fast as the level
    says (:func:`.surgeon.surgeon_hands`; the slower and faster motion variants)."""
    spec = level_name if isinstance(level_name, Level) else level(level_name)
    rig = operating_room_rig(distortion=distortion, seed=seed)
    if spec.crew is not None:
        if speed != 1.0:
            raise ValueError("speed is for a surgeon's levels (L0-L2)")
        return _simulate_crew(spec, rig, frames, seed, fps)
    hands = surgeon_hands(frames, spec.scene, fps=fps, seed=seed, speed=speed)
    hidden = occlusion(rig, hands, spec.scene.tool_radius)
    if spec.min_views > 0:
        hidden = ensure_min_views(rig, hands.joints, hidden, spec.min_views)
    detections, truth_2d = simulate_detections(rig, hands.joints, hidden, spec.detector, fps, seed)
    info = _figures(spec, frames, fps, seed, hands.joints, hidden, detections, truth_2d)
    if speed != 1.0:  # (only then: a level's files stay as they were)
        info["speed"] = speed
    return OperatingRoomSequence(spec, rig, hands.joints, detections, truth_2d, hidden, hands.bone_lengths, seed, fps, info)


def _simulate_crew(spec: Level, rig: Rig, frames: int, seed: int, fps: float) -> OperatingRoomSequence:
    crew = crew_hands(frames, spec.scene, spec.crew, fps=fps, seed=seed)
    hands = crew.hands
    H = hands.joints.shape[1]
    hidden = occlusion(
        rig, hands, spec.scene.tool_radius, chunk=max(25, 500 // H), bodies=crew.bodies, body_radius=spec.crew.body_radius
    )
    if spec.min_views > 0:
        hidden = ensure_min_views(rig, hands.joints, hidden, spec.min_views)
    detections, truth_2d = simulate_crew_detections(
        rig, hands.joints, hidden, spec.detector, fps, seed,
        view_tracks=spec.crew.view_tracks, body_labels=spec.crew.body_labels,
    )  # fmt: skip
    info = _figures(spec, frames, fps, seed, hands.joints, hidden, detections, truth_2d)
    in_image = np.isfinite(truth_2d.keypoints[..., 0])  # [T, C, H, 21]
    shown = in_image.any(axis=-1)
    whole_hidden = shown & ~(in_image & ~hidden).any(axis=-1)
    info.update(
        {
            "people": spec.crew.people,
            "present_share": crew.present.mean(axis=0).round(4).tolist(),
            "hand_frames": int(crew.present.sum() * 2),
            "whole_hand_hidden_share": float(whole_hidden.sum() / max(shown.sum(), 1)),
        }
    )
    slots = tuple(HandSlot(side, p, person=p) for p in range(spec.crew.people) for side in ("left", "right"))
    return OperatingRoomSequence(
        spec, rig, hands.joints, detections, truth_2d, hidden, hands.bone_lengths, seed, fps, info, slots
    )


def _figures(spec: Level, frames: int, fps: float, seed: int, joints, hidden, detections, truth_2d) -> dict:
    """scene.json's figures of a run: occlusion, observability, wrist speed, detected share."""
    visible_views = (truth_2d.confidence == 1.0).sum(axis=1)
    in_truth = np.all(np.isfinite(joints), axis=-1)  # an absent person's hands do not count
    with np.errstate(invalid="ignore"):
        speed = np.linalg.norm(np.diff(joints[:, :, 0], axis=0), axis=-1) * fps
    speed = speed[np.isfinite(speed)]
    shown = in_truth[:, None] if spec.crew is not None else np.ones_like(hidden)
    detected = (detections.confidence > 0).mean() if spec.crew is None else _detected_share(detections, in_truth)
    return {
        "level": spec.name,
        "description": spec.description,
        "frames": frames,
        "fps": fps,
        "seed": seed,
        "hidden_share": float(hidden[np.broadcast_to(shown, hidden.shape)].mean()),
        "joints_under_2_visible_views": float((visible_views[in_truth] < 2).mean()),
        "wrist_speed_p50_mps": float(np.median(speed)) if speed.size else 0.0,
        "wrist_speed_max_mps": float(speed.max()) if speed.size else 0.0,
        "observed_share": float(detected),
    }


def _detected_share(detections: Detections, in_truth: np.ndarray) -> float:
    """Detected joint views over the joint views of the hands present (unassigned detections
    have no true slot to divide by)."""
    C = len(detections.cameras)
    return float((detections.confidence > 0).sum() / max(in_truth.sum() * C, 1))


def write_sequence(sequence: OperatingRoomSequence, folder: str | Path) -> dict[str, Path]:
    """rig.toml, detections.jsonl, truth.jsonl (3D), truth_2d.jsonl and scene.json in folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {
        "rig": folder / "rig.toml",
        "detections": folder / "detections.jsonl",
        "truth": folder / "truth.jsonl",
        "truth_2d": folder / "truth_2d.jsonl",
        "scene": folder / "scene.json",
    }
    write_rig_toml(sequence.rig, paths["rig"])
    write_detections(sequence.detections, paths["detections"])
    write_poses(sequence.truth_poses(), paths["truth"])
    write_detections(sequence.truth_2d, paths["truth_2d"])
    description = {
        **sequence.info,
        "scene": dataclasses.asdict(sequence.level.scene),
        "detector": dataclasses.asdict(sequence.level.detector),
        "bone_lengths_m": sequence.bone_lengths.round(5).tolist(),
    }
    if sequence.level.scene.bone_variation == 0:  # (only then: a level's files stay as they were)
        del description["scene"]["bone_variation"]
    if sequence.level.crew is not None:
        description["crew"] = dataclasses.asdict(sequence.level.crew)
    atomic_write(paths["scene"], json.dumps(description, indent=2) + "\n")
    return paths
