"""Where a live frame set's time goes, stage by stage, with and without the keyframe schedule.

    python bench/profile_live.py                      # 4 cameras, 1080p, 30 sets per variant, every 10th frame
    python bench/profile_live.py --stride 1 --no-write  # consecutive frames (a front end that keeps up)
    python bench/profile_live.py --compare batch        # each track's hand crop alone, against one batch a set
    python bench/profile_live.py --compare predict      # tracks' boxes from the last keypoints, against moved on

The clip is bench_live's (bench_frontend's scene played 30 frames forward then back), taken
every ``--stride``-th frame (default 10: the sets a live run on this machine gets to, the others
dropped, so tracks see the hand move as far between sets as they do live). Run one
thread, one stage after the other (no reader or 3D threads competing), so each stage's time is
its own: per camera and frame, decoding split into OpenCV's grab() (demux and decode) and
retrieve() (the colour conversion to BGR and the copy); then per set the causal front end
(:class:`~handgraph.clients.live.causal.CausalFrontEnd`) with each model's onnxruntime calls,
the crops' resampling and colour conversion (``mediapipe_models._crop``), the side checks, and
the rest (tracking bookkeeping, post-processing: the step's time minus the parts timed);
grouping the set (:func:`~handgraph.clients.live.framesets.group_frames`); and the 3D stage (the
in-process IncrementalSmoother, LocalEstimator's). The variants run in turns over the same
decoded sets, so the machine's load weighs on both alike: with ``--compare schedule`` (the
default) ``redetect_every`` 1 (detectors on every set a hand is untracked, as before the
schedule) against the default schedule; with ``--compare batch`` each track's hand crop run on
its own (``batch_hands`` False, the CPU's default) against the set's crops in one batch; with ``--compare
predict`` each track's box from its last keypoints alone (``predict_boxes`` False) against the box
moved on with the hand's motion to the set's capture time (frame number / 30 fps, as a live run's
readers stamp them). It prints a table
and writes its section of docs/benchmarks.md (unless --no-write).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_frontend import RESOLUTIONS  # noqa: E402
from bench_live import HALF_LOOP, looping_clip  # noqa: E402
from handgraph.clients.frontend import mediapipe_models  # noqa: E402
from handgraph.clients.frontend.pipeline import build_front_end  # noqa: E402
from handgraph.clients.live import causal  # noqa: E402
from handgraph.clients.live.causal import REDETECT_EVERY, CausalFrontEnd, warm_up  # noqa: E402
from handgraph.clients.live.framesets import group_frames  # noqa: E402
from handgraph.clients.live.pipeline import HAND_SLOTS, LocalEstimator  # noqa: E402
from handgraph.clients.live.sources import TimedFrame  # noqa: E402
from handgraph.estimators.types import FrameDetections  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402


class Stopwatch:
    """Seconds and calls per label, accumulated by the wrappers :meth:`wrap` puts on callables."""

    def __init__(self):
        self.seconds, self.calls = defaultdict(float), defaultdict(int)

    def wrap(self, label: str, function):
        def timed(*args, **kwargs):
            tick = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[label] += time.perf_counter() - tick
                self.calls[label] += 1

        return timed

    def reset(self) -> None:
        self.seconds.clear()
        self.calls.clear()


def decode(videos: list[str], keep: set[int]) -> tuple[dict[int, list[np.ndarray]], dict]:
    """The frames numbered in ``keep`` of every video ({t: [C] images}), and the median ms of
    grab() and retrieve() per frame over every frame (the others freed at once, as a reader
    frees the frames no set took: holding them all would measure memory pressure instead)."""
    grabs, retrieves, frames = [], [], {t: [] for t in keep}
    for video in videos:
        capture = cv2.VideoCapture(video)
        for t in range(10**6):
            tick = time.perf_counter()
            if not capture.grab():
                break
            grabbed = time.perf_counter()
            _, image = capture.retrieve()
            retrieves.append((time.perf_counter() - grabbed) * 1000)
            grabs.append((grabbed - tick) * 1000)
            if t in frames:
                frames[t].append(image)
        capture.release()
    return frames, {"grab": float(np.median(grabs)), "retrieve": float(np.median(retrieves))}


def instrument(front, watch: Stopwatch) -> None:
    """Time each model's onnxruntime calls, the crops and the side checks (in this process only)."""
    for label, model in (("person detector", front.person), ("body model", front.pose), ("hand model", front.hand), ("palm detector", front.palm)):
        if model is not None:
            model.run = watch.wrap(label, model.run)
    mediapipe_models._crop = watch.wrap("crops + colour conversion", mediapipe_models._crop)
    causal.resolve_shared_hands = watch.wrap("side checks", causal.resolve_shared_hands)
    causal.harmonise_views = watch.wrap("side checks", causal.harmonise_views)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(RESOLUTIONS), default="1080p")
    parser.add_argument("--cameras", type=int, default=4)
    parser.add_argument("--sets", type=int, default=30, help="frame sets per variant and round (default 30)")
    parser.add_argument("--stride", type=int, default=10, help="every N-th frame of the looped clip (default 10)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--compare", choices=("schedule", "batch", "predict"), default="schedule", help="the two variants (module docstring)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()

    size = RESOLUTIONS[args.size]
    front = build_front_end(threads=1)
    warm_up(front, size)
    with tempfile.TemporaryDirectory(prefix="handgraph-profile-live-") as scratch:
        rig, videos = looping_clip(size, args.cameras, Path(scratch))
        numbers = [(t * args.stride) % (2 * HALF_LOOP) for t in range(args.sets)]
        clip, decode_ms = decode(videos, set(numbers))
    frames = [clip[number] for number in numbers]
    watch = Stopwatch()
    instrument(front, watch)
    if args.compare == "schedule":
        variants = {"before (detectors on every set)": {"redetect_every": 1}, f"after (keyframes every {REDETECT_EVERY} sets)": {}}
    elif args.compare == "batch":
        variants = {"one hand-model run per track": {"batch_hands": False}, "a set's crops in one batch": {"batch_hands": True}}
    else:
        variants = {"boxes from the last keypoints": {"predict_boxes": False}, "boxes moved on to the capture time": {"predict_boxes": True}}
    titles = {"schedule": "", "batch": ", hand crops one by one and batched", "predict": ", tracks' boxes predicted between sets"}
    results = {label: defaultdict(list) for label in variants}
    counts = {}
    period = 1 / 30
    for _ in range(args.rounds):
        for label, options in variants.items():
            front_end, estimator = CausalFrontEnd(front, rig, **options), LocalEstimator(rig)
            totals = defaultdict(float)
            for t, images in enumerate(frames):
                watch.reset()
                tick = time.perf_counter()
                keypoints, confidence = front_end.step(images, [t * args.stride * period] * len(images))
                stepped = time.perf_counter()
                group_frames([TimedFrame(image, t * period, t) for image in images], period)
                grouped = time.perf_counter()
                estimator.smoother.add(FrameDetections(t, t * period, keypoints, confidence, rig.names, HAND_SLOTS))
                solved = time.perf_counter()
                parts = dict(watch.seconds)
                step_s = stepped - tick
                for part, seconds in parts.items():
                    totals[part] += seconds
                totals["tracking bookkeeping, post-processing (the rest of the step)"] += step_s - sum(parts.values())
                totals["front end, whole step"] += step_s
                totals["grouping the set"] += grouped - stepped
                totals["3D (IncrementalSmoother.add)"] += solved - grouped
                for part, calls in watch.calls.items():
                    totals[f"calls: {part}"] += calls
            for part, seconds in totals.items():
                results[label][part].append(seconds / len(frames))
            counts[label] = dict(front_end.counts)
    per_set = {label: {part: float(np.mean(values)) for part, values in parts.items()} for label, parts in results.items()}

    labels = list(variants)
    stages = [
        "person detector", "body model", "hand model", "palm detector", "crops + colour conversion", "side checks",
        "tracking bookkeeping, post-processing (the rest of the step)", "front end, whole step", "grouping the set",
        "3D (IncrementalSmoother.add)",
    ]  # fmt: skip
    C = args.cameras
    lines = [
        f"## Live: profile of a frame set, {C} cameras at {args.size}" + titles[args.compare],
        "",
        (
            f"Command: `{command_line()}` ({machine()}; MediaPipe's models, one onnxruntime thread each; one thread, stages one "
            f"after the other; {args.sets} sets, every {args.stride}th frame of the clip, x {args.rounds} rounds per variant, the variants in turns; load average "
            f"{os.getloadavg()[0]:.1f} on 2 shared cores at the end)."
        ),
        "",
        f"Decoding, per camera frame (median): grab() {decode_ms['grab']:.1f} ms (demux and decode), retrieve() "
        f"{decode_ms['retrieve']:.1f} ms (the colour conversion to BGR and the copy); for {C} cameras at 30 fps the readers "
        f"need {C * 30 * (decode_ms['grab'] + decode_ms['retrieve']) / 1000:.2f} core-seconds a second, "
        f"{C * 30 * decode_ms['retrieve'] / 1000:.2f} of them in retrieve().",
        "",
        f"| stage, ms per set (mean) | {' | '.join(labels)} |",
        "|---|---:|---:|",
    ]
    for stage in stages:
        values = [per_set[label].get(stage, 0.0) * 1000 for label in labels]
        calls = [per_set[label].get(f"calls: {stage}", 0.0) for label in labels]
        shown = [f"{v:.1f}" + (f" ({n:.2f} calls)" if n else "") for v, n in zip(values, calls)]
        name = f"**{stage}**" if stage == "front end, whole step" else stage
        lines.append(f"| {name} | {' | '.join(shown)} |")
    before, after = (per_set[label]["front end, whole step"] for label in labels)
    lines += [
        "",
        f"Front end per set: {before * 1000:.0f} ms {labels[0]}, {after * 1000:.0f} ms {labels[1]} ({before / after:.2f} x); "
        f"counts of the last round: {labels[0]} {counts[labels[0]]}; {labels[1]} {counts[labels[1]]}.",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section(f"profile_live_{C}x{args.size}" + ("" if args.compare == "schedule" else f"_{args.compare}"), body)


if __name__ == "__main__":
    main()
