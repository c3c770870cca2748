"""Metrics on hand-made cases whose answers are known by hand (docs/metrics.md)."""

import json
import math

import numpy as np
import pytest

from handgraph.estimators.camera import Camera, Rig
from handgraph.estimators.metrics import (
    COCO_HAND_SIGMAS,
    PCK2D_THRESHOLDS_PX,
    PCK3D_THRESHOLDS_MM,
    check_truth_covers,
    coco_ap,
    evaluate,
    format_table,
    joint_mask,
    oks,
)
from handgraph.estimators.skeleton import NUM_JOINTS, canonical_hand
from handgraph.estimators.types import Detections, HandSlot, Poses

LEFT, RIGHT = HandSlot("left"), HandSlot("right")


def poses(joints, frames=None, hands=(LEFT, RIGHT), valid=None):
    joints = np.asarray(joints, dtype=np.float64)
    T, H = joints.shape[:2]
    frames = np.arange(T) if frames is None else np.asarray(frames)
    valid = np.all(np.isfinite(joints), axis=-1) if valid is None else np.asarray(valid)
    return Poses(frames, frames / 30.0, joints, valid, np.zeros((T, H, NUM_JOINTS), int), np.full((T, H, NUM_JOINTS), np.nan), hands)


def hands_sequence(T=4):
    """[T, 2, 21, 3] two hands 1 m in front of the origin, moving 1 cm per frame along x."""
    left = canonical_hand("left") + [-0.15, 0.0, 1.0]
    right = canonical_hand("right") + [0.15, 0.0, 1.0]
    base = np.stack([left, right])
    return np.stack([base + [0.01 * t, 0.0, 0.0] for t in range(T)])


def offsets(shape, length_m, seed=0):
    """Random directions of exactly ``length_m``."""
    d = np.random.default_rng(seed).normal(size=shape + (3,))
    return d / np.linalg.norm(d, axis=-1, keepdims=True) * length_m


# -- joint mask --------------------------------------------------------------------------------


def test_joint_mask_presets_and_lists():
    assert joint_mask(None).all() and joint_mask("all").all() and joint_mask(" ALL ").all()
    paper = joint_mask("paper")
    assert paper.dtype == bool and paper.shape == (21,)
    assert list(np.flatnonzero(~paper)) == [0, 1]  # wrist and thumb CMC ("palm base")
    assert list(np.flatnonzero(~joint_mask("0,1,5"))) == [0, 1, 5]
    assert list(np.flatnonzero(~joint_mask(" 20 , 3,3"))) == [3, 20]


@pytest.mark.parametrize("spec", ["bogus", "21", "-1", "", "1,,2", "1.5", ",".join(map(str, range(21)))])
def test_joint_mask_rejects_bad_specs_naming_them(spec):
    with pytest.raises(ValueError) as error:
        joint_mask(spec)
    assert repr(spec) in str(error.value)


# -- 3D ----------------------------------------------------------------------------------------


def test_every_joint_off_by_7_mm():
    truth = hands_sequence()
    r = evaluate(poses(truth + offsets(truth.shape[:-1], 0.007)), poses(truth))
    assert r["mpjpe_mm"] == pytest.approx(7.0, abs=1e-9)
    assert r["pck3d_5mm"] == 0.0
    assert r["pck3d_10mm"] == r["pck3d_25mm"] == r["pck3d_50mm"] == 100.0
    assert r["mpck3d"] == pytest.approx(75.0)
    assert r["coverage_3d"] == 100.0
    assert (r["frames"], r["frames_matched"], r["joints"], r["joints_estimated"]) == (4, 4, 4 * 2 * 21, 4 * 2 * 21)


