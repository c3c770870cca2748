"""The live view: a real LiveView server fed by a publishing thread, read over HTTP and in a real
headless chromium (tests/browser.py).

The frame sets are synthetic but real: four cameras of the simulator's ring rig, each image a
grey gradient with the true hands drawn on it, the simulator's noisy detections as the 2D
hands, and the 3D hands estimated from them by the real IncrementalSmoother. The figures have
the shape of the live run's ``LiveFigures.snapshot()`` plus a key the page does not know.
"""

from __future__ import annotations

import json
import re
import threading
import urllib.error
import urllib.request
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from handgraph.clients.liveview import LiveView
from handgraph.clients.liveview.latest import VIEW_WIDTH, css_colour
from handgraph.clients.rendering import hand_colour, overlay_frame
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.simulation.basic import hand_motion, observe, ring_rig
from handgraph.estimators.skeleton import BONES
from handgraph.estimators.types import FrameDetections, FramePoses, HandSlot

from browser import open_page

SETS = 12  # frame sets in the sequence; the first FIRST are published, then the rest on demand
FIRST = 8
WAIT_S = 30.0  # bound of every wait on another thread or the browser
SIZE = (640, 480)  # width, height of each camera


@dataclass
class FrameSet:
    images: dict[str, np.ndarray]
    detections: FrameDetections
    poses: FramePoses
    figures: dict


def live_figures(i: int) -> dict:
    """The figures after set ``i``, shaped as the live run's snapshot (key names theirs)."""
    return {
        "elapsed_s": 0.1 * i,
        "sets_grouped": i + 1,
        "sets_dropped": 2 * i,
        "frames_per_s": 12.04 + 0.5 * i,
        "latency_ms": {"p50": 45.66 + i, "p99": 120.31 + i, "max": 140.0 + i},
        "cameras": [
            {"name": f"cam{c:02d}", "state": "reading", "reconnects": c % 2, "skew_ms": {"p50": 1.24 + c, "p99": 3.46, "max": 4.0}}
            for c in range(4)
        ],
        "front_end": {"keyframes": 3},
        "spare_mb": 17.33,  # a figure the page has no label for: shown generically
    }


@pytest.fixture(scope="module")
def sequence() -> list[FrameSet]:
    rig = ring_rig(4, radius=1.0, height=1.5, size=SIZE, focal_px=520.0)
    truth = hand_motion(SETS, seed=5)
    detections = observe(rig, truth, noise_px=1.0, seed=5)
    smoother = IncrementalSmoother(rig, None, detections.hands)
    sets = []
    for i, frame in enumerate(detections):
        images = {}
        for camera in rig.cameras:
            u = np.linspace(40, 110, SIZE[0], dtype=np.float32)
            background = np.repeat(np.broadcast_to(u, (SIZE[1], SIZE[0]))[..., None], 3, axis=2).astype(np.uint8)
            no_hands = np.zeros((0, 21, 2))
            images[camera.name] = overlay_frame(background, camera, no_hands, no_hands[..., 0], (), truth[i])
        sets.append(FrameSet(images, frame, smoother.add(frame), live_figures(i)))
    return sets


class Publisher(threading.Thread):
    """Publishes the first FIRST sets, waits for :attr:`go_on`, then publishes the rest."""

    def __init__(self, view: LiveView, sets: list[FrameSet]):
        super().__init__(daemon=True)
        self.view, self.sets = view, sets
        self.first_done, self.go_on, self.all_done = threading.Event(), threading.Event(), threading.Event()
        self.error: BaseException | None = None

    def run(self):
        try:
            for i, s in enumerate(self.sets):
                if i == FIRST:
                    self.first_done.set()
                    if not self.go_on.wait(WAIT_S):
                        return
                self.view.publish(s.images, s.detections, s.poses, s.figures)
            self.all_done.set()
        except BaseException as error:  # seen by the test, not lost in the thread
            self.error = error
            self.first_done.set()
            self.all_done.set()


