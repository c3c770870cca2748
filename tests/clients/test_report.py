"""`handgraph report`: the page in a real headless chromium (tests/browser.py), on simulated
recordings (one surgeon; a crew of people) and with camera frames from a short clip."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from handgraph.clients.cli.main import main
from handgraph.clients.frontend.sample_clip import write_video
from handgraph.clients.report.definitions import DEFINITIONS
from handgraph.clients.report.frames import WIDTH, fullest_frame
from handgraph.clients.report.page import format_value
from handgraph.clients.report.profiles import profiles
from handgraph.estimators.camera import Rig
from handgraph.estimators.io import read_poses, read_rig, write_poses, write_rig_toml
from handgraph.estimators.kinematics import UNITS, KinematicsConfig, kinematics
from handgraph.estimators.types import Poses

from browser import open_page  # tests/browser.py (tests/ is on the path, as for accuracy.py)

READY = "document.body.dataset.ready === '1'"


@pytest.fixture(scope="module")
def surgeon(tmp_path_factory):
    """A simulated surgeon (L1, 3 s), smoothed by DLT: the rig folder and the poses file."""
    folder = tmp_path_factory.mktemp("surgeon")
    assert main(["simulate", "--level", "L1", "--frames", "90", "--seed", "3", "--out", str(folder)]) == 0
    poses = folder / "poses.jsonl"
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "detections.jsonl"), "--out", str(poses), "--method", "dlt"]) == 0
    return folder, poses


@pytest.fixture(scope="module")
def surgeon_report(surgeon, tmp_path_factory):
    _, poses = surgeon
    out = tmp_path_factory.mktemp("surgeon-report") / "report.html"
    assert main(["report", "--poses", str(poses), "--window", "1", "--resamples", "5", "--out", str(out)]) == 0
    return out


def _pixels(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def test_the_page_loads_without_errors_and_draws_its_plots(surgeon_report, tmp_path):
    with open_page(surgeon_report, ready=READY) as page:
        sizes = page.evaluate(
            "[...document.querySelectorAll('.plot svg, #view3d, table.metrics')]"
            ".map(e => { const r = e.getBoundingClientRect(); return [e.tagName.toLowerCase(), r.width, r.height]; })"
        )
        lines = page.evaluate("[...document.querySelectorAll('.plot svg')].map(s => s.querySelectorAll('polyline.series').length)")
        png = page.screenshot()
        assert page.errors == []
        assert page.requests == [surgeon_report.resolve().as_uri()]  # the page itself, nothing else
    assert [tag for tag, _, _ in sizes].count("svg") == 4  # speed and aperture of both hands
    assert "canvas" in [tag for tag, _, _ in sizes] and [tag for tag, _, _ in sizes].count("table") >= 3
    assert all(width > 100 and height > 50 for _, width, height in sizes), sizes
    assert all(n >= 1 for n in lines), lines
    image = _pixels(png)
    assert image.shape[0] > 2000 and float(image.std()) > 20  # a long page, not a blank one
    (tmp_path / "report.png").write_bytes(png)  # to look at by hand: pytest --basetemp


def test_the_scrubber_moves_the_3d_view_and_the_time_cursor(surgeon_report):
    with open_page(surgeon_report, ready=READY) as page:
        before = page.evaluate("[document.getElementById('view3d').toDataURL(), view3d.dataset.frame, document.querySelector('line.cursor').getAttribute('x1')]")
        page.evaluate("scrub.value = '60'; scrub.dispatchEvent(new Event('input'))")
        after = page.evaluate("[view3d.toDataURL(), view3d.dataset.frame, document.querySelector('line.cursor').getAttribute('x1')]")
        page.evaluate("view3d.dispatchEvent(new PointerEvent('pointerdown', {clientX: 100, clientY: 100, pointerId: 1}));"
                      "view3d.dispatchEvent(new PointerEvent('pointermove', {clientX: 180, clientY: 120, pointerId: 1}))")  # fmt: skip
        turned = page.evaluate("view3d.toDataURL()")
        page.evaluate("scrub.value = '0'; scrub.dispatchEvent(new Event('input')); play.click()")
        page.wait_for("Number(view3d.dataset.frame) > 10", timeout=10)  # playing, at the recording's speed
        page.evaluate("play.click()")
        label = page.evaluate("play.textContent")
        assert page.errors == []
    assert label == "Play"  # paused again
    assert before[1] == "0" and after[1] == "60"
    assert after[0] != before[0] and turned != after[0]
    assert float(after[2]) > float(before[2])


def test_the_table_shows_the_metrics_and_intervals_of_kinematics(surgeon, surgeon_report):
    rows = kinematics(read_poses(surgeon[1]), KinematicsConfig(window_s=1, resamples=5)).rows  # the command's options
    whole = [r for r in rows if (r.window_start_s, r.window_end_s) == (0.0, 3.0)]
    with open_page(surgeon_report, ready=READY) as page:
        shown = page.evaluate(
            "[...document.querySelectorAll('table.metrics:not(.windows) tr[data-metric]')].map(r => [r.dataset.hand, r.dataset.point,"
            " r.dataset.metric, r.cells[2].textContent, r.cells[3].textContent, r.cells[4].textContent])"
        )
    expected = []
    for r in whole:
        interval = "–" if np.isnan(r.ci_low) else f"{format_value(r.ci_low, r.unit)} to {format_value(r.ci_high, r.unit)}"
        expected.append([r.hand, r.point, r.metric, format_value(r.value, r.unit), interval, r.unit])
    assert sorted(shown) == sorted(expected)
    assert len(shown) > 100


def test_the_marked_movements_and_idle_periods_are_the_metrics(surgeon, surgeon_report):
    _, poses_file = surgeon
    poses = read_poses(poses_file)
    rows = kinematics(poses, KinematicsConfig(window_s=1, resamples=0)).rows
    whole = {(r.hand, r.metric): r.value for r in rows if r.point == "wrist" and r.window_start_s == 0.0 and r.window_end_s == 3.0}
    with open_page(surgeon_report, ready=READY) as page:
        marked = page.evaluate(
            "[...document.querySelectorAll('.plot[data-kind=speed]')].map(p => [p.querySelectorAll('rect.movement').length,"
            " p.querySelectorAll('rect.idle').length])"
        )
        data = page.evaluate("JSON.parse(document.getElementById('report-data').textContent)")
    for (movements, idle), hand, slot in zip(marked, data["hands"], poses.hands):
        assert movements == whole[slot.label, "movement_count"] == len(hand["movements"])
        assert idle == len(hand["idle"])
        assert sum(b - a for a, b in hand["idle"]) == pytest.approx(whole[slot.label, "idle_time"], abs=1e-6)
    assert any(n > 0 for n, _ in marked)


def test_long_recordings_are_thinned_for_the_page_but_not_their_periods(surgeon):
    poses = read_poses(surgeon[1])
    config = KinematicsConfig(resamples=0)
    full, thin = profiles(poses, config), profiles(poses, config, max_samples=20)
    assert len(full.times) == 90 and thin.times == full.times[::5] and thin.frames == full.frames[::5]
    for whole, thinned in zip(full.hands, thin.hands):
        assert len(thinned.speed) == len(thinned.aperture) == len(thinned.joints) == 18
        assert thinned.speed == whole.speed[::5]
        assert thinned.movements == whole.movements and thinned.idle == whole.idle


def test_the_file_is_self_contained(surgeon_report):
    text = surgeon_report.read_text()
    assert not re.search(r"https?:", text, re.IGNORECASE)
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:|#)""", text)


