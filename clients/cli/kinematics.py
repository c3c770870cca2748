"""`handgraph kinematics`: surgical-skill motion metrics of a 3D poses file, as tables that
analysis backends load (docs/kinematics.md).

Writes DIR/metrics.csv (the tidy table: one metric of one point of one hand over one window per
row) and DIR/frames.csv (the per-frame kinematics), or .parquet files with --format parquet
(pyarrow, the optional extra "parquet").
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

from tqdm import tqdm

from handgraph.estimators.io import read_poses
from handgraph.estimators.io.atomic import atomic_open, atomic_path
from handgraph.estimators.kinematics import METRIC_COLUMNS, KinematicsConfig, frame_table, kinematics

from .errors import UsageError
from .options import fraction_below_one, non_negative_number, positive_number
from .outputs import check_output

FORMATS = ("csv", "parquet")
DEFAULT_RESAMPLES = KinematicsConfig.resamples


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "kinematics",
        help="motion metrics of 3D hands (path length, speed, smoothness, tremor, grip, bimanual) with confidence intervals",
        description=(
            "Compute surgical-skill motion metrics from a 3D poses file: per person, hand and point (wrist, "
            "fingertips), over the whole recording and over windows, each with a confidence interval from the "
            "file's covariances or, without them, from resampling the measurement noise. A file with batch's "
            "smoothing bias (handgraph smooth --covariance debiased, the choice for motion metrics) is scored as its "
            "debiased estimate, joints - smoothing_bias. Writes metrics.csv "
            "(columns " + ", ".join(METRIC_COLUMNS) + ") and frames.csv (positions, velocities, speeds, grip "
            "aperture, joint angles, validity per frame). See docs/kinematics.md."
        ),
    )
    parser.add_argument("--poses", required=True, help="3D poses: .jsonl or .npz (e.g. from handgraph smooth)")
    parser.add_argument("--out", required=True, help="output folder (created; metrics and frames files of the same names are replaced)")
    parser.add_argument("--format", choices=FORMATS, default="csv", help="table format (default csv; parquet needs pyarrow)")
    add_metric_arguments(parser)
    parser.set_defaults(func=run)


def add_metric_arguments(parser) -> None:
    """--window, --resamples, --seed, --movement-jerk-fraction and --movement-minimum-prominence:
    how the metrics are computed (here and in `report`)."""
    parser.add_argument("--window", type=positive_number, default=KinematicsConfig.window_s, help="window length of the windowed metrics, s (default 10)")
    parser.add_argument(
        "--resamples",
        type=int,
        default=DEFAULT_RESAMPLES,
        help=f"noise draws behind the confidence intervals (default {DEFAULT_RESAMPLES}; 0: no intervals)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise draws")
    parser.add_argument(
        "--movement-jerk-fraction",
        type=non_negative_number,
        default=KinematicsConfig.movement_jerk_fraction,
        help=f"a movement's jerk (its LDLJ) from a smoothing window of this fraction of the movement's own time scale, never "
        f"shorter than the {KinematicsConfig.smoothing_window_s:g} s window (default {KinematicsConfig.movement_jerk_fraction:g}; "
        "0: that window for every movement; docs/kinematics.md)",
    )  # fmt: skip
    parser.add_argument(
        "--movement-minimum-prominence",
        type=fraction_below_one,
        default=KinematicsConfig.movement_minimum_prominence,
        help="a movement's ends move out past the speed minima that the speed falls below again by more than this fraction "
        "of the movement's peak speed before it rises out of them by as much (wobbles), never past one under the idle "
        f"speed (default {KinematicsConfig.movement_minimum_prominence:g}; 0: to the first minimum; docs/kinematics.md)",
    )  # fmt: skip


def metric_config(args) -> KinematicsConfig:
    """The KinematicsConfig of :func:`add_metric_arguments`' options."""
    return KinematicsConfig(
        window_s=args.window, resamples=args.resamples, seed=args.seed, movement_jerk_fraction=args.movement_jerk_fraction,
        movement_minimum_prominence=args.movement_minimum_prominence,
    )


def _cell(value):
    """A CSV cell: empty for None and NaN, floats in full precision."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return repr(value) if isinstance(value, float) else value


def _write_csv(columns: dict[str, list], path: Path) -> None:
    with atomic_open(path, newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        writer.writerows([_cell(v) for v in row] for row in zip(*columns.values()))


def _write_parquet(columns: dict[str, list], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    with atomic_path(path) as temporary:
        pq.write_table(pa.table(columns), temporary)


def _check_parquet() -> None:
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise UsageError("--format parquet needs pyarrow: pip install 'handgraph[parquet]'") from None


def run(args) -> int:
    if args.resamples < 0:
        raise UsageError(f"--resamples must be >= 0, got {args.resamples}")
    if args.format == "parquet":
        _check_parquet()
    out = check_output(args.out, [args.poses], kind="folder")
    poses = read_poses(args.poses)
    config = metric_config(args)
    with tqdm(total=config.resamples, desc="noise draws", unit="draw", file=sys.stderr, disable=None, leave=False) as bar:
        result = kinematics(poses, config, progress=lambda n: bar.update(n - bar.n))
    for note in result.notes:
        print(f"handgraph kinematics: note: {note}", file=sys.stderr)
    metrics = {name: [getattr(row, name) for row in result.rows] for name in METRIC_COLUMNS}
    frames = frame_table(poses, config)
    write = _write_parquet if args.format == "parquet" else _write_csv
    out.mkdir(parents=True, exist_ok=True)
    write(metrics, out / f"metrics.{args.format}")
    write(frames, out / f"frames.{args.format}")
    hands = len({(row.person, row.hand) for row in result.rows if row.hand != "both"})
    bimanual = " and their bimanual figures" if any(row.hand == "both" for row in result.rows) else ""
    print(
        f"{out}: {len(result.rows)} metrics of {hands} hand(s){bimanual} over {len({(row.window_start_s, row.window_end_s) for row in result.rows})} "
        f"window(s) and {len(frames['frame'])} frame rows; {result.uncertainty}"
    )
    return 0
