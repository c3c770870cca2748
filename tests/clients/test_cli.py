"""The `handgraph` command line, run in-process through main() and once as the installed script."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from handgraph.clients.cli.main import main
from handgraph.estimators.io import read_poses, read_poses_c3d, write_detections, write_rig_toml
from handgraph.estimators.simulation import simulate
from handgraph.estimators.types import Detections


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    seq = simulate(25, 6, noise_px=1.0, seed=21)
    write_rig_toml(seq.rig, folder / "rig.toml")
    write_detections(seq.detections, folder / "det.jsonl")
    return folder, seq


@pytest.mark.parametrize("method", ["batch", "incremental", "dlt", "robust-dlt"])
def test_smooth_writes_poses_close_to_the_truth(inputs, method, capsys):
    folder, seq = inputs
    out = folder / f"out_{method}.jsonl"
    code = main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(out), "--method", method])
    assert code == 0
    poses = read_poses(out)
    assert len(poses) == 25 and poses.valid.mean() > 0.99
    error = np.linalg.norm(poses.joints - seq.truth, axis=-1)[poses.valid] * 1000
    assert error.mean() < 2.0
    assert "frames" in capsys.readouterr().out


def test_smooth_warns_of_detections_that_do_not_fit_their_cameras(inputs, tmp_path, capsys):
    folder, seq = inputs
    det, order = seq.detections, [2, 1, 0, 3, 4, 5]  # cam00's detections given as cam02's, and back
    swapped = Detections(det.keypoints[:, order], det.confidence[:, order], det.frames, det.times, det.cameras, det.hands)
    write_detections(swapped, tmp_path / "swapped.jsonl")
    argv = ["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(tmp_path / "swapped.jsonl"), "--out", str(tmp_path / "o.npz")]
    assert main([*argv, "--method", "dlt"]) == 0
    err = capsys.readouterr().err
    assert "handgraph smooth: warning: camera 'cam00' is far off" in err and "camera 'cam02'" in err, err
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(tmp_path / "p.npz"), "--method", "dlt"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_smooth_with_covariance_writes_what_the_kinematics_intervals_draw_from(inputs, tmp_path, capsys):
    folder, _ = inputs
    argv = ["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl")]
    assert main([*argv, "--out", str(tmp_path / "plain.jsonl")]) == 0
    assert main([*argv, "--out", str(tmp_path / "cov.jsonl"), "--covariance"]) == 0
    plain, poses = read_poses(tmp_path / "plain.jsonl"), read_poses(tmp_path / "cov.jsonl")
    assert plain.covariance is None and plain.lag_covariance is None
    assert np.allclose(poses.joints, plain.joints, equal_nan=True)  # the estimate itself is the same
    variances = np.trace(poses.covariance[poses.valid], axis1=-2, axis2=-1)
    assert np.all(variances > 0) and np.all(np.isfinite(poses.lag_covariance[2:][poses.valid[2:]]))
    kinematics_out = tmp_path / "kin"
    assert main(["kinematics", "--poses", str(tmp_path / "cov.jsonl"), "--out", str(kinematics_out), "--resamples", "5"]) == 0
    assert "correlated across frames as their lag covariances say" in capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "dlt.jsonl"), "--covariance", "--method", "dlt"]) == 2
    assert "--covariance: only the batch and incremental methods compute covariances, not --method dlt" in capsys.readouterr().err
    # The sampling covariances: the same estimate, each joint's spread smaller than the posterior's.
    assert main([*argv, "--out", str(tmp_path / "sampling.npz"), "--covariance", "sampling"]) == 0
    sampling = read_poses(tmp_path / "sampling.npz")
    assert np.allclose(sampling.joints, plain.joints, rtol=0, atol=1e-6, equal_nan=True)  # plain: JSON Lines, 6 decimals
    sampling_variances = np.trace(sampling.covariance[poses.valid], axis1=-2, axis2=-1)
    assert np.all(sampling_variances > 0) and np.all(sampling_variances < variances)
    assert main([*argv, "--out", str(tmp_path / "inc.npz"), "--covariance", "sampling", "--method", "incremental"]) == 2
    assert "--covariance sampling: only the batch method computes sampling covariances, not --method incremental" in capsys.readouterr().err
    # The debiased kind: the same estimate with its smoothing bias, whose debiased estimate kinematics reads.
    assert main([*argv, "--out", str(tmp_path / "debiased.jsonl"), "--covariance", "debiased"]) == 0
    debiased = read_poses(tmp_path / "debiased.jsonl")
    assert np.allclose(debiased.joints, plain.joints, equal_nan=True)
    np.testing.assert_array_equal(np.isfinite(debiased.smoothing_bias).all(axis=-1), debiased.valid)
    assert np.abs(debiased.smoothing_bias[debiased.valid]).max() > 1e-5
    debiased_variances = np.trace(debiased.covariance[poses.valid], axis1=-2, axis2=-1)
    assert np.all(debiased_variances > sampling_variances)
    assert main(["kinematics", "--poses", str(tmp_path / "debiased.jsonl"), "--out", str(tmp_path / "kin_debiased"), "--resamples", "5"]) == 0
    assert "metrics of the debiased estimate (joints - smoothing_bias" in capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "inc.npz"), "--covariance", "debiased", "--method", "incremental"]) == 2
    assert "--covariance debiased: only the batch method computes debiased covariances, not --method incremental" in capsys.readouterr().err


def test_smooth_incremental_with_covariance_writes_the_stream_s_covariances(inputs, tmp_path):
    """The live stream's covariances (what it had at each frame) through the file path; the
    joints are the stream's without them."""
    folder, _ = inputs
    argv = ["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--method", "incremental"]
    assert main([*argv, "--out", str(tmp_path / "plain.npz")]) == 0
    assert main([*argv, "--out", str(tmp_path / "cov.npz"), "--covariance"]) == 0
    plain, poses = read_poses(tmp_path / "plain.npz"), read_poses(tmp_path / "cov.npz")
    assert plain.covariance is None and plain.lag_covariance is None
    assert np.array_equal(poses.joints, plain.joints, equal_nan=True)
    T, H = poses.valid.shape[:2]
    assert poses.covariance.shape == (T, H, 21, 3, 3) and poses.lag_covariance.shape == (T, H, 21, 2, 3, 3)
    assert np.all(np.trace(poses.covariance[poses.valid], axis1=-2, axis2=-1) > 0)
    assert np.all(np.isfinite(poses.lag_covariance[2:][poses.valid[2:]]))


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".trc", ".c3d"])
def test_smooth_output_forms(inputs, suffix):
    folder, _ = inputs
    out = folder / f"out{suffix}"
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(out), "--method", "dlt"]) == 0
    assert out.stat().st_size > 1000


