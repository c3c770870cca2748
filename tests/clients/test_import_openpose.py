"""`handgraph import-openpose` end to end: a simulated crew's 2D hands written here as OpenPose
JSON folders, imported, smoothed and scored per person; and its errors (one line, exit 2)."""

import json

import numpy as np
import pytest

from handgraph.clients.cli.main import main
from handgraph.estimators.io import read_detections, read_poses, write_rig_toml
from handgraph.estimators.simulation import simulate


def openpose_person(hands: dict) -> dict:
    """An OpenPose person with these hands ({side: ([21, 2] pixels, [21] confidence)}); a side
    not given is OpenPose's 63 zeros, a missing joint 0, 0, 0."""
    entry = {"person_id": [-1], "pose_keypoints_2d": [0.0] * 75, "face_keypoints_2d": []}
    for side in ("left", "right"):
        points = np.zeros((21, 3))
        if side in hands:
            pixels, confidence = hands[side]
            seen = confidence > 0
            points[seen] = np.column_stack([pixels, confidence])[seen]
        entry[f"hand_{side}_keypoints_2d"] = points.reshape(-1).tolist()
    return entry


def write_openpose_folders(detections, folder) -> list:
    """One folder per camera of OpenPose files: each view's people listed by their body label,
    and in even cameras a person without hands (body points only) listed first."""
    folders = []
    for c, camera in enumerate(detections.cameras):
        camera_folder = folder / f"{camera}_json"
        camera_folder.mkdir()
        for t, frame in enumerate(detections.frames):
            people: dict[int, dict] = {}
            for h, slot in enumerate(detections.hands):
                if np.any(detections.confidence[t, c, h] > 0):
                    body = int(detections.body[t, c, h]) if detections.body is not None else 0
                    hands = people.setdefault(body, {})
                    assert slot.side not in hands, "a person with two hands of one side"
                    hands[slot.side] = (detections.keypoints[t, c, h], detections.confidence[t, c, h])
            listed = [openpose_person(people[body]) for body in sorted(people)]
            if c % 2 == 0:
                listed.insert(0, openpose_person({}))
            record = {"version": 1.3, "people": listed}
            (camera_folder / f"{camera}_{frame:012d}_keypoints.json").write_text(json.dumps(record))
        folders.append(camera_folder)
    return folders


def view_hands(detections, t: int, c: int) -> list:
    """The hands one view saw in one frame, as sorted (side, rounded pixels) pairs."""
    out = []
    for h, slot in enumerate(detections.hands):
        seen = detections.confidence[t, c, h] > 0
        if seen.any():
            out.append((slot.side, tuple(np.round(np.where(seen[:, None], detections.keypoints[t, c, h], -1), 3).ravel())))
    return sorted(out)


@pytest.fixture(scope="module")
def crew(tmp_path_factory):
    """A simulated crew of three (L3, whole-body detector labels) as OpenPose folders; camera
    cam01 has no file for frame 5 (a frame where it saw nothing)."""
    folder = tmp_path_factory.mktemp("openpose")
    (folder / "model.toml").write_text("[crew]\nbody_labels = true\n")
    argv = ["simulate", "--level", "L3", "--frames", "20", "--seed", "1", "--model", str(folder / "model.toml"), "--out", str(folder)]
    assert main(argv) == 0
    original = read_detections(folder / "detections.jsonl")
    folders = write_openpose_folders(original, folder)
    (folders[1] / f"{original.cameras[1]}_{5:012d}_keypoints.json").unlink()
    return folder, original, folders