def test_every_metric_has_a_definition():
    assert DEFINITIONS.keys() == UNITS.keys()


def test_a_multi_person_file(tmp_path):
    assert main(["simulate", "--level", "L3", "--frames", "60", "--seed", "2", "--out", str(tmp_path)]) == 0
    out = tmp_path / "report.html"
    assert main(["report", "--poses", str(tmp_path / "truth.jsonl"), "--resamples", "3", "--out", str(out)]) == 0
    people = {slot.person for slot in read_poses(tmp_path / "truth.jsonl").hands}
    assert len(people) > 1
    with open_page(out, ready=READY) as page:
        captions = page.evaluate("[...document.querySelectorAll('table.metrics caption')].map(c => c.textContent)")
        colours = page.evaluate("JSON.parse(document.getElementById('report-data').textContent).hands.map(h => h.colour)")
        lengths = page.evaluate("document.querySelectorAll('tr[data-metric=path_length][data-point=wrist]').length")
        windows = page.evaluate("document.querySelectorAll('details.windows').length")
        assert page.errors == []
    assert lengths == len(colours) and windows == 0  # 2 s in one 10 s window: each metric once, no windowed table
    for person in people:
        assert any(c.startswith(f"person {person} ") for c in captions), captions
    assert len(set(colours)) == len(colours)  # every hand its own colour


