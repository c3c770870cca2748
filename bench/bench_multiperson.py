"""Every method on L0-L5 beside a naive baseline and an oracle: what the association costs.

    python bench/bench_multiperson.py             # the full run (see docs/benchmarks.md for its time)
    python bench/bench_multiperson.py --quick     # 40 frames, one seed, print only

For each level of the simulated operating room (L0-L2 one surgeon, L3-L5 a crew of three;
docs/simulation.md) and each seed, every method runs on:

- associated: the detections without their identities (``assigned`` False, as a multi-person
  2D detector gives them; L0-L2's are relabelled so), through ``estimate``, which associates
  first;
- given (L0-L2 only): the single-person detections with their slots taken as the identity, as
  every method took them before the association existed (swapped views included);
- oracle: the same detections with the true association (OperatingRoomSequence.oracle_detections:
  every 2D hand under the hand it truly is), the same solver;

and the naive baseline (estimators/baselines.py: per side label, greedy cross-view clustering,
DLT, nearest-wrist linking) runs once per level. Scores: estimators/metrics.py evaluate with
identity=True (per-frame Hungarian matching of estimated to true hands within 50 mm; all joints),
the mean over the seeds; time is the CPU time per frame of the whole call (association included),
which a machine shared with other work inflates less than wall time.
On L5, how soon an entering hand is tracked: frames from the first frame it is detected in 2
views to the first frame an estimated hand is matched to it. Then the per-frame latency of a
3-person, 12-camera stream: the incremental rows' own figures, and AssociatingSmoother alone on
bench/bench_association.py's 12-camera ring with three people. It prints the tables and
rewrites its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests" / "estimators"))
from multi_person import THREE_PEOPLE, observe_people, surgeons  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.baselines import naive_estimate  # noqa: E402
from handgraph.estimators.identity_metrics import DEFAULT_GATE_MM, match_hands  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.metrics import evaluate  # noqa: E402
from handgraph.estimators.multiperson import AssociatingSmoother  # noqa: E402
from handgraph.estimators.simulation import (  # noqa: E402
    CREW_LEVELS,
    GOPRO_FOCAL_PX,
    GOPRO_SIZE,
    LEVELS,
    SITE,
    SURGEON_LEVELS,
    ring_rig,
    simulate_operating_room,
)
from handgraph.estimators.skeleton import NUM_JOINTS  # noqa: E402

METHODS = ("batch", "incremental", "robust-dlt", "dlt", "reference")
VARIANTS = ("associated", "given", "oracle", "naive")
SCORES = ("mpjpe_mm", "recall", "false_hand_rate", "idsw_per_1000", "idf1", "side_error_rate", "ms_per_frame")
STREAM_TARGET_MS = 30.0  # the issue's: incremental p99 per frame, 3 people, 12 cameras
ENTRY_FRAMES = 5  # the issue's: a person entering is tracked within 5 frames of being seen by 2 views


def inputs(seq, variant: str):
    """The detections a variant gives every method."""
    if variant == "oracle":
        return seq.oracle_detections()
    if variant == "associated":
        return dataclasses.replace(seq.detections, assigned=False)
    return seq.detections  # "given"


def entry_latencies(poses, seq) -> list[float]:
    """Per hand entering after the first frame (L5): frames from its first frame detected in 2
    views to the first frame an estimated hand is matched to it (inf: never)."""
    truth = seq.truth_poses()
    partner = match_hands(poses, truth, np.ones(NUM_JOINTS, dtype=bool), DEFAULT_GATE_MM).partner
    present = truth.valid.any(axis=-1)  # [T, H]
    detected = (seq.oracle_detections().confidence > 0).any(axis=-1).sum(axis=1) >= 2  # [T, H]
    latencies = []
    for t0, h in zip(*np.nonzero(present[1:] & ~present[:-1])):
        stay = present[t0 + 1 :, h]
        end = t0 + 1 + (int(np.argmin(stay)) if not stay.all() else stay.size)
        seen = np.flatnonzero(detected[t0 + 1 : end, h])
        if not seen.size:
            continue  # never in 2 views: nothing to track
        first = t0 + 1 + seen[0]
        tracked = np.flatnonzero(partner[first:end, h] >= 0)
        latencies.append(float(tracked[0]) if tracked.size else np.inf)
    return latencies


def score(poses, seq, seconds: float) -> dict:
    figures = evaluate(poses, seq.truth_poses(), identity=True)
    figures["ms_per_frame"] = 1000.0 * seconds / len(seq.detections)
    if poses.info.get("latency_ms_p99") is not None:  # the incremental method's per-frame figures
        figures["latency_ms"] = (poses.info["latency_ms_p50"], poses.info["latency_ms_p99"])
    if seq.level.crew is not None and seq.level.crew.enter_leave:
        figures["entry_latencies"] = entry_latencies(poses, seq)
    return figures


def run_level(name: str, frames: int, seeds, methods, variants, reference_levels) -> list[dict]:
    rows = {}
    for seed in seeds:
        seq = simulate_operating_room(name, frames, seed=seed)
        runs = [("naive", "naive")] if "naive" in variants else []
        for variant in variants:
            if variant == "naive" or (variant == "given" and name not in SURGEON_LEVELS):
                continue
            runs += [(m, variant) for m in methods if m != "reference" or name in reference_levels]
        for method, variant in runs:
            started = time.process_time()
            if variant == "naive":
                poses = naive_estimate(seq.rig, seq.detections)
            else:
                poses = estimate(seq.rig, inputs(seq, variant), method)
            figures = score(poses, seq, time.process_time() - started)
            rows.setdefault((method, variant), []).append(figures)
            print(
                f"  {name} seed {seed} {method:11s} {variant:10s} MPJPE {figures['mpjpe_mm']:7.2f} mm  recall "
                f"{figures['recall']:.3f}  false {figures['false_hand_rate']:5.2f}%  IDSW/1000 {figures['idsw_per_1000']:6.2f}  "
                f"{figures['ms_per_frame']:7.2f} ms/frame",
                file=sys.stderr,
            )
    return [mean_row(name, method, variant, runs) for (method, variant), runs in rows.items()]


def mean_row(level: str, method: str, variant: str, runs: list[dict]) -> dict:
    row = {"level": level, "method": method, "variant": variant, "seeds": len(runs)}
    for key in SCORES:
        values = np.array([r[key] for r in runs], dtype=np.float64)
        row[key] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
    if "latency_ms" in runs[0]:  # the worst seed's
        row["latency_ms"] = tuple(max(r["latency_ms"][i] for r in runs) for i in (0, 1))
    if "entry_latencies" in runs[0]:
        row["entry_latencies"] = [latency for r in runs for latency in r["entry_latencies"]]
    return row


def table(rows: list[dict]) -> list[str]:
    lines = [
        "| level | method | detections | MPJPE mm | recall | false hands % | IDSW / 1000 | IDF1 | side errors % | ms / frame |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['level']} | {r['method']} | {r['variant']} | {r['mpjpe_mm']:.2f} | {r['recall']:.4f} | "
            f"{r['false_hand_rate']:.2f} | {r['idsw_per_1000']:.2f} | {r['idf1']:.4f} | {r['side_error_rate']:.2f} | "
            f"{r['ms_per_frame']:.2f} |"
        )
    return lines


def entries(rows: list[dict]) -> list[str]:
    lines = [
        f"| method | detections | entering hands | tracked within {ENTRY_FRAMES} frames | median frames | most frames |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        if "entry_latencies" not in r or not r["entry_latencies"]:
            continue
        latencies = np.array(r["entry_latencies"])
        within = int((latencies <= ENTRY_FRAMES).sum())
        lines.append(
            f"| {r['method']} | {r['variant']} | {latencies.size} | {within} | {np.median(latencies):.0f} | {latencies.max():.0f} |"
        )
    return lines


def latencies(rows: list[dict]) -> list[str]:
    lines = ["| level | detections | per frame p50 ms | p99 ms |", "|---|---|---:|---:|"]
    for r in rows:
        if "latency_ms" in r:
            lines.append(f"| {r['level']} | {r['variant']} | {r['latency_ms'][0]:.1f} | {r['latency_ms'][1]:.1f} |")
    return lines


def stream_latency(frames: int) -> dict:
    """Per-frame time of AssociatingSmoother.add on bench_association.py's 12-camera ring with
    its three people (L1 motion and detector, occlusion): wall and CPU (of the process) p50, p99
    and max from frame 10, ms."""
    rig = ring_rig(12, radius=1.5, height=1.6, target=tuple(SITE), size=GOPRO_SIZE, focal_px=GOPRO_FOCAL_PX)
    level = LEVELS["L1"]
    scene = observe_people(surgeons(THREE_PEOPLE, frames, level.scene), level.detector, seed=15, occlude=True, rig=rig)
    smoother = AssociatingSmoother(rig)
    wall, cpu = [], []
    for frame in scene.frames:
        started, started_cpu = time.perf_counter(), time.process_time()
        smoother.add(frame)
        wall.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
    figures = {"frames": frames}
    for name, seconds in (("wall", wall), ("cpu", cpu)):
        steady = np.array(seconds[10:]) * 1000.0
        figures[name] = {"p50": float(np.percentile(steady, 50)), "p99": float(np.percentile(steady, 99)), "max": float(steady.max())}
    return figures


def targets(rows: list[dict], stream: dict | None) -> list[str]:
    """The issue's targets, for the factor-graph methods on associated detections."""
    by = {(r["level"], r["method"], r["variant"]): r for r in rows}
    out = []
    for method in ("batch", "incremental"):
        for name in LEVELS:
            row, oracle, given = (by.get((name, method, v)) for v in ("associated", "oracle", "given"))
            if row is None:
                continue
            checks = []
            if name in SURGEON_LEVELS and given is not None:
                checks.append(("MPJPE within 2% of the given slots'", row["mpjpe_mm"] <= 1.02 * given["mpjpe_mm"],
                               f"{row['mpjpe_mm']:.2f} vs {given['mpjpe_mm']:.2f} mm"))
                checks.append(("side errors under 1%", row["side_error_rate"] < 1.0, f"{row['side_error_rate']:.2f}%"))
            if name in CREW_LEVELS:
                recall, switches = (0.97, 1.0) if name == "L3" else (0.93, 3.0)
                checks.append((f"recall >= {recall}", row["recall"] >= recall, f"{row['recall']:.4f}"))
                checks.append((f"IDSW <= {switches:g} / 1000", row["idsw_per_1000"] <= switches, f"{row['idsw_per_1000']:.2f}"))
            if name == "L3":
                checks.append(("false hands <= 2%", row["false_hand_rate"] <= 2.0, f"{row['false_hand_rate']:.2f}%"))
                if oracle is not None:
                    checks.append(("MPJPE within 1.25x the oracle's", row["mpjpe_mm"] <= 1.25 * oracle["mpjpe_mm"],
                                   f"{row['mpjpe_mm']:.2f} vs {oracle['mpjpe_mm']:.2f} mm"))
            if row.get("entry_latencies"):
                latest = max(row["entry_latencies"])
                checks.append((f"entering hands tracked within {ENTRY_FRAMES} frames", latest <= ENTRY_FRAMES, f"at most {latest:.0f}"))
            out.append(f"- {name}, {method}: " + "; ".join(
                f"{label}: {'met' if ok else '**not met**'} ({value})" for label, ok, value in checks
            ))  # fmt: skip
    if stream is not None:
        p99 = stream["cpu"]["p99"]
        verdict = "met" if p99 < STREAM_TARGET_MS else "**not met**"
        out.append(f"- a 3-person, 12-camera stream: incremental p99 under {STREAM_TARGET_MS:g} ms per frame: {verdict} ({p99:.1f} ms CPU)")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--seeds", default="1,2", help="comma list (seed 0 chose the naive baseline's gate)")
    parser.add_argument("--levels", default=",".join(LEVELS))
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--reference-levels", default="L0,L1,L2,L3", help="where the (slow) reference method runs")
    parser.add_argument("--stream-frames", type=int, default=300, help="frames of the stream latency run (0: none)")
    parser.add_argument("--quick", action="store_true", help="40 frames, one seed, print only")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.frames, args.seeds, args.stream_frames, args.no_write = 40, "1", 60, True
    seeds = [int(s) for s in args.seeds.split(",")]
    levels, methods, variants, reference_levels = (
        tuple(v.split(",")) for v in (args.levels, args.methods, args.variants, args.reference_levels)
    )

    started, load_before = time.perf_counter(), os.getloadavg()[0]
    rows = [row for name in levels for row in run_level(name, args.frames, seeds, methods, variants, reference_levels)]
    stream = stream_latency(args.stream_frames) if args.stream_frames else None
    minutes, load_after = (time.perf_counter() - started) / 60.0, os.getloadavg()[0]
    body = "\n".join(
        [
            "## Several people: every method beside a naive baseline and an oracle",
            "",
            f"Command: `{command_line()}` ({machine()}; {minutes:.0f} minutes; load average {load_before:.1f} before, "
            f"{load_after:.1f} after, on 2 cores). {args.frames} frames at 30 fps per level and seed, seeds "
            f"{', '.join(map(str, seeds))}, each figure the mean over the seeds. Detections: *associated* without their "
            "identities, through `estimate` (the association first); *given* the single-person slots as the identity "
            "(as before the association); *oracle* the true association (the same detections, each 2D hand under the hand "
            "it truly is), the same solver; *naive* the baseline of estimators/baselines.py (per side label, greedy "
            "cross-view clustering, DLT, nearest-wrist linking). Scores: `evaluate(..., identity=True)`, estimated hands "
            "matched to true hands per frame within 50 mm (docs/metrics.md), all joints; time: CPU time of the whole "
            "call per frame, association included. The reference method (about 0.1-0.3 s per frame with 3 people) "
            f"runs on {', '.join(reference_levels)} only.",
            "",
            *table(rows),
            "",
            f"Entering hands on L5 (people coming in): frames from the first frame a hand is detected in 2 views to the "
            "first frame an estimated hand is matched to it, over the seeds.",
            "",
            *entries(rows),
            "",
            "The incremental method per frame (the stream a live session gets: association and solve of each frame, "
            "wall time as `estimate` reports it; L3-L5 are 12 cameras and 3 people; the worst seed):",
            "",
            *latencies(rows),
            "",
            *(
                [
                    f"AssociatingSmoother.add alone on bench/bench_association.py's 12-camera ring with its three people (L1 "
                    f"motion and detector, occlusion), {stream['frames']} frames, time per frame from frame 10: CPU p50 "
                    f"{stream['cpu']['p50']:.1f} ms, p99 {stream['cpu']['p99']:.1f} ms, max {stream['cpu']['max']:.1f} ms; "
                    f"wall p50 {stream['wall']['p50']:.1f} ms, p99 {stream['wall']['p99']:.1f} ms, max "
                    f"{stream['wall']['max']:.1f} ms.",
                    "",
                ]
                if stream
                else []
            ),
            "Against the issue's targets (associated detections):",
            "",
            *(targets(rows, stream) or ["- no associated rows in this run"]),
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_multiperson", body)


if __name__ == "__main__":
    main()
