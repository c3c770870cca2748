"""The int8 hand model (clients/frontend/quantize.py) against fp32 on real crops, its cache, and
the option that asks for it (build_front_end's hand_precision, `live --hand-precision`).

The crops are the sample clip's: the man by the bus (bus.jpg, the cached test photo) as the
photo itself and as the clip's cameras film it, each hand in the box the palm detector gives it
(the int8 copy is calibrated on boxes from the hands' landmarks, turned and scaled at random).
Everything is built from the model cache and the photo the other front-end tests use: nothing
is downloaded.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend import mediapipe_models as mm
from handgraph.clients.frontend import model_store, quantize, sample_clip
from handgraph.clients.frontend.errors import FrontEndInputError
from handgraph.clients.frontend.pipeline import build_front_end
from handgraph.estimators.io import write_rig_toml

# Tolerances, as fractions of the hand box's side (about 70 px here): measured 0.36 % median
# over these crops' joints, at most 3.6 % for one joint.
MEDIAN_TOLERANCE = 0.015
JOINT_TOLERANCE = 0.06


@pytest.fixture(scope="module")
def photo(bus_photo_path) -> np.ndarray:
    return np.ascontiguousarray(cv2.imread(str(bus_photo_path))[sample_clip.MAN_BY_THE_BUS])


@pytest.fixture(scope="module")
def cache(models, tmp_path_factory, photo):
    """A model cache of its own (the installed fp32 files linked in), its int8 copy built there."""
    root = tmp_path_factory.mktemp("cache")
    folder = model_store.model_dir(root)
    folder.mkdir(parents=True)
    installed = model_store.model_dir()
    for item in installed.iterdir():
        if item.is_file() and not item.name.startswith(".") and ".int8." not in item.name:
            (folder / item.name).symlink_to(item)
    messages = []
    paths = quantize.ensure_int8_models(cache_dir=root, progress=messages.append, photo=photo)
    return root, paths, messages


def palm_crops(palm, images):
    """(image, hand box) of every palm the fp32 palm detector finds in each image."""
    return [(image, found.hand_box) for image in images for found in palm(image)]


def test_the_int8_hand_model_keeps_fp32_keypoints_on_real_crops(models, cache, photo):
    _, paths, _ = cache
    fp32, int8 = mm.HandLandmarker(models["hand_landmark_full"], threads=1), mm.HandLandmarker(paths["hand_landmark_full"], threads=1)
    views = sample_clip.render_views(photo, sample_clip.scene_rig(), frames=1)
    crops = palm_crops(mm.PalmDetector(models["palm_detection_full"], threads=1), [photo, views[0][0], views[3][0]])
    assert len(crops) >= 5  # both hands in the photo, and in most views
    for image, box in crops:
        a, b = fp32(image, box), int8(image, box)
        assert np.isfinite(a.keypoints).all() and np.isfinite(b.keypoints).all()
        assert a.side == b.side
        assert abs(a.presence - b.presence) < 0.1
        distance = np.linalg.norm(a.keypoints - b.keypoints, axis=1) / box.size[0]
        assert np.median(distance) < MEDIAN_TOLERANCE, distance
        assert distance.max() < JOINT_TOLERANCE, distance
    assert not np.array_equal(fp32(*crops[0]).keypoints, int8(*crops[0]).keypoints)  # it is another model


def test_the_int8_copy_is_cached_and_rebuilt_when_stale(cache, photo):
    root, paths, messages = cache
    path = paths["hand_landmark_full"]
    assert path.name == "hand_landmark_full.int8.onnx" and path.parent == model_store.model_dir(root)
    assert len(messages) == 1 and "quantising hand_landmark_full" in messages[0]
    record = path.with_name("hand_landmark_full.int8.json")
    built = path.read_bytes()
    again = []
    assert quantize.ensure_int8_models(cache_dir=root, progress=again.append, photo=photo) == paths
    assert again == [] and path.read_bytes() == built  # reused
    stale = json.loads(record.read_text()) | {"quantizer_revision": -1}
    record.write_text(json.dumps(stale))
    quantize.ensure_int8_models(cache_dir=root, progress=again.append, photo=photo)
    assert len(again) == 1 and json.loads(record.read_text())["quantizer_revision"] == quantize.QUANTIZER_REVISION
    assert path.read_bytes() == built  # the same calibration gives the same model
    with pytest.raises(ValueError, match="palm_detection_full"):
        quantize.ensure_int8_models(["palm_detection_full"], cache_dir=root)


def test_hand_precision_chooses_the_hand_model_and_refuses_bad_values(models, tmp_path):
    assert build_front_end(threads=1).hand.model_path.name == "hand_landmark_full.onnx"  # offline detect's: fp32
    with pytest.raises(FrontEndInputError, match="hand_precision must be one of fp32, int8, got 'int4'") as caught:
        build_front_end(hand_precision="int4")
    assert caught.value.parameter == "hand_precision"
    given = tmp_path / "rtmpose_hand.onnx"
    given.write_bytes(b"not loaded")
    with pytest.raises(FrontEndInputError, match="applies to MediaPipe's hand model only"):
        build_front_end(hand_model=given, hand_precision="int8")


def test_live_refuses_a_bad_hand_precision_in_one_line(models, tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    write_rig_toml(sample_clip.scene_rig(), rig)
    frames = [np.full((800, 600, 3), 90, dtype=np.uint8)] * 2
    sources = [str(sample_clip.write_video(tmp_path / f"cam{c}.mp4", frames, fps=10.0)) for c in range(4)]
    base = ["live", "--rig", str(rig), "--cameras", *sources, "--report-every", "0"]
    with pytest.raises(SystemExit) as exited:
        main([*base, "--hand-precision", "int4"])
    assert exited.value.code == 2
    assert "argument --hand-precision: invalid choice: 'int4' (choose from 'fp32', 'int8')" in capsys.readouterr().err
    given = tmp_path / "hand.onnx"
    given.write_bytes(b"not loaded")
    assert main([*base, "--hand-model", str(given), "--hand-precision", "int8"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("handgraph live: error: --hand-precision int8 applies to MediaPipe's hand model only") and err.count("\n") == 1, err