def test_mixed_errors_per_threshold():
    truth = hands_sequence(1)[:, :1]  # one frame, one hand
    error = np.repeat([3.0, 20.0, 40.0], 7) / 1000.0  # 7 joints each at 3, 20 and 40 mm
    r = evaluate(poses(truth + offsets((1, 1, 21), 1.0) * error[:, None], hands=(LEFT,)), poses(truth, hands=(LEFT,)))
    assert r["mpjpe_mm"] == pytest.approx(21.0)
    expected = {5: 100 / 3, 10: 100 / 3, 25: 200 / 3, 50: 100.0}
    for d in PCK3D_THRESHOLDS_MM:
        assert r[f"pck3d_{d}mm"] == pytest.approx(expected[d])
    assert r["mpck3d"] == pytest.approx(np.mean(list(expected.values())))


def test_missing_joints_count_in_coverage_and_pck_not_in_mpjpe():
    truth = hands_sequence(2)
    estimate = truth + offsets(truth.shape[:-1], 0.007)
    estimate[:, :, :7] = np.nan  # a third of every hand not estimated
    r = evaluate(poses(estimate), poses(truth))
    assert r["mpjpe_mm"] == pytest.approx(7.0)
    assert r["coverage_3d"] == pytest.approx(200 / 3)
    assert r["pck3d_10mm"] == pytest.approx(200 / 3)  # PCK is over every ground-truth joint
    assert r["pck3d_5mm"] == 0.0
    assert r["joints_estimated"] == 2 * 2 * 14


def test_joints_missing_from_the_truth_do_not_count():
    truth = hands_sequence(1)
    gt = truth.copy()
    gt[:, :, 10:] = np.nan
    estimate = truth + offsets(truth.shape[:-1], 0.004)
    estimate[:, :, 15:] += 1.0  # wildly wrong, but not in the truth
    r = evaluate(poses(estimate), poses(gt))
    assert r["joints"] == 2 * 10 and r["mpjpe_mm"] == pytest.approx(4.0) and r["pck3d_5mm"] == 100.0


def test_frames_are_matched_by_number():
    truth = hands_sequence(10)  # the hands move 1 cm per frame, so a misaligned frame is >= 10 mm off
    frames = np.array([2, 4, 6, 8, 100])  # 100 is not in the truth: ignored
    estimate = np.concatenate([truth[[2, 4, 6, 8]], truth[:1]]) + offsets((5, 2, 21), 0.003)
    r = evaluate(poses(estimate, frames=frames), poses(truth, frames=np.arange(10)))
    assert r["frames"] == 10 and r["frames_matched"] == 4
    assert r["mpjpe_mm"] == pytest.approx(3.0)
    assert r["coverage_3d"] == pytest.approx(40.0)
    assert r["pck3d_5mm"] == pytest.approx(40.0)


def test_hands_are_matched_by_slot():
    truth = hands_sequence(3)
    extra = HandSlot("left", 1)
    # The estimate lists its slots in another order, has a slot the truth lacks, and lacks "left".
    estimate = np.stack([truth[:, 1], truth[:, 0] + 5.0], axis=1) + offsets((3, 2, 21), 0.002)
    r = evaluate(poses(estimate, hands=(RIGHT, extra)), poses(truth))
    assert r["mpjpe_mm"] == pytest.approx(2.0)
    assert r["coverage_3d"] == pytest.approx(50.0)  # "left" is all missing
    # The same hands stored in the other order: matched by (side, track), not by position.
    swapped = evaluate(poses(truth[:, ::-1], hands=(RIGHT, LEFT)), poses(truth))
    assert swapped["mpjpe_mm"] == pytest.approx(0.0, abs=1e-12) and swapped["coverage_3d"] == 100.0
    by_position = evaluate(poses(truth[:, ::-1]), poses(truth))
    assert by_position["mpjpe_mm"] > 100.0


def test_mask_leaves_out_joints():
    truth = hands_sequence(2)
    estimate = truth + offsets(truth.shape[:-1], 0.006)
    estimate[:, :, :2] += 0.5  # wrist and thumb CMC far off
    all_joints = evaluate(poses(estimate), poses(truth))
    paper = evaluate(poses(estimate), poses(truth), mask=joint_mask("paper"))
    assert all_joints["mpjpe_mm"] > 40.0
    assert paper["mpjpe_mm"] == pytest.approx(6.0)
    assert paper["joints"] == 2 * 2 * 19 and paper["pck3d_10mm"] == 100.0