def test_smooth_writes_c3d_as_jsonl_within_float32(inputs):
    folder, _ = inputs
    argv = ["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--method", "dlt"]
    assert main([*argv, "--out", str(folder / "same.c3d")]) == 0 and main([*argv, "--out", str(folder / "same.npz")]) == 0
    c3d, npz = read_poses_c3d(folder / "same.c3d"), read_poses(folder / "same.npz")
    assert c3d.hands == npz.hands and np.array_equal(c3d.frames, npz.frames) and np.array_equal(c3d.valid, npz.valid)
    np.testing.assert_allclose(c3d.joints[c3d.valid], npz.joints[npz.valid], rtol=2e-7, atol=1e-9)


def test_c3d_without_ezc3d_is_refused_before_any_work(inputs, tmp_path, monkeypatch, capsys):
    folder, _ = inputs
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # import ezc3d now raises ImportError
    out = tmp_path / "o.c3d"
    inputs = {"smooth": ["--detections", str(folder / "det.jsonl")], "run": ["--videos", "cam0.mp4", "cam1.mp4"]}
    for command, given in inputs.items():  # run: before it opens the videos
        assert main([command, *given, "--rig", str(folder / "rig.toml"), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "C3D files need ezc3d, the optional extra 'c3d': pip install 'handgraph[c3d]'" in err, err
        assert err.count("\n") == 1 and err.startswith(f"handgraph {command}: error: --out {out}: ") and not out.exists()


def test_config_file_is_used(inputs):
    folder, _ = inputs
    config = folder / "config.json"
    config.write_text(json.dumps({"robust_kernel": "cauchy", "motion_model": "constant_position"}))
    out = folder / "out_config.jsonl"
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(out), "--config", str(config)]) == 0


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"--rig": "missing.toml"}, "missing.toml"),
        ({"--detections": "bad.jsonl"}, "line 1"),
        ({"--config": "bad.toml"}, "robust_kernel"),
        ({"--out": "poses.xyz"}, "--out"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(inputs, tmp_path, change, needle, capsys):
    folder, _ = inputs
    (tmp_path / "bad.jsonl").write_text('{"frame": 0, "views": {"cam00": [{"hand": "middle", "keypoints": []}]}}\n')
    (tmp_path / "bad.toml").write_text('robust_kernel = "l1"\n')
    args = {"--rig": str(folder / "rig.toml"), "--detections": str(folder / "det.jsonl"), "--out": str(tmp_path / "o.jsonl")}
    for key, value in change.items():
        args[key] = value if value.startswith("missing") else str(tmp_path / value)
    argv = ["smooth"] + [item for pair in args.items() for item in pair]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_import_caliscope(caliscope_dir, tmp_path, capsys):
    out = tmp_path / "caliscope.jsonl"
    assert main(["import-caliscope", "--csv", str(caliscope_dir / "detections_holistic.csv"), "--rig", str(caliscope_dir / "calibration.toml"), "--out", str(out)]) == 0
    assert "267 frames, 4 cameras" in capsys.readouterr().out
    assert sum(1 for _ in out.open()) == 267


def test_installed_script_help_and_demo(tmp_path):
    script = shutil.which("handgraph") or str(__import__("pathlib").Path(sys.executable).with_name("handgraph"))
    help_text = subprocess.run([script, "--help"], capture_output=True, text=True, check=True).stdout
    for command in ("smooth", "demo", "import-caliscope", "simulate", "eval"):
        assert command in help_text
    demo = subprocess.run(
        [script, "demo", "--frames", "20", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300
    )
    assert demo.returncode == 0, demo.stderr
    for method in ("dlt", "robust-dlt", "reference", "incremental", "batch"):
        assert method in demo.stdout
    for name in ("truth.jsonl", "truth_2d.jsonl", "poses_batch.jsonl", "poses_reference.jsonl", "trajectory.png"):
        assert (tmp_path / name).exists(), name
    overlay = next(tmp_path.glob("overlay_*.png"))
    assert overlay.stat().st_size > 10_000


def test_simulate_then_smooth_then_eval(tmp_path, capsys):
    assert main(["simulate", "--level", "L2", "--frames", "15", "--seed", "2", "--out", str(tmp_path)]) == 0
    assert "L2" in capsys.readouterr().out
    assert main(["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "detections.jsonl"), "--out", str(tmp_path / "poses.jsonl")]) == 0
    capsys.readouterr()
    code = main(["eval", "--poses", str(tmp_path / "poses.jsonl"), "--truth", str(tmp_path / "truth.jsonl"), "--rig", str(tmp_path / "rig.toml"),
                 "--truth-2d", str(tmp_path / "truth_2d.jsonl"), "--detections", str(tmp_path / "detections.jsonl"), "--json"])
    assert code == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["mpjpe_mm"] < 10.0 and figures["mje_px"] > figures["mre_px"] > 0


def test_simulate_rejects_a_bad_model_file(tmp_path, capsys):
    model = tmp_path / "model.toml"
    model.write_text("[detector]\nnoise = 2\n")
    assert main(["simulate", "--level", "L1", "--frames", "5", "--model", str(model), "--out", str(tmp_path / "x")]) == 2
    assert "noise" in capsys.readouterr().err


def test_smooth_without_any_hand_says_so(inputs, tmp_path, capsys):
    folder, _ = inputs
    empty = tmp_path / "empty.jsonl"
    empty.write_text('{"frame": 0, "time": 0.0, "views": {}}\n{"frame": 1, "time": 0.1, "views": {}}\n')
    out = tmp_path / "poses.jsonl"
    assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(empty), "--out", str(out)]) == 0
    assert "no hand could be estimated" in capsys.readouterr().out
    assert [json.loads(line)["hands"] for line in out.read_text().splitlines()] == [[], []]


def test_an_internal_value_error_is_a_bug_not_bad_input(inputs, tmp_path, monkeypatch, capsys):
    """Only our input-error types exit 2; a plain ValueError from our code keeps its traceback."""
    from handgraph.clients.cli import smooth

    def broken(*args, **kwargs):
        raise ValueError("an internal inconsistency")

    monkeypatch.setattr(smooth, "estimate_with_progress", broken)
    folder, _ = inputs
    argv = ["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(tmp_path / "o.jsonl")]
    with pytest.raises(ValueError, match="an internal inconsistency"):
        main(argv)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["demo", "--frames", "1"], "--frames must be at least 2"),
        (["simulate", "--frames", "1", "--out", "OUT"], "--frames must be at least 2"),
        (["simulate", "--model", "MODEL", "--out", "OUT"], "not valid TOML"),
    ],
)
def test_bad_numbers_and_files_once_checked_by_a_bare_value_error_still_exit_2(tmp_path, argv, needle, capsys):
    (tmp_path / "model.toml").write_text("[detector\n")
    argv = [{"OUT": str(tmp_path / "out"), "MODEL": str(tmp_path / "model.toml")}.get(a, a) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err


def test_a_bad_fps_is_refused_by_the_parser(inputs, tmp_path, capsys):
    folder, _ = inputs
    with pytest.raises(SystemExit) as exited:
        main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(tmp_path / "o.jsonl"), "--fps", "-1"])
    assert exited.value.code == 2 and "--fps: must be a positive number" in capsys.readouterr().err


