"""Identity-aware scoring of several people's hands (docs/metrics.md, "Identity metrics").

Estimated hands are matched to true hands frame by frame, CLEAR-MOT style: a correspondence
of the previous frame that is still within the gate is kept, the other hands are matched by the
Hungarian algorithm on their mean joint error, and no pair beyond the gate (default 50 mm)
counts. From the matching: recall of the true hands seen by at least 2 views, the false-hand
rate, identity switches (CLEAR-MOT IDSW, Bernardin and Stiefelhagen 2008) per 1,000 true
hand-frames, IDF1 with its IDP and IDR (Ristani et al. 2016) and the side-error rate. The
estimate re-indexed onto the true hands (:attr:`HandMatching.matched`) is what the published
metrics are then computed on.

An identity is a hand slot (side, track, person): an estimated hand whose track changes slot
changes identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .types import Poses

DEFAULT_GATE_MM = 50.0

_UNMATCHED = -1
_OUT_OF_GATE = 1e12  # the Hungarian cost of a pair beyond the gate: never chosen over one within
_CHUNK_FRAMES = 500


def uses_identities(estimate: Poses, truth: Poses) -> bool:
    """Whether either side names people (some hand slot has a ``person``): multi-person data."""
    return any(slot.person is not None for slot in (*estimate.hands, *truth.hands))


def _joints(poses: Poses, mask: np.ndarray) -> np.ndarray:
    """[T, H, 21, 3] valid, finite joints of the mask, NaN elsewhere."""
    ok = poses.valid & np.all(np.isfinite(poses.joints), axis=-1) & mask
    return np.where(ok[..., None], poses.joints, np.nan)


def _on_frames(values: np.ndarray, src_frames: np.ndarray, dst_frames: np.ndarray, fill) -> np.ndarray:
    """values [T_src, ...] re-indexed onto dst_frames by frame number, ``fill`` where absent."""
    out = np.full((len(dst_frames),) + values.shape[1:], fill, dtype=values.dtype)
    _, di, si = np.intersect1d(dst_frames, src_frames, assume_unique=True, return_indices=True)
    out[di] = values[si]
    return out


def hand_distances(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[T, Ht, He] mean joint error in mm between every true and estimated hand of each frame,
    over the joints both have; NaN where they have none in common.

    estimate: [T, He, 21, 3], truth: [T, Ht, 21, 3] metres, NaN where missing."""
    out = np.full((truth.shape[0], truth.shape[1], estimate.shape[1]), np.nan)
    for start in range(0, truth.shape[0], _CHUNK_FRAMES):  # bounds the [t, Ht, He, 21, 3] differences
        frames = slice(start, start + _CHUNK_FRAMES)
        error = np.linalg.norm(truth[frames, :, None] - estimate[frames, None], axis=-1) * 1000.0  # [t, Ht, He, 21]
        both = np.isfinite(error)
        count = both.sum(axis=-1)
        out[frames] = np.where(count > 0, np.where(both, error, 0.0).sum(axis=-1) / np.maximum(count, 1), np.nan)
    return out


@dataclass
class HandMatching:
    """Estimated hands matched to true hands, on the truth's frames.

    partner: [T, Ht] the estimated hand matched to each true hand (-1 = none); distance: [T, Ht, He]
    mean joint errors (mm, NaN = nothing in common); truth_present [T, Ht], estimate_present
    [T, He]: hands with at least one joint of the mask; observable [T, Ht]: true hands seen by
    at least 2 views; matched: the estimate re-indexed onto the truth's frames and hand slots.
    """

    partner: np.ndarray
    distance: np.ndarray
    truth_present: np.ndarray
    estimate_present: np.ndarray
    observable: np.ndarray
    gate_mm: float
    matched: Poses


def match_hands(estimate: Poses, truth: Poses, mask: np.ndarray, gate_mm: float = DEFAULT_GATE_MM) -> HandMatching:
    """Match estimated to true hands frame by frame (CLEAR-MOT: correspondences kept while within
    the gate, Hungarian on mean joint error for the rest, nothing beyond ``gate_mm``)."""
    if not (np.isfinite(gate_mm) and gate_mm > 0):
        raise ValueError(f"gate_mm must be a positive number of millimetres, got {gate_mm!r}")
    gt = _joints(truth, mask)
    est = _on_frames(_joints(estimate, mask), estimate.frames, truth.frames, np.nan)
    distance = hand_distances(est, gt)
    truth_present = np.isfinite(gt).all(axis=-1).any(axis=-1)  # [T, Ht]
    estimate_present = np.isfinite(est).all(axis=-1).any(axis=-1)  # [T, He]
    T, Ht = truth_present.shape
    within = np.isfinite(distance) & (distance <= gate_mm)
    partner = np.full((T, Ht), _UNMATCHED, dtype=np.int64)
    previous = np.full(Ht, _UNMATCHED, dtype=np.int64)  # the correspondences of frame t - 1
    for t in range(T if est.shape[1] else 0):
        kept = (previous != _UNMATCHED) & within[t, np.arange(Ht), np.maximum(previous, 0)]
        partner[t, kept] = previous[kept]
        rows = np.flatnonzero(~kept & truth_present[t])
        cols = np.setdiff1d(np.flatnonzero(estimate_present[t]), previous[kept])
        if rows.size and cols.size:
            sub = within[t][np.ix_(rows, cols)]
            cost = np.where(sub, distance[t][np.ix_(rows, cols)], _OUT_OF_GATE)
            r, c = linear_sum_assignment(cost)
            good = sub[r, c]
            partner[t, rows[r[good]]] = cols[c[good]]
        previous = partner[t]
    views = np.where(mask, truth.views, 0).max(axis=-1)  # [T, Ht] most views seeing one joint
    observable = truth_present & (views >= 2) if np.any(truth.views) else truth_present
    return HandMatching(
        partner, distance, truth_present, estimate_present, observable, float(gate_mm),
        _matched_poses(estimate, truth, partner),
    )  # fmt: skip