def test_bad_arguments():
    truth = poses(hands_sequence(1))
    with pytest.raises(ValueError, match="mask"):
        evaluate(truth, truth, mask=np.ones(20, bool))
    with pytest.raises(ValueError, match="truth_2d"):
        evaluate(truth, truth, rig=single_camera_rig())


def test_no_overlap_gives_nan_not_an_error():
    truth = hands_sequence(2)
    r = evaluate(poses(truth, frames=[10, 11]), poses(truth))
    assert r["frames_matched"] == 0 and r["coverage_3d"] == 0.0 and r["pck3d_50mm"] == 0.0
    assert math.isnan(r["mpjpe_mm"])


# -- OKS and AP --------------------------------------------------------------------------------


def test_oks_of_a_perfect_prediction_is_one():
    gt = np.random.default_rng(0).uniform(0, 500, (3, 21, 2))
    visible = np.ones((3, 21), bool)
    np.testing.assert_allclose(oks(gt, gt, visible, np.array([1e4, 1.0, 0.0])), 1.0)


def test_oks_known_values():
    gt = np.zeros((21, 2))
    pred = gt.copy()
    pred[0] = [3.0, 4.0]  # wrist 5 px off
    visible = np.zeros(21, bool)
    visible[0] = True
    k = 2 * 0.029
    expected = math.exp(-25.0 / (2 * 10000.0 * k * k))  # = exp(-0.37158) = 0.6897
    assert expected == pytest.approx(0.6897, abs=1e-4)
    assert oks(pred, gt, visible, np.array(10000.0)) == pytest.approx(expected)
    visible[5] = True  # index MCP exact: the mean of the two
    assert oks(pred, gt, visible, np.array(10000.0)) == pytest.approx((expected + 1.0) / 2)
    pred[5] = np.nan  # a missing predicted keypoint scores 0
    assert oks(pred, gt, visible, np.array(10000.0)) == pytest.approx(expected / 2)
    assert math.isnan(oks(pred, gt, np.zeros(21, bool), np.array(10000.0)))
    assert COCO_HAND_SIGMAS.shape == (21,) and COCO_HAND_SIGMAS[0] == 0.029


def test_ap_of_perfect_predictions_is_one():
    r = coco_ap(np.ones(5), np.linspace(0.1, 0.9, 5), 5)
    assert r == pytest.approx({"ap": 1.0, "ap50": 1.0, "ap75": 1.0})


def test_ap_hand_computed_mixed_case():
    # Two ground-truth hands. By score: A (OKS 0.82), a false positive C, B (OKS 0.63).
    # t in {.50, .55, .60}: TP FP TP -> recall .5 .5 1, precision envelope 1 2/3 2/3:
    #   51 recall points (0..0.50) at 1, 50 at 2/3 -> 253/303.
    # t in {.65 .. .80}: TP FP FP -> 51 points at 1, the rest unreached (0) -> 51/101.
    # t in {.85, .90, .95}: nothing -> 0.
    r = coco_ap(np.array([0.82, np.nan, 0.63]), np.array([0.9, 0.7, 0.6]), 2)
    assert r["ap50"] == pytest.approx(253 / 303)
    assert r["ap75"] == pytest.approx(51 / 101)
    assert r["ap"] == pytest.approx((3 * 253 / 303 + 4 * 51 / 101) / 10)
    assert r["ap"] == pytest.approx(457 / 1010)