def test_version_is_the_installed_distributions(capsys):
    import importlib.metadata

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"handgraph {importlib.metadata.version('handgraph')}\n"


def test_a_missing_input_file_has_one_wording_everywhere(inputs, tmp_path, capsys):
    """The rig (read by our own reader) and the detections (by open()) are both 'no such file'."""
    folder, _ = inputs
    for missing in (["--rig", str(tmp_path / "gone.toml"), "--detections", str(folder / "det.jsonl")],
                    ["--rig", str(folder / "rig.toml"), "--detections", str(tmp_path / "gone.jsonl")]):
        assert main(["smooth", *missing, "--out", str(tmp_path / "p.jsonl")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "gone." in err and err.rstrip().endswith(": no such file"), err


def test_a_rig_camera_without_its_matrix_is_named_not_dropped(inputs, tmp_path, capsys):
    """Dropped, the camera used to leave its detections without a camera: the error blamed them."""
    import tomllib

    import tomli_w

    folder, _ = inputs
    rig = tomllib.loads((folder / "rig.toml").read_text())
    del rig["cam_1"]["matrix"]
    (tmp_path / "rig.toml").write_text(tomli_w.dumps(rig))
    argv = ["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(folder / "det.jsonl"), "--out", str(tmp_path / "p.jsonl")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rig.toml: camera" in err and "field 'matrix' is missing" in err, err


def test_simulate_a_crew_then_smooth_then_eval_with_identities(tmp_path, capsys):
    """A several-person file (track null) is associated across views and time before the solver."""
    assert main(["simulate", "--level", "L3", "--frames", "20", "--seed", "1", "--out", str(tmp_path)]) == 0
    assert '"track":null' in (tmp_path / "detections.jsonl").read_text().splitlines()[0]
    capsys.readouterr()
    out = tmp_path / "poses.jsonl"
    assert main(["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "detections.jsonl"), "--out", str(out)]) == 0
    assert "person 2" in capsys.readouterr().out
    assert main(["eval", "--poses", str(out), "--truth", str(tmp_path / "truth.jsonl"), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["recall"] >= 0.95 and figures["id_switches"] == 0 and figures["mpjpe_mm"] < 10.0


def test_associate_recovers_a_view_with_swapped_sides(inputs, tmp_path, capsys):
    folder, seq = inputs
    keypoints, confidence = seq.detections.keypoints.copy(), seq.detections.confidence.copy()
    keypoints[:, 0], confidence[:, 0] = keypoints[:, 0, ::-1], confidence[:, 0, ::-1]
    swapped = Detections(keypoints, confidence, seq.detections.frames, seq.detections.times, seq.detections.cameras, seq.detections.hands)
    write_detections(swapped, tmp_path / "swapped.jsonl")
    errors = {}
    for flag in (["--association", "never"], ["--association", "always"]):
        out = tmp_path / f"poses_{flag[1]}.jsonl"
        assert main(["smooth", "--rig", str(folder / "rig.toml"), "--detections", str(tmp_path / "swapped.jsonl"), "--out", str(out), *flag]) == 0
        poses = read_poses(out)
        assert sorted(slot.side for slot in poses.hands) == ["left", "right"]
        order = [[slot.side for slot in seq.hands].index(slot.side) for slot in poses.hands]
        errors[flag[1]] = np.nanmean(np.linalg.norm(poses.joints - seq.truth[:, order], axis=-1))
    capsys.readouterr()
    assert errors["always"] < errors["never"]
