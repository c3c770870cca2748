"""Benchmark of `handgraph live`: sustained frame sets per second, capture-to-3D latency and
memory over a run, with video files played in real time as cameras.

    python bench/bench_live.py                                  # 4 cameras, 1080p, 30 fps, 60 s
    python bench/bench_live.py --size 4K --duration 30
    python bench/bench_live.py --cameras 8 --duration 30        # cameras 4-7 repeat 0-3's views
    python bench/bench_live.py --redetect-every 1 --no-write    # detectors on every untracked set (before the schedule)
    python bench/bench_live.py --no-predict --no-write          # tracks' boxes from the last keypoints alone (before prediction)
    python bench/bench_live.py --hand-precision fp32 int8 --duration 120   # one run per hand model precision, back to back
    python bench/bench_live.py --views-per-set all 2 --duration 120        # every view of a set, then 2 in turn
    python bench/bench_live.py --hand-precision int8 --views-per-set 2 --duration 600 --every 60   # the soak: its own section

The clip is bench_frontend's scene (the man by the bus on a plane moving in front of four
calibrated cameras, 90 % of the frame's height), 30 frames forward then the same backward, so
that played with --loop it goes on without a jump. The run is the CLI's own pipeline
(:class:`handgraph.clients.live.pipeline.LiveRun`: MediaPipe's models, one onnxruntime thread
each, the in-process IncrementalSmoother). Every ``--every`` seconds it samples the live figures
(LiveFigures.snapshot) and the process's resident memory, and the latency percentiles of the
results of that interval alone (besides the snapshot's, over the last 1000 results), prints a
row, and at the end writes its section of docs/benchmarks.md (unless --no-write). With several
``--hand-precision`` or ``--views-per-set`` values, one run per combination, back to back in
this process, on the same clip; a single run with an option (int8, or views a set) gets a
section of its own, beside the default's. Each run's section says which intervals met issue 13's
targets (10 sets/s, p50 under 150 ms, p99 under 300 ms) and whether resident memory stayed flat.
Absolute figures depend on how busy the shared machine is; the table says what the load average was.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_frontend import RESOLUTIONS, scene_clip  # noqa: E402
from handgraph.clients.frontend.pipeline import build_front_end  # noqa: E402
from handgraph.clients.frontend.quantize import PRECISIONS  # noqa: E402
from handgraph.clients.frontend.sample_clip import load_photo, write_video  # noqa: E402
from handgraph.clients.live.causal import REDETECT_EVERY, CausalFrontEnd, warm_up  # noqa: E402
from handgraph.clients.live.pipeline import LiveRun, LiveSettings  # noqa: E402
from handgraph.clients.live.sources import ReplayClock, open_source  # noqa: E402
from handgraph.estimators.camera import Rig  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

HALF_LOOP = 30  # frames forward, then back


def resident_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def looping_clip(size: tuple[int, int], cameras: int, folder: Path) -> tuple[Rig, list[str]]:
    """The scene's 4 cameras (repeated up to ``cameras``), each video 30 frames forward then back."""
    rig, paths = scene_clip(load_photo(), size, HALF_LOOP, folder)
    looped = []
    for path in paths:
        capture, frames = cv2.VideoCapture(str(path)), []
        while len(frames) < HALF_LOOP and (grabbed := capture.read())[0]:
            frames.append(grabbed[1])
        capture.release()
        looped.append(str(write_video(path.with_name("loop_" + path.name), frames + frames[::-1], fps=30.0)))
    rig = Rig(tuple(rig.cameras[c % 4].with_name(f"cam{c}") for c in range(cameras)))
    return rig, [looped[c % 4] for c in range(cameras)]


def step_ms(rig: Rig, videos: list[str], fronts: dict, sets: int = 8, rounds: int = 2) -> dict:
    """Median ms per frame set of the causal front end on the clip's first ``sets`` sets, for
    each front end of ``fronts`` (label -> FrontEnd), taken in turns so that the machine's load
    weighs on all of them alike."""
    captures = [cv2.VideoCapture(v) for v in videos]
    frames = [[c.read()[1] for c in captures] for _ in range(sets)]
    for capture in captures:
        capture.release()
    samples = {label: [] for label in fronts}
    for _ in range(rounds):
        for label, front in fronts.items():
            causal = CausalFrontEnd(front, rig)
            for images in frames:
                tick = time.perf_counter()
                causal.step(images)
                samples[label].append((time.perf_counter() - tick) * 1000)
    return {label: float(np.median(values)) for label, values in samples.items()}