def test_ap_false_negatives_and_edge_cases():
    assert coco_ap(np.ones(1), np.ones(1), 2) == pytest.approx({"ap": 51 / 101, "ap50": 51 / 101, "ap75": 51 / 101})
    assert coco_ap(np.array([]), np.array([]), 3) == {"ap": 0.0, "ap50": 0.0, "ap75": 0.0}
    assert all(math.isnan(v) for v in coco_ap(np.ones(2), np.ones(2), 0).values())
    # a false positive ranked first: precision 1/2 then 2/3 -> envelope 2/3 at every recall
    assert coco_ap(np.array([0.0, 1.0, 1.0]), np.array([1.0, 0.9, 0.8]), 2)["ap"] == pytest.approx(2 / 3)


# -- 2D ----------------------------------------------------------------------------------------


def single_camera_rig():
    return Rig((Camera.look_at("cam0", (0.0, -0.3, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0), focal_px=1500.0, size=(1920, 1080)),))


def as_detections(keypoints, confidence=None, frames=None, cameras=("cam0",), hands=(LEFT, RIGHT)):
    keypoints = np.asarray(keypoints, dtype=np.float64)
    T = keypoints.shape[0]
    confidence = np.ones(keypoints.shape[:-1]) if confidence is None else confidence
    frames = np.arange(T) if frames is None else np.asarray(frames)
    return Detections(keypoints, confidence, frames, frames / 30.0, cameras, hands)


@pytest.fixture(scope="module")
def scene():
    rig = single_camera_rig()
    truth = hands_sequence(3)
    pixels = np.moveaxis(rig.project(truth), 0, 1)  # [T, 1, 2, 21, 2]
    assert np.isfinite(pixels).all()
    return rig, truth, pixels


def test_reprojection_of_the_truth_is_perfect(scene):
    rig, truth, pixels = scene
    r = evaluate(poses(truth), poses(truth), rig=rig, truth_2d=as_detections(pixels))
    assert r["mre_px"] == pytest.approx(0.0, abs=1e-9) and r["coverage_2d"] == 100.0
    assert r["mpck2d"] == 100.0
    assert (r["ap_reprojected"], r["ap50_reprojected"], r["ap75_reprojected"]) == pytest.approx((1.0, 1.0, 1.0))
    assert (r["frames_2d"], r["instances_2d"], r["keypoints_2d"]) == (3, 6, 3 * 2 * 21)


def test_reprojection_error_of_a_known_pixel_offset(scene):
    rig, truth, pixels = scene
    r = evaluate(poses(truth), poses(truth), rig=rig, truth_2d=as_detections(pixels + [4.8, 6.4]))  # 8 px
    assert r["mre_px"] == pytest.approx(8.0)
    expected = {5: 0.0, 10: 100.0, 20: 100.0, 30: 100.0}
    assert {tau: r[f"pck2d_{tau}px"] for tau in PCK2D_THRESHOLDS_PX} == expected
    assert r["mpck2d"] == pytest.approx(75.0)


def test_reprojection_missing_joints_and_frames(scene):
    rig, truth, pixels = scene
    estimate = truth.copy()
    estimate[:, 0, :7] = np.nan  # left hand: 14 of 21 joints
    r = evaluate(poses(estimate[1:], frames=[1, 2]), poses(truth), rig=rig, truth_2d=as_detections(pixels))
    # in the 2D truth: 3 frames x 42 keypoints; estimated: 2 frames x (14 + 21)
    assert r["coverage_2d"] == pytest.approx(100 * 70 / 126)
    assert r["pck2d_5px"] == pytest.approx(100 * 70 / 126)
    assert r["mre_px"] == pytest.approx(0.0, abs=1e-9)
    # 6 ground-truth instances, 4 predicted: two rights (score 1, OKS 1) and two lefts (score and
    # OKS 14/21). OKS >= t for t <= 0.65: recall 4/6 at precision 1 -> 67 of 101 recall points;
    # t >= 0.70: recall 2/6 at precision 1 (the lefts come after) -> 34 points.
    assert r["ap50_reprojected"] == pytest.approx(67 / 101)
    assert r["ap75_reprojected"] == pytest.approx(34 / 101)
    assert r["ap_reprojected"] == pytest.approx((4 * 67 + 6 * 34) / 1010)


