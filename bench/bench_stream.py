"""A stream's cost per frame and its accuracy, this tree beside an earlier revision, in one run.

    python bench/bench_stream.py --base e7bab91        # see docs/benchmarks.md for its time
    python bench/bench_stream.py --base e7bab91 --quick --no-write

Each side runs in its own process (the earlier revision exported with ``git archive`` to a
temporary folder and imported from there), the two alternating ``--rounds`` times on the same
inputs, so that a machine shared with other work slows both alike; the table gives each side's
best round and the ratio. Time is the CPU time of the process per ``add`` (time.process_time),
from frame 10 on:

- the 3-person, 12-camera stream of bench_multiperson.py (AssociatingSmoother on
  bench_association.py's ring, L1 motion and detector, occlusion);
- bench_core.py's 12 cameras x 2 hands, one person (IncrementalSmoother), with its MPJPE;
- accuracy: the incremental method on L3-L5 without identities (``estimate``, which
  associates), scored as bench_multiperson.py scores it (identity-aware MPJPE, recall,
  identity switches per 1,000 hand-frames), deterministic, so from the first round only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from report import command_line, machine, write_section  # noqa: E402

PACKAGES = {"estimators": "estimators"}  # what the workloads import from a tree


def child(tree: Path, args) -> dict:
    """The workloads on the handgraph of ``tree`` (this process imports nothing of it before)."""
    sys.path[:0] = [str(tree / "bench"), str(tree / "tests" / "estimators")]
    import numpy as np
    from multi_person import THREE_PEOPLE, observe_people, surgeons

    from handgraph.estimators.config import EstimatorConfig
    from handgraph.estimators.incremental import IncrementalSmoother
    from handgraph.estimators.methods import estimate
    from handgraph.estimators.metrics import evaluate
    from handgraph.estimators.multiperson import AssociatingSmoother
    from handgraph.estimators.simulation import (
        GOPRO_FOCAL_PX, GOPRO_SIZE, LEVELS, SITE, hand_motion, observe, ring_rig, simulate_operating_room,
    )  # fmt: skip

    import handgraph.estimators

    assert Path(handgraph.estimators.__file__).resolve().is_relative_to(tree.resolve()), handgraph.estimators.__file__

    def percentiles(seconds) -> dict:
        steady = np.array(seconds[10:]) * 1000.0
        return {"p50": float(np.percentile(steady, 50)), "p99": float(np.percentile(steady, 99)), "max": float(steady.max())}

    def timed(smoother, frames) -> tuple[list, list]:
        out, cpu = [], []
        for frame in frames:
            started = time.process_time()
            out.append(smoother.add(frame))
            cpu.append(time.process_time() - started)
        return out, cpu

    figures = {}
    rig = ring_rig(12, radius=1.5, height=1.6, target=tuple(SITE), size=GOPRO_SIZE, focal_px=GOPRO_FOCAL_PX)
    level = LEVELS["L1"]
    scene = observe_people(surgeons(THREE_PEOPLE, args.frames, level.scene), level.detector, seed=15, occlude=True, rig=rig)
    _, cpu = timed(AssociatingSmoother(rig), scene.frames)
    figures["crew"] = percentiles(cpu)

    rig = ring_rig(12)
    truth = hand_motion(args.frames, seed=0)
    detections = observe(rig, truth, seed=0, noise_px=2.0, outlier_fraction=0.03, dropout=0.05)
    poses, cpu = timed(IncrementalSmoother(rig, EstimatorConfig(), detections.hands), detections)
    joints = np.stack([p.joints for p in poses])
    valid = np.stack([p.valid for p in poses])
    figures["one_person"] = percentiles(cpu)
    figures["one_person"]["mpjpe_mm"] = float(np.linalg.norm(joints - truth, axis=-1)[valid].mean() * 1000.0)

    if args.accuracy:
        import dataclasses

        for name in args.levels.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                seq = simulate_operating_room(name, args.level_frames, seed=seed)
                poses = estimate(seq.rig, dataclasses.replace(seq.detections, assigned=False), "incremental")
                scores = evaluate(poses, seq.truth_poses(), identity=True)
                figures[f"{name} seed {seed}"] = {k: float(scores[k]) for k in ("mpjpe_mm", "recall", "idsw_per_1000")}
    return figures


def export(revision: str, into: Path) -> Path:
    """The tree of ``revision`` under ``into``, importable as handgraph from ``into/root``."""
    tree = into / "tree"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    package = into / "root" / "handgraph"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")  # a regular package: found before the editable install's
    for name, folder in PACKAGES.items():
        (package / name).symlink_to(tree / folder)
    return tree


def run_side(tree: Path, import_root: Path | None, args) -> dict:
    env = dict(os.environ)
    if import_root is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(import_root)] + env.get("PYTHONPATH", "").split(os.pathsep))
    command = [sys.executable, str(ROOT / "bench" / "bench_stream.py"), "--child", str(tree), "--frames", str(args.frames),
               "--levels", args.levels, "--seeds", args.seeds, "--level-frames", str(args.level_frames)]  # fmt: skip
    if args.accuracy:
        command.append("--accuracy")
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"{' '.join(command)} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", help="the git revision to compare with (required)")
    parser.add_argument("--frames", type=int, default=300, help="frames of each timed stream")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--levels", default="L3,L4,L5")
    parser.add_argument("--seeds", default="1,2")
    parser.add_argument("--level-frames", type=int, default=200)
    parser.add_argument("--quick", action="store_true", help="100 frames, one round, L3 only at 60 frames")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--accuracy", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(Path(args.child), args)))
        return
    if not args.base:
        parser.error("--base is required")
    if args.quick:
        args.frames, args.rounds, args.levels, args.seeds, args.level_frames = 100, 1, "L3", "1", 60

    started, load_before = time.perf_counter(), os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as scratch:
        base_tree = export(args.base, Path(scratch))
        sides = {"before": (base_tree, Path(scratch) / "root"), "after": (ROOT, None)}
        rounds = {name: [] for name in sides}
        for r in range(args.rounds):
            for name, (tree, import_root) in sides.items():
                args.accuracy = r == 0
                rounds[name].append(run_side(tree, import_root, args))
                print(f"round {r + 1} {name}: {rounds[name][-1]}", file=sys.stderr, flush=True)
    minutes, load_after = (time.perf_counter() - started) / 60.0, os.getloadavg()[0]

    def best(name, workload, key):
        return min(r[workload][key] for r in rounds[name])

    lines = [
        "| stream | before p50 / p99 / max ms | after p50 / p99 / max ms | after / before p50 | p99 |",
        "|---|---:|---:|---:|---:|",
    ]
    for workload, label in (("crew", "3 people, 12 cameras"), ("one_person", "12 cameras x 2 hands, one person")):
        b, a = ([best(n, workload, k) for k in ("p50", "p99", "max")] for n in ("before", "after"))
        lines.append(
            f"| {label} | {b[0]:.1f} / {b[1]:.1f} / {b[2]:.1f} | {a[0]:.1f} / {a[1]:.1f} / {a[2]:.1f} | "
            f"{a[0] / b[0]:.2f} | {a[1] / b[1]:.2f} |"
        )
    accuracy = [
        "| run | before MPJPE mm | after MPJPE mm | before recall | after recall | before IDSW / 1000 | after IDSW / 1000 |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    before, after = rounds["before"][0], rounds["after"][0]
    b, a = before["one_person"]["mpjpe_mm"], after["one_person"]["mpjpe_mm"]
    accuracy.append(f"| 12 cameras x 2 hands, one person | {b:.4f} | {a:.4f} | | | | |")
    for key in (k for k in before if k not in ("crew", "one_person")):
        b, a = before[key], after[key]
        accuracy.append(
            f"| {key} | {b['mpjpe_mm']:.4f} | {a['mpjpe_mm']:.4f} | {b['recall']:.4f} | {a['recall']:.4f} | "
            f"{b['idsw_per_1000']:.2f} | {a['idsw_per_1000']:.2f} |"
        )
    body = "\n".join(
        [
            "## A stream's cost per frame: this tree beside an earlier revision",
            "",
            f"Command: `{command_line()}` ({machine()}; {minutes:.0f} minutes; load average {load_before:.1f} before, "
            f"{load_after:.1f} after, on 2 cores shared with other work). CPU time per frame from frame 10 on, "
            f"{args.frames} frames, each side's best of {args.rounds} alternating rounds (bench/bench_stream.py's docstring).",
            "",
            *lines,
            "",
            f"Accuracy, the same runs (incremental, detections without identities, {args.level_frames} frames per level and seed):",
            "",
            *accuracy,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_stream", body)


if __name__ == "__main__":
    main()
