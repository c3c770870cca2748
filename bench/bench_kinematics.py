"""Why smoothing matters, measured: motion metrics (estimators/kinematics) from the truth and
from each estimator on the simulated operating room (issue 14 item 2).

    python bench/bench_kinematics.py                       # L0-L5, 300 frames: ~10 minutes on 2 cores
    python bench/bench_kinematics.py --levels L1 --no-write
    python bench/bench_kinematics.py --levels L0 L3 --no-write --config fixed.json   # other estimator settings
    python bench/bench_kinematics.py --no-write --movement-jerk-fraction 0           # every movement's jerk at 0.5 s
    python bench/bench_kinematics.py --seed 1 --no-write --poses-cache /tmp/kin      # estimates kept for the next run

For each level it simulates one recording, estimates it with batch, incremental and weighted
DLT, computes the metrics of the truth and of each estimate over the whole recording (no
confidence intervals: they do not change the values) and prints, per hand's wrist, each metric
side by side, with the issue's targets for batch checked: strictly, and with idle time read to
its resolution of one frame (docs/kinematics.md, "Idle time is counted in frames"). It rewrites
its section of docs/benchmarks.md.

On the crew levels (L3-L5) the estimate's hands are associated without their identities, so
each estimated hand track is first given the true hand it is matched to in most frames
(identity_metrics.match_hands, per frame within 50 mm): a true hand's estimate is every track
given to it, so that a hand split into fragments, or a fragment of another hand, shows in its
figures rather than being matched away frame by frame.

With --poses-cache DIR each level's truth and estimates are written to DIR (a pickle per level,
seed, frame count and estimator config) and read from there by the next run: a change of the
metrics alone is then measured on the same estimates in seconds rather than minutes. The cache
knows nothing of the estimators' code: empty it when that changes.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import load_config  # noqa: E402
from handgraph.estimators.identity_metrics import match_hands  # noqa: E402
from handgraph.estimators.kinematics import KinematicsConfig, kinematics  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.simulation import CREW_LEVELS, simulate_operating_room  # noqa: E402
from handgraph.estimators.skeleton import NUM_JOINTS  # noqa: E402
from handgraph.estimators.types import Poses  # noqa: E402

METHODS = ("batch", "incremental", "dlt")
METRICS = ("path_length", "mean_speed", "rms_jerk", "ldlj", "sparc", "idle_time", "movement_count")
# The targets for batch against the truth: (kind, tolerance); "rel" relative, "abs" absolute.
TARGETS = {"path_length": ("rel", 0.03), "ldlj": ("abs", 0.5), "sparc": ("abs", 0.1), "idle_time": ("rel", 0.05), "movement_count": ("rel", 0.10)}
TARGET_TEXT = ", ".join(f"{m} within {t * 100:g}%" if k == "rel" else f"{m} within {t:g}" for m, (k, t) in TARGETS.items())
CONFIG = KinematicsConfig(resamples=0)


def wrist_metrics(poses, config: KinematicsConfig = CONFIG) -> dict[tuple[str, str], float]:
    """{(hand, metric): value} of each hand's wrist over the whole recording, NaN for a metric
    left out (ldlj and sparc of a wrist without movements); a hand is named with its person where
    the poses have people ("p1 left")."""
    rows = kinematics(poses, config).rows
    whole = (rows[0].window_start_s, max(r.window_end_s for r in rows))
    found = {
        (r.hand if r.person is None else f"p{r.person} {r.hand}", r.metric): r.value
        for r in rows
        if r.point == "wrist" and r.hand != "both" and (r.window_start_s, r.window_end_s) == whole and r.metric in METRICS
    }
    hands = dict.fromkeys(hand for hand, _ in found)
    return {(hand, metric): found.get((hand, metric), float("nan")) for hand in hands for metric in METRICS}


def number(value: float) -> str:
    return f"{value:.4g}" if np.isfinite(value) else "n/a"


def track_votes(estimate: Poses, truth: Poses) -> np.ndarray:
    """[He, Ht] in how many frames each estimated track is matched to each true hand."""
    partner = match_hands(estimate, truth, np.ones(NUM_JOINTS, dtype=bool)).partner  # [T, Ht] estimated hand or -1
    votes = np.zeros((len(estimate.hands), partner.shape[1]), dtype=np.int64)
    for k in range(partner.shape[1]):
        matched = partner[:, k] >= 0
        np.add.at(votes[:, k], partner[matched, k], 1)
    return votes


def on_true_hands(estimate: Poses, truth: Poses) -> Poses:
    """The estimate with the truth's hand slots: each estimated track under the true hand it is
    matched to in most frames (module docstring); where two tracks given to one true hand share
    a frame, the one matched to it in more frames."""
    votes = track_votes(estimate, truth)
    T, Ht = len(truth.frames), len(truth.hands)
    joints = np.full((T, Ht, NUM_JOINTS, 3), np.nan)
    valid = np.zeros((T, Ht, NUM_JOINTS), dtype=bool)
    # The uncertainty travels with its track (bench_kinematics_coverage.py reads it).
    carried = {name: getattr(estimate, name) for name in ("covariance", "lag_covariance", "smoothing_bias") if getattr(estimate, name) is not None}
    moved = {name: np.full((T, Ht, *array.shape[2:]), np.nan) for name, array in carried.items()}
    on_truth_frames = np.searchsorted(truth.frames, estimate.frames)
    for e in np.argsort(votes.max(axis=1)):  # fewest votes first: the best-matched track is written last
        if votes[e].max() == 0:
            continue  # matched to no true hand: a false hand, not a true hand's figures
        k = int(votes[e].argmax())
        present = estimate.valid[:, e].any(axis=-1)
        rows = on_truth_frames[present]
        joints[rows, k], valid[rows, k] = estimate.joints[present, e], estimate.valid[present, e]
        for name, array in carried.items():
            moved[name][rows, k] = array[present, e]
    return Poses(
        frames=truth.frames, times=truth.times, joints=joints, valid=valid, views=np.zeros((T, Ht, NUM_JOINTS), dtype=np.int64),
        reprojection_error=np.full((T, Ht, NUM_JOINTS), np.nan), hands=truth.hands, **moved,
    )  # fmt: skip


def off(metric: str, value: float, truth: float) -> str:
    """How far ``value`` is from the truth: percent for the relative targets, difference otherwise."""
    kind = TARGETS.get(metric, ("rel", None))[0]
    if not (np.isfinite(value) and np.isfinite(truth)):
        return "n/a"
    if kind == "abs":
        return f"{value - truth:+.2f}"
    return f"{100 * (value - truth) / truth:+.0f}%" if truth else f"{value - truth:+.3g}"


def met(metric: str, value: float, truth: float, frame_s: float = 0.0) -> bool | None:
    """Whether ``value`` meets the metric's target; None without a target or a truth value to meet.
    With ``frame_s`` (the frame period, s), idle time is read at its resolution: also met within
    one frame period of the truth's (docs/kinematics.md, "Idle time is counted in frames")."""
    if metric not in TARGETS or not np.isfinite(truth):
        return None
    if not np.isfinite(value):
        return False  # the truth has a figure the estimate lacks
    kind, tolerance = TARGETS[metric]
    if metric == "idle_time" and abs(value - truth) <= frame_s * (1 + 1e-9):  # a rounding margin: both are whole frames
        return True
    error = abs(value - truth) / abs(truth) if kind == "rel" and truth else abs(value - truth)
    return error <= tolerance