def test_a_crew_imported_from_openpose_is_smoothed_into_each_persons_hands(crew, capsys):
    folder, original, folders = crew
    capsys.readouterr()
    det = folder / "imported.jsonl"
    assert main(["import-openpose", "--folders", *map(str, folders), "--rig", str(folder / "rig.toml"), "--out", str(det)]) == 0
    printed = capsys.readouterr().out
    assert "20 frames at 30 fps" in printed and "up to 3 people with hands in one view" in printed, printed
    assert f"frames without a file (nothing seen): {original.cameras[1]} 1" in printed, printed
    imported = read_detections(det)
    assert not imported.assigned and imported.cameras == original.cameras
    np.testing.assert_allclose(imported.times, original.times)
    for t in range(len(original)):
        for c in range(len(original.cameras)):
            expected = [] if (t, c) == (5, 1) else view_hands(original, t, c)
            assert view_hands(imported, t, c) == expected, (t, c)
    # Person indices: the bodiless person listed first in even cameras shifts the others by one.
    assert imported.body[:, 0][imported.body[:, 0] >= 0].min() == 1 and imported.body[:, 1][imported.body[:, 1] >= 0].min() == 0

    poses = folder / "poses.jsonl"
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(det), "--out", str(poses)]) == 0
    assert "person 2" in capsys.readouterr().out
    assert sorted({slot.person for slot in read_poses(poses).hands}) == [0, 1, 2]
    assert main(["eval", "--poses", str(poses), "--truth", str(folder / "truth.jsonl"), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["recall"] >= 0.95 and figures["id_switches"] == 0 and figures["mpjpe_mm"] < 10.0, figures


def test_cameras_names_each_folders_camera(crew, capsys):
    folder, original, folders = crew
    by_order = folder / "by_order.jsonl"
    by_name = folder / "by_name.jsonl"
    rig = ["--rig", str(folder / "rig.toml")]
    assert main(["import-openpose", "--folders", *map(str, folders), *rig, "--out", str(by_order)]) == 0
    names = list(original.cameras)
    argv = ["import-openpose", "--folders", *map(str, folders[::-1]), "--cameras", *names[::-1], *rig, "--out", str(by_name)]
    assert main(argv) == 0
    assert by_name.read_bytes() == by_order.read_bytes()
    # Fewer folders than cameras: by name only; the rest of the rig's cameras are all-missing.
    assert main(["import-openpose", "--folders", str(folders[3]), "--cameras", names[3], *rig, "--out", str(by_name)]) == 0
    one = read_detections(by_name)
    assert one.cameras == original.cameras and np.all(np.delete(one.confidence, 3, axis=1) == 0)
    capsys.readouterr()


def test_single_person_openpose_files_as_assigned_hands(tmp_path, capsys):
    seq = simulate(12, 4, noise_px=0.5, seed=5)
    write_rig_toml(seq.rig, tmp_path / "rig.toml")
    folders = write_openpose_folders(seq.detections, tmp_path)
    out = tmp_path / "det.jsonl"
    argv = ["import-openpose", "--folders", *map(str, folders), "--rig", str(tmp_path / "rig.toml"), "--out", str(out)]
    assert main(argv) == 0
    assert "--single-person would write them" in capsys.readouterr().out
    assert main([*argv, "--single-person"]) == 0
    det = read_detections(out)
    assert det.assigned and [slot.side for slot in det.hands] == ["left", "right"]
    assert main(["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(out), "--out", str(tmp_path / "p.jsonl"), "--method", "dlt"]) == 0
    poses = read_poses(tmp_path / "p.jsonl")
    error = np.linalg.norm(poses.joints - seq.truth, axis=-1)[poses.valid] * 1000
    assert poses.valid.mean() > 0.95 and np.mean(error) < 5.0


def test_bad_input_is_one_line_and_exit_2(crew, tmp_path, capsys):
    folder, original, folders = crew
    rig = ["--rig", str(folder / "rig.toml")]
    bad = tmp_path / "bad_json"
    bad.mkdir()
    (bad / "cam_000000000000_keypoints.json").write_text(json.dumps({"people": [{"hand_left_keypoints_2d": [1, 2]}]}))
    names = list(original.cameras)
    cases = [
        (["--folders", str(bad), "--cameras", names[0]], "cam_000000000000_keypoints.json: people[0].hand_left_keypoints_2d: expected 63 numbers"),
        (["--folders", *map(str, folders[:2])], "--folders: 2 folders for a rig of 12 cameras"),
        (["--folders", str(folders[0]), "--cameras", "cam99"], "--cameras: 'cam99' is not a camera of the rig"),
        (["--folders", *map(str, folders[:2]), "--cameras", names[0], names[0]], "named more than once"),
        (["--folders", *map(str, folders[:2]), "--cameras", names[0]], "--cameras: 1 names for 2 folders"),
        (["--folders", str(folders[0]), "--cameras", names[0], "--single-person"], "single-person import takes at most one"),
        (["--folders", str(tmp_path / "nowhere"), "--cameras", names[0]], "nowhere: no such folder"),
        (["--folders", *map(str, folders[::-1])], f"is named after camera {names[-1]!r} but is in the place of camera {names[0]!r}"),
        (["--folders", str(folders[0]), str(folders[0]), "--cameras", *names[:2]], "given more than once"),
    ]
    for args, needle in cases:
        assert main(["import-openpose", *args, *rig, "--out", str(tmp_path / "o.jsonl")]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("handgraph import-openpose: error: ") and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o.jsonl").exists()


def test_help_names_the_layout(capsys):
    with pytest.raises(SystemExit) as exit:
        main(["import-openpose", "--help"])
    assert exit.value.code == 0
    assert "--single-person" in capsys.readouterr().out
