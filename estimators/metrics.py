"""Accuracy metrics of 3D hand estimates and 2D detections against ground truth.

The metrics of the published surgical hand-pose paper, as it defines them (docs/metrics.md has
every formula and convention):

* 3D: MPJPE (mm), PCK3D at 5/10/25/50 mm and their mean mPCK3D (%).
* Reprojection (needs a rig and 2D ground truth): MRE (px), PCK2D at 5/10/20/30 px and mPCK2D
  (%), and COCO keypoint AP / AP50 / AP75 of the reprojected estimates.
* Detections (needs 2D ground truth): MJE (px) and COCO keypoint AP / AP50 / AP75.

Estimate and truth are matched by frame number and by hand slot (side, track); anything in the
truth that the estimate lacks counts as missing. With several people (hand slots naming a
person) the hands are matched per frame instead, and identity metrics are added
(:mod:`.identity_metrics`). Mean errors (MPJPE, MRE, MJE) are over the
joints both estimated and in the truth, each reported with its coverage; PCK is over every
ground-truth joint, a missing estimate counting as a miss. PCK and coverage are percentages,
AP a fraction in [0, 1]. An undefined value (nothing to average) is NaN.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .camera import Rig
from .identity_metrics import DEFAULT_GATE_MM, identity_scores, match_hands, uses_identities
from .skeleton import JOINT_NAMES, NUM_JOINTS
from .types import Detections, HandSlot, Poses

__all__ = [
    "PCK2D_THRESHOLDS_PX",
    "PCK3D_THRESHOLDS_MM",
    "COCO_HAND_SIGMAS",
    "OKS_THRESHOLDS",
    "RECALL_THRESHOLDS",
    "MASK_PRESETS",
    "joint_mask",
    "check_truth_covers",
    "evaluate",
    "oks",
    "coco_ap",
    "format_table",
    "excluded_joints_label",
]

PCK2D_THRESHOLDS_PX = (5, 10, 20, 30)
PCK3D_THRESHOLDS_MM = (5, 10, 25, 50)

# COCO-WholeBody's per-keypoint OKS sigmas of the hand, in the 21-joint order of skeleton.py.
COCO_HAND_SIGMAS = np.array(
    [0.029, 0.022, 0.035, 0.037, 0.047, 0.026, 0.025, 0.024, 0.035, 0.018, 0.024,
     0.022, 0.026, 0.017, 0.021, 0.021, 0.032, 0.020, 0.019, 0.022, 0.031]
)  # fmt: skip
COCO_HAND_SIGMAS.setflags(write=False)

# pycocotools' COCOeval parameters for keypoints: OKS thresholds 0.50:0.05:0.95 and 101 recall
# points 0:0.01:1, built exactly as pycocotools builds them.
OKS_THRESHOLDS = np.linspace(0.5, 0.95, int(np.round((0.95 - 0.5) / 0.05)) + 1, endpoint=True)
RECALL_THRESHOLDS = np.linspace(0.0, 1.0, int(np.round((1.0 - 0.0) / 0.01)) + 1, endpoint=True)

# Joints each preset excludes. "paper": the paper removed the wrist and the palm base from its
# ground truth; we read "palm base" as the thumb CMC (joint 1), the one keypoint of the 21 that
# sits inside the palm rather than on the wrist crease or a finger.
MASK_PRESETS = {"all": (), "paper": (0, 1)}


# --------------------------------------------------------------------------------------------
# Joint mask


def joint_mask(spec: str | None) -> np.ndarray:
    """[21] bool, the joints that count: "all" (or None), "paper" (no wrist, no thumb CMC) or a
    comma list of joint indices to exclude, e.g. "0,1,5". Raises ValueError naming the spec."""
    mask = np.ones(NUM_JOINTS, dtype=bool)
    if spec is None:
        return mask
    text = str(spec).strip().lower()
    if text in MASK_PRESETS:
        mask[list(MASK_PRESETS[text])] = False
        return mask
    expected = (
        f"expected one of {', '.join(repr(p) for p in MASK_PRESETS)} or a comma list of joint indices "
        f"0-{NUM_JOINTS - 1} to exclude"
    )
    parts = [p.strip() for p in text.split(",")]
    if not text or not all(p.isdigit() for p in parts):
        raise ValueError(f"joint mask {spec!r}: {expected}")
    excluded = [int(p) for p in parts]
    out_of_range = sorted({j for j in excluded if j >= NUM_JOINTS})
    if out_of_range:
        raise ValueError(f"joint mask {spec!r}: joint indices {out_of_range} out of range; {expected}")
    mask[excluded] = False
    if not mask.any():
        raise ValueError(f"joint mask {spec!r} excludes every joint")
    return mask


def _check_mask(mask) -> np.ndarray:
    if mask is None:
        return np.ones(NUM_JOINTS, dtype=bool)
    mask = np.asarray(mask)
    if mask.shape != (NUM_JOINTS,) or mask.dtype != bool:
        raise ValueError(f"mask must be a [21] bool array (see joint_mask), got {mask.dtype} {mask.shape}")
    if not mask.any():
        raise ValueError("mask excludes every joint")
    return mask


# --------------------------------------------------------------------------------------------
# OKS and COCO AP


def oks(pred: np.ndarray, gt: np.ndarray, visible: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Object keypoint similarity of hand instances, as pycocotools computes it.

    pred, gt: [..., 21, 2] pixels; visible: [..., 21] bool, the ground-truth keypoints that
    count; area: [...] px^2, the ground truth's object area s^2. Returns [...]:
    sum_i exp(-d_i^2 / (2 s^2 k_i^2)) [v_i] / sum_i [v_i] with k_i = 2 sigma_i (COCO-WholeBody
    hand sigmas). A predicted keypoint that is missing (NaN) scores 0; an instance with no
    visible keypoint is NaN. pycocotools' eps is added to the area, so a zero area still gives
    1 for an exact prediction.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    visible = np.asarray(visible, dtype=bool)
    area = np.asarray(area, dtype=np.float64)
    d2 = np.sum((pred - gt) ** 2, axis=-1)  # [..., 21]
    k2 = (2.0 * COCO_HAND_SIGMAS) ** 2
    with np.errstate(invalid="ignore", over="ignore"):
        similarity = np.exp(-d2 / (2.0 * k2 * (area[..., None] + np.spacing(1))))
    similarity = np.where(visible & np.isfinite(similarity), similarity, 0.0)
    count = visible.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, similarity.sum(axis=-1) / count, np.nan)


def coco_ap(oks_values: np.ndarray, scores: np.ndarray, n_ground_truth: int) -> dict[str, float]:
    """COCO keypoint AP of predictions each matched to at most one ground-truth instance.

    oks_values: [N] OKS of each prediction with its ground truth (NaN or 0 for a prediction with
    none: a false positive); scores: [N] prediction confidences; n_ground_truth: ground-truth
    instances, those without a prediction being false negatives. Returns {"ap", "ap50", "ap75"}:
    for each OKS threshold t in 0.50:0.05:0.95 a prediction is a true positive when OKS >= t;
    predictions sorted by descending score (stable, as pycocotools); precision made monotone and
    sampled at 101 recall points (0 beyond the reached recall); AP is the mean over both. NaN
    when there is no ground truth.
    """
    oks_values = np.nan_to_num(np.asarray(oks_values, dtype=np.float64).reshape(-1), nan=-1.0)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if oks_values.shape != scores.shape:
        raise ValueError(f"oks_values and scores must have the same length, got {oks_values.size} and {scores.size}")
    if n_ground_truth <= 0:
        return {"ap": float("nan"), "ap50": float("nan"), "ap75": float("nan")}
    n = oks_values.size
    order = np.argsort(-scores, kind="mergesort")
    # pycocotools matches when oks >= min(t, 1 - 1e-10).
    tp = oks_values[order][None, :] >= np.minimum(OKS_THRESHOLDS, 1 - 1e-10)[:, None]  # [10, N]
    tp_sum = np.cumsum(tp, axis=1, dtype=np.float64)
    fp_sum = np.cumsum(~tp, axis=1, dtype=np.float64)
    recall = tp_sum / n_ground_truth
    precision = tp_sum / (tp_sum + fp_sum + np.spacing(1))
    precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]  # monotone envelope
    sampled = np.zeros((len(OKS_THRESHOLDS), len(RECALL_THRESHOLDS)))
    if n:
        for t in range(len(OKS_THRESHOLDS)):  # 10 thresholds; each row vectorised
            idx = np.searchsorted(recall[t], RECALL_THRESHOLDS, side="left")
            reached = idx < n
            sampled[t, reached] = precision[t, idx[reached]]
    per_threshold = sampled.mean(axis=1)
    return {
        "ap": float(per_threshold.mean()),
        "ap50": float(per_threshold[np.flatnonzero(np.isclose(OKS_THRESHOLDS, 0.5))[0]]),
        "ap75": float(per_threshold[np.flatnonzero(np.isclose(OKS_THRESHOLDS, 0.75))[0]]),
    }


# --------------------------------------------------------------------------------------------
# Alignment of estimate to truth


def _regrid(values, src_frames, src_slots, dst_frames, dst_slots, hand_axis: int, fill=np.nan) -> np.ndarray:
    """Re-index ``values`` [T_src, ..., H_src (at hand_axis), ...] onto (dst_frames, dst_slots):
    frames matched by number, slots by (side, track); ``fill`` where the source has none."""
    values = np.asarray(values)
    shape = list(values.shape)
    shape[0], shape[hand_axis] = len(dst_frames), len(dst_slots)
    out = np.full(shape, fill, dtype=values.dtype)
    _, di, si = np.intersect1d(dst_frames, src_frames, assume_unique=True, return_indices=True)
    lookup = {(slot.side, slot.track): i for i, slot in enumerate(src_slots)}  # a person is not part of a slot's name
    pairs = [(d, lookup[key]) for d, key in enumerate((slot.side, slot.track) for slot in dst_slots) if key in lookup]
    if di.size and pairs:
        dh, sh = (np.array(p) for p in zip(*pairs))
        source = np.moveaxis(values[si], hand_axis, 0)[sh]  # [H_match, T_match, ...]
        np.moveaxis(out, hand_axis, 0)[dh[:, None], di[None, :]] = source
    return out


def _camera_regrid(values: np.ndarray, src_cameras: Sequence[str], dst_cameras: Sequence[str], fill) -> np.ndarray:
    """values [T, C_src, ...] -> [T, C_dst, ...] by camera name, ``fill`` for absent cameras."""
    lookup = {name: i for i, name in enumerate(src_cameras)}
    out = np.full((values.shape[0], len(dst_cameras)) + values.shape[2:], fill, dtype=values.dtype)
    pairs = [(d, lookup[name]) for d, name in enumerate(dst_cameras) if name in lookup]
    if pairs:
        dc, sc = (np.array(p) for p in zip(*pairs))
        out[:, dc] = values[:, sc]
    return out


def _without_person(slots: Sequence[HandSlot]) -> tuple[HandSlot, ...]:
    return tuple(HandSlot(slot.side, slot.track) for slot in slots)


def _slot_union(first: Sequence[HandSlot], second: Sequence[HandSlot]) -> tuple[HandSlot, ...]:
    return tuple(first) + tuple(sorted(set(second) - set(first)))


def _estimated_joints(poses: Poses) -> np.ndarray:
    """[T, H, 21, 3] joints, NaN where not valid."""
    return np.where((poses.valid & np.all(np.isfinite(poses.joints), axis=-1))[..., None], poses.joints, np.nan)


# --------------------------------------------------------------------------------------------
# Scoring


def _ratio(numerator, denominator, scale: float = 1.0) -> float:
    return float(numerator) / float(denominator) * scale if denominator else float("nan")


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else float("nan")


def _score_3d(estimate: Poses, truth: Poses, mask: np.ndarray) -> dict:
    est = _regrid(_estimated_joints(estimate), estimate.frames, estimate.hands, truth.frames, truth.hands, 1)
    gt = _estimated_joints(truth)
    in_truth = np.all(np.isfinite(gt), axis=-1) & mask  # [T, H, 21]
    both = in_truth & np.all(np.isfinite(est), axis=-1)
    error_mm = np.linalg.norm(est - gt, axis=-1) * 1000.0
    n_truth = int(in_truth.sum())
    out = {
        "frames": int(len(truth)),
        "frames_matched": int(np.intersect1d(truth.frames, estimate.frames).size),
        "joints": n_truth,
        "joints_estimated": int(both.sum()),
        "mpjpe_mm": _mean(error_mm[both]),
        "coverage_3d": _ratio(both.sum(), n_truth, 100.0),
    }
    hits = [_ratio(np.count_nonzero(error_mm[both] < d), n_truth, 100.0) for d in PCK3D_THRESHOLDS_MM]
    out.update({f"pck3d_{d}mm": h for d, h in zip(PCK3D_THRESHOLDS_MM, hits)})
    out["mpck3d"] = float(np.mean(hits))
    return out


def _score_2d(pred, pred_present, pred_score, gt, mask, *, prefix: str, error_key: str, coverage_key: str, pck: bool):
    """pred, gt: [T, C, H, 21, 2] pixels (NaN missing) on one grid; pred_present, pred_score:
    [T, C, H] the predicted instances and their scores."""
    gt_visible = np.all(np.isfinite(gt), axis=-1) & mask  # [T, C, H, 21]
    both = gt_visible & np.all(np.isfinite(pred), axis=-1)
    error = np.linalg.norm(pred - gt, axis=-1)
    n_truth = int(gt_visible.sum())
    out = {error_key: _mean(error[both]), coverage_key: _ratio(both.sum(), n_truth, 100.0)}
    if pck:
        hits = [_ratio(np.count_nonzero(error[both] < tau), n_truth, 100.0) for tau in PCK2D_THRESHOLDS_PX]
        out.update({f"pck2d_{tau}px": h for tau, h in zip(PCK2D_THRESHOLDS_PX, hits)})
        out["mpck2d"] = float(np.mean(hits))
    # COCO AP: one instance per (frame, camera, slot) with ground truth; matched by slot.
    gt_instance = gt_visible.any(axis=-1)  # [T, C, H]
    u, v = gt[..., 0], gt[..., 1]
    span_u = np.where(gt_visible, u, -np.inf).max(axis=-1) - np.where(gt_visible, u, np.inf).min(axis=-1)
    span_v = np.where(gt_visible, v, -np.inf).max(axis=-1) - np.where(gt_visible, v, np.inf).min(axis=-1)
    with np.errstate(invalid="ignore"):
        area = np.where(gt_instance, span_u * span_v, 0.0)  # the tight box of the visible truth
    p = pred_present
    values = np.where(gt_instance[p], oks(pred[p], gt[p], gt_visible[p], area[p]), 0.0)
    ap = coco_ap(values, pred_score[p], int(gt_instance.sum()))
    out.update({f"{key}_{prefix}": value for key, value in ap.items()})
    return out


def _check_2d_grid(truth_2d: Detections, rig: Rig | None) -> None:
    if rig is not None:
        unknown = [name for name in truth_2d.cameras if name not in rig.names]
        if unknown:
            raise ValueError(f"cameras {unknown} of the 2D truth are not in the rig (cameras: {list(rig.names)})")


def check_truth_covers(frames, truth_frames, what: str = "the truth", of: str = "the estimate") -> None:
    """Refuse a partial truth: one that has some of the frames [T] the estimate has, not all.

    A truth file cut short (an interrupted write, a shorter recording) would otherwise be scored
    on its frames only, with figures that look complete. A truth that shares no frame with the
    estimate is left to :func:`evaluate`, which reports undefined metrics (NaN) for it.
    Raises ValueError naming ``what`` and ``of``.
    """
    frames = np.unique(np.asarray(frames))
    missing = np.setdiff1d(frames, np.asarray(truth_frames))
    if 0 < missing.size < frames.size:
        first = ", ".join(str(int(f)) for f in missing[:3]) + (", ..." if missing.size > 3 else "")
        raise ValueError(
            f"{what} lacks {missing.size} of the {frames.size} frames of {of} (frames {first}): "
            "a partial file? score against a truth that covers every estimated frame"
        )


def evaluate(
    estimate: Poses,
    truth: Poses,
    *,
    rig: Rig | None = None,
    truth_2d: Detections | None = None,
    detections: Detections | None = None,
    mask: np.ndarray | None = None,
    identity: bool | None = None,
    gate_mm: float = DEFAULT_GATE_MM,
) -> dict[str, float]:
    """Every metric that the given inputs allow, as a flat JSON-serialisable dict.

    Always (estimate vs truth, metres): frames, frames_matched, joints, joints_estimated,
    mpjpe_mm, coverage_3d, pck3d_<d>mm for d in PCK3D_THRESHOLDS_MM, mpck3d.
    With rig and truth_2d (estimate projected by rig.project vs truth_2d, distorted pixels):
    frames_2d, keypoints_2d, instances_2d, mre_px, coverage_2d, pck2d_<tau>px, mpck2d,
    ap_reprojected, ap50_reprojected, ap75_reprojected.
    With detections and truth_2d: mje_px, coverage_detections, ap_detections,
    ap50_detections, ap75_detections.
    mask: [21] bool, the joints that count (see joint_mask); default all. Frames without truth
    are ignored: call :func:`check_truth_covers` first to refuse a truth cut short.
    identity: match estimated to true hands per frame (identity_metrics.match_hands, within
    ``gate_mm``) instead of by hand slot, score everything above on the matched hands and add
    the identity metrics (hand_frames, recall, false_hand_rate, id_switches, idsw_per_1000,
    idf1, idp, idr, side_error_rate; docs/metrics.md). None (default): where the estimate or
    the truth names people (multi-person data); single-person data is matched by slot.
    """
    mask = _check_mask(mask)
    if rig is not None and truth_2d is None:
        raise ValueError("rig= needs truth_2d= (the 2D ground truth to compare the reprojections with)")
    if detections is not None and truth_2d is None:
        raise ValueError("detections= needs truth_2d= (the 2D ground truth to compare them with)")
    if detections is not None and not detections.assigned:
        raise ValueError(
            "detections= carry no identities (multi-person detections): they cannot be scored by hand slot"
        )
    identity_results = {}
    if identity or (identity is None and uses_identities(estimate, truth)):
        matching = match_hands(estimate, truth, mask, gate_mm)
        identity_results = identity_scores(matching, estimate, truth)
        estimate = matching.matched
    results = _score_3d(estimate, truth, mask)
    results.update(identity_results)
    if truth_2d is None:
        return results
    _check_2d_grid(truth_2d, rig)
    gt_visible = np.all(np.isfinite(truth_2d.keypoints), axis=-1) & mask
    results.update(
        {
            "frames_2d": int(len(truth_2d)),
            "keypoints_2d": int(gt_visible.sum()),
            "instances_2d": int(gt_visible.any(axis=-1).sum()),
        }
    )
    if rig is not None:
        # 2D truth names a hand by (side, track) only: a person is a 3D (pose) attribute.
        truth_slots, estimate_slots = _without_person(truth_2d.hands), _without_person(estimate.hands)
        slots = _slot_union(truth_slots, estimate_slots)
        gt = _regrid(truth_2d.keypoints, truth_2d.frames, truth_slots, truth_2d.frames, slots, 2)
        est = _regrid(_estimated_joints(estimate), estimate.frames, estimate_slots, truth_2d.frames, slots, 1)
        est = np.where(mask[:, None], est, np.nan)
        cameras = rig.subset(truth_2d.cameras)
        projected = np.moveaxis(cameras.project(est), 0, 1)  # [T, C, H, 21, 2]
        sizes = np.array([c.size for c in cameras], dtype=np.float64)[None, :, None, None, :]
        inside = np.all((projected >= -0.5) & (projected <= sizes - 0.5), axis=-1)
        # An instance is predicted where any masked joint projects into the image; its score is
        # the fraction of the masked joints the estimate has (the same in every view).
        present = inside.any(axis=-1)
        fraction = np.all(np.isfinite(est), axis=-1).sum(axis=-1) / mask.sum()  # [T, H]
        score = np.broadcast_to(fraction[:, None, :], present.shape)
        results.update(
            _score_2d(
                projected, present, score, gt, mask,
                prefix="reprojected", error_key="mre_px", coverage_key="coverage_2d", pck=True,
            )  # fmt: skip
        )
    if detections is not None:
        slots = _slot_union(truth_2d.hands, detections.hands)
        gt = _regrid(truth_2d.keypoints, truth_2d.frames, truth_2d.hands, truth_2d.frames, slots, 2)
        keypoints = _camera_regrid(detections.keypoints, detections.cameras, truth_2d.cameras, np.nan)
        confidence = _camera_regrid(detections.confidence, detections.cameras, truth_2d.cameras, 0.0)
        keypoints = _regrid(keypoints, detections.frames, detections.hands, truth_2d.frames, slots, 2)
        confidence = _regrid(confidence, detections.frames, detections.hands, truth_2d.frames, slots, 2, 0.0)
        keypoints = np.where(mask[:, None], keypoints, np.nan)
        detected = np.all(np.isfinite(keypoints), axis=-1)
        # An instance is predicted where any masked keypoint is detected; its score is the mean
        # confidence over the masked keypoints, a missing one counting as 0.
        present = detected.any(axis=-1)
        score = np.where(detected, confidence, 0.0).sum(axis=-1) / mask.sum()
        results.update(
            _score_2d(
                keypoints, present, score, gt, mask,
                prefix="detections", error_key="mje_px", coverage_key="coverage_detections", pck=False,
            )  # fmt: skip
        )
    return results


# --------------------------------------------------------------------------------------------
# Table


def _rows(results: dict) -> list[tuple[str, str, str, str]]:
    """(metric, value, unit, note) rows for the keys present."""
    rows = []

    def add(label, key, unit, digits, note=""):
        if key in results:
            value = results[key]
            text = "n/a" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"
            rows.append((label, text, unit, note))

    def coverage(key):
        value = results.get(key)
        return "" if value is None or not np.isfinite(value) else f"coverage {value:.1f}%"

    add("MPJPE", "mpjpe_mm", "mm", 2, coverage("coverage_3d"))
    for d in PCK3D_THRESHOLDS_MM:
        add(f"PCK3D@{d}mm", f"pck3d_{d}mm", "%", 1)
    add("mPCK3D", "mpck3d", "%", 1)
    add("Recall", "recall", "", 3, "true hands seen by >= 2 views, matched")
    add("False hands", "false_hand_rate", "%", 1, "of the estimated hands")
    switches = results.get("id_switches", "?")
    add("ID switches", "idsw_per_1000", "/1000", 2, f"{switches} in all, per 1000 true hand-frames")
    add("IDF1", "idf1", "", 3)
    add("IDP", "idp", "", 3)
    add("IDR", "idr", "", 3)
    add("Side errors", "side_error_rate", "%", 1, "of the matched hands")
    add("MRE", "mre_px", "px", 2, f"{coverage('coverage_2d')} (mean: the estimate reprojected vs the 2D truth)".strip())
    for tau in PCK2D_THRESHOLDS_PX:
        add(f"PCK2D@{tau}px", f"pck2d_{tau}px", "%", 1)
    add("mPCK2D", "mpck2d", "%", 1)
    for kind in ("reprojected", "detections"):
        if kind == "detections":
            add("MJE (detections)", "mje_px", "px", 2, coverage("coverage_detections"))
        for name in ("ap", "ap50", "ap75"):
            add(f"{name.upper()} ({kind})", f"{name}_{kind}", "", 3)
    return rows


def format_table(results: dict) -> str:
    """A readable, aligned text table of the results of :func:`evaluate`."""
    lines = []
    if "frames" in results:
        lines.append(
            f"frames: {results['frames']} in the truth, {results.get('frames_matched', '?')} estimated; "
            f"3D joints: {results.get('joints', '?')} in the truth, {results.get('joints_estimated', '?')} estimated"
        )
    if "hand_frames" in results:
        lines.append(
            f"hands: {results['hand_frames']} true hand-frames ({results.get('hand_frames_observable', '?')} seen by "
            f">= 2 views), {results.get('hand_frames_estimated', '?')} estimated, "
            f"{results.get('hand_frames_matched', '?')} matched within {results.get('gate_mm', DEFAULT_GATE_MM):g} mm"
        )
    if "frames_2d" in results:
        lines.append(
            f"2D truth: {results['frames_2d']} frames, {results.get('instances_2d', '?')} hand instances, "
            f"{results.get('keypoints_2d', '?')} keypoints"
        )
    if "joint_mask" in results:
        lines.append(f"joint mask: {results['joint_mask']}")
    rows = _rows(results)
    if rows:
        header = ("metric", "value", "unit", "")
        widths = [max(len(r[i]) for r in rows + [header]) for i in range(3)]
        lines.append("")
        lines.append(f"{header[0]:<{widths[0]}}  {header[1]:>{widths[1]}}  {header[2]:<{widths[2]}}".rstrip())
        for label, value, unit, note in rows:
            lines.append(f"{label:<{widths[0]}}  {value:>{widths[1]}}  {unit:<{widths[2]}}  {note}".rstrip())
    return "\n".join(lines)


def excluded_joints_label(mask: np.ndarray) -> str:
    """A short description of a mask: "all joints" or "excluding 0 wrist, 1 thumb_cmc"."""
    excluded = np.flatnonzero(~np.asarray(mask, dtype=bool))
    if not excluded.size:
        return "all joints"
    return "excluding " + ", ".join(f"{j} {JOINT_NAMES[j]}" for j in excluded)
