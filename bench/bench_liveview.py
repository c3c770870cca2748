"""What the live view costs a live run: publishing a frame set, each camera's JPEG when a page
asks for it (against encoding the full frame, what a view without downscaling would do), and a
30 sets/s run watched by a page-like poller. Prints a table and writes its section of
docs/benchmarks.md.

    python bench/bench_liveview.py            # about a minute on 2 cores
    python bench/bench_liveview.py --no-write # print only

Frames are synthetic (blurred noise with the simulator's true hands drawn on it, so that JPEG
has texture to encode, and its noisy detections as the overlay); every figure is from this one
run, side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.clients.liveview import LiveView  # noqa: E402
from handgraph.clients.liveview.latest import JPEG_QUALITY, CameraFrame, hands_of  # noqa: E402
from handgraph.clients.rendering import overlay_frame  # noqa: E402
from handgraph.estimators.simulation.basic import hand_motion, observe, ring_rig  # noqa: E402

CAMERAS = 4
PAGE_POLL_S = 0.2  # the page's /state poll (page.html POLL_MS)


def scene(size: tuple[int, int], sets: int):
    """Frame sets of CAMERAS cameras at ``size`` (width, height): (images per set, detections)."""
    width, height = size
    rig = ring_rig(CAMERAS, radius=1.0, height=1.5, size=size, focal_px=0.8 * width)
    truth = hand_motion(sets, seed=1)
    detections = observe(rig, truth, seed=1)
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 3)
    none = np.zeros((0, 21, 2))
    images = [
        {cam.name: overlay_frame(texture, cam, none, none[..., 0], (), truth[i]) for cam in rig.cameras} for i in range(sets)
    ]
    return images, list(detections)


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=30) as reply:
        return reply.read()


def costs(size: tuple[int, int], sets: int) -> dict:
    """Publish time, first and cached image request, the view's encode in-process, and a
    full-size encode, at ``size``."""
    images, frames = scene(size, sets)
    publish, first, cached, inproc, full, small_bytes, full_bytes = [], [], [], [], [], [], []
    with LiveView() as view:
        for i in range(sets):
            start = time.perf_counter()
            view.publish(images[i], frames[i], None, {"frames_per_s": 30.0})
            publish.append(time.perf_counter() - start)
            for name, image in images[i].items():
                start = time.perf_counter()
                body = get(f"{view.url}frame/{name}.jpg")
                first.append(time.perf_counter() - start)
                small_bytes.append(len(body))
                start = time.perf_counter()
                get(f"{view.url}frame/{name}.jpg")
                cached.append(time.perf_counter() - start)
                frame = CameraFrame(i, image, *hands_of(frames[i], name))
                start = time.perf_counter()
                frame.jpeg(lambda: None)
                inproc.append(time.perf_counter() - start)
                start = time.perf_counter()
                ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                full.append(time.perf_counter() - start)
                full_bytes.append(encoded.size)
        state = get(f"{view.url}state")
        assert view.latest.encodes == sets * CAMERAS
    ms = lambda values: 1000 * float(np.median(values))  # the median: the machine is shared
    return {
        "publish_ms": ms(publish), "first_ms": ms(first), "cached_ms": ms(cached), "inproc_ms": ms(inproc), "full_ms": ms(full),
        "small_kb": np.mean(small_bytes) / 1024, "full_kb": np.mean(full_bytes) / 1024, "state_kb": len(state) / 1024,
    }  # fmt: skip


def watched_run(size: tuple[int, int], rate: float, seconds: float) -> dict:
    """A run publishing ``rate`` sets per second for ``seconds`` while a poller does what the page
    does (poll /state every PAGE_POLL_S, fetch each camera's image when its set is newer)."""
    images, frames = scene(size, 30)
    stop = threading.Event()
    fetched = [0]
    with LiveView() as view:

        def page():
            shown = -1
            while not stop.wait(PAGE_POLL_S):
                state = json.loads(get(f"{view.url}state"))
                if state["seq"] != shown:
                    shown = state["seq"]
                    for camera in state["cameras"]:
                        get(view.url.rstrip("/") + camera["image"])
                        fetched[0] += 1

        poller = threading.Thread(target=page, daemon=True)
        poller.start()
        published, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            k = published % len(images)
            view.publish(images[k], frames[k], None, {"frames_per_s": rate})
            published += 1
            time.sleep(max(0.0, start + published / rate - time.perf_counter()))
        stop.set()
        poller.join(30)
        elapsed = time.perf_counter() - start
        return {"published_per_s": published / elapsed, "encodes_per_s": view.latest.encodes / elapsed, "sets": published, "encodes": view.latest.encodes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=15, help="frame sets per size for the cost table")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of the watched run")
    parser.add_argument("--no-write", action="store_true", help="print only; do not write docs/benchmarks.md")
    args = parser.parse_args()

    load = os.getloadavg()[0]
    rows = []
    for label, size in (("1080p", (1920, 1080)), ("4K", (3840, 2160))):
        c = costs(size, args.sets)
        rows.append(
            f"| {label} | {c['publish_ms']:.3f} | {c['first_ms']:.1f} | {c['cached_ms']:.2f} | {c['inproc_ms']:.1f} | "
            f"{c['full_ms']:.1f} | {c['full_ms'] / c['inproc_ms']:.1f} x | {c['small_kb']:.0f} | {c['full_kb']:.0f} | {c['state_kb']:.1f} |"
        )
    run = watched_run((1920, 1080), 30.0, args.seconds)
    body = f"""## Live view: what serving the browser costs a live run

`{command_line()}` ({machine()}; {CAMERAS} cameras, {args.sets} frame sets per size, a shared
2-core machine, load average {load:.1f} at the start: medians, compare within a row). *publish*: `LiveView.publish` of one set with its 2D
hands (stores references: no resize, no encode). *first image*: a page's request for one
camera's frame over HTTP on 127.0.0.1, which downscales it to 480 px wide, draws the hands and
encodes it (once per camera per set); *again*: the same request answered from the cache; *view
encode*: that downscale, drawing and encode alone, in-process (no HTTP). *full encode*:
`cv2.imencode` of the full frame at the same quality, what a view that served the frames as
captured would pay per camera, and its ratio to the view's encode.

| Size | publish ms/set | first image ms | again ms | view encode ms | full encode ms | full / view | view JPEG kB | full JPEG kB | /state kB |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}

Watched run (1080p): {run['published_per_s']:.1f} sets published per second for {args.seconds:g} s
while a poller did what the page does (/state every {PAGE_POLL_S:g} s, each camera's image when
its set is newer): {run['encodes']} encodes for {run['sets']} sets, {run['encodes_per_s']:.1f}
encodes per second ({run['encodes_per_s'] / CAMERAS:.1f} sets a second shown of
{run['published_per_s']:.1f}). Without a page open, nothing is encoded at all.
"""
    print(body)
    if not args.no_write:
        write_section("liveview", body)


if __name__ == "__main__":
    main()
