"""Occlusion: which joints each camera cannot see behind a hand part or a tool."""

from __future__ import annotations

import numpy as np

from ..camera import Rig
from ..skeleton import BONES, NUM_JOINTS
from .surgeon import HandsTruth

# Capsule radii of the hand's own parts (m): the palm is wide, fingers are thin.
_PALM_BONES = {0, 4, 8, 12, 16}  # bone indices from the wrist to each finger base
_BONE_RADIUS = np.array([0.016 if b in _PALM_BONES else 0.008 for b in range(len(BONES))])


def _segment_distance(p0, p1, q0, q1):
    """Distance between segments p0-p1 and q0-q1 (broadcast over leading axes) and the
    parameter s in [0, 1] of the closest point on p."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    denom = np.maximum(a * e - b * b, 1e-15)
    s = np.clip((b * f - c * e) / denom, 0.0, 1.0)
    t = np.clip((b * s + f) / np.maximum(e, 1e-15), 0.0, 1.0)
    s = np.clip((b * t - c) / np.maximum(a, 1e-15), 0.0, 1.0)
    closest = (p0 + d1 * s[..., None]) - (q0 + d2 * t[..., None])
    return np.linalg.norm(closest, axis=-1), s


def _capsules(truth: HandsTruth, tool_radius: float, frames: slice, bodies, body_radius: float):
    """Capsules of every hand's bones (and tools, and bodies) for some frames: ends a, b
    [T, K, 3], radius [K], and exempt [H, 21, K]: capsule k ends at joint j of hand h (it cannot
    hide it). NaN capsules (an absent person's) hide nothing."""
    joints = truth.joints[frames]
    T, H = joints.shape[:2]
    a = joints[:, :, BONES[:, 0]].reshape(T, -1, 3)
    b = joints[:, :, BONES[:, 1]].reshape(T, -1, 3)
    radius = np.tile(_BONE_RADIUS, H)
    n_bones = len(BONES)
    exempt = np.zeros((H, NUM_JOINTS, H * n_bones), dtype=bool)
    for h in range(H):
        for k, (parent, child) in enumerate(BONES):
            exempt[h, parent, h * n_bones + k] = exempt[h, child, h * n_bones + k] = True
    tools = truth.tools[frames]
    if tool_radius > 0 and np.isfinite(tools).any():
        a = np.concatenate([a, tools[:, :, 0]], axis=1)
        b = np.concatenate([b, tools[:, :, 1]], axis=1)
        radius = np.concatenate([radius, np.full(H, tool_radius)])
        exempt = np.concatenate([exempt, np.zeros((H, NUM_JOINTS, H), dtype=bool)], axis=2)
    if bodies is not None and body_radius > 0:
        P = bodies.shape[1]
        a = np.concatenate([a, bodies[frames, :, 0]], axis=1)
        b = np.concatenate([b, bodies[frames, :, 1]], axis=1)
        radius = np.concatenate([radius, np.full(P, body_radius)])
        exempt = np.concatenate([exempt, np.zeros((H, NUM_JOINTS, P), dtype=bool)], axis=2)
    return a, b, radius, exempt


def occlusion(
    rig: Rig,
    truth: HandsTruth,
    tool_radius: float,
    chunk: int = 250,
    bodies: np.ndarray | None = None,
    body_radius: float = 0.0,
) -> np.ndarray:
    """[T, C, H, 21] True where a joint is hidden from a camera by a hand part, a tool or a body.

    Each line of sight from a camera centre to a joint is tested against capsules: every bone
    of every hand (except the bones that end at that joint), each hand's tool and each body
    (bodies [T, P, 2, 3], the axis of a capsule of ``body_radius``). A joint is hidden when a
    capsule crosses the line of sight before it. Frames go in chunks to bound memory.
    """
    T, H = truth.joints.shape[:2]
    centres = np.stack([c.center for c in rig.cameras])  # [C, 3]
    hidden = np.zeros((T, len(rig), H, NUM_JOINTS), dtype=bool)
    for start in range(0, T, chunk):
        frames = slice(start, min(start + chunk, T))
        a, b, radius, exempt = _capsules(truth, tool_radius, frames, bodies, body_radius)
        target = truth.joints[frames][..., None, :]  # [t, H, 21, 1, 3]
        for c, eye in enumerate(centres):
            # Lines of sight [t, H, 21, 1, 3] against capsules [t, 1, 1, K, 3].
            dist, s = _segment_distance(eye, target, a[:, None, None], b[:, None, None])
            length = np.linalg.norm(target - eye, axis=-1)
            before_joint = s * length < length - radius
            hidden[frames, c] = np.any((dist < radius) & before_joint & ~exempt, axis=-1)
    return hidden


def ensure_min_views(rig: Rig, joints: np.ndarray, hidden: np.ndarray, min_views: int) -> np.ndarray:
    """hidden [T, C, H, 21] with joints [T, H, 21, 3] un-hidden in their nearest cameras until
    each is visible in ``min_views`` views (where enough cameras have it in the image)."""
    projected = np.moveaxis(rig.project(joints), 0, 1)
    sizes = np.array([c.size for c in rig.cameras], dtype=np.float64)[None, :, None, None, :]
    in_image = np.all((projected >= 0) & (projected <= sizes - 1), axis=-1)
    depth = np.moveaxis(rig.depths(joints), 0, 1)  # [T, C, 2, 21]
    depth_order = np.argsort(depth, axis=1)
    visible = in_image & ~hidden
    short = visible.sum(axis=1) < min_views  # [T, 2, 21]
    if not np.any(short):
        return hidden
    hidden = hidden.copy()
    for t, h, j in zip(*np.nonzero(short)):
        for c in depth_order[t, :, h, j]:
            if visible[t, :, h, j].sum() >= min_views:
                break
            if in_image[t, c, h, j] and hidden[t, c, h, j]:
                hidden[t, c, h, j] = False
                visible[t, c, h, j] = True
    return hidden
