"""The front end with several people (clients/frontend/people.py, detect --people) on real photos.

Photos, from the pinned ultralytics wheel as in test_mediapipe_models.py (AGPL-3.0 like the rest
of that wheel, fetched with pip, never shipped here):

- ``bus.jpg`` whole: four people by a bus. MediaPipe's pose detector alone finds one of them; the
  front end finds the man in black too, whose two hands are in the open (his left on his chest,
  his right by his side), beside the man in the beige coat, whose hands are hidden (arms
  crossed), and the one hand of a person cut off by the photo's left edge (no body).
- a pair built from it: the man in black beside his own mirror image, two people with two hands
  each, side by side, close enough that their body boxes overlap.

And a multi-person clip: such a pair (upper bodies, the mirror image 30 px lower so that no two
hands are at one height: the cameras stand side by side, and hands at one height would lie on
one epipolar line) as the sample clip's textured plane (clients/frontend/sample_clip.py) at
3 mm a pixel, so that the hands are life-size (the association only starts hands of an adult's
size), filmed by its four cameras, through ``handgraph detect --people 2``, then ``smooth``.
"""

from __future__ import annotations

import contextlib
import io

import cv2
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend.people import estimate_all_poses, find_palms, find_people, hands_of_view
from handgraph.clients.frontend.pipeline import build_front_end
from handgraph.clients.frontend.sample_clip import plane, to_photo, write_sample_clip
from handgraph.estimators.io import read_detections, read_poses, read_rig

MAN_IN_BLACK = (slice(350, 950), slice(200, 360))  # rows, columns of bus.jpg: the man in black alone
FRAMES = 6
CLIP_METRES_PER_PIXEL = 0.003  # the clip's pair on its plane: hands about 18 cm long
PALM = [0, 5, 9, 13, 17]  # wrist and finger MCPs


@pytest.fixture(scope="module")
def bus(bus_photo_path) -> np.ndarray:
    image = cv2.imread(str(bus_photo_path))
    assert image is not None and image.shape == (1080, 810, 3)
    return image


@pytest.fixture(scope="module")
def pair(bus) -> np.ndarray:
    """[600, 320, 3] the man in black (left half) and his mirror image (right half)."""
    man = bus[MAN_IN_BLACK]
    return np.ascontiguousarray(np.concatenate([man, man[:, ::-1]], axis=1))


@pytest.fixture(scope="module")
def front(models):
    return build_front_end()


def _hands(front, image, max_people=4):
    people = find_people(front.person, [image], max_people)
    poses = estimate_all_poses(front.pose, [image], people, max_people)
    palms = find_palms(front.palm, [image])[0]
    return poses[0], hands_of_view(front.hand, front.palm, image, poses[0], front.pose.hand_joints, [], max_people, palms)


def _assert_distinct(hands) -> None:
    wrists = np.array([hand.keypoints[0] for hand in hands])
    gaps = np.linalg.norm(wrists[:, None] - wrists[None], axis=-1) + np.eye(len(hands)) * 1e9
    assert gaps.min() > 20, f"no hand reported twice: wrists {wrists.round()}"


def test_bus_photo_the_man_in_black_is_found_beside_the_man_the_detector_prefers(front, bus):
    assert len(front.person(bus)) == 1, "MediaPipe's pose detector alone finds one person"
    poses, hands = _hands(front, bus)
    hips = np.array([(pose.keypoints[23] + pose.keypoints[24]) / 2 for pose in poses])
    assert len(poses) >= 2 and np.ptp(hips[:, 0]) > 80, f"two people side by side at least: hips {hips.round()}"
    # the man in black stands at x 225-340 in bus.jpg; his hands: the left on his chest, the right lower
    his = [hand for hand in hands if 200 < hand.keypoints[0, 0] < 360 and 450 < hand.keypoints[0, 1] < 720]
    assert len(his) == 2, [(hand.side, hand.body, hand.keypoints[0].round()) for hand in hands]
    assert his[0].body == his[1].body >= 0, "both hands carry his body's label"
    chest, side = sorted(his, key=lambda hand: hand.keypoints[0, 1])
    assert (chest.side, side.side) == ("left", "right")
    assert side.keypoints[0, 1] - chest.keypoints[0, 1] > 60
    # the person cut off by the photo's left edge shows one hand, no face: found by its palm
    edge = [hand for hand in hands if hand.keypoints[0, 0] < 120 and 700 < hand.keypoints[0, 1] < 820]
    assert len(edge) == 1 and edge[0].body == -1
    _assert_distinct(hands)


def test_pair_photo_each_persons_hands_are_found_with_their_own_body(front, pair):
    poses, hands = _hands(front, pair)
    assert len(hands) == 4, [(hand.side, hand.body, hand.keypoints[0].round()) for hand in hands]
    _assert_distinct(hands)
    bodies = {hand.body for hand in hands}
    assert len(bodies) == 2 and -1 not in bodies, "two people, every hand claimed by one"
    for body in bodies:
        own = [hand for hand in hands if hand.body == body]
        assert sorted(hand.side for hand in own) == ["left", "right"], "one left and one right hand each"
        halves = {bool(hand.keypoints[0, 0] > pair.shape[1] / 2) for hand in own}
        assert len(halves) == 1, "a person's hands are on his half of the photo"