def get(url: str) -> tuple[int, str, bytes]:
    """Status, content type and body of a GET (an HTTP error's too)."""
    try:
        with urllib.request.urlopen(url, timeout=WAIT_S) as reply:
            return reply.status, reply.headers["Content-Type"], reply.read()
    except urllib.error.HTTPError as error:
        return error.code, error.headers["Content-Type"], error.read()


def get_state(view: LiveView) -> dict:
    status, kind, body = get(view.url + "state")
    assert (status, kind) == (200, "application/json")
    return json.loads(body)


def colour_pixels(image: np.ndarray, bgr, tolerance: int = 45) -> int:
    """How many pixels of ``image`` are within ``tolerance`` of the colour ``bgr`` in every channel."""
    return int(np.all(np.abs(image.astype(int) - np.array(bgr)) <= tolerance, axis=-1).sum())


def test_binds_to_loopback_by_default():
    with LiveView() as view:
        assert view.host == "127.0.0.1"
        assert view.url == f"http://127.0.0.1:{view.port}/"
        assert view.port > 0
        status, kind, body = get(view.url)
        assert (status, kind) == (200, "text/html; charset=utf-8")
        assert b"<canvas" in body
        assert re.search(rb"(src|href)=\"(https?:)?//", body) is None, "the page loads nothing from elsewhere"


def test_a_port_in_use_is_a_clear_error():
    with LiveView() as view:
        with pytest.raises(OSError, match=f"the live view cannot listen on 127.0.0.1:{view.port}: "):
            LiveView(port=view.port)


def test_camera_names_that_need_quoting(sequence):
    image = sequence[0].images["cam00"]
    with LiveView() as view:
        view.publish({"left cam/1 é?": image})
        (camera,) = get_state(view)["cameras"]
        assert camera["name"] == "left cam/1 é?" and camera["image"].startswith("/frame/left%20cam%2F1%20")
        status, kind, body = get(view.url.rstrip("/") + camera["image"])
        assert (status, kind) == (200, "image/jpeg") and body[:2] == b"\xff\xd8"


