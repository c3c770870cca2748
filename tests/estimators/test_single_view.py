"""Hands seen by one camera: bridged by batch between frames seen by two views, never invented."""

import numpy as np
import pytest

from handgraph.estimators.config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, DEFAULT_SIGMA_ACCELERATION, EstimatorConfig
from handgraph.estimators.initialisation import initial_values
from handgraph.estimators.io import FormatError, read_poses, write_poses
from handgraph.estimators.methods import estimate
from handgraph.estimators.prepare import single_view_bridges
from handgraph.estimators.simulation import hand_motion, observe, ring_rig
from handgraph.estimators.skeleton import DEFAULT_BONE_LENGTHS
from handgraph.estimators.types import HandSlot

# chi-square with 3 degrees of freedom at the probability of a 1D 3-sigma interval (99.73 %):
# the 3-sigma ellipsoid of a 3D joint.
CHI2_3_THREE_SIGMA = 14.16


def _four_cameras(frames: int, seed: int, only_camera_zero: dict[int, slice]):
    """A 4-camera ring, two moving hands, 1 px noise; hand h seen by camera 0 alone in the
    frames only_camera_zero[h]."""
    rig = ring_rig(4)
    truth = hand_motion(frames, seed=seed)
    det = observe(rig, truth, noise_px=1.0, seed=seed)
    for h, span in only_camera_zero.items():
        det.confidence[span, 1:, h] = 0.0
    det.keypoints[det.confidence == 0] = np.nan
    return rig, truth, det


@pytest.fixture(scope="module")
def five_frame_gap():
    rig, truth, det = _four_cameras(40, seed=21, only_camera_zero={0: slice(15, 20)})
    poses = estimate(rig, det, method="batch", config=EstimatorConfig(compute_covariance=True))
    return rig, truth, poses


def test_five_frames_seen_by_one_camera_are_estimated_within_their_covariance(five_frame_gap):
    rig, truth, poses = five_frame_gap
    assert poses.single_view[:, 0].tolist() == [15 <= t < 20 for t in range(40)]
    assert not poses.single_view[:, 1].any()
    assert poses.valid[15:20, 0].all()
    assert poses.info["single_view_hand_frames"] == 5
    error = (poses.joints - truth)[15:20, 0]  # [5, 21, 3]
    covariance = poses.covariance[15:20, 0]  # [5, 21, 3, 3]
    mahalanobis2 = np.einsum("tji,tjik,tjk->tj", error, np.linalg.inv(covariance), error)
    assert np.mean(mahalanobis2 <= CHI2_3_THREE_SIGMA) >= 0.95
    # An honest covariance, not only a wide one: the squared distances average about 3.
    assert 1.0 < mahalanobis2.mean() < 4.5
    assert np.linalg.norm(error, axis=-1).mean() < 0.003


@pytest.fixture(scope="module")
def five_frame_gap_fixed_motion_noise():
    """The same scene under the fixed motion prior (sigma_acceleration 5 m/s^2) the bridging was
    first measured with: a looser prior than the one batch learns on this slow scene, so the
    depth along the ray is left to it more; and the skeleton priors at the fixed 4 mm."""
    rig, truth, det = _four_cameras(40, seed=21, only_camera_zero={0: slice(15, 20)})
    config = EstimatorConfig(
        compute_covariance=True, sigma_acceleration=DEFAULT_SIGMA_ACCELERATION, bone_sigma=DEFAULT_BONE_SIGMA, palm_sigma=DEFAULT_PALM_SIGMA
    )
    return rig, truth, estimate(rig, det, method="batch", config=config)


@pytest.fixture(scope="module")
def five_frame_gap_fixed_skeleton():
    """The same scene with the learnt motion noise and the bone-length and palm priors at the
    fixed 4 mm the bridging was measured with (batch learns 1 mm, its floor, on this 1 px scene:
    :func:`test_a_stiff_learnt_skeleton_moves_a_bridged_hand_as_one`)."""
    rig, truth, det = _four_cameras(40, seed=21, only_camera_zero={0: slice(15, 20)})
    config = EstimatorConfig(compute_covariance=True, bone_sigma=DEFAULT_BONE_SIGMA, palm_sigma=DEFAULT_PALM_SIGMA)
    return rig, truth, estimate(rig, det, method="batch", config=config)


