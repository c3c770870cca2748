"""Reading several synchronised cameras: offsets, stride, random access backward, bad files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from handgraph.clients.frontend.errors import FrontEndWarning
from handgraph.clients.frontend.video import VideoError, open_videos

SIZE = (64, 48)  # width, height


def _squares():
    """The 12 squares of 16 x 16 pixels of a frame, each one bit (survives mp4v compression)."""
    return [(slice(16 * r, 16 * r + 16), slice(16 * c, 16 * c + 16)) for r in range(3) for c in range(4)]


def numbered(index: int) -> np.ndarray:
    """A frame whose black and white squares spell its index in binary."""
    image = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    for bit, square in enumerate(_squares()):
        if index >> bit & 1:
            image[square] = 255
    return image


def level(image: np.ndarray) -> int:
    """The index a frame spells."""
    return sum(1 << bit for bit, square in enumerate(_squares()) if image[square].mean() > 128)


def write_video(path: Path, count: int, fps: float = 25.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, SIZE)
    if not writer.isOpened():
        pytest.skip("this OpenCV cannot write mp4v")
    for i in range(count):
        writer.write(numbered(i))
    writer.release()
    return path


def write_folder(path: Path, count: int) -> Path:
    path.mkdir()
    for i in range(count):  # names whose text order is not their number order
        cv2.imwrite(str(path / f"frame_{i}.png"), numbered(i))
    return path


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clips")
    return {
        "a": write_video(folder / "a.mp4", 40),
        "b": write_video(folder / "b.mp4", 30),
        "images": write_folder(folder / "images", 25),
    }


def test_offsets_and_stride_pick_the_synchronised_frames(clips):
    short = pytest.warns(FrontEndWarning, match=r"images: ends after 12 frames \(one frame in 2\), the other videos have 20, 14")
    with short, open_videos([clips["a"], clips["b"], clips["images"]], offsets=[0, 3, 1], stride=2) as videos:
        # the shortest after its offset ends the clip: 25 images from 1, every 2nd -> 12
        assert len(videos) == 12
        assert videos.fps == 25.0
        np.testing.assert_array_equal(videos.frame_numbers, np.arange(12) * 2)
        np.testing.assert_allclose(videos.times, np.arange(12) * 2 / 25.0)
        for t, images in videos:
            assert [level(image) for image in images] == [2 * t, 3 + 2 * t, 1 + 2 * t]
    with open_videos([clips["a"]], max_frames=5) as videos:
        assert len(videos) == 5


def test_frames_read_backward_equal_frames_read_forward(clips):
    short = pytest.warns(FrontEndWarning, match="images: ends after 25 frames, the other videos have 40")
    with short, open_videos([clips["a"], clips["images"]], cache_mb=0.3) as videos:
        camera = videos.cameras[0]
        assert camera.block == 5  # 0.15 MB a camera: 3 blocks of 5 frames of 64 x 48 x 3 bytes
        forward = [camera.frame(t).copy() for t in range(len(videos))]
        backward = [camera.frame(t).copy() for t in reversed(range(len(videos)))][::-1]
        for a, b in zip(forward, backward):
            np.testing.assert_array_equal(a, b)
        assert [level(f) for f in forward] == list(range(25))
        # one decode per block of 5: forward 5; backward only the 2 that fell out of the cache
        assert camera.decoded_blocks == 5 + 2
        with pytest.raises(IndexError):
            camera.frame(25)


def test_image_folders_sort_by_number_and_default_to_30_fps(clips):
    with open_videos([clips["images"]]) as videos:
        assert videos.fps == 30.0
        assert [level(videos.frames(t)[0]) for t in (0, 9, 10, 24)] == [0, 9, 10, 24]


def test_a_video_shorter_than_its_header_ends_the_clip(clips):
    with open_videos([clips["a"]]) as videos:
        # as if the header claimed 45 frames where the file holds 40 (a recording cut short)
        videos.cameras[0].source.count = videos.length = videos.cameras[0].length = 45
        with pytest.warns(FrontEndWarning, match=r"a\.mp4: frame 40 could not be decoded \(its header says 45 frames\)"):
            seen = [t for t, _ in videos]
        assert seen == list(range(40)) and videos.length == 40
        with pytest.raises(IndexError):
            videos.frames(42)


def test_a_short_video_that_cuts_the_clip_is_named(clips, recwarn):
    with open_videos([clips["a"], clips["b"], clips["a"]]) as videos:
        assert len(videos) == 30
    messages = [str(w.message) for w in recwarn if w.category is FrontEndWarning]
    assert messages == [f"{clips['b']}: ends after 30 frames, the other videos have 40, 40: every camera is cut to 30"]
    recwarn.clear()
    with open_videos([clips["a"], clips["b"]], offsets=[10, 0]) as videos:  # 30 frames each: nothing cut
        assert len(videos) == 30
    with open_videos([clips["a"], clips["b"]], max_frames=20):  # max_frames cuts before either ends
        pass
    assert not [w for w in recwarn if w.category is FrontEndWarning]


def test_a_video_that_ends_before_its_header_says_is_named(clips):
    with open_videos([clips["a"]]) as videos:
        videos.cameras[0].source.count = videos.length = videos.cameras[0].length = 45
        with pytest.warns(FrontEndWarning, match=r"a\.mp4: frame 40 could not be decoded .*every camera is cut to its 40 frames"):
            assert len([t for t, _ in videos]) == 40


@pytest.mark.parametrize(
    "make, options, needle",
    [
        (lambda d: d / "missing.mp4", {}, "missing.mp4: no such video file or image folder"),
        (lambda d: (d / "notes.mp4").write_text("not a video") and d / "notes.mp4", {}, "notes.mp4: cannot be opened as a video"),
        (lambda d: (d / "empty").mkdir() or d / "empty", {}, "empty: the folder holds no images"),
        (lambda d: d, {"offsets": [0, 0]}, "^offsets has 2 values for 1 videos"),
        (lambda d: d, {"offsets": [-1]}, "must be >= 0"),
        (lambda d: d, {"stride": 0}, "^stride must be at least 1"),
        (lambda d: d, {"max_frames": 0}, "^max_frames must be at least 1"),
        (lambda d: d, {"offsets": [40]}, "offset 40 is beyond its 40 frames"),
    ],
)
def test_bad_input_names_the_file_or_option(clips, tmp_path, make, options, needle):
    path = make(tmp_path)
    if path == tmp_path:
        path = clips["a"]
    with pytest.raises(VideoError, match=needle.replace("[", r"\[")):
        open_videos([path], **options)


def test_an_odd_image_in_a_folder_and_disagreeing_rates_are_named(clips, tmp_path):
    folder = write_folder(tmp_path / "odd", 3)
    cv2.imwrite(str(folder / "frame_1.png"), np.zeros((10, 10, 3), np.uint8))
    with open_videos([folder]) as videos, pytest.raises(VideoError, match="frame_1.png: is 10x10"):
        videos.frames(1)
    other = write_video(tmp_path / "fast.mp4", 10, fps=50.0)
    with pytest.raises(VideoError, match="frame rates differ"):
        open_videos([clips["a"], other])
    with pytest.warns(FrontEndWarning, match="fast.mp4: ends after 10 frames"), open_videos([clips["a"], other], fps=25.0) as videos:
        assert videos.fps == 25.0