def test_state_schema_images_and_lazy_encoding(sequence):
    first, second = sequence[0], sequence[1]
    with LiveView() as view:
        assert get_state(view)["seq"] == 0 and get_state(view)["cameras"] == []
        assert view.publish(first.images, first.detections, first.poses, first.figures) == 1
        assert view.latest.encodes == 0, "nothing is encoded before a page asks"
        state = get_state(view)
        assert set(state) == {"view", "seq", "age_s", "cameras", "bones", "poses", "figures"}
        assert state["seq"] == 1 and state["age_s"] >= 0
        assert [c["name"] for c in state["cameras"]] == list(first.images)
        assert all(c["seq"] == 1 and (c["width"], c["height"]) == SIZE for c in state["cameras"])
        assert state["bones"] == BONES.tolist()
        assert state["figures"] == json.loads(json.dumps(first.figures))
        poses = state["poses"]
        assert poses["frame"] == first.poses.frame and poses["time"] == pytest.approx(first.poses.time)
        assert [h["label"] for h in poses["hands"]] == ["left", "right"]
        for h, hand in enumerate(poses["hands"]):
            assert hand["colour"] == css_colour(first.poses.hands[h])
            assert len(hand["joints"]) == 21
            for j, joint in enumerate(hand["joints"]):
                if first.poses.valid[h, j]:
                    np.testing.assert_allclose(joint, first.poses.joints[h, j], atol=1e-5)
                else:
                    assert joint is None

        # Each camera's image: a JPEG VIEW_WIDTH wide with the 2D hands drawn in their colours.
        for camera in state["cameras"]:
            status, kind, body = get(view.url.rstrip("/") + camera["image"])
            assert (status, kind) == (200, "image/jpeg")
            image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
            assert image.shape == (SIZE[1] * VIEW_WIDTH // SIZE[0], VIEW_WIDTH, 3)
            published = first.images[camera["name"]]
            for side in ("left", "right"):
                assert colour_pixels(published, hand_colour(side).bgr) == 0
                assert colour_pixels(image, hand_colour(side).bgr) > 20, f"{camera['name']}: no {side} hand drawn"
        assert view.latest.encodes == 4
        get(view.url + "frame/cam00.jpg")
        assert view.latest.encodes == 4, "at most one encode per camera per published set"

        # A camera left out of a set keeps its last frame, and says which set it is from.
        partial = {name: image for name, image in second.images.items() if name != "cam03"}
        assert view.publish(partial, second.detections, None, {}) == 2
        state = get_state(view)
        assert {c["name"]: c["seq"] for c in state["cameras"]} == {"cam00": 2, "cam01": 2, "cam02": 2, "cam03": 1}
        assert state["poses"]["frame"] == first.poses.frame, "poses=None keeps the last 3D hands"
        assert state["figures"] == {}, "an empty dict is new figures, none"
        get(view.url + "frame/cam03.jpg")
        assert view.latest.encodes == 4
        get(view.url + "frame/cam00.jpg")
        assert view.latest.encodes == 5

        # The 3D hands published on their own (as a run's estimating thread would): the images stay.
        assert view.publish(None, None, second.poses, None) == 3
        state = get_state(view)
        assert state["poses"]["frame"] == second.poses.frame and state["figures"] == {}
        assert {c["name"]: c["seq"] for c in state["cameras"]} == {"cam00": 2, "cam01": 2, "cam02": 2, "cam03": 1}
        get(view.url + "frame/cam00.jpg")
        assert view.latest.encodes == 5

        status, _, body = get(view.url + "frame/nowhere.jpg")
        assert status == 404 and b"nowhere" in body
        status, _, body = get(view.url + "elsewhere")
        assert status == 404 and b"/state" in body


def test_state_is_strict_json_with_odd_figures(sequence):
    with LiveView() as view:
        view.publish(None, None, None, {"nan_ms": float("nan"), "array": np.arange(3), "count": np.int64(4), "ok": np.bool_(True)})
        status, _, body = get(view.url + "state")
        assert status == 200
        assert json.loads(body)["figures"] == {"nan_ms": None, "array": [0, 1, 2], "count": 4, "ok": True}


def test_hands_are_coloured_per_side_and_person(sequence):
    """One subject's hands have the overlay's colours; each further person turns both."""
    overlay = {side: "#{2:02x}{1:02x}{0:02x}".format(*hand_colour(side).bgr) for side in ("left", "right")}
    for side in ("left", "right"):
        assert css_colour(HandSlot(side)) == css_colour(HandSlot(side, person=0)) == overlay[side]
    colours = [css_colour(HandSlot(side, track=p, person=p)) for p in range(4) for side in ("left", "right")]
    assert len(set(colours)) == 8, colours
    s = sequence[0]
    people = FramePoses(s.poses.frame, s.poses.time, s.poses.joints, s.poses.valid, s.poses.views, s.poses.reprojection_error,
                        (HandSlot("left", 1, person=1), HandSlot("right", 1, person=1)))  # fmt: skip
    with LiveView() as view:
        view.publish(None, None, people, None)
        hands = get_state(view)["poses"]["hands"]
    assert [(h["label"], h["person"], h["colour"]) for h in hands] == [
        ("left#1", 1, css_colour(people.hands[0])), ("right#1", 1, css_colour(people.hands[1]))
    ]


def test_publish_rejects_bad_input_naming_the_field(sequence):
    s = sequence[0]
    with LiveView() as view:
        with pytest.raises(ValueError, match=r"frame_set\['cam00'\] must be a BGR image \[H, W, 3\] uint8, got float64"):
            view.publish({"cam00": s.images["cam00"].astype(float)})
        with pytest.raises(ValueError, match=r"frame_set\['cam00'\] must be a BGR image .* got uint8 \(480, 640\)"):
            view.publish({"cam00": s.images["cam00"][..., 0]})
        with pytest.raises(TypeError, match="frame_set must be a dict"):
            view.publish([s.images["cam00"]])
        with pytest.raises(TypeError, match="poses must be FramePoses or None, got Poses"):
            from handgraph.estimators.types import Poses

            view.publish(None, poses=Poses.from_frames([s.poses]))
        with pytest.raises(TypeError, match="figures must be a dict, got list"):
            view.publish(None, figures=[1, 2])
        assert get_state(view)["seq"] == 0, "a rejected set is not published, not even in part"


def shown(key: str) -> str:
    """A JavaScript expression: the text the page shows for a figure key (null: not shown)."""
    return f"(document.querySelector('[data-key=\"{key}\"]') || {{}}).textContent"


def hand_pixels_js(css: str, centre: bool = False) -> str:
    """A JavaScript expression: how many canvas pixels have the colour ``css`` (#rrggbb), within
    12 per channel; with ``centre``, [count, mean x, mean y]."""
    r, g, b = (int(css[k : k + 2], 16) for k in (1, 3, 5))
    return f"""(() => {{
        const c = document.getElementById('scene');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0, x = 0, y = 0;
        for (let i = 0; i < d.length; i += 4)
            if (Math.abs(d[i] - {r}) <= 12 && Math.abs(d[i + 1] - {g}) <= 12 && Math.abs(d[i + 2] - {b}) <= 12) {{
                n++; x += (i / 4) % c.width; y += Math.floor(i / 4 / c.width);
            }}
        return {'[n, x / n, y / n]' if centre else 'n'};
    }})()"""


def test_page_shows_cameras_hands_and_figures_and_updates(sequence, tmp_path):
    with LiveView() as view:
        publisher = Publisher(view, sequence)
        publisher.start()
        assert publisher.first_done.wait(WAIT_S) and publisher.error is None
        last = sequence[FIRST - 1]
        with open_page(view.url, ready=f"document.body.dataset.seq === '{FIRST}'") as page:
            # Every camera's image has loaded, at the view's width.
            images = f"[...document.querySelectorAll('#cameras img')]"
            page.wait_for(f"{images}.length === 4 && {images}.every(i => i.complete && i.naturalWidth > 0)", WAIT_S)
            assert page.evaluate(f"{images}.map(i => i.naturalWidth)") == [VIEW_WIDTH] * 4
            assert page.evaluate(f"{images}.map(i => i.alt)") == [f"camera cam{c:02d}" for c in range(4)]

            # The figures as published, for a person: units, one decimal.
            f = last.figures
            assert page.evaluate(shown("tile.frames_per_s")) == f"{f['frames_per_s']:.1f} fps" == "15.5 fps"
            assert page.evaluate(shown("tile.latency_p50")) == f"{f['latency_ms']['p50']:.1f} ms"
            assert page.evaluate(shown("tile.latency_p99")) == f"{f['latency_ms']['p99']:.1f} ms"
            assert page.evaluate(shown("tile.sets_dropped")) == str(f["sets_dropped"])
            assert page.evaluate(shown("tile.reconnects")) == "2"  # summed over the cameras
            assert page.evaluate(shown("latency_ms")) == "p50 52.7 · p99 127.3 · max 147.0 ms"
            assert page.evaluate(shown("cameras.cam01.skew_ms")) == "p50 2.2 · p99 3.5 ms"
            assert page.evaluate(shown("cameras.cam01.reconnects")) == "1"
            assert page.evaluate(shown("caption.cam01")) == "640×480 · reading · skew 2.2 ms · reconnects 1"
            assert page.evaluate(shown("caption.cam00")) == "640×480 · reading · skew 1.2 ms"
            assert page.evaluate(shown("front_end.keyframes")) == "3"
            assert page.evaluate(shown("spare_mb")) == "17.3 MB"
            assert page.evaluate(shown("elapsed_s")) == "0.7 s"
            assert "Spare" in page.evaluate("document.getElementById('figures').textContent")

            # The 3D hands drawn in their colours; dragging turns the view.
            for slot in last.poses.hands:
                assert page.evaluate(hand_pixels_js(css_colour(slot))) > 30, f"the {slot.label} hand is not drawn"
            assert "left: 21/21 joints" in page.evaluate("document.getElementById('legend').textContent")
            turn = json.loads(page.evaluate("document.getElementById('scene').dataset.turn"))
            np.testing.assert_allclose(np.array(turn) @ np.array(turn).T, np.eye(3), atol=1e-9)
            assert turn[1][2] > 0.8, "the rig's z points up the screen at first"
            left = css_colour(last.poses.hands[0])
            before = page.evaluate(hand_pixels_js(left, centre=True))
            box = page.evaluate("(() => { const r = document.getElementById('scene').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()")
            page.send("Input.dispatchMouseEvent", type="mousePressed", x=box[0], y=box[1], button="left", buttons=1, clickCount=1)
            page.send("Input.dispatchMouseEvent", type="mouseMoved", x=box[0] + 80, y=box[1] + 20, button="left", buttons=1)
            page.send("Input.dispatchMouseEvent", type="mouseReleased", x=box[0] + 80, y=box[1] + 20, button="left", buttons=1, clickCount=1)
            turned = np.array(json.loads(page.evaluate("document.getElementById('scene').dataset.turn")))
            np.testing.assert_allclose(turned @ turned.T, np.eye(3), atol=1e-9)
            # 80 px across turns the view 0.8 rad about the screen's vertical (the vertical drag then tilts it)
            assert np.degrees(np.arccos(np.dot(turn[0], turned[0]))) == pytest.approx(np.degrees(0.8), abs=0.01)
            after = page.evaluate(hand_pixels_js(left, centre=True))
            assert after[0] > 30 and np.hypot(after[1] - before[1], after[2] - before[2]) > 5, "the hand moved on the canvas"

            # The page follows new sets: the last one's sequence number, figures and frame.
            publisher.go_on.set()
            assert publisher.all_done.wait(WAIT_S) and publisher.error is None
            final = sequence[-1]
            page.wait_for(f"document.body.dataset.seq === '{SETS}'", WAIT_S)
            page.wait_for(f"{shown('tile.frames_per_s')} === '{final.figures['frames_per_s']:.1f} fps'", WAIT_S)
            page.wait_for(f"{images}.every(i => i.complete && i.closest('figure').dataset.seq === '{SETS}')", WAIT_S)
            assert f"frame {final.poses.frame}" in page.evaluate("document.getElementById('frame').textContent")
            assert page.evaluate("document.body.dataset.connection") == "live"
            (tmp_path / "liveview.png").write_bytes(page.screenshot())
            assert page.errors == [] and page.failed == []
            outside = [url for url in page.requests if not url.startswith(view.url) and not url.startswith("data:")]
            assert outside == [], "the page fetches nothing from elsewhere"
        publisher.join(WAIT_S)


def test_page_survives_the_server_going_away(sequence):
    s = sequence[0]
    view = LiveView()
    try:
        view.publish(s.images, s.detections, s.poses, s.figures)
        port, first_view = view.port, view.latest.view_id
        with open_page(view.url, ready="document.body.dataset.seq === '1'") as page:
            view.close()
            page.wait_for("document.body.dataset.connection === 'disconnected'", WAIT_S)
            assert page.evaluate("document.getElementById('status').textContent").startswith("disconnected")
            page.wait_for("Number(document.body.dataset.retryMs) >= 1000", WAIT_S)  # it backs off
            assert page.evaluate(shown("tile.frames_per_s")) == "12.0 fps", "the last figures stay shown"

            # A view started again on the same port: the page picks it up by itself.
            view = LiveView(port=port)
            assert view.latest.view_id != first_view
            later = sequence[3]
            view.publish(later.images, later.detections, later.poses, later.figures)
            page.wait_for("document.body.dataset.connection === 'live'", WAIT_S)
            page.wait_for(f"{shown('tile.frames_per_s')} === '{later.figures['frames_per_s']:.1f} fps'", WAIT_S)
            page.wait_for("[...document.querySelectorAll('#cameras img')].every(i => i.complete && i.naturalWidth > 0)", WAIT_S)
            # While the server was away the browser logged its failed polls, and nothing else.
            assert page.errors, "chromium reports refused connections"
            assert all("/state" in e and "uncaught" not in e for e in page.errors), page.errors
    finally:
        view.close()