# At least how much larger a bridged joint's spread is along the ray than across it, and its
# largest variance than any joint's seen by two views: under the learnt motion noise (a tighter
# prior on this slow scene, which pins the depth better; measured 1.5-2.0x and 2.0-2.5x) and
# under the fixed 5 m/s^2 (measured 3.1-5.5x, and over 4x), both with the 4 mm skeleton priors.
@pytest.mark.parametrize(
    "scene, along_over_across, over_two_views",
    [("five_frame_gap_fixed_skeleton", 1.2, 1.5), ("five_frame_gap_fixed_motion_noise", 2.0, 4.0)],
    ids=["learnt", "fixed"],
)
def test_a_bridged_joint_is_least_certain_along_its_camera_ray(scene, along_over_across, over_two_views, request):
    rig, truth, poses = request.getfixturevalue(scene)
    covariance = poses.covariance[15:20, 0]
    ray = truth[15:20, 0] - rig.cameras[0].center
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    along = np.einsum("tji,tjik,tjk->tj", ray, covariance, ray)
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    assert np.all(np.abs(np.einsum("tji,tji->tj", eigenvectors[..., :, 2], ray)) > 0.99)
    assert np.all(np.sqrt(along / eigenvalues[..., 1]) > along_over_across)
    seen_by_two = poses.covariance[10:15, 0]
    assert np.all(np.linalg.eigvalsh(covariance)[..., 2] > over_two_views * np.linalg.eigvalsh(seen_by_two)[..., 2].max())


def test_a_stiff_learnt_skeleton_moves_a_bridged_hand_as_one(five_frame_gap):
    """With the skeleton priors batch learns on this clean scene (their floor, 1 mm), a bridged
    hand's joints are uncertain together: the least certain direction is the hand's, within 30
    degrees of each joint's ray (measured 22 at most), and still wider than any joint's seen by
    two views (measured 1.26x)."""
    rig, truth, poses = five_frame_gap
    assert np.max(poses.info["bone_sigmas"]) < 0.002
    covariance = poses.covariance[15:20, 0]
    ray = truth[15:20, 0] - rig.cameras[0].center
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    assert np.all(np.abs(np.einsum("tji,tji->tj", eigenvectors[..., :, 2], ray)) > np.cos(np.radians(30.0)))
    seen_by_two = poses.covariance[10:15, 0]
    assert np.all(eigenvalues[..., 2] > np.linalg.eigvalsh(seen_by_two)[..., 2].max())


def test_a_hand_only_ever_seen_by_one_camera_is_not_estimated():
    rig, truth, det = _four_cameras(30, seed=22, only_camera_zero={1: slice(None)})
    poses = estimate(rig, det, method="batch")
    assert not poses.valid[:, 1].any()
    assert not poses.single_view.any()
    assert poses.valid[:, 0].all()


@pytest.mark.parametrize("span", [slice(8, 20), slice(0, 5), slice(35, 40)], ids=["too-long", "start", "end"])
def test_one_view_frames_outside_a_bridged_gap_get_nothing(span):
    """A gap longer than single_view_bridge_frames, or one open at the recording's start or end."""
    rig, truth, det = _four_cameras(40, seed=23, only_camera_zero={0: span})
    config = EstimatorConfig(single_view_bridge_frames=10, single_view_end_frames=0)
    poses = estimate(rig, det, method="batch", config=config)
    assert not poses.valid[span, 0].any()
    assert not poses.single_view.any()
    assert poses.valid[:, 1].all()


def test_bridging_off_leaves_the_gap_unestimated():
    rig, truth, det = _four_cameras(40, seed=21, only_camera_zero={0: slice(15, 20)})
    poses = estimate(rig, det, method="batch", config=EstimatorConfig(single_view_bridge_frames=0))
    assert not poses.valid[15:20, 0].any() and not poses.single_view.any()