def level_poses(
    level: str, frames: int, seed: int, config_path: Path | None = None, cache: Path | None = None
) -> tuple[Poses, dict[str, Poses], float]:
    """One level's recording: the truth's poses, each method's estimate (on the truth's hand slots
    at the crew levels) and the frame rate; read from ``cache`` when it holds them, else computed
    (and written there)."""
    key = hashlib.sha256(config_path.read_bytes()).hexdigest()[:12] if config_path else "defaults"
    path = cache / f"{level}_seed{seed}_frames{frames}_{key}.pkl" if cache else None
    if path is not None and path.exists():
        with path.open("rb") as file:
            return pickle.load(file)
    config = load_config(config_path) if config_path else None
    seq = simulate_operating_room(level, frames, seed=seed)
    true_poses = seq.truth_poses()
    estimates = {}
    for method in METHODS:
        poses = estimate(seq.rig, seq.detections, method=method, config=config)
        estimates[method] = on_true_hands(poses, true_poses) if level in CREW_LEVELS else poses
        print(f"  {level} {method} done", file=sys.stderr)
    found = (true_poses, estimates, float(seq.fps))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as file:
            pickle.dump(found, file)
    return found


def level_rows(
    level: str, frames: int, seed: int, config_path: Path | None = None, metrics: KinematicsConfig = CONFIG,
    cache: Path | None = None,
) -> tuple[list[str], list[dict]]:
    """The table's lines for one level, and one record per (hand, metric): truth, each method's
    value, and whether batch meets its target (None: no target)."""
    true_poses, poses, fps = level_poses(level, frames, seed, config_path, cache)
    truth = wrist_metrics(true_poses, metrics)
    estimates = {method: wrist_metrics(poses[method], metrics) for method in METHODS}
    lines, records = [], []
    for hand, metric in truth:
        t = truth[hand, metric]
        values = {method: estimates[method].get((hand, metric), float("nan")) for method in METHODS}
        verdict, at_frames = met(metric, values["batch"], t), met(metric, values["batch"], t, 1.0 / fps)
        records.append(
            {"level": level, "hand": hand, "metric": metric, "truth": t, **values, "met": verdict, "met_at_frames": at_frames, "fps": fps}
        )  # fmt: skip
        mark = "" if verdict is None else (" yes" if verdict else " within one frame" if at_frames else " **no**")
        cells = " | ".join(number(values[m]) + ("" if np.isnan(t) or np.isnan(values[m]) else f" ({off(metric, values[m], t)})") for m in METHODS)
        mark = " undefined (no movement)" if metric in TARGETS and np.isnan(t) else mark
        lines.append(f"| {level} | {hand} | {metric} | {number(t)} | {cells} |{mark} |")
    return lines, records


