"""The 21-joint hand model shared by MediaPipe, COCO-WholeBody and RTMPose hand models.

0 wrist; 1-4 thumb CMC, MCP, IP, tip; 5-8 index MCP, PIP, DIP, tip; 9-12 middle; 13-16 ring;
17-20 pinky. Each finger's chain hangs off the wrist, so bone i is (PARENTS[i], i) for i = 1..20.

Hand frame used by :func:`articulated_hand`: origin at the wrist, +y distal (towards the middle
MCP), +z volar (out of the palm), +x radial (thumb side) for a right hand; a left hand is the
mirror image (x -> -x).
"""

from __future__ import annotations

import numpy as np

NUM_JOINTS = 21

JOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)  # fmt: skip

FINGERS = {
    "thumb": (1, 2, 3, 4),
    "index": (5, 6, 7, 8),
    "middle": (9, 10, 11, 12),
    "ring": (13, 14, 15, 16),
    "pinky": (17, 18, 19, 20),
}
FINGER_NAMES = tuple(FINGERS)

PARENTS = np.array([-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19])

# [20, 2] (parent, child) joint pairs.
BONES = np.array([(PARENTS[j], j) for j in range(1, NUM_JOINTS)])

FINGERTIPS = np.array([4, 8, 12, 16, 20])
MCP_JOINTS = np.array([2, 5, 9, 13, 17])

# Pairs across the nearly rigid palm (wrist and the four finger MCPs) that are not bones. Their
# distances change by a few millimetres at most when the palm arches, so fixing them is a
# rotation-invariant shape prior that costs one native RangeFactor3 each.
PALM_PAIRS = np.array([(5, 9), (9, 13), (13, 17), (5, 13), (9, 17), (5, 17)])

# Bend-angle limits (radians) at each finger's three joints, proximal to distal, after the
# flexion ranges used by Spurr et al. (2020, "Weakly supervised 3D hand pose estimation via
# biomechanical constraints"): the factor graph's optional joint-limit factors and the published
# method's biomechanical term.
BEND_LIMITS = {"thumb": (1.0, 1.0, 1.6), "other": (1.6, 1.9, 1.6)}

# Adult default bone lengths in metres, in BONES order.
# Phalanges: segment-to-hand-length ratios of Buchholz, Armstrong & Goldstein (1992),
# "Anthropometric data for describing the kinematics of the human hand", Ergonomics 35(3),
# for a hand length of 0.19 m (about the adult mean). Wrist -> MCP lengths include the carpus,
# because the keypoint "wrist" sits at the wrist crease, not at the carpometacarpal joint; they
# match the caliscope recording's triangulated wrist -> index / middle MCP (9.6 cm, 9.2 cm).
_HAND_LENGTH = 0.19
_PHALANX_RATIOS = {
    "thumb": (0.251, 0.196, 0.158),
    "index": (0.265, 0.143, 0.097),
    "middle": (0.277, 0.170, 0.108),
    "ring": (0.259, 0.165, 0.107),
    "pinky": (0.206, 0.117, 0.093),
}
_WRIST_TO_BASE = {"thumb": 0.035, "index": 0.093, "middle": 0.091, "ring": 0.084, "pinky": 0.078}


def _default_bone_lengths() -> np.ndarray:
    lengths = []
    for finger in FINGER_NAMES:
        lengths.append(_WRIST_TO_BASE[finger])
        lengths.extend(r * _HAND_LENGTH for r in _PHALANX_RATIOS[finger])
    return np.array(lengths)


DEFAULT_BONE_LENGTHS = _default_bone_lengths()
DEFAULT_BONE_LENGTHS.setflags(write=False)

# Palm geometry of the hand frame: the in-plane angle (degrees, radial positive) of each finger's
# base joint seen from the wrist, and of the finger's straight direction beyond it.
_BASE_ANGLE_DEG = {"thumb": 50.0, "index": 15.0, "middle": 2.0, "ring": -11.0, "pinky": -24.0}
_FINGER_ANGLE_DEG = {"thumb": 40.0, "index": 6.0, "middle": 0.0, "ring": -6.0, "pinky": -12.0}
_THUMB_OPPOSITION_DEG = 35.0  # the thumb rests rotated out of the palm plane, towards volar


