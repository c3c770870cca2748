"""The evaluation report: every method at every complexity level, the published ablation, scaling
with frames and cameras, and the real recording. Prints tables, writes PNG plots to docs/img/
and its section of docs/benchmarks.md.

    python bench/bench_eval.py            # the full report (about 15 minutes on 2 cores)
    python bench/bench_eval.py --quick    # smaller sizes, for a look (does not write the report)

All figures come from this one run. The simulator (estimators/simulation/operating_room.py) is
fixed before any method runs: its parameters are documented in docs/simulation.md and never
tuned towards a method.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import REPORT, command_line, machine, write_section  # noqa: E402

from handgraph.estimators.camera import Camera, Rig  # noqa: E402
from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.io import read_caliscope_holistic, read_rig  # noqa: E402
from handgraph.estimators.metrics import evaluate  # noqa: E402
from handgraph.estimators.simulation import (  # noqa: E402
    GOPRO_FOCAL_PX,
    GOPRO_SIZE,
    LEVELS,
    SITE,
    SURGEON_LEVELS,
    occlusion,
    simulate_detections,
    simulate_operating_room,
    surgeon_hands,
)
from handgraph.estimators.methods import estimate, reference_estimate  # noqa: E402
from handgraph.estimators.reference import ReferenceConfig  # noqa: E402
from handgraph.estimators.results import view_errors  # noqa: E402
from handgraph.estimators.skeleton import BONES, bone_lengths  # noqa: E402

IMAGES = REPORT.parent / "img"
CALISCOPE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "caliscope-4cam"

METHODS = [
    ("weighted DLT", "dlt"),
    ("robust DLT", "robust-dlt"),
    ("reference (published)", "reference"),
    ("factor graph, batch", "batch"),
    ("factor graph, incremental", "incremental"),
]


def timed(fn, *args, **kwargs):
    started = time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - started


LITERAL_REFERENCE = "reference, all-sums reading"


def run_method(method: str, rig, detections):
    """-> (poses, wall seconds); LITERAL_REFERENCE is the reference with its other reading."""
    if method == LITERAL_REFERENCE:
        return timed(reference_estimate, rig, detections, reference=ReferenceConfig(joint_average=False))
    return timed(estimate, rig, detections, method=method)


def levels_table(frames: int, seed: int) -> tuple[list[dict], list[str]]:
    rows, detector = [], []
    for name in SURGEON_LEVELS:
        seq = simulate_operating_room(name, frames, seed=seed)
        truth = seq.truth_poses()
        # The detector's own quality at this level (the same input for every method).
        d = evaluate(truth, truth, rig=seq.rig, truth_2d=seq.truth_2d, detections=seq.detections)
        detector.append(
            f"| {name} | {d['mje_px']:.2f} | {d['coverage_detections']:.1f} | {d['ap_detections']:.3f} | "
            f"{seq.info['hidden_share'] * 100:.0f} |"
        )
        for label, method in METHODS + [(LITERAL_REFERENCE, LITERAL_REFERENCE)]:
            poses, wall = run_method(method, seq.rig, seq.detections)
            figures = evaluate(poses, truth, rig=seq.rig, truth_2d=seq.truth_2d)
            rows.append({"level": name, "method": label, "wall_s": wall, "fps": frames / wall, **figures})
            print(f"  {name} {label:28s} MPJPE {figures['mpjpe_mm']:7.2f} mm  {wall:7.2f} s", file=sys.stderr)
    lines = [
        "The detector at each level (its 2D detections against the 2D truth):",
        "",
        "| level | MJE px | detected % | COCO AP | joint views occluded % |",
        "|---|---:|---:|---:|---:|",
        *detector,
        "",
        "| level | method | MPJPE mm | MRE px | mPCK2D % | mPCK3D % | AP (reprojected) | coverage % | wall s | frames/s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['level']} | {r['method']} | {r['mpjpe_mm']:.2f} | {r['mre_px']:.2f} | {r['mpck2d']:.1f} | "
            f"{r['mpck3d']:.1f} | {r['ap_reprojected']:.3f} | {r['coverage_3d']:.1f} | {r['wall_s']:.2f} | {r['fps']:.0f} |"
        )
    return rows, lines


def goals(rows: list[dict]) -> list[str]:
    out = []
    by = {(r["level"], r["method"]): r for r in rows}
    for name in SURGEON_LEVELS:
        fg, ref, dlt = by[(name, "factor graph, batch")], by[(name, "reference (published)")], by[(name, "weighted DLT")]
        better = fg["mpjpe_mm"] < ref["mpjpe_mm"]
        speed = ref["wall_s"] / fg["wall_s"]
        out.append(
            f"- {name}: factor graph {fg['mpjpe_mm']:.2f} mm vs reference {ref['mpjpe_mm']:.2f} mm "
            f"({'better' if better else 'NOT better'}), at {speed:.2g}x its speed "
            f"({'met' if better and speed >= 30 else 'missed'}: goal better at 30x or more); "
            f"vs weighted DLT {dlt['mpjpe_mm']:.2f} mm: {100 * (1 - fg['mpjpe_mm'] / dlt['mpjpe_mm']):.0f}% lower"
            + (f" ({'met' if fg['mpjpe_mm'] <= 0.6 * dlt['mpjpe_mm'] else 'missed'}: goal 40% or more on L2)" if name == "L2" else "")
        )
    fg_walls = [by[(name, "factor graph, batch")]["wall_s"] for name in SURGEON_LEVELS]
    ref_walls = [by[(name, "reference (published)")]["wall_s"] for name in SURGEON_LEVELS]
    out.append(
        f"- Speed in context: the reference here is our reimplementation of the published optimiser "
        f"(per-frame 63-variable L-BFGS-B with analytic numpy gradients), {min(ref_walls):.1f}-{max(ref_walls):.1f} s "
        f"per sequence; the factor graph took {min(fg_walls):.1f}-{max(fg_walls):.1f} s. The paper reports "
        f"30-45 minutes per 300-frame sequence for its own implementation on a laptop GPU, "
        f"{30 * 60 / max(fg_walls):.0f}-{45 * 60 / min(fg_walls):.0f}x the factor graph's time here "
        "(other hardware and sequences: indicative, not a measurement of ours)."
    )
    return out


def ablation(frames: int, seed: int, level_name: str) -> list[str]:
    seq = simulate_operating_room(level_name, frames, seed=seed)
    truth = seq.truth_poses()
    reference_steps = [
        ("reprojection only", ReferenceConfig(w_smooth=0.0, w_shape=0.0)),
        ("+ smoothness (20)", ReferenceConfig(w_shape=0.0)),
        ("+ shape (50): the published setting", ReferenceConfig()),
        ("+ biomechanical (5)", ReferenceConfig(w_biomech=5.0)),
        ("published setting, literal all-sums reading", ReferenceConfig(joint_average=False)),
    ]
    graph_steps = [
        ("projections only", EstimatorConfig(motion_model="none", bone_sigma=0.0, shape_prior=False)),
        ("+ temporal (constant velocity)", EstimatorConfig(bone_sigma=0.0, shape_prior=False)),
        ("+ bone lengths", EstimatorConfig(shape_prior=False)),
        ("+ palm shape prior: the default", EstimatorConfig()),
        ("+ joint-angle limits", EstimatorConfig(joint_limits=True)),
    ]
    lines = [f"On {level_name}, {frames} frames, seed {seed}.", "", "| method | terms | MPJPE mm | mPCK3D % | wall s |", "|---|---|---:|---:|---:|"]
    for label, ref in reference_steps:
        poses, wall = timed(reference_estimate, seq.rig, seq.detections, reference=ref)
        f = evaluate(poses, truth)
        lines.append(f"| reference | {label} | {f['mpjpe_mm']:.2f} | {f['mpck3d']:.1f} | {wall:.2f} |")
    for label, config in graph_steps:
        poses, wall = timed(estimate, seq.rig, seq.detections, method="batch", config=config)
        f = evaluate(poses, truth)
        lines.append(f"| factor graph | {label} | {f['mpjpe_mm']:.2f} | {f['mpck3d']:.1f} | {wall:.2f} |")
    return lines


def ring_of_gopros(n: int) -> Rig:
    """n 4K portrait cameras, alternately near (1.2 m) and far (3 m), around the site."""
    cameras = []
    for i in range(n):
        azimuth = 2 * np.pi * i / n
        radius, height = (1.15, 0.6) if i % 2 == 0 else (2.8, 1.55)
        eye = SITE + np.array([radius * np.cos(azimuth), radius * np.sin(azimuth), height])
        cameras.append(Camera.look_at(f"cam{i:02d}", eye, SITE, focal_px=GOPRO_FOCAL_PX, size=GOPRO_SIZE))
    return Rig(tuple(cameras))


def scaling(frame_counts, camera_counts, seed: int, reference_max_frames: int) -> tuple[list[str], dict]:
    level_spec = LEVELS["L1"]
    timings = {"frames": {}, "cameras": {}}
    lines = ["Wall seconds (frames per second) on L1, 12 cameras, against the number of frames:", "",
             "| frames | " + " | ".join(label for label, _ in METHODS) + " |", "|---:|" + "---:|" * len(METHODS)]
    for n in frame_counts:
        seq = simulate_operating_room(level_spec, n, seed=seed)
        cells = []
        for label, method in METHODS:
            if method == "reference" and n > reference_max_frames:
                cells.append("not run")
                continue
            _, wall = timed(estimate, seq.rig, seq.detections, method=method)
            timings["frames"].setdefault(label, []).append((n, wall))
            cells.append(f"{wall:.2f} ({n / wall:.0f})")
            print(f"  frames {n} {label}: {wall:.2f} s", file=sys.stderr)
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "Against the number of cameras (300 frames of L1 hands, a ring of GoPros alternating 1.2 m and 3 m):", "",
              "| cameras | " + " | ".join(label for label, _ in METHODS) + " | factor graph MPJPE mm |", "|---:|" + "---:|" * (len(METHODS) + 1)]
    hands = surgeon_hands(300, level_spec.scene, seed=seed)
    for n in camera_counts:
        rig = ring_of_gopros(n)
        hidden = occlusion(rig, hands, level_spec.scene.tool_radius)
        detections, _ = simulate_detections(rig, hands.joints, hidden, level_spec.detector, 30.0, seed)
        cells, error = [], float("nan")
        for label, method in METHODS:
            poses, wall = timed(estimate, rig, detections, method=method)
            timings["cameras"].setdefault(label, []).append((n, wall))
            cells.append(f"{wall:.2f}")
            if method == "batch":
                e = np.linalg.norm(poses.joints - hands.joints, axis=-1)[poses.valid] * 1000
                error = float(e.mean())
            print(f"  cameras {n} {label}: {wall:.2f} s", file=sys.stderr)
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {error:.2f} |")
    return lines, timings


def bone_spread_mm(poses) -> float:
    """The median over hands and bones of the interquartile range of each bone's length across
    the frames where both its joints are estimated (mm)."""
    lengths = bone_lengths(poses.joints)
    both = poses.valid[..., BONES[:, 0]] & poses.valid[..., BONES[:, 1]]
    q75, q25 = np.nanpercentile(np.where(both, lengths, np.nan), [75, 25], axis=0)
    return float(np.nanmedian(q75 - q25) * 1000)


def real_recording() -> list[str]:
    if not (CALISCOPE / "calibration.toml").exists():
        return [f"The caliscope recording is not at {CALISCOPE}; section skipped."]
    rig = read_rig(CALISCOPE / "calibration.toml")
    detections = read_caliscope_holistic(CALISCOPE / "detections_holistic.csv", rig.names)
    lines = [
        "caliscope's 4-webcam recording (1280x720, MediaPipe Holistic 2D, 267 frames; no 3D truth). "
        "Residual: median distance between each estimate's projection and the detections, over the "
        "joints every method reports. Leave-one-camera-out: estimate from the other 3 cameras, project "
        "into the left-out one, median distance to its detections. Bone spread: median over bones of "
        "the interquartile range of each bone's length across frames.",
        "",
        "| method | residual px | leave-one-out px (per camera) | bone spread mm | wall s |",
        "|---|---:|---|---:|---:|",
    ]
    results = {}
    for label, method in METHODS:
        poses, wall = timed(estimate, rig, detections, method=method)
        results[label] = (poses, wall)
    common = np.logical_and.reduce([p.valid for p, _ in results.values()])
    for label, method in METHODS:
        poses, wall = results[label]
        errors = view_errors(rig, poses.joints, detections.keypoints)
        residual = np.median(errors[(detections.confidence > 0) & common[:, None]])
        loo = []
        for c, name in enumerate(rig.names):
            others = [n for n in rig.names if n != name]
            held_out = estimate(rig.subset(others), detections.select_cameras(others), method=method)
            projected = rig[name].project(held_out.joints)
            distance = np.linalg.norm(projected - detections.keypoints[:, c], axis=-1)
            seen = (detections.confidence[:, c] > 0) & held_out.valid & np.isfinite(distance)
            loo.append(np.median(distance[seen]) if seen.any() else np.nan)
        spread = bone_spread_mm(poses)
        lines.append(
            f"| {label} | {residual:.1f} | " + " / ".join(f"{v:.1f}" for v in loo) + f" (median {np.nanmedian(loo):.1f}) | {spread:.2f} | {wall:.2f} |"
        )
        print(f"  caliscope {label}: residual {residual:.1f} px", file=sys.stderr)
    return lines


def plots(rows: list[dict], timings: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    IMAGES.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4))
    levels = list(SURGEON_LEVELS)
    width = 0.8 / len(METHODS)
    for k, (label, _) in enumerate(METHODS):
        values = [next(r["mpjpe_mm"] for r in rows if r["level"] == lv and r["method"] == label) for lv in levels]
        ax.bar(np.arange(len(levels)) + k * width, values, width, label=label)
    ax.set_xticks(np.arange(len(levels)) + 0.4 - width / 2, levels)
    ax.set_ylabel("MPJPE (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("Accuracy by complexity level")
    fig.tight_layout()
    fig.savefig(IMAGES / "mpjpe_by_level.png", dpi=110)
    plt.close(fig)
    for key, xlabel, name in (("frames", "frames", "time_vs_frames.png"), ("cameras", "cameras", "time_vs_cameras.png")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for label, points in timings[key].items():
            xs, ys = zip(*points)
            ax.plot(xs, ys, "o-", label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("wall time (s)")
        ax.set_xscale("log" if key == "frames" else "linear")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(IMAGES / name, dpi=110)
        plt.close(fig)
    return [
        "![MPJPE by level](img/mpjpe_by_level.png)",
        "![time against frames](img/time_vs_frames.png) ![time against cameras](img/time_vs_cameras.png)",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small sizes; prints only")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    frames = 100 if args.quick else 300
    frame_counts = (100, 300) if args.quick else (100, 300, 1000, 3000, 10000)
    camera_counts = (4, 8) if args.quick else (4, 8, 12, 16, 24)
    started = time.perf_counter()
    rows, table = levels_table(frames, args.seed)
    goal_lines = goals(rows)
    ablation_lines = ablation(frames, args.seed + 1, "L2")
    scaling_lines, timings = scaling(frame_counts, camera_counts, args.seed + 2, reference_max_frames=300 if args.quick else 1000)
    real_lines = real_recording()
    plot_lines = [] if args.quick else plots(rows, timings)
    body = "\n".join(
        [
            "## Evaluation: levels, methods, ablation, scaling, real data",
            "",
            f"Command: `{command_line()}` ({machine()}), {time.perf_counter() - started:.0f} s in all. "
            f"Simulated operating room (docs/simulation.md), {frames} frames per level at 30 fps, seed {args.seed}; "
            "metrics as the published paper defines them (docs/metrics.md), all joints, errors over the joints "
            "a method reports (coverage beside them).",
            "",
            "### Every method at every level",
            "",
            *table,
            "",
            "Against the goals:",
            "",
            *goal_lines,
            "",
            "### The published ablation",
            "",
            *ablation_lines,
            "",
            "### Scaling",
            "",
            *scaling_lines,
            "",
            *plot_lines,
            "",
            "### The real recording",
            "",
            *real_lines,
        ]
    )
    print(body)
    if not args.quick:
        write_section("bench_eval", body)


if __name__ == "__main__":
    main()
