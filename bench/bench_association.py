"""Benchmark of the association (estimators/association.py): time per frame and quality.

    python bench/bench_association.py                 # about a minute on 2 cores
    python bench/bench_association.py --no-write      # print only

For 4, 12 and 24 cameras (a ring at 1.5 m around the site, GoPro-class 4K portrait) and 1 to 3
people (the test scene of tests/estimators/multi_person.py: simulated surgeons around the
table, L1 motion, the L1 detector with occlusion), it runs HandAssociator over 150 frames and
reports the time per frame once the tracks exist (p50 and p99 of frames 10 on, the best of
three runs), the first frame's (where every track starts), and recall, false hands and
identity switches against the truth (the streaming associator's: no backward pass). It prints
a table and rewrites its section of docs/benchmarks.md. Times are the CPU time of the
associating thread (time.thread_time), which a machine shared with other work inflates less
than wall time; the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests" / "estimators"))
from multi_person import THREE_PEOPLE, observe_people, score, surgeons  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.association import HandAssociator  # noqa: E402
from handgraph.estimators.simulation import GOPRO_FOCAL_PX, GOPRO_SIZE, LEVELS, SITE, ring_rig  # noqa: E402

TARGET_MS = 1.0  # the issue's: at 12 cameras and 3 people


def run(scene) -> tuple[np.ndarray, list]:
    associator = HandAssociator(scene.rig)
    times, results = [], []
    for frame in scene.frames:
        start = time.thread_time()
        results.append(associator.step(frame))
        times.append(time.thread_time() - start)
    return np.array(times) * 1000, results


def measure(cameras: int, people: int, frames: int, repeats: int) -> dict:
    rig = ring_rig(cameras, radius=1.5, height=1.6, target=tuple(SITE), size=GOPRO_SIZE, focal_px=GOPRO_FOCAL_PX)
    level = LEVELS["L1"]
    scene = observe_people(surgeons(THREE_PEOPLE[:people], frames, level.scene), level.detector, seed=cameras + people, occlude=True, rig=rig)
    runs = [run(scene) for _ in range(repeats)]
    steady = min((np.percentile(t[10:], 50), np.percentile(t[10:], 99)) for t, _ in runs)
    quality = score(scene, runs[0][1])
    return {
        "cameras": cameras,
        "people": people,
        "p50": steady[0],
        "p99": steady[1],
        "first": min(t[0] for t, _ in runs),
        "recall": quality.recall,
        "false": quality.false,
        "switches": quality.switches,
        "hand_frames": quality.hand_frames,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()

    load_before = os.getloadavg()[0]
    rows = [measure(c, p, args.frames, args.repeats) for c in (4, 12, 24) for p in (1, 2, 3)]
    load_after = os.getloadavg()[0]
    lines = [
        "| cameras | people | per frame p50 / p99 ms | first frame ms | recall | false hands % | identity switches | hand-frames |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['cameras']} | {r['people']} | {r['p50']:.2f} / {r['p99']:.2f} | {r['first']:.1f} | {r['recall']:.4f} | "
            f"{100 * r['false']:.2f} | {r['switches']} | {r['hand_frames']} |"
        )
    target = next(r for r in rows if r["cameras"] == 12 and r["people"] == 3)
    smallest = rows[0]
    verdict = "met" if target["p50"] <= TARGET_MS else "not met"
    body = "\n".join(
        [
            "## Association (several people)",
            "",
            f"Command: `{command_line()}` ({machine()}; load average {load_before:.1f} before, {load_after:.1f} after, on 2 cores). "
            f"{args.frames} frames at 30 fps per row; a ring of cameras 2160x3840 at 1.5 m around the site; the people of "
            "tests/estimators/multi_person.py (two facing each other across the table, one at its end) with L1 motion and the L1 "
            "detector (5 px heavy-tailed noise, 1% gross outliers, side swaps, lost tracks, dropped views) and occlusion. "
            "Per frame: CPU time of the associating thread, steady state (frame 10 on), best of the repeats; the first frame "
            "starts every track. Quality: the streaming associator (no backward pass), hands counted from their third frame "
            "seen by 2 views.",
            "",
            *lines,
            "",
            f"Against the issue's target of at most {TARGET_MS:g} ms per frame at 12 cameras and 3 people: **{verdict}** "
            f"(p50 {target['p50']:.2f} ms, at the load average above). Of that, {smallest['p50']:.2f} ms is what a frame costs "
            "at 4 cameras and 1 person: the part that does not grow with the number of 2D hands (a few hundred small numpy "
            "operations per frame).",
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_association", body)


if __name__ == "__main__":
    main()
