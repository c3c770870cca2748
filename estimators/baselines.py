"""A naive multi-person baseline: the association done the obvious way, to show what a real
association (estimators/association.py) is worth.

Per frame and detected side label, taken as true: the view listing the most hands of that side
seeds one cluster per hand; every other view in turn (most hands first) joins its hands to the
clusters greedily, closest first, where the median distance between the hand's joint rays and the
cluster (its rays while it has one view, its DLT once it has two) is within a gate; hands left
over seed new clusters. Each cluster of 2 views or more is a hand, triangulated by DLT. Hands are
linked from frame to frame, per side, by the nearest 3D wrist (Hungarian, gated) into tracks,
each a hand slot (side, k) with no person. The detector's hints (view_track, body) are not used.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .camera import Rig
from .config import EstimatorConfig
from .methods import estimate
from .prepare import MIN_TRIANGULATED_JOINTS, prepare_observations, triangulate_every_view
from .skeleton import NUM_JOINTS
from .types import HAND_SIDES, Detections, HandSlot, Poses

CLUSTER_GATE_M = 0.06
"""A view's hand joins a cluster when its rays pass this close (median over joints, m): chosen
on L1 and L3 (seed 0, 40 frames), where 4 cm split far-camera hands off their clusters."""
LINK_GATE_M = 0.10
"""A hand continues a track whose last wrist is this close (m); else it starts a new one."""


def naive_estimate(rig: Rig, detections: Detections, config: EstimatorConfig | None = None) -> Poses:
    """3D hands of multi-person detections (slots need not be assigned) by the naive baseline:
    :func:`naive_association`, then the weighted DLT of every frame (method "dlt")."""
    config = config or EstimatorConfig()
    # The naive association's slots are the identity: "auto" keeps estimate's own association out.
    poses = estimate(rig, naive_association(rig, detections, config), "dlt", config.replace(association="auto"))
    poses.info["method"] = "naive"
    return poses


def naive_association(rig: Rig, detections: Detections, config: EstimatorConfig | None = None) -> Detections:
    """Unassigned detections [T, C, K, 21, 2] -> assigned detections [T, C, N, 21, 2], one slot
    HandSlot(side, k) per track the baseline linked (cameras in rig order)."""
    config = config or EstimatorConfig()
    observations = prepare_observations(rig, detections, config)
    detections = observations.detections  # cameras in rig order
    centres = np.stack([camera.center for camera in rig.cameras])  # [C, 3]
    rays = _rays(rig, observations.pixels)  # [T, C, K, 21, 3]
    placed = []  # (frame index, slot, members [C]: the view's detected slot, -1 = none)
    slots: list[HandSlot] = []
    for side in HAND_SIDES:
        columns = np.array([k for k, hand in enumerate(detections.hands) if hand.side == side], dtype=np.int64)
        if not columns.size:
            continue
        linker = _Linker(config.max_gap_s)
        for t in range(len(detections)):
            members, joints = _cluster(
                rig, centres, observations.pixels[t][:, columns], observations.confidence[t][:, columns],
                rays[t][:, columns], config,
            )  # fmt: skip
            for members_row, track in zip(members, linker.link(_hand_centres(joints), float(detections.times[t]))):
                placed.append((t, len(slots) + track, np.where(members_row >= 0, columns[members_row], -1)))
        slots.extend(HandSlot(side, k) for k in range(linker.tracks))
    T, C = len(detections), len(rig)
    keypoints = np.full((T, C, len(slots), NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((T, C, len(slots), NUM_JOINTS))
    for t, slot, members in placed:
        views = np.flatnonzero(members >= 0)
        keypoints[t, views, slot] = detections.keypoints[t, views, members[views]]
        confidence[t, views, slot] = detections.confidence[t, views, members[views]]
    return Detections(keypoints, confidence, detections.frames, detections.times, detections.cameras, tuple(slots))


def _rays(rig: Rig, pixels: np.ndarray) -> np.ndarray:
    """Unit world directions [T, C, K, 21, 3] of undistorted pixels [T, C, K, 21, 2] (NaN stays NaN)."""
    homogeneous = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    out = np.empty(pixels.shape[:-1] + (3,))
    for c, camera in enumerate(rig.cameras):
        # x_cam = K^-1 [u, v, 1], world direction R^T x_cam: as rows, x @ K^-T @ R.
        out[:, c] = homogeneous[:, c] @ np.linalg.inv(camera.K).T @ camera.R
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _cluster(
    rig: Rig, centres: np.ndarray, pixels: np.ndarray, confidence: np.ndarray, rays: np.ndarray, config: EstimatorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """One frame's hands of one side: pixels [C, S, 21, 2] undistorted, confidence [C, S, 21],
    rays [C, S, 21, 3] -> members [M, C] (each cluster's slot in each view, -1 = none) and
    joints [M, 21, 3] (DLT, NaN where not triangulated) of the clusters of 2 views or more."""
    C = len(rig)
    present = (confidence > 0).any(axis=-1)  # [C, S]
    members = np.zeros((0, C), dtype=np.int64)
    joints = np.zeros((0, NUM_JOINTS, 3))
    for c in np.argsort(-present.sum(axis=1), kind="stable"):
        hands = np.flatnonzero(present[c])
        if not hands.size:
            break
        distance = _distances(members, joints, centres, rays, centres[c], rays[c, hands])
        # Clusters with a DLT first: a single ray pair also meets by chance far from any hand.
        triangulated = ((members >= 0).sum(axis=1) >= 2)[:, None]
        joined = _greedy(np.where(triangulated, distance, np.inf), np.full(hands.size, -1))
        joined = _greedy(np.where(triangulated | (joined >= 0)[None], np.inf, distance), joined)
        seeds = np.flatnonzero(joined < 0)  # new clusters
        joined[seeds] = len(members) + np.arange(seeds.size)
        members = np.concatenate([members, np.full((seeds.size, C), -1)])
        members[joined, c] = hands
        joints = _triangulate(rig, members, pixels, confidence, config)
    keep = ((members >= 0).sum(axis=1) >= 2) & (np.isfinite(joints).all(axis=-1).sum(axis=-1) >= MIN_TRIANGULATED_JOINTS)
    return members[keep], joints[keep]


def _greedy(distance: np.ndarray, joined: np.ndarray) -> np.ndarray:
    """joined [N] (each hand's cluster, -1 = none) with more pairs of distance [M, N] within
    CLUSTER_GATE_M, closest first, each cluster taking one hand; the clusters already in joined
    take no other."""
    joined = joined.copy()
    distance = np.where(np.isin(np.arange(len(distance)), joined)[:, None], np.inf, distance)
    while distance.size and distance.min() <= CLUSTER_GATE_M:
        cluster, hand = np.unravel_index(np.argmin(distance), distance.shape)
        joined[hand] = cluster
        distance[cluster, :] = np.inf
        distance[:, hand] = np.inf
    return joined


def _distances(
    members: np.ndarray, joints: np.ndarray, centres: np.ndarray, rays: np.ndarray, origin: np.ndarray, hand_rays: np.ndarray
) -> np.ndarray:
    """[M, N] median distance (m) between each cluster and each of a view's hands over the joints
    both have (inf with fewer than MIN_TRIANGULATED_JOINTS): from the cluster's DLT joints to the
    hand's rays, or for a one-view cluster between the two views' rays.

    members [M, C], joints [M, 21, 3]; centres [C, 3] and rays [C, S, 21, 3] of every view;
    origin [3] and hand_rays [N, 21, 3] of the view's hands."""
    distance = np.full((len(members), len(hand_rays), NUM_JOINTS), np.nan)
    for m, row in enumerate(members):
        if np.count_nonzero(row >= 0) >= 2:
            offset = joints[m][None] - origin  # [1, 21, 3] to the DLT joints
        else:
            view = int(np.flatnonzero(row >= 0)[0])
            across = np.cross(rays[view, row[view]][None], hand_rays)  # [N, 21, 3], normal to both rays
            with np.errstate(invalid="ignore", divide="ignore"):
                distance[m] = np.abs(((centres[view] - origin) * across).sum(axis=-1)) / np.linalg.norm(across, axis=-1)
            continue
        along = (offset * hand_rays).sum(axis=-1, keepdims=True)
        distance[m] = np.linalg.norm(offset - along * hand_rays, axis=-1)
    count = np.isfinite(distance).sum(axis=-1, keepdims=True)
    ordered = np.sort(distance, axis=-1)  # NaN last; a median by hand (np.nanmedian is slow here)
    low, high = (np.take_along_axis(ordered, np.maximum(k, 0), axis=-1) for k in ((count - 1) // 2, count // 2))
    return np.where(count >= MIN_TRIANGULATED_JOINTS, (low + high) / 2.0, np.inf)[..., 0]


def _triangulate(rig: Rig, members: np.ndarray, pixels: np.ndarray, confidence: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """[M, 21, 3] weighted DLT of each cluster's views (NaN with fewer than 2)."""
    views = np.arange(len(rig))[:, None]
    index = np.maximum(members.T, 0)  # [C, M]
    used = (members.T >= 0)[..., None]
    cluster_pixels = np.where(used[..., None], pixels[views, index], np.nan)
    cluster_confidence = np.where(used, confidence[views, index], 0.0)
    return triangulate_every_view(rig, cluster_pixels[None], cluster_confidence[None], config).points[0]


def _hand_centres(joints: np.ndarray) -> np.ndarray:
    """[M, 3] where each hand is: its wrist, or the mean of its joints without one."""
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(np.where(np.isfinite(joints), joints, np.nan), axis=1) if len(joints) else np.zeros((0, 3))
    return np.where(np.isfinite(joints[:, 0]), joints[:, 0], mean)


class _Linker:
    """Frame-to-frame tracks of one side: each hand continues the track whose last centre is
    nearest (Hungarian, within LINK_GATE_M) among those seen within max_gap_s, or starts one."""

    def __init__(self, max_gap_s: float):
        self.max_gap_s = max_gap_s
        self.tracks = 0
        self._last = np.zeros((0, 3))
        self._seen = np.zeros(0)

    def link(self, centres: np.ndarray, time: float) -> np.ndarray:
        """centres [M, 3] -> [M] track ids."""
        ids = np.full(len(centres), -1)
        alive = np.flatnonzero(time - self._seen <= self.max_gap_s)
        if alive.size and len(centres):
            distance = np.linalg.norm(centres[:, None] - self._last[alive][None], axis=-1)
            rows, cols = linear_sum_assignment(np.where(distance <= LINK_GATE_M, distance, 1e9))
            good = distance[rows, cols] <= LINK_GATE_M
            ids[rows[good]] = alive[cols[good]]
        new = np.flatnonzero(ids < 0)
        ids[new] = self.tracks + np.arange(new.size)
        self.tracks += new.size
        self._last = np.concatenate([self._last, np.zeros((new.size, 3))])
        self._seen = np.concatenate([self._seen, np.zeros(new.size)])
        self._last[ids] = centres
        self._seen[ids] = time
        return ids
