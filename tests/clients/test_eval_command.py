"""`handgraph eval` end to end: files written with handgraph's own writers, run through main()."""

import json

import numpy as np
import pytest

from handgraph.clients.cli.main import main
from handgraph.estimators.io import write_detections, write_poses, write_rig_toml
from handgraph.estimators.simulation import simulate
from handgraph.estimators.types import Detections, Poses


def truth_poses(seq, joints=None, frames=None):
    joints = seq.truth if joints is None else joints
    frames = seq.detections.frames if frames is None else frames
    shape = joints.shape[:-1]
    return Poses(frames, frames / 30.0, joints, np.ones(shape, bool), np.zeros(shape, int), np.full(shape, np.nan), seq.hands)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("eval")
    seq = simulate(20, 4, noise_px=1.0, seed=1)
    write_rig_toml(seq.rig, folder / "rig.toml")
    write_poses(truth_poses(seq), folder / "truth.jsonl")
    pixels = np.moveaxis(seq.rig.project(seq.truth), 0, 1)  # [T, C, H, 21, 2]
    truth_2d = Detections(pixels, np.ones(pixels.shape[:-1]), seq.detections.frames, seq.detections.times, seq.rig.names, seq.hands)
    write_detections(truth_2d, folder / "truth2d.jsonl")
    write_detections(seq.detections, folder / "det.jsonl")
    direction = np.random.default_rng(0).normal(size=seq.truth.shape)
    off = seq.truth + direction / np.linalg.norm(direction, axis=-1, keepdims=True) * 0.007  # 7 mm
    write_poses(truth_poses(seq, off), folder / "off7.jsonl")
    write_poses(truth_poses(seq, off), folder / "off7.npz")
    write_poses(truth_poses(seq, frames=seq.detections.frames + 1000), folder / "elsewhere.jsonl")
    return {name: str(folder / name) for name in ("rig.toml", "truth.jsonl", "truth2d.jsonl", "det.jsonl", "off7.jsonl", "off7.npz", "elsewhere.jsonl")}