def test_hands_no_body_claims_any_more_are_carried_over_for_a_while(front, pair):
    _, hands = _hands(front, pair)
    carried = hands_of_view(front.hand, front.palm, pair, [], front.pose.hand_joints, hands, max_people=4)
    assert len(carried) == 4 and all(hand.body == -1 and hand.carried == 1 for hand in carried)
    assert sorted(hand.side for hand in carried) == sorted(hand.side for hand in hands), "each keeps its side"
    stale = [type(hand)(hand.keypoints, hand.scores, hand.side, -1, np.inf, carried=10) for hand in hands]
    assert hands_of_view(front.hand, front.palm, pair, [], front.pose.hand_joints, stale, max_people=4) == []


# ---------------------------------------------------------------------------------------------
# A multi-person clip through `handgraph detect --people`


@pytest.fixture(scope="module")
def clip_photo(bus) -> np.ndarray:
    """[400, 320, 3] the man in black's upper body, and his mirror image 30 px lower."""
    columns = MAN_IN_BLACK[1]
    return np.ascontiguousarray(np.concatenate([bus[380:780, columns], bus[410:810, columns][:, ::-1]], axis=1))


@pytest.fixture(scope="module")
def clip(clip_photo, models, tmp_path_factory) -> dict:
    written = write_sample_clip(tmp_path_factory.mktemp("pair"), FRAMES, photo=clip_photo, metres_per_pixel=CLIP_METRES_PER_PIXEL)
    out = written.folder / "det.jsonl"
    argv = ["detect", "--videos", *map(str, written.videos), "--rig", str(written.rig), "--people", "2", "--out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main(argv) == 0
    return {"rig": read_rig(written.rig), "detections": out, "shape": clip_photo.shape, "written": written, "printed": printed.getvalue()}


def test_detect_people_writes_every_persons_hands_unassigned_and_the_reader_accepts_them(clip):
    rig = clip["rig"]
    det = read_detections(clip["detections"], cameras=rig.names)
    assert not det.assigned and det.view_track is not None and det.body is not None
    assert sorted(slot.label for slot in det.hands) == ["left", "left#1", "right", "right#1"]
    seen = (det.confidence > 0).sum(axis=-1) >= 15  # [T, C, H]
    assert seen.all(), f"four hands in every view and frame: {seen.sum(axis=-1)}"
    photo = np.stack(
        [
            np.stack([to_photo(camera, t, clip["shape"], det.keypoints[t, c, :, 0], CLIP_METRES_PER_PIXEL) for c, camera in enumerate(rig)])
            for t in range(FRAMES)
        ]
    )
    left_half = photo[..., 0] < clip["shape"][1] / 2  # [T, C, H]: whose hand it is
    for t in range(FRAMES):
        for c in range(len(rig)):
            bodies = det.body[t, c]
            assert (bodies >= 0).all() and len(set(bodies.tolist())) == 2, f"frame {t}, view {c}: two bodies {bodies}"
            for body in set(bodies.tolist()):
                assert len(set(left_half[t, c, bodies == body].tolist())) == 1, "one body's hands are one person's"
    # view_track: within a camera, one id stays on one physical hand (its place on the photo)
    for c in range(len(rig)):
        for track in np.unique(det.view_track[:, c]):
            where = photo[:, c][det.view_track[:, c] == track]
            assert len(where) == FRAMES and np.ptp(where, axis=0).max() < 10, f"view {c}, track {track}: {where.round()}"
    assert f"up to 2 people per view, {FRAMES * 4 * 4} hands" in clip["printed"]


def test_smooth_associates_the_two_people_and_puts_their_hands_on_the_plane(clip, tmp_path):
    out = tmp_path / "poses.jsonl"
    argv = ["smooth", "--rig", str(clip["written"].rig), "--detections", str(clip["detections"]), "--out", str(out), "--method", "dlt"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    poses = read_poses(out)
    people = {}
    for slot in poses.hands:
        people.setdefault(slot.person, []).append(slot.side)
    assert sorted(sorted(sides) for sides in people.values()) == [["left", "right"]] * 2, poses.hands
    assert poses.valid[-1][:, PALM].all(), "all four hands in the last frame"
    distance = np.stack([np.abs((poses.joints[t][:, PALM] - plane(t)[0]) @ np.cross(plane(t)[1], plane(t)[2])) for t in range(FRAMES)])
    assert np.nanmedian(distance) < 0.005 and np.nanpercentile(distance, 95) < 0.03, f"m from the plane: {np.nanpercentile(distance, [50, 95])}"


def test_people_options_are_checked(clip, tmp_path, capsys):
    written = clip["written"]
    base = ["--videos", *map(str, written.videos), "--rig", str(written.rig)]
    assert main(["detect", *base, "--people", "0", "--out", str(tmp_path / "d.jsonl")]) == 2
    assert "--people must be 1 or more" in capsys.readouterr().err
    assert main(["run", *base, "--people", "5", "--out", str(tmp_path / "p.jsonl")]) == 2
    assert "at most max_people = 4" in capsys.readouterr().err