def test_detections_mje_and_ap(scene):
    rig, truth, pixels = scene
    gt = as_detections(pixels)
    r = evaluate(poses(truth), poses(truth), truth_2d=gt, detections=as_detections(pixels + [3.0, 4.0]))
    assert r["mje_px"] == pytest.approx(5.0) and r["coverage_detections"] == 100.0
    assert "mre_px" not in r  # no rig: no reprojection metrics
    perfect = evaluate(poses(truth), poses(truth), truth_2d=gt, detections=gt)
    assert perfect["mje_px"] == 0.0 and perfect["ap_detections"] == pytest.approx(1.0)
    # half of the instances missing (the right hand): recall 1/2 at precision 1
    half = pixels.copy()
    half[:, :, 1] = np.nan
    r = evaluate(poses(truth), poses(truth), truth_2d=gt, detections=as_detections(half))
    assert r["coverage_detections"] == pytest.approx(50.0) and r["ap_detections"] == pytest.approx(51 / 101)


def test_detection_without_truth_is_a_false_positive(scene):
    rig, truth, pixels = scene
    gt = as_detections(pixels[:1])  # one frame, two hands
    extra = HandSlot("right", 1)
    keypoints = np.concatenate([pixels[:1], pixels[:1, :, 1:]], axis=2)  # a third, spurious hand
    confidence = np.ones((1, 1, 3, 21))
    confidence[:, :, :2] = 0.9  # the spurious one is ranked first
    det = as_detections(keypoints, confidence, hands=(LEFT, RIGHT, extra))
    r = evaluate(poses(truth[:1]), poses(truth[:1]), truth_2d=gt, detections=det)
    assert r["mje_px"] == 0.0
    assert r["ap_detections"] == pytest.approx(2 / 3)


def test_detection_cameras_are_matched_by_name(scene):
    rig, truth, pixels = scene
    gt = as_detections(pixels)
    det = as_detections(np.concatenate([pixels + 100.0, pixels + [3.0, 4.0]], axis=1), cameras=("other", "cam0"))
    assert evaluate(poses(truth), poses(truth), truth_2d=gt, detections=det)["mje_px"] == pytest.approx(5.0)


def test_truth_2d_camera_not_in_the_rig(scene):
    rig, truth, pixels = scene
    with pytest.raises(ValueError, match="not in the rig"):
        evaluate(poses(truth), poses(truth), rig=rig, truth_2d=as_detections(pixels, cameras=("camX",)))


def test_results_are_json_and_tabulate(scene):
    rig, truth, pixels = scene
    gt = as_detections(pixels)
    r = evaluate(poses(truth), poses(truth), rig=rig, truth_2d=gt, detections=gt, mask=joint_mask("paper"))
    assert json.loads(json.dumps(r)) == r
    assert all(isinstance(v, (int, float)) for v in r.values())
    table = format_table(r)
    for label in ("MPJPE", "PCK3D@5mm", "mPCK3D", "MRE", "PCK2D@30px", "mPCK2D", "AP75 (reprojected)", "MJE", "AP (detections)"):
        assert label in table
    lines = {line.split()[0]: line for line in table.splitlines() if line.strip()}
    assert lines["MPJPE"].index(" mm ") == lines["mPCK3D"].index(" %") == lines["MRE"].index(" px ")


def test_a_partial_truth_is_refused_by_check_truth_covers():
    check_truth_covers([0, 1, 2], [0, 1, 2, 3])  # covered
    check_truth_covers([10, 11], [0, 1])  # no frame in common: evaluate() reports NaN for it
    with pytest.raises(ValueError, match=r"the truth lacks 2 of the 5 frames of the estimate \(frames 3, 4\)"):
        check_truth_covers(np.arange(5), np.arange(3))


# -- identity metrics (several people) ----------------------------------------------------------


