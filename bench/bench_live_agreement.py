"""Live 2D keypoints against offline `detect`'s: how well each agrees with the triangulation.

    python bench/bench_live_agreement.py                 # 4 cameras, 1080p, 60 frames
    python bench/bench_live_agreement.py --frames 30 --no-write
    python bench/bench_live_agreement.py --hand-precision fp32 int8   # live with each hand model precision
    python bench/bench_live_agreement.py --views-per-set all 2        # live on every view of a set, and on 2 in turn

The issue's target: live 2D keypoints within 10 % of the offline ones' agreement with the
triangulation. On one clip (bench_live's: bench_frontend's scene, the man by the bus on a plane
moving in front of four calibrated cameras, 30 frames forward then back), the 2D hands of
offline ``detect`` (body model on every frame, best keyframes, tracking forward and backward)
and of the causal front end (:class:`~handgraph.clients.live.causal.CausalFrontEnd`, every set
in order, none dropped: this compares the front ends, not the machine's speed) each go through
the same batch smoother; the figure is the median distance, px, between each detected joint
and the projection of its 3D joint (every camera, hand and frame where both exist). Also the
live 2D against the offline 3D, one reference for both. With several ``--hand-precision``
or ``--views-per-set`` values the live rows come once per combination (offline ``detect`` stays
fp32, every view), each with the median distance of its 3D joints to the offline 3D's.

The real recording (shared/data/caliscope-4cam) has no videos, only its MediaPipe Holistic
detections, so no front end can run on it: the clip is rendered from a real photo instead.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_frontend import RESOLUTIONS  # noqa: E402
from bench_live import looping_clip  # noqa: E402
from handgraph.clients.frontend.pipeline import build_front_end, detect  # noqa: E402
from handgraph.clients.frontend.quantize import PRECISIONS  # noqa: E402
from handgraph.clients.live.causal import REDETECT_EVERY, CausalFrontEnd, warm_up  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.results import view_errors  # noqa: E402
from handgraph.estimators.types import Detections  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

FPS = 30.0


def live_detections(front, rig, videos: list[str], frames: int, views_per_set: int | None = None) -> Detections:
    """The causal front end on every frame set of the videos, in order, each told its frames'
    times (t / 30 fps) as a live run's readers stamp them; views_per_set: CausalFrontEnd's."""
    captures = [cv2.VideoCapture(v) for v in videos]
    causal = CausalFrontEnd(front, rig, views_per_set=views_per_set)
    keypoints, confidence = [], []
    for t in range(frames):
        images = [capture.read()[1] for capture in captures]
        k, c = causal.step(images, [t / FPS] * len(images))
        keypoints.append(k)
        confidence.append(c)
    for capture in captures:
        capture.release()
    return Detections(
        np.stack(keypoints), np.stack(confidence), np.arange(frames), np.arange(frames) / FPS, rig.names, causal.hands,
    )  # fmt: skip


def agreement(rig, detections: Detections, joints: np.ndarray) -> tuple[float, int]:
    """Median px between detected joints and their 3D joints' projections [T, H, 21, 3]; and how many."""
    errors = view_errors(rig, joints, detections.keypoints)  # [T, C, H, 21]
    seen = (detections.confidence > 0) & np.isfinite(errors)
    return float(np.median(errors[seen])), int(seen.sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(RESOLUTIONS), default="1080p")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--method", default="batch")
    parser.add_argument("--hand-precision", nargs="+", choices=PRECISIONS, default=["fp32"], help="the live front end's hand model, one run each")
    parser.add_argument(
        "--views-per-set", nargs="+", type=lambda text: None if text == "all" else int(text), default=[None], metavar="N",
        help="the live front end's views a set (all, or a count, taken in turn), one run each",
    )
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()

    size = RESOLUTIONS[args.size]
    front = build_front_end(threads=1)
    warm_up(front, size)
    with tempfile.TemporaryDirectory(prefix="handgraph-bench-agreement-") as scratch:
        rig, videos = looping_clip(size, 4, Path(scratch))
        offline = detect(videos, rig, front, max_frames=args.frames, progress=False)
        fronts = {"fp32": front}
        for precision in args.hand_precision:
            if precision not in fronts:
                fronts[precision] = build_front_end(threads=1, hand_precision=precision)
                warm_up(fronts[precision], size)
        lives = {
            (precision, views): live_detections(fronts[precision], rig, videos, len(offline), views)
            for precision in args.hand_precision
            for views in args.views_per_set
        }
    offline_3d = estimate(rig, offline, method=args.method)
    off, off_n = agreement(rig, offline, offline_3d.joints)
    seen_offline = float((offline.confidence > 0).any(axis=-1).mean())
    lines = [
        f"## Live: 2D agreement with the triangulation, live against offline `detect` (4 cameras at {args.size})"
        + (", by hand-model precision and views a set" if len(lives) > 1 else ""),
        "",
        (
            f"Command: `{command_line()}` ({machine()}; MediaPipe's models; {len(offline)} frames of bench_live's clip, every "
            f"set in order; 3D by `{args.method}` from each front end's 2D; live's keyframe schedule every {REDETECT_EVERY} sets; "
            f"load average {os.getloadavg()[0]:.1f})."
        ),
        "",
        "| 2D keypoints | 3D from | median reprojection distance, px | joints | views with a hand |",
        "|---|---|---:|---:|---:|",
        f"| offline `detect` | offline 2D | {off:.2f} | {off_n} | {seen_offline:.0%} |",
    ]
    verdicts = []
    several = len(lives) > 1
    for (precision, views), live in lives.items():
        name = "live (causal)" + (f", hand model {precision}" if len(args.hand_precision) > 1 else "")
        name += f", {views} views a set" if views is not None else ", every view" if len(args.views_per_set) > 1 else ""
        live_3d = estimate(rig, live, method=args.method).joints
        on, on_n = agreement(rig, live, live_3d)
        cross, cross_n = agreement(rig, live, offline_3d.joints)
        apart = np.linalg.norm(live_3d - offline_3d.joints, axis=-1) * 1000  # the rig is in metres
        lines += [
            f"| {name} | live 2D | {on:.2f} | {on_n} | {float((live.confidence > 0).any(axis=-1).mean()):.0%} |",
            f"| {name} | offline 2D | {cross:.2f} | {cross_n} | |",
        ]
        verdicts.append(
            f"{name}: {on / off:.2f} x the offline median ({'within' if on <= 1.1 * off else 'outside'} the issue's 10 %); "
            f"against the offline 3D, {cross / off:.2f} x"
            + (f"; its 3D joints {np.nanmedian(apart):.1f} mm from the offline 3D's (median)." if several else ".")
        )
    lines += [
        "",
        " ".join(verdicts) + " The real recording (caliscope-4cam) has no videos, only its detections, so it cannot give this figure.",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        compared = ("_precision" if len(args.hand_precision) > 1 else "") + ("_views" if len(args.views_per_set) > 1 else "")
        write_section("bench_live_agreement" + compared, body)


if __name__ == "__main__":
    main()