def live_run(rig: Rig, videos: list[str], front, args, views: int | None) -> tuple[list, dict, float]:
    """One live run of ``args.duration`` s on the looped videos, the models on ``views`` views
    a set (None: all): the rows sampled every
    ``args.every`` s (time, sets/s, the interval's latency (p50, p99) ms, snapshot, MiB, load),
    the final figures, and the resident memory before the cameras started."""
    clock = ReplayClock()
    openers = [open_source(v, realtime=True, loop=True, clock=clock) for v in videos]
    settings = LiveSettings(
        duration_s=args.duration, report_every_s=None, redetect_every=args.redetect_every, predict_boxes=not args.no_predict, views_per_set=views,
    )  # fmt: skip
    run = LiveRun(rig, openers, videos, front, settings)
    latencies, taken = [], threading.Lock()
    recorded = run.figures.result

    def result(latency_s: float) -> None:  # the interval's latencies, besides the figures' window
        with taken:
            latencies.append(latency_s)
        recorded(latency_s)

    run.figures.result = result
    rows, stop = [], threading.Event()

    def sample():
        started = time.monotonic()
        previous = 0
        while not stop.wait(args.every):
            snapshot = run.figures.snapshot()
            with taken:
                interval = np.asarray(latencies[previous:]) * 1000
                previous = len(latencies)
            percentiles = tuple(float(np.percentile(interval, q)) for q in (50, 99)) if interval.size else (float("nan"),) * 2
            done = interval.size
            rows.append((time.monotonic() - started, done / args.every, percentiles, snapshot, resident_mib(), os.getloadavg()[0]))
            r = rows[-1]
            print(
                f"{r[0]:6.1f} s  {r[1]:5.2f} sets/s  interval p50 {percentiles[0]:.0f} ms p99 {percentiles[1]:.0f} ms  "
                f"dropped {snapshot['sets_dropped']}/{snapshot['sets_grouped']}  pending max {snapshot['pending_max']}  "
                f"{r[4]:.0f} MiB  load {r[5]:.1f}",
                flush=True,
            )

    sampler = threading.Thread(target=sample, daemon=True)
    memory_before = resident_mib()
    sampler.start()
    final = run.run()
    stop.set()
    sampler.join()
    return rows, final, memory_before


TARGET_SETS_PER_S, TARGET_P50_MS, TARGET_P99_MS = 10.0, 150.0, 300.0  # issue 13's targets
MEMORY_FLAT_MIB = 50.0  # the later half's peak resident memory over the earlier half's that still counts as flat


def interval_counts(before: dict | None, snapshot: dict) -> tuple[int, int, list[int]]:
    """Sets dropped and grouped, and the sets each camera was absent from, between two
    snapshots (``before`` None: since the start)."""
    earlier = lambda key: 0 if before is None else before[key]
    absent = [c["missing_sets"] - (0 if before is None else b["missing_sets"]) for c, b in zip(snapshot["cameras"], (before or snapshot)["cameras"])]
    return snapshot["sets_dropped"] - earlier("sets_dropped"), snapshot["sets_grouped"] - earlier("sets_grouped"), absent