@pytest.fixture(scope="module")
def clip(surgeon, tmp_path_factory):
    """Two of the simulated rig's cameras and a 2-frame video each; the truth's first frame is the one shown."""
    folder, _ = surgeon
    out = tmp_path_factory.mktemp("clip")
    rig = read_rig(folder / "rig.toml")
    two = Rig(rig.cameras[:2])
    write_rig_toml(two, out / "rig.toml")
    rng = np.random.default_rng(0)
    videos = []
    for camera in two:
        width, height = camera.size
        backdrop = cv2.resize(rng.integers(40, 200, (9, 16, 3), dtype=np.uint8), (width, height), interpolation=cv2.INTER_LINEAR)
        videos.append(write_video(out / f"{camera.name}.mp4", [backdrop, backdrop], fps=30.0))
    truth = read_poses(folder / "truth.jsonl")
    assert fullest_frame(truth) == 0
    return out / "rig.toml", videos, folder / "truth.jsonl"


def test_the_camera_frames_with_the_overlay(clip, tmp_path):
    rig, videos, poses = clip
    out = tmp_path / "report.html"
    assert main(["report", "--poses", str(poses), "--videos", *map(str, videos), "--rig", str(rig), "--resamples", "0", "--out", str(out)]) == 0
    assert out.stat().st_size < 2_000_000
    assert not re.search(r"https?:", out.read_text(), re.IGNORECASE)
    with open_page(out, ready=READY) as page:
        page.wait_for("[...document.images].every(i => i.complete)")
        images = page.evaluate("[...document.querySelectorAll('figure.camera img')].map(i => [i.src.slice(0, 23), i.naturalWidth])")
        assert page.errors == []
    assert [src for src, _ in images] == ["data:image/jpeg;base64,"] * 2
    assert all(0 < width <= WIDTH for _, width in images), images  # cut to the hands, never wider than 640 px


def _fails(argv, capsys, *expected) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    message = capsys.readouterr().err
    assert all(e in message for e in expected) and "Traceback" not in message, message
    return message


def test_bad_input_is_one_clear_line(surgeon, clip, tmp_path, capsys):
    _, poses = surgeon
    rig, videos, _ = clip
    out = str(tmp_path / "report.html")
    _fails(["report", "--poses", str(tmp_path / "missing.jsonl"), "--out", out], capsys, "missing.jsonl", "no such file")
    _fails(["report", "--poses", str(poses), "--videos", str(videos[0]), "--out", out], capsys, "--videos needs --rig")
    _fails(["report", "--poses", str(poses), "--rig", str(rig), "--out", out], capsys, "--rig needs --videos")
    _fails(["report", "--poses", str(poses), "--videos", str(videos[0]), "--rig", str(rig), "--out", out], capsys, "1 videos for a rig of 2 cameras")
    _fails(["report", "--poses", str(poses), "--out", str(tmp_path / "report.pdf")], capsys, "--out must end in .html")
    estimate = read_poses(poses)
    later = tmp_path / "later.jsonl"  # the same hands from frame 100 on: past the clip's 2 frames
    write_poses(Poses(estimate.frames + 100, estimate.times + 100 / 30, estimate.joints, estimate.valid, estimate.views,
                      estimate.reprojection_error, estimate.hands), later)  # fmt: skip
    _fails(["report", "--poses", str(later), "--videos", *map(str, videos), "--rig", str(rig), "--out", out], capsys, "frame 100 is past the videos' end")
    few = tmp_path / "few.jsonl"
    first = slice(0, 8)
    write_poses(Poses(estimate.frames[first], estimate.times[first], estimate.joints[first], estimate.valid[first], estimate.views[first],
                      estimate.reprojection_error[first], estimate.hands), few)  # fmt: skip
    _fails(["report", "--poses", str(few), "--out", out], capsys, "too few frames")
    assert not (tmp_path / "report.html").exists()