def crew_truth(T=10, people=2):
    """[T, 2P] hands of ``people`` people 0.5 m apart, slots naming each hand's person."""
    joints = np.concatenate([hands_sequence(T) + [0.0, 0.5 * p, 0.0] for p in range(people)], axis=1)
    slots = tuple(HandSlot(side, p, person=p) for p in range(people) for side in ("left", "right"))
    return poses(joints, hands=slots)


def estimate_of(truth, order, slots=None, shift_m=0.0):
    """The truth's hands in the estimated slots ``order`` [T, He] (index of the true hand, -1 =
    none), each joint moved by ``shift_m``."""
    order = np.asarray(order)
    T, He = order.shape
    picked = truth.joints[np.arange(T)[:, None], np.maximum(order, 0)] + offsets(truth.joints.shape[2:3], shift_m)
    joints = np.where((order >= 0)[..., None, None], picked, np.nan)
    slots = slots or tuple(HandSlot(truth.hands[i].side, 10 + k, person=k // 2) for k, i in enumerate(order[0]))
    return poses(joints, hands=slots)


def test_a_perfect_estimate_of_a_crew():
    truth = crew_truth()
    est = estimate_of(truth, np.tile([3, 1, 0, 2], (10, 1)))  # other slots and track ids: matched per frame
    r = evaluate(est, truth)
    assert r["recall"] == 1.0 and r["id_switches"] == 0 and r["idf1"] == 1.0 and r["idp"] == 1.0 and r["idr"] == 1.0
    assert r["false_hands"] == 0 and r["false_hand_rate"] == 0.0 and r["side_error_rate"] == 0.0
    assert r["hand_frames"] == r["hand_frames_matched"] == 40 and r["mpjpe_mm"] == 0.0 and r["coverage_3d"] == 100.0


def test_identity_switches_as_clear_mot_counts_them():
    truth = crew_truth()
    # Hand 0's track ends at frame 5 and a new track takes over: 1 switch.
    order = np.tile([0, 1, 2, 3, -1], (10, 1))
    order[5:, 0], order[5:, 4] = -1, 0
    slots = tuple(HandSlot(side, k) for k, side in enumerate(("left", "right", "left", "right", "left")))
    r = evaluate(estimate_of(truth, order, slots), truth, identity=True)
    assert r["id_switches"] == 1 and r["idsw_per_1000"] == pytest.approx(1000 / 40) and r["recall"] == 1.0
    # IDF1: hand 0's best track covers 5 of its 10 frames; the other 5 are an unmatched identity.
    assert r["idf1"] == pytest.approx(2 * 35 / (40 + 40))
    # Two tracks exchange their hands from frame 5 on: each true hand switches once.
    order = np.tile([0, 1, 2, 3], (10, 1))
    order[5:, [0, 2]] = order[5:, [2, 0]]
    r = evaluate(estimate_of(truth, order, slots[:4]), truth, identity=True)
    assert r["id_switches"] == 2 and r["side_error_rate"] == 0.0
    # A switch is counted where the hand is matched again, not while it is unmatched.
    order = np.tile([0, 1, 2, 3], (10, 1))
    order[3:5, 0] = -1
    r = evaluate(estimate_of(truth, order, slots[:4]), truth, identity=True)
    assert r["id_switches"] == 0 and r["hand_frames_matched"] == 38


def test_a_phantom_hand_is_a_false_hand():
    truth = crew_truth()
    est = estimate_of(truth, np.tile([0, 1, 2, 3], (10, 1)))
    phantom = np.concatenate([est.joints, est.joints[:, :1] + [0.0, 0.0, 0.5]], axis=1)  # 0.5 m above hand 0
    est = poses(phantom, hands=est.hands + (HandSlot("left", 99, person=9),))
    r = evaluate(est, truth)
    assert r["false_hands"] == 10 and r["false_hand_rate"] == pytest.approx(100 * 10 / 50)
    assert r["recall"] == 1.0 and r["id_switches"] == 0 and r["idp"] == pytest.approx(40 / 50)


def test_the_gate_decides_a_match():
    truth = crew_truth()
    est = estimate_of(truth, np.tile([0, 1, 2, 3], (10, 1)), shift_m=0.06)  # every joint 60 mm off
    r = evaluate(est, truth)
    assert r["gate_mm"] == 50.0 and r["recall"] == 0.0 and r["false_hand_rate"] == 100.0 and r["idf1"] == 0.0
    assert math.isnan(r["mpjpe_mm"]) and r["coverage_3d"] == 0.0
    r = evaluate(est, truth, gate_mm=70.0)
    assert r["recall"] == 1.0 and r["mpjpe_mm"] == pytest.approx(60.0)
    with pytest.raises(ValueError, match="gate_mm"):
        evaluate(est, truth, gate_mm=0.0)


def test_side_errors_and_recall_of_the_observable_hands():
    truth = crew_truth(T=4)
    truth.views[:] = 3
    truth.views[:, 3] = 1  # hand 3 is seen by one view only: not in the recall
    est = estimate_of(truth, np.tile([0, 1, 2, -1], (4, 1)), slots=tuple(HandSlot(s, k) for k, s in enumerate(("right", "right", "right", "left"))))
    r = evaluate(est, truth)
    assert r["hand_frames"] == 16 and r["hand_frames_observable"] == 12 and r["recall"] == 1.0
    assert r["side_error_rate"] == pytest.approx(100 * 8 / 12)  # slots 0 and 2 carry the wrong side
    assert "Recall" in format_table(r) and "IDF1" in format_table(r)


def test_single_person_scores_exactly_as_before():
    """Today's figures of an L1 scene, to the last digit (computed before identity matching existed)."""
    from handgraph.estimators.simulation import simulate_operating_room

    seq = simulate_operating_room("L1", 20, seed=0)
    truth = seq.truth_poses()
    rng = np.random.default_rng(0)
    valid = rng.random(truth.valid.shape) > 0.05
    est = Poses(truth.frames, truth.times, truth.joints + rng.normal(0, 0.004, truth.joints.shape), valid, truth.views, truth.reprojection_error, truth.hands)
    r = evaluate(est, truth, rig=seq.rig, truth_2d=seq.truth_2d, detections=seq.detections, mask=joint_mask("paper"))
    assert r == {
        'frames': 20, 'frames_matched': 20, 'joints': 760, 'joints_estimated': 727, 'mpjpe_mm': 6.427177845785653,
        'coverage_3d': 95.65789473684211, 'pck3d_5mm': 31.710526315789473, 'pck3d_10mm': 85.0,
        'pck3d_25mm': 95.65789473684211, 'pck3d_50mm': 95.65789473684211, 'mpck3d': 77.00657894736842,
        'frames_2d': 20, 'keypoints_2d': 9120, 'instances_2d': 480, 'mre_px': 6.762690508663417,
        'coverage_2d': 95.65789473684211, 'pck2d_5px': 42.16008771929825, 'pck2d_10px': 74.51754385964912,
        'pck2d_20px': 94.56140350877193, 'pck2d_30px': 95.6359649122807, 'mpck2d': 76.71875,
        'ap_reprojected': 0.12663558546174344, 'ap50_reprojected': 0.7038790159962708,
        'ap75_reprojected': 6.781500067815e-05, 'mje_px': 26.59334034481141, 'coverage_detections': 82.25877192982456,
        'ap_detections': 0.0676671446262209, 'ap50_detections': 0.2175708687960552,
        'ap75_detections': 0.028802880288028805,
    }  # fmt: skip


def test_detections_without_identities_are_not_scored_by_slot():
    truth = crew_truth(T=2)
    det = Detections(np.zeros((2, 1, 2, NUM_JOINTS, 2)), np.ones((2, 1, 2, NUM_JOINTS)), [0, 1], [0.0, 0.1], ("cam",), (LEFT, RIGHT), assigned=False)
    with pytest.raises(ValueError, match="no identities"):
        evaluate(truth, truth, truth_2d=det, detections=det)