def miss(record: dict) -> str:
    """How far batch is off on a missed target; idle time in frames (its resolution)."""
    truth, value = record["truth"], record["batch"]
    if record["metric"] == "idle_time":
        fps = record["fps"]
        return f"{(value - truth) * fps:+.0f} frames against a tolerance of {TARGETS['idle_time'][1] * truth * fps:.2g} frames"
    return f"{number(value)} against {truth:.4g}"


def findings(records: list[dict]) -> list[str]:
    """Sentences on where batch misses its targets, and how far DLT's figures are off."""
    targets = [r for r in records if r["metric"] in TARGETS]
    judged = [r for r in targets if r["met"] is not None]
    undefined = [r for r in targets if np.isnan(r["truth"])]
    missed = sorted({r["level"] for r in judged if not r["met"]})
    frame_only = [r for r in judged if r["met_at_frames"] and not r["met"]]
    text = [
        f"The issue's targets for batch ({TARGET_TEXT}): {sum(r['met'] for r in judged)} of {len(judged)} met strictly, "
        f"{sum(r['met_at_frames'] for r in judged)} of {len(judged)} with idle time read to its resolution (within 5% or "
        f"one frame period, docs/kinematics.md: {len(frame_only)} idle time{'s' if len(frame_only) != 1 else ''} "
        "one frame off where 5% of the truth's is under a frame, marked \"within one frame\")"
        + (f"; {len(undefined)} of the {len(targets)} have no truth value (a wrist without movements has no "
           "smoothness: docs/kinematics.md)" if undefined else "") + "."
    ]  # fmt: skip
    for level in missed:
        misses = [r for r in judged if r["level"] == level and not r["met"]]
        text.append(
            f"Missed strictly at {level}: "
            + ", ".join(f"{r['hand']} {r['metric']} ({miss(r)}{'; within one frame' if r['met_at_frames'] else ''})" for r in misses)
            + "."
        )  # fmt: skip
    def spread(metric: str, relative: bool) -> str:
        offs = [(r["dlt"] - r["truth"]) / r["truth"] * 100 if relative else r["dlt"] - r["truth"]
                for r in records if r["metric"] == metric and np.isfinite(r["dlt"]) and np.isfinite(r["truth"])]  # fmt: skip
        if not offs:
            return "n/a"
        return f"{min(offs):+.0f}% to {max(offs):+.0f}%" if relative else f"{min(offs):+.2f} to {max(offs):+.2f}"
    text.append(
        f"Weighted DLT, unsmoothed: path length {spread('path_length', True)} off the truth's, rms jerk "
        f"{spread('rms_jerk', True)}, LDLJ {spread('ldlj', False)}, SPARC {spread('sparc', False)}: the noise of raw "
        "triangulations reads as extra distance and as jerky, less smooth movement."
    )
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=["L0", "L1", "L2", *CREW_LEVELS])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--config", type=Path, default=None, help="estimator config (TOML or JSON); default: the defaults")
    parser.add_argument(
        "--movement-jerk-fraction", type=float, default=CONFIG.movement_jerk_fraction,
        help="KinematicsConfig.movement_jerk_fraction (0: every movement's jerk through the smoothing window)",
    )  # fmt: skip
    parser.add_argument("--poses-cache", type=Path, default=None, help="folder that keeps each level's truth and estimates between runs")
    args = parser.parse_args()
    metrics = KinematicsConfig(resamples=0, movement_jerk_fraction=args.movement_jerk_fraction)
    lines = [
        "| level | hand | metric (wrist) | truth | batch | incremental | DLT | batch within target |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    records = []
    for level in args.levels:
        rows, found = level_rows(level, args.frames, args.seed, args.config, metrics, args.poses_cache)
        lines += rows
        records += found
    body = "\n".join(
        [
            "## Motion metrics: truth against each estimator",
            "",
            f"Command: `{command_line()}` ({machine()}). One simulated recording per level ({args.frames} frames at 30 fps, "
            f"seed {args.seed}); the metrics of docs/kinematics.md over the whole recording, of each hand's wrist, from the "
            "truth and from each estimate (in brackets: how far from the truth's, percent or difference). Units: m, m/s, "
            "m/s^3, s; LDLJ and SPARC dimensionless. On L3-L5 (three people, associated without identities) each "
            "estimated hand track is scored as the true hand it matches in most frames (the bench's docstring); a "
            "person's hands away from the room are gaps in truth and estimate alike.",
            "",
            *lines,
            "",
            " ".join(findings(records)),
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_kinematics", body)


if __name__ == "__main__":
    main()
