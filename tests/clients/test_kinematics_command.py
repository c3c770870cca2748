"""`handgraph kinematics` on a small simulated recording smoothed by `handgraph smooth`."""

from __future__ import annotations

import csv
import math
import sys

import pytest

from handgraph.clients.cli.main import main
from handgraph.estimators.kinematics import METRIC_COLUMNS


@pytest.fixture(scope="module")
def poses_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("kinematics")
    assert main(["simulate", "--level", "L1", "--frames", "45", "--seed", "3", "--out", str(folder)]) == 0
    poses = folder / "poses.jsonl"
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "detections.jsonl"), "--out", str(poses), "--method", "dlt"]) == 0
    return poses


def _read(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def test_writes_the_tidy_metrics_and_the_frames(poses_file, tmp_path, capsys):
    capsys.readouterr()
    out = tmp_path / "kin"
    assert main(["kinematics", "--poses", str(poses_file), "--out", str(out), "--window", "1", "--resamples", "5"]) == 0
    summary = capsys.readouterr().out
    assert "2 hand(s) and their bimanual figures over 3 window(s)" in summary and "draws of white noise" in summary, summary
    with open(out / "metrics.csv", newline="") as stream:
        assert next(csv.reader(stream)) == list(METRIC_COLUMNS)
    rows = _read(out / "metrics.csv")
    assert {r["person"] for r in rows} == {""}  # a single-person file
    assert {r["hand"] for r in rows} == {"left", "right", "both"}
    assert {(r["window_start_s"], r["window_end_s"]) for r in rows} == {("0.0", "1.5"), ("0.0", "1.0"), ("1.0", "1.5")}
    lengths = [r for r in rows if r["metric"] == "path_length" and r["point"] == "wrist" and r["window_start_s"] == "0.0" and r["window_end_s"] == "1.5"]
    assert len(lengths) == 2 and all(r["unit"] == "m" and float(r["ci_low"]) <= float(r["ci_high"]) for r in lengths)
    assert {"sparc", "ldlj", "tremor_band_power", "flexion_mean", "speed_correlation"} <= {r["metric"] for r in rows}
    frames = _read(out / "frames.csv")
    assert len(frames) == 2 * 45
    assert {"wrist_x", "wrist_vx", "wrist_speed", "wrist_valid", "index_tip_speed", "grip_aperture", "index_pip_flexion"} <= set(frames[0])
    assert all(math.isfinite(float(f["wrist_speed"])) for f in frames)


def test_parquet(poses_file, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    assert main(["kinematics", "--poses", str(poses_file), "--out", str(tmp_path), "--format", "parquet", "--resamples", "0"]) == 0
    table = pq.read_table(tmp_path / "metrics.parquet")
    assert table.column_names == list(METRIC_COLUMNS)
    assert pq.read_table(tmp_path / "frames.parquet").num_rows == 2 * 45


def test_parquet_without_pyarrow_says_how_to_get_it(poses_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow then fails
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    assert main(["kinematics", "--poses", str(poses_file), "--out", str(tmp_path), "--format", "parquet"]) == 2
    assert capsys.readouterr().err.strip() == (
        "handgraph kinematics: error: --format parquet needs pyarrow: pip install 'handgraph[parquet]'"
    )


def test_too_few_frames_is_a_usage_error(tmp_path, capsys):
    assert main(["simulate", "--level", "L0", "--frames", "4", "--seed", "1", "--out", str(tmp_path)]) == 0
    assert main(["kinematics", "--poses", str(tmp_path / "truth.jsonl"), "--out", str(tmp_path / "k")]) == 2
    assert "handgraph kinematics: error: too few frames for motion metrics: 4, at least 15 are needed" in capsys.readouterr().err


def test_help(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["kinematics", "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "--window" in text and "--format {csv,parquet}" in text and "metrics.csv" in text


def _ldlj_and_path_length(poses_file, out, option: str, value: str) -> tuple[dict, dict]:
    """`kinematics` of ``poses_file`` into ``out`` with no intervals and ``option`` ``value``:
    its LDLJ and path length rows, by (person, hand, point, window start)."""
    assert main(["kinematics", "--poses", str(poses_file), "--out", str(out), "--resamples", "0", option, value]) == 0
    rows = _read(out / "metrics.csv")
    key = lambda r: (r["person"], r["hand"], r["point"], r["window_start_s"])  # noqa: E731
    ldlj = {key(r): r["value"] for r in rows if r["metric"] == "ldlj" and r["value"]}
    return ldlj, {key(r): r["value"] for r in rows if r["metric"] == "path_length"}


def _usage_error(poses_file, out, option: str, value: str, capsys) -> str:
    """`kinematics` with ``option`` ``value`` exits 2: its message."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(["kinematics", "--poses", str(poses_file), "--out", str(out), option, value])
    assert exit_.value.code == 2
    return capsys.readouterr().err


def test_movement_jerk_fraction_reaches_the_ldlj_and_a_negative_one_is_refused(poses_file, tmp_path, capsys):
    """--movement-jerk-fraction sets each movement's jerk window: 0 keeps the 0.5 s window for
    every movement, a large fraction lengthens it for the recording's movements and so changes
    their LDLJ (and nothing that does not come from jerk); a negative one is a usage error."""
    (ldlj_0, path_0), (ldlj_5, path_5) = (_ldlj_and_path_length(poses_file, tmp_path / v, "--movement-jerk-fraction", v) for v in ("0", "5"))
    assert ldlj_0 and ldlj_0.keys() == ldlj_5.keys()
    assert any(ldlj_0[key] != ldlj_5[key] for key in ldlj_0)
    assert path_5 == path_0
    error = _usage_error(poses_file, tmp_path / "bad", "--movement-jerk-fraction", "-1", capsys)
    assert "argument --movement-jerk-fraction: must be a number >= 0, got -1" in error


def test_movement_minimum_prominence_reaches_the_movements_and_one_is_refused(tmp_path, capsys):
    """--movement-minimum-prominence sets where a movement's ends stop: 0 at the first speed
    minimum, 0.05 (the default) past the wobbles within 5% of the movement's peak speed, which on
    the DLT of L3's slow movements moves some movement's ends and so its LDLJ (and leaves the path
    length alone); 1 or more is a usage error naming the option."""
    assert main(["simulate", "--level", "L3", "--frames", "150", "--seed", "3", "--out", str(tmp_path)]) == 0
    poses_file = tmp_path / "poses.jsonl"
    assert main(["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "detections.jsonl"), "--out", str(poses_file), "--method", "dlt"]) == 0
    (ldlj_0, path_0), (ldlj_5, path_5) = (_ldlj_and_path_length(poses_file, tmp_path / v, "--movement-minimum-prominence", v) for v in ("0", "0.05"))
    assert ldlj_0 and ldlj_0.keys() == ldlj_5.keys()
    assert any(ldlj_0[key] != ldlj_5[key] for key in ldlj_0)
    assert path_5 == path_0
    error = _usage_error(poses_file, tmp_path / "bad", "--movement-minimum-prominence", "1", capsys)
    assert "argument --movement-minimum-prominence: must be a number in [0, 1), got 1" in error