def target_verdict(rows: list) -> str:
    """Whether each sampled interval met issue 13's targets (sets/s, the interval's p50 and p99)
    and resident memory stayed flat, in words."""
    misses = []
    for t, rate, (p50, p99), *_ in rows:
        missed = [
            f"{what} {value:.{digits}f}"
            for what, value, bad, digits in (
                ("sets/s", rate, rate < TARGET_SETS_PER_S, 2), ("p50 ms", p50, not p50 < TARGET_P50_MS, 0), ("p99 ms", p99, not p99 < TARGET_P99_MS, 0),
            )
            if bad
        ]  # fmt: skip
        if missed:
            misses.append(f"{t:.0f} s ({', '.join(missed)})")
    memory = [row[4] for row in rows]
    half = (len(memory) + 1) // 2
    rise = max(memory[half:], default=memory[-1]) - max(memory[:half])  # the later half's peak over the earlier half's
    met = len(rows) - len(misses)
    return (
        f"{met} of {len(rows)} intervals met {TARGET_SETS_PER_S:.0f} sets/s, p50 under {TARGET_P50_MS:.0f} ms and p99 under {TARGET_P99_MS:.0f} ms"
        + (f"; missed: {'; '.join(misses)}" if misses else "")
        + f"; resident memory {memory[0]:.0f} MiB at the first sample, {memory[-1]:.0f} MiB at the last, {min(memory):.0f}-{max(memory):.0f} MiB, "
        + f"the later half's peak {rise:+.0f} MiB from the earlier half's ({'flat' if rise < MEMORY_FLAT_MIB else 'rising'}: "
        + f"under {MEMORY_FLAT_MIB:.0f} MiB counts as flat)."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(RESOLUTIONS), default="1080p")
    parser.add_argument("--cameras", type=int, default=4)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of live run (default 60)")
    parser.add_argument("--every", type=float, default=10.0, help="seconds between samples (default 10)")
    parser.add_argument("--no-threads-check", action="store_true", help="skip the front end's one-thread vs default-threads measurement")
    parser.add_argument("--redetect-every", type=int, default=REDETECT_EVERY, help=f"the front end's keyframe schedule, sets (default {REDETECT_EVERY})")
    parser.add_argument("--no-predict", action="store_true", help="tracks' boxes from their last keypoints alone, not moved on to each set's capture time")
    parser.add_argument(
        "--hand-precision", nargs="+", choices=PRECISIONS, default=["fp32"], help="the hand model's precision; several: one run each, back to back"
    )
    parser.add_argument(
        "--views-per-set", nargs="+", type=lambda text: None if text == "all" else int(text), default=[None], metavar="N",
        help="the front end's views a set (all, or a count, taken in turn); several: one run each, back to back",
    )  # fmt: skip
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()

    size = RESOLUTIONS[args.size]
    front = build_front_end(threads=1)
    warm_up(front, size)
    with tempfile.TemporaryDirectory(prefix="handgraph-bench-live-") as scratch:
        rig, videos = looping_clip(size, args.cameras, Path(scratch))
        threads = None
        if not args.no_threads_check:
            pooled = build_front_end()
            warm_up(pooled, size)
            threads = step_ms(rig, videos, {"1": front, "default": pooled})
            del pooled
            print(f"front end per set: one thread {threads['1']:.0f} ms, default threads {threads['default']:.0f} ms", flush=True)
        runs = {}
        for precision in args.hand_precision:
            chosen = front if precision == "fp32" else build_front_end(threads=1, hand_precision=precision)
            warm_up(chosen, size)
            for views in args.views_per_set:
                label = precision + ("" if views is None else f", {views} views a set")
                runs[label] = live_run(rig, videos, chosen, args, views)
    several = len(runs) > 1
    title = f"## Live: {args.cameras} cameras at {args.size} ({size[0]}x{size[1]}), 30 fps files played in real time"
    (only,) = runs if not several else (None,)
    optioned = only is not None and only != "fp32"  # a single run with the options: its own section, beside the default's
    lines = [
        title + (": " + " / ".join(runs) + ", runs back to back" if several else f", {only}" if optioned else ""),
        "",
        (
            f"Command: `{command_line()}` ({machine()}; MediaPipe's models on onnxruntime's CPU provider, one thread each; "
            "in-process IncrementalSmoother; 2 cores shared with other work: the load average is in the table). "
            "Latency of the interval: the results of that interval alone; of the last 1000: the live figures' own window."
        ),
        "",
        "| run | time | sets/s (interval) | latency p50 / p99 (interval) | p50 / p99 (last 1000) | dropped / grouped (interval) "
        "| sets each camera was absent from (interval) | pending max | resident memory | load average |",
        "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for label, (rows, final, memory_before) in runs.items():
        before = None
        for t, rate, interval, snapshot, mib, load in rows:
            latency = snapshot["latency_ms"]
            dropped, grouped, absent = interval_counts(before, snapshot)
            before = snapshot
            lines.append(
                f"| {label} | {t:.0f} s | {rate:.2f} | {interval[0]:.0f} / {interval[1]:.0f} ms | {latency['p50']:.0f} / {latency['p99']:.0f} ms "
                f"| {dropped} / {grouped} | {absent} | {snapshot['pending_max']} | {mib:.0f} MiB | {load:.1f} |"
            )
    lines.append("")
    for label, (rows, final, memory_before) in runs.items():
        skew = max((c["skew_ms"]["p99"] or 0.0) for c in final["cameras"])
        lines.append(
            f"Whole run{f' ({label})' if several else ''}: {final['sets_estimated']} sets in 3D in {final['elapsed_s']:.0f} s "
            f"({final['sets_estimated'] / final['elapsed_s']:.2f} sets/s), {final['sets_dropped']} of {final['sets_grouped']} sets dropped, "
            f"per-camera skew p99 at most {skew:.1f} ms (files replayed on one clock), sets each camera was absent from "
            f"{[c['missing_sets'] for c in final['cameras']]}, front end: {final['front_end']}; resident memory before the "
            f"cameras started {memory_before:.0f} MiB."
        )
        lines.append(f"Issue 13's target{f' ({label})' if several else ''}: {target_verdict(rows)}")
    if threads is not None:
        lines += [
            "",
            (
                f"The causal front end per set on the clip's first 8 sets, in turns (median): one onnxruntime thread per model "
                f"{threads['1']:.0f} ms, onnxruntime's default threads {threads['default']:.0f} ms "
                f"({threads['default'] / threads['1']:.2f} x): why `live` runs one thread per model by default."
            ),
        ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        compared = ("_precision" if len(args.hand_precision) > 1 else "") + ("_views" if len(args.views_per_set) > 1 else "")
        if optioned:
            compared = f"_{args.hand_precision[0]}" + ("" if args.views_per_set[0] is None else f"_{args.views_per_set[0]}views")
        write_section(f"bench_live_{args.cameras}x{args.size}{compared}", body)


if __name__ == "__main__":
    main()