def run_eval(capsys, *argv):
    code = main(["eval", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_table_of_3d_metrics(files, capsys):
    code, out, err = run_eval(capsys, "--poses", files["off7.jsonl"], "--truth", files["truth.jsonl"])
    assert code == 0, err
    lines = {line.split()[0]: line.split() for line in out.splitlines() if line.strip()}
    assert lines["MPJPE"][1:3] == ["7.00", "mm"]
    assert lines["PCK3D@5mm"][1] == "0.0" and lines["PCK3D@10mm"][1] == "100.0" and lines["mPCK3D"][1] == "75.0"
    assert "MRE" not in lines and "frames: 20 in the truth, 20 estimated" in out


def test_json_with_every_metric(files, capsys):
    code, out, err = run_eval(
        capsys,
        "--poses", files["off7.npz"], "--truth", files["truth.jsonl"], "--rig", files["rig.toml"],
        "--truth-2d", files["truth2d.jsonl"], "--detections", files["det.jsonl"], "--json",
    )  # fmt: skip
    assert code == 0, err
    r = json.loads(out)
    assert r["mpjpe_mm"] == pytest.approx(7.0, abs=1e-3)  # files hold micrometres
    assert (r["pck3d_5mm"], r["pck3d_10mm"], r["mpck3d"]) == (0.0, 100.0, 75.0)
    assert r["frames"] == 20 and r["joints"] == 20 * 2 * 21 and r["coverage_3d"] == 100.0
    assert 1.0 < r["mre_px"] < 20.0 and r["coverage_2d"] == 100.0 and 0.0 < r["mpck2d"] < 100.0
    assert 0.0 <= r["ap_reprojected"] < 1.0 and r["ap50_reprojected"] >= r["ap75_reprojected"]
    assert 1.0 < r["mje_px"] < 1.6  # 1 px Gaussian noise per axis: mean distance 1.25 px
    assert r["coverage_detections"] == pytest.approx(100.0, abs=1.0)
    assert 0.9 < r["ap_detections"] <= 1.0
    assert r["joint_mask"].startswith("all")


def test_the_truth_scores_perfectly(files, capsys):
    code, out, err = run_eval(
        capsys, "--poses", files["truth.jsonl"], "--truth", files["truth.jsonl"], "--rig", files["rig.toml"],
        "--truth-2d", files["truth2d.jsonl"], "--json",
    )  # fmt: skip
    assert code == 0, err
    r = json.loads(out)
    assert r["mpjpe_mm"] == 0.0 and r["mre_px"] < 0.01 and r["mpck2d"] == 100.0
    assert r["ap_reprojected"] == pytest.approx(1.0)


def test_joint_mask_paper(files, capsys):
    code, out, err = run_eval(capsys, "--poses", files["off7.jsonl"], "--truth", files["truth.jsonl"], "--joint-mask", "paper", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["joints"] == 20 * 2 * 19 and "0 wrist, 1 thumb_cmc" in r["joint_mask"]


def test_undefined_metrics_are_null_in_json(files, capsys):
    code, out, err = run_eval(capsys, "--poses", files["elsewhere.jsonl"], "--truth", files["truth.jsonl"], "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["mpjpe_mm"] is None and r["frames_matched"] == 0 and r["coverage_3d"] == 0.0
    code, out, err = run_eval(capsys, "--poses", files["elsewhere.jsonl"], "--truth", files["truth.jsonl"])
    assert code == 0 and "n/a" in out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--truth-2d", "truth2d.jsonl"], "--truth-2d needs --rig"),
        (["--rig", "rig.toml"], "--rig needs --truth-2d"),
        (["--detections", "det.jsonl"], "--detections needs --truth-2d"),
        (["--joint-mask", "0,x"], "joint mask '0,x'"),
        (["--joint-mask", "25"], "out of range"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(files, capsys, extra, message):
    extra = [files.get(a, a) for a in extra]
    code, out, err = run_eval(capsys, "--poses", files["off7.jsonl"], "--truth", files["truth.jsonl"], *extra)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("handgraph eval: error: ") and message in err


def test_missing_file_exits_2(files, capsys, tmp_path):
    code, out, err = run_eval(capsys, "--poses", str(tmp_path / "nope.jsonl"), "--truth", files["truth.jsonl"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "nope.jsonl" in err


def cut_short(source, target, lines):
    """The first ``lines`` lines of a JSON Lines file: what an interrupted write used to leave."""
    with open(source) as f:
        target.write_text("".join(line for _, line in zip(range(lines), f)))
    return str(target)


def test_a_truth_cut_short_is_refused(files, tmp_path, capsys):
    partial = cut_short(files["truth.jsonl"], tmp_path / "truth.jsonl", 8)
    code, out, err = run_eval(capsys, "--poses", files["off7.jsonl"], "--truth", partial)
    assert code == 2 and out == "" and err.count("\n") == 1
    assert f"--truth {partial} lacks 12 of the 20 frames of --poses {files['off7.jsonl']}" in err


def test_a_2d_truth_cut_short_is_refused(files, tmp_path, capsys):
    partial = cut_short(files["truth2d.jsonl"], tmp_path / "truth_2d.jsonl", 5)
    argv = ["--poses", files["off7.jsonl"], "--truth", files["truth.jsonl"], "--rig", files["rig.toml"], "--truth-2d", partial]
    code, out, err = run_eval(capsys, *argv)
    assert code == 2 and err.count("\n") == 1 and f"--truth-2d {partial} lacks 15 of the 20 frames of --poses" in err


def test_detections_beyond_the_2d_truth_are_refused(files, tmp_path, capsys):
    poses = cut_short(files["off7.jsonl"], tmp_path / "poses.jsonl", 5)  # the estimate within the 2D truth
    partial = cut_short(files["truth2d.jsonl"], tmp_path / "truth_2d.jsonl", 5)
    argv = ["--poses", poses, "--truth", files["truth.jsonl"], "--rig", files["rig.toml"], "--truth-2d", partial, "--detections", files["det.jsonl"]]
    code, out, err = run_eval(capsys, *argv)
    assert code == 2 and f"lacks 15 of the 20 frames of --detections {files['det.jsonl']}" in err


def test_a_simulated_crew_is_scored_by_identity(tmp_path, capsys):
    out_dir = tmp_path / "l3"
    assert main(["simulate", "--level", "L3", "--frames", "4", "--seed", "1", "--out", str(out_dir)]) == 0
    assert "3 people" in capsys.readouterr().out
    truth = str(out_dir / "truth.jsonl")
    common = ["--truth", truth, "--rig", str(out_dir / "rig.toml"), "--truth-2d", str(out_dir / "truth_2d.jsonl")]
    code, out, err = run_eval(capsys, "--poses", truth, *common, "--json")
    assert code == 0, err
    results = json.loads(out)
    assert results["hand_frames"] == 24 and results["recall"] == 1.0 and results["idf1"] == 1.0
    assert results["id_switches"] == 0 and results["false_hand_rate"] == 0.0 and results["mre_px"] == pytest.approx(0, abs=1e-3)
    code, out, err = run_eval(capsys, "--poses", truth, *common)
    assert code == 0 and "ID switches" in out and "matched within 50 mm" in out
    code, out, err = run_eval(capsys, "--poses", truth, "--truth", truth, "--matching", "slots", "--json")
    assert code == 0 and "recall" not in json.loads(out)
    code, _, err = run_eval(capsys, "--poses", truth, *common, "--detections", str(out_dir / "detections.jsonl"))
    assert code == 2 and "carry no identities" in err
    with pytest.raises(SystemExit) as exit_info:
        run_eval(capsys, "--poses", truth, "--truth", truth, "--gate-mm", "0")
    assert exit_info.value.code == 2 and "--gate-mm" in capsys.readouterr().err
