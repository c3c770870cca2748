"""Live 2D keypoints against offline `detect`'s: how well each agrees with the triangulation.

    python bench/bench_live_agreement.py                 # 4 cameras, 1080p, 60 frames
    python bench/bench_live_agreement.py --frames 30 --no-write
    python bench/bench_live_agreement.py --hand-precision fp32 int8   # live with each hand model precision

The issue's target: live 2D keypoints within 10 % of the offline ones' agreement with the
triangulation. On one clip (bench_live's: bench_frontend's scene, the man by the bus on a plane
moving in front of four calibrated cameras, 30 frames forward then back), the 2D hands of
offline ``detect`` (body model on every frame, best keyframes, tracking forward and backward)
and of the causal front end (:class:`~handgraph.clients.live.causal.CausalFrontEnd`, every set
in order, none dropped: this compares the front ends, not the machine's speed) each go through
the same batch smoother; the figure is the median distance, px, between each detected joint
and the projection of its 3D joint (every camera, hand and frame where both exist). Also the
live 2D against the offline 3D, one reference for both. With ``--hand-precision fp32 int8``
the live rows come once per precision of the hand model (offline ``detect`` stays fp32).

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


def live_detections(front, rig, videos: list[str], frames: int) -> Detections:
    """The causal front end on every frame set of the videos, in order."""
    captures = [cv2.VideoCapture(v) for v in videos]
    causal = CausalFrontEnd(front, rig)
    keypoints, confidence = [], []
    for _ in range(frames):
        images = [capture.read()[1] for capture in captures]
        k, c = causal.step(images)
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
        lives = {precision: live_detections(fronts[precision], rig, videos, len(offline)) for precision in args.hand_precision}
    offline_3d = estimate(rig, offline, method=args.method)
    off, off_n = agreement(rig, offline, offline_3d.joints)
    seen_offline = float((offline.confidence > 0).any(axis=-1).mean())
    lines = [
        f"## Live: 2D agreement with the triangulation, live against offline `detect` (4 cameras at {args.size})",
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
    for precision, live in lives.items():
        name = "live (causal)" if args.hand_precision == ["fp32"] else f"live (causal), hand model {precision}"
        on, on_n = agreement(rig, live, estimate(rig, live, method=args.method).joints)
        cross, cross_n = agreement(rig, live, offline_3d.joints)
        lines += [
            f"| {name} | live 2D | {on:.2f} | {on_n} | {float((live.confidence > 0).any(axis=-1).mean()):.0%} |",
            f"| {name} | offline 2D | {cross:.2f} | {cross_n} | |",
        ]
        verdicts.append(
            f"{name}: {on / off:.2f} x the offline median ({'within' if on <= 1.1 * off else 'outside'} the issue's 10 %); "
            f"against the offline 3D, {cross / off:.2f} x."
        )
    lines += [
        "",
        " ".join(verdicts) + " The real recording (caliscope-4cam) has no videos, only its detections, so it cannot give this figure.",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("bench_live_agreement" if args.hand_precision == ["fp32"] else "bench_live_agreement_precision", body)


if __name__ == "__main__":
    main()
