"""Do the motion metrics' confidence intervals stay within each metric's range, and what does
keeping them there cost in coverage? (issue 14 item 1: intervals a backend can ingest.)

    python bench/bench_interval_ranges.py --poses-cache /tmp/k7/covcache          # L0-L5, seeds 0-2
    python bench/bench_interval_ranges.py --levels L1 --seeds 0 --draws correlated --no-write

On the recordings of bench_kinematics_coverage.py (batch with compute_covariance; its cache is
read, and written where a recording is missing), the metrics of every point over the whole
recording and their noise draws are computed once per way of drawing, and three interval rules
are applied to the same draws, side by side:
- ``basic``: [2 v - q_hi, 2 v - q_lo] on the metric's own scale (the rule before ranges);
- ``transformed``: the basic interval on the scale of the metric's range, mapped back, for every
  bounded metric (uncertainty.transformed_interval);
- ``transformed where needed``: the basic interval where it lies within the range (counts'
  ends rounded outwards), the transformed one where it does not (uncertainty.ranged_interval:
  what kinematics() reports).
Per metric: how many intervals leave the range (that of its row: tables.row_ranges) (and how many values lie outside it, which no
rule changes), and the share of intervals holding the truth.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from bench_kinematics_coverage import DRAWS, level_poses, with_draws  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.kinematics import RANGES, KinematicsConfig  # noqa: E402
from handgraph.estimators.kinematics.tables import TIME_WITHIN, metric_draws, row_ranges  # noqa: E402
from handgraph.estimators.kinematics.uncertainty import Range, basic_interval, draw_quantiles, ranged_interval, transformed_interval  # noqa: E402
from handgraph.estimators.simulation import CREW_LEVELS  # noqa: E402

RULES = ("basic", "transformed", "transformed where needed")


def within(low: float, high: float, bounds: Range) -> bool:
    return bounds.low <= low <= high <= bounds.high


def interval(rule: str, value: float, q_low: float, q_high: float, bounds: Range) -> tuple[float, float]:
    if rule == "basic":
        return basic_interval(value, q_low, q_high)
    return (transformed_interval if rule == "transformed" else ranged_interval)(value, q_low, q_high, bounds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=["L0", "L1", "L2", *CREW_LEVELS])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--resamples", type=int, default=100)
    parser.add_argument("--draws", nargs="+", choices=DRAWS, default=list(DRAWS))
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--poses-cache", type=Path, default=None, help="folder that keeps each recording's truth and estimate between runs")
    args = parser.parse_args()
    config = KinematicsConfig(resamples=args.resamples)
    # [draws][metric] -> counts: intervals, values outside the range, and per rule (outside, covers, scored)
    tally: dict = {}
    for level in args.levels:
        for seed in args.seeds:
            truth, batch = level_poses(level, args.frames, seed, args.poses_cache)
            true_values = metric_draws(truth, KinematicsConfig(resamples=0)).estimate
            for draws in args.draws:
                poses = with_draws(batch, draws)
                if poses is None:
                    continue
                found = metric_draws(poses, config)
                quantiles = draw_quantiles(found.estimate, found.samples, config.confidence)
                ranges = row_ranges(found.estimate, found.spans)
                for key, (q_low, q_high) in quantiles.items():
                    if key[3] != 0:  # the whole recording only, as the coverage bench
                        continue
                    metric, value, bounds = key[-1], found.estimate[key], ranges[key]
                    t = true_values.get(key, np.nan)
                    counts = tally.setdefault(draws, {}).setdefault(metric, {"n": 0, "value out": 0, **{r: [0, 0, 0] for r in RULES}})
                    counts["n"] += 1
                    counts["value out"] += not (bounds.low <= value <= bounds.high)
                    for rule in RULES:
                        low, high = interval(rule, value, q_low, q_high, bounds)
                        counts[rule][0] += not within(low, high, bounds)
                        if np.isfinite(t):
                            counts[rule][1] += low <= t <= high
                            counts[rule][2] += 1
            print(f"  {level} seed {seed} scored", file=sys.stderr)
    lines = []
    for draws, metrics in tally.items():
        lines += [
            f"Draws: {draws}.",
            "",
            "| metric | range | intervals | values out of range | " + " | ".join(f"{r}: out of range" for r in RULES) + " | "
            + " | ".join(f"{r}: covers" for r in RULES) + " |",
            "|---|---|---:|---:|" + "---:|" * (2 * len(RULES)),
        ]  # fmt: skip
        for metric, counts in metrics.items():
            bounds = RANGES[metric]
            span = f"[{bounds.low:g}, {TIME_WITHIN.get(metric, f'{bounds.high:g}')}]" + (" integer" if bounds.integer else "")
            out = " | ".join(str(counts[r][0]) for r in RULES)
            cover = " | ".join(f"{counts[r][1] / counts[r][2]:.1%}" if counts[r][2] else "n/a" for r in RULES)
            lines.append(f"| {metric} | {span} | {counts['n']} | {counts['value out']} | {out} | {cover} |")
        lines.append("")
    body = "\n".join(
        [
            "## Motion metrics: intervals within each metric's range",
            "",
            f"Command: `{command_line()}` ({machine()}). Levels {' '.join(args.levels)}, seeds "
            f"{' '.join(map(str, args.seeds))}, {args.frames} frames each; batch with compute_covariance; 95% intervals from "
            f"{args.resamples} draws; every point of every hand over the whole recording. The three rules are applied to the "
            "same draws (bench/bench_interval_ranges.py's docstring); 'out of range': intervals with an end outside the "
            "metric's range (docs/kinematics.md); 'covers': the share holding the truth, where the truth has the metric.",
            "",
            *lines,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_interval_ranges", body)


if __name__ == "__main__":
    main()