def test_only_gaps_between_linked_frames_are_bridged_and_ends_only_when_asked():
    present = np.array([0, 1, 0, 0, 1, 0, 1, 0, 0, 0, 1, 0], bool)[:, None]
    seen = np.ones_like(present)
    times = np.arange(12) / 30.0
    links = np.array([-1, -1, -1, -1, 1, -1, 4, -1, -1, -1, -1, -1])[:, None]  # frame 10 starts anew

    def bridged(gap_frames, end_frames, seen=seen, max_gap_s=0.5):
        return single_view_bridges(present, seen, times, links, gap_frames, end_frames, max_gap_s)

    assert np.flatnonzero(bridged(2, 0)[0]).tolist() == [2, 3, 5]
    assert np.flatnonzero(bridged(1, 0)[0]).tolist() == [5]
    assert np.flatnonzero(bridged(2, 1)[0]).tolist() == [0, 2, 3, 5, 7, 9, 11]
    # Between two segments each end takes the frames nearer to it, and the links stay apart.
    single_view, new_links = bridged(2, 2)
    assert np.flatnonzero(single_view[:, 0]).tolist() == [0, 2, 3, 5, 7, 8, 9, 11]
    assert new_links[:, 0].tolist() == [-1, 0, 1, 2, 3, 4, 5, 6, 7, -1, 9, 10]
    assert bridged(2, 2, max_gap_s=0.05)[0][7:10, 0].tolist() == [True, False, True]  # ends within max_gap_s
    unseen = seen.copy()
    unseen[2] = False  # a frame no view sees gets no variables
    assert np.flatnonzero(bridged(2, 0, seen=unseen)[0]).tolist() == [3, 5]


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_the_validity_class_survives_a_file(five_frame_gap, tmp_path, suffix):
    poses = five_frame_gap[2]
    path = tmp_path / f"poses{suffix}"
    write_poses(poses, path)
    back = read_poses(path)
    np.testing.assert_array_equal(back.single_view, poses.single_view)
    np.testing.assert_array_equal(back.valid, poses.valid)


def test_an_unknown_validity_class_is_named(five_frame_gap, tmp_path):
    path = tmp_path / "poses.jsonl"
    write_poses(five_frame_gap[2], path)
    lines = path.read_text().splitlines()
    assert '"validity":"single_view"' in lines[15] and '"validity"' not in lines[14]
    lines[15] = lines[15].replace('"validity":"single_view"', '"validity":"one view"')
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r'line 16.*hands\[0\]\.validity.*"multi_view" or "single_view"'):
        read_poses(path)


def test_the_frames_before_a_track_starts_are_bridged_when_asked():
    rig, truth, det = _four_cameras(40, seed=24, only_camera_zero={0: slice(0, 5)})
    det.confidence[5, 1:, 0, 20] = 0.0  # the first frame seen by 2 views lacks a joint
    det.keypoints[det.confidence == 0] = np.nan
    config = EstimatorConfig(single_view_end_frames=5, compute_covariance=True)
    poses = estimate(rig, det, method="batch", config=config)
    assert poses.single_view[:, 0].tolist() == [t < 5 for t in range(40)]
    assert poses.valid[:5, 0].all()
    error = (poses.joints - truth)[:5, 0]
    covariance = poses.covariance[:5, 0]
    mahalanobis2 = np.einsum("tji,tjik,tjk->tj", error, np.linalg.inv(covariance), error)
    assert np.mean(mahalanobis2 <= CHI2_3_THREE_SIGMA) >= 0.95
    # One end only: the further from it, the less certain.
    largest = np.linalg.eigvalsh(covariance)[..., 2].mean(axis=-1)  # [5], frames 0-4
    assert np.all(np.diff(largest) < 0)