def bone_index(parent: int, child: int) -> int:
    """Index into BONES of the bone (parent, child)."""
    matches = np.flatnonzero((BONES[:, 0] == parent) & (BONES[:, 1] == child))
    if matches.size == 0:
        raise KeyError(f"({parent}, {child}) is not a bone")
    return int(matches[0])


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """[..., 21, 3] joints -> [..., 20] bone lengths (NaN where a joint is NaN)."""
    joints = np.asarray(joints, dtype=np.float64)
    return np.linalg.norm(joints[..., BONES[:, 1], :] - joints[..., BONES[:, 0], :], axis=-1)


def pair_distances(joints: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """[..., 21, 3] joints -> [..., P] distances between the joint pairs [P, 2]."""
    joints = np.asarray(joints, dtype=np.float64)
    return np.linalg.norm(joints[..., pairs[:, 1], :] - joints[..., pairs[:, 0], :], axis=-1)


def _rotate_towards(direction: np.ndarray, towards: np.ndarray, angle: float) -> np.ndarray:
    return np.cos(angle) * direction + np.sin(angle) * towards


def articulated_hand(
    side: str = "right",
    flexion: np.ndarray | None = None,
    abduction: np.ndarray | None = None,
    lengths: np.ndarray | None = None,
) -> np.ndarray:
    """[21, 3] joints of a hand in its own frame (see module docstring).

    flexion: [5, 3] radians per finger (thumb..pinky) at its three joints (MCP, PIP, DIP; for the
    thumb CMC-MCP, MCP, IP), positive curls towards the palm. abduction: [5] radians, radial
    positive, applied at the base of each finger. lengths: [20] bone lengths (default adult).
    """
    flexion = np.zeros((5, 3)) if flexion is None else np.asarray(flexion, dtype=np.float64).reshape(5, 3)
    abduction = np.zeros(5) if abduction is None else np.asarray(abduction, dtype=np.float64).reshape(5)
    lengths = DEFAULT_BONE_LENGTHS if lengths is None else np.asarray(lengths, dtype=np.float64).reshape(20)
    x, y, z = np.eye(3)
    joints = np.zeros((NUM_JOINTS, 3))
    bone = 0
    for f, finger in enumerate(FINGER_NAMES):
        chain = FINGERS[finger]
        base_angle = np.radians(_BASE_ANGLE_DEG[finger])
        base_dir = np.cos(base_angle) * y + np.sin(base_angle) * x
        if finger == "thumb":
            base_dir = _rotate_towards(base_dir, z, np.radians(15.0))  # the CMC sits volar of the palm plane
        joints[chain[0]] = base_dir * lengths[bone]
        bone += 1
        angle = np.radians(_FINGER_ANGLE_DEG[finger]) + abduction[f]
        direction = np.cos(angle) * y + np.sin(angle) * x
        if finger == "thumb":
            direction = _rotate_towards(direction, z, np.radians(_THUMB_OPPOSITION_DEG))
            # The thumb flexes across the palm: towards volar and ulnar.
            curl_towards = z - 0.6 * x
            curl_towards -= direction * (curl_towards @ direction)
            curl_towards /= np.linalg.norm(curl_towards)
        else:
            curl_towards = z
        total = 0.0
        for k in range(3):
            total += flexion[f, k]
            segment = _rotate_towards(direction, curl_towards, total)
            joints[chain[k + 1]] = joints[chain[k]] + segment * lengths[bone]
            bone += 1
    if side == "left":
        joints[:, 0] *= -1.0
    elif side != "right":
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return joints


def canonical_hand(side: str = "right", lengths: np.ndarray | None = None) -> np.ndarray:
    """[21, 3] a relaxed, slightly curled hand in its own frame: the fallback initial guess."""
    relaxed = np.tile(np.radians([15.0, 20.0, 10.0]), (5, 1))
    relaxed[0] = np.radians([10.0, 10.0, 10.0])
    return articulated_hand(side, flexion=relaxed, lengths=lengths)