def _matched_poses(estimate: Poses, truth: Poses, partner: np.ndarray) -> Poses:
    """The estimate on the truth's frames and hand slots: true hand h of frame t gets its matched
    estimated hand, and nothing where it has none."""
    T, Ht = partner.shape
    has = partner != _UNMATCHED
    index = np.maximum(partner, 0)
    frames_ = np.arange(T)[:, None]

    def pick(values, fill):
        aligned = _on_frames(np.asarray(values), estimate.frames, truth.frames, fill)
        if aligned.shape[1] == 0:  # an estimate without hands
            return np.full((T, Ht) + aligned.shape[2:], fill, dtype=aligned.dtype)
        chosen = aligned[frames_, index]
        return np.where(has.reshape(has.shape + (1,) * (chosen.ndim - 2)), chosen, fill)

    covariance = None if estimate.covariance is None else pick(estimate.covariance, np.nan)
    return Poses(
        frames=truth.frames,
        times=truth.times,
        joints=pick(estimate.joints, np.nan),
        valid=pick(estimate.valid, False),
        views=pick(estimate.views, 0),
        reprojection_error=pick(estimate.reprojection_error, np.nan),
        hands=truth.hands,
        covariance=covariance,
        info=dict(estimate.info),
    )


def _ratio(numerator, denominator, scale: float = 1.0) -> float:
    return float(numerator) / float(denominator) * scale if denominator else float("nan")


def identity_switches(partner: np.ndarray) -> int:
    """CLEAR-MOT IDSW: the times a true hand is matched to another estimated hand than the one
    it was last matched to (partner [T, Ht], -1 = unmatched)."""
    switches = 0
    for column in partner.T:
        matched = column[column != _UNMATCHED]
        switches += int(np.count_nonzero(matched[1:] != matched[:-1]))
    return switches


def id_scores(matching: HandMatching) -> dict[str, float]:
    """IDF1, IDP and IDR (Ristani et al. 2016): true and estimated identities matched once for
    the whole sequence (Hungarian on the frames they agree within the gate), IDTP the frames of
    agreement of the matched pairs; IDF1 = 2 IDTP / (true hand-frames + estimated hand-frames)."""
    agree = (np.isfinite(matching.distance) & (matching.distance <= matching.gate_mm)).sum(axis=0)  # [Ht, He]
    idtp = 0
    if agree.size:
        r, c = linear_sum_assignment(-agree)
        idtp = int(agree[r, c].sum())
    n_truth = int(matching.truth_present.sum())
    n_estimate = int(matching.estimate_present.sum())
    return {
        "idf1": _ratio(2 * idtp, n_truth + n_estimate),
        "idp": _ratio(idtp, n_estimate),
        "idr": _ratio(idtp, n_truth),
    }


def identity_scores(matching: HandMatching, estimate: Poses, truth: Poses) -> dict[str, float]:
    """The identity metrics of a matching as a flat dict (docs/metrics.md lists the keys)."""
    has = matching.partner != _UNMATCHED
    n_truth = int(matching.truth_present.sum())
    estimated_matched = np.zeros_like(matching.estimate_present)
    t, h = np.nonzero(has)
    estimated_matched[t, matching.partner[t, h]] = True
    n_estimate = int(matching.estimate_present.sum())
    false_hands = int((matching.estimate_present & ~estimated_matched).sum())
    true_sides = np.array([slot.side for slot in truth.hands])
    estimated_sides = np.array([slot.side for slot in estimate.hands])
    wrong_side = int(np.count_nonzero(true_sides[h] != estimated_sides[matching.partner[t, h]])) if t.size else 0
    switches = identity_switches(matching.partner)
    observable = int(matching.observable.sum())
    return {
        "gate_mm": matching.gate_mm,
        "hand_frames": n_truth,
        "hand_frames_observable": observable,
        "hand_frames_estimated": n_estimate,
        "hand_frames_matched": int(has.sum()),
        "recall": _ratio((has & matching.observable).sum(), observable),
        "false_hands": false_hands,
        "false_hand_rate": _ratio(false_hands, n_estimate, 100.0),
        "id_switches": switches,
        "idsw_per_1000": _ratio(switches, n_truth, 1000.0),
        **id_scores(matching),
        "side_error_rate": _ratio(wrong_side, has.sum(), 100.0),
    }