def test_a_single_view_showing_the_other_hand_is_not_bridged():
    rig, truth, det = _four_cameras(40, seed=21, only_camera_zero={0: slice(15, 20)})
    det.keypoints[15:20, 0, 0] = det.keypoints[15:20, 0, 1]  # camera 0 labels the right hand left
    poses = estimate(rig, det, method="batch")
    assert not poses.single_view.any()
    assert not poses.valid[15:20, 0].any()


def test_a_track_end_reaching_over_an_unseen_frame_is_solved():
    """The frames before a track starts seen by one camera, with one frame between them that no
    camera sees: the end's link skips that frame, so the bridged frames have no adjacent frame
    to take starting values from. They used to start as NaN, and Levenberg-Marquardt then
    stopped before its first step, leaving every joint of the recording at its DLT."""
    rig, truth, det = _four_cameras(40, seed=25, only_camera_zero={0: slice(0, 5)})
    det.confidence[3, :, 0] = 0.0  # frame 3: no camera sees the left hand
    det.keypoints[det.confidence == 0] = np.nan
    ends = estimate(rig, det, method="batch", config=EstimatorConfig(single_view_end_frames=5))
    assert ends.info["iterations"][0] > 0
    # Frames 0-2 get variables too, but validity does not reach over a frame without any.
    assert ends.single_view[:, 0].tolist() == [t == 4 for t in range(40)]
    error = np.linalg.norm(ends.joints - truth, axis=-1)  # [T, H, 21]
    assert np.all(error[4, 0] < 0.01)
    # The frames seen by 2 views end where they end without the bridged frames.
    plain = estimate(rig, det, method="batch", config=EstimatorConfig(single_view_end_frames=0))
    moved = np.linalg.norm(ends.joints - plain.joints, axis=-1)[5:]
    assert np.nanmedian(moved) < 1e-4 and np.nanmax(moved) < 2e-3


def test_a_hand_frame_left_without_starting_values_is_refused():
    """A hand-frame with variables but nothing to start them from (no joint triangulated, no
    time link) is refused, not handed to Levenberg-Marquardt as NaN."""
    points = np.where(np.arange(3)[:, None, None, None] == 0, 0.5, np.nan) * np.ones((3, 1, 21, 3))
    valid = np.isfinite(points[..., 0])
    present = np.array([[True], [False], [True]])  # frame 2: no joint and no link
    links = np.full((3, 1), -1)
    with pytest.raises(RuntimeError, match=r"no starting value .*\[\[2, 0\]\]"):
        initial_values(points, valid, present, links, (HandSlot("left"),), DEFAULT_BONE_LENGTHS[None])


def test_a_joint_no_camera_sees_is_estimated_near_frames_that_saw_it_and_says_so():
    """A hand seen by every camera with one fingertip hidden from all of them: weighted DLT
    has no such joint; batch holds it by the bones and the motion, reports it with 0 views
    and no reprojection error, and only within interpolate_frames of a frame that saw it."""
    rig, truth, det = _four_cameras(60, seed=26, only_camera_zero={})
    det.confidence[10:16, :, 0, 8] = 0.0  # the left index tip, 6 frames
    det.confidence[20:45, :, 0, 12] = 0.0  # the left middle tip, 25 frames
    det.keypoints[det.confidence == 0] = np.nan
    config = EstimatorConfig()
    dlt = estimate(rig, det, method="dlt")
    poses = estimate(rig, det, method="batch", config=config)
    assert not dlt.valid[10:16, 0, 8].any() and not dlt.valid[20:45, 0, 12].any()
    assert poses.valid[10:16, 0, 8].all()
    assert np.all(poses.views[10:16, 0, 8] == 0) and np.all(np.isnan(poses.reprojection_error[10:16, 0, 8]))
    assert np.all(np.linalg.norm(poses.joints - truth, axis=-1)[10:16, 0, 8] < 0.003)  # measured under 1 mm
    reach = config.interpolate_frames
    assert poses.valid[20 : 20 + reach, 0, 12].all() and poses.valid[45 - reach : 45, 0, 12].all()
    assert not poses.valid[20 + reach : 45 - reach, 0, 12].any()
    assert not poses.single_view.any()
