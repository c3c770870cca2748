"""`handgraph batch` on a manifest of three small simulated recordings, one with a bad rig."""

from __future__ import annotations

import dataclasses
import json
import re
import sys

import pytest

from handgraph.clients.cli.main import main


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Three simulated recordings (rec0, rec1, rec2), rec2 with a rig whose cameras are renamed."""
    root = tmp_path_factory.mktemp("archive")
    for seed in range(3):
        assert main(["simulate", "--level", "L0", "--frames", "8", "--seed", str(seed), "--out", str(root / f"rec{seed}")]) == 0
    rig = (root / "rec2" / "rig.toml").read_text()
    (root / "rec2" / "bad_rig.toml").write_text(re.sub(r'name = "([^"]+)"', r'name = "other-\1"', rig))
    return root


def _manifest(root, config_text: str) -> str:
    (root / "estimator.toml").write_text(config_text)
    manifest = root / "recordings.toml"
    manifest.write_text(
        """
[[recording]]
name = "a"
rig = "rec0/rig.toml"
detections = "rec0/detections.jsonl"

[[recording]]
name = "b"
rig = "rec1/rig.toml"
detections = "rec1/detections.jsonl"
method = "incremental"
config = "estimator.toml"

[[recording]]
name = "c"
rig = "rec2/bad_rig.toml"
detections = "rec2/detections.jsonl"
"""
    )
    return str(manifest)


def _statuses(stdout: str) -> dict[str, str]:
    """recording -> status, from the summary table."""
    rows = [line.split() for line in stdout.splitlines()]
    return {row[0]: row[1] for row in rows if len(row) > 1 and row[1] in ("done", "skipped", "failed")}


def test_two_done_one_failed_then_skipped_then_only_the_changed_one_again(recordings, tmp_path, capsys):
    out = tmp_path / "out"
    manifest = _manifest(recordings, 'robust_kernel = "huber"\n')
    assert main(["batch", "--manifest", manifest, "--out", str(out), "--jobs", "2"]) == 1  # one failed
    stdout = capsys.readouterr().out
    assert _statuses(stdout) == {"a": "done", "b": "done", "c": "failed"}, stdout
    assert 'camera "far0" is not in the rig' in stdout  # c's reason, naming the field at fault
    assert not (out / "c" / "done.json").exists()

    # The outputs are what `handgraph smooth` writes for the same inputs and options.
    expected = tmp_path / "expected"
    for name, extra in (("a", []), ("b", ["--method", "incremental", "--config", str(recordings / "estimator.toml")])):
        rec = recordings / f"rec{'ab'.index(name)}"
        poses = expected / f"{name}.jsonl"
        assert main(["smooth", "--rig", str(rec / "rig.toml"), "--detections", str(rec / "detections.jsonl"), "--out", str(poses), *extra]) == 0
        assert (out / name / "poses.jsonl").read_bytes() == poses.read_bytes()
    done = json.loads((out / "b" / "done.json").read_text())
    assert done["frames"] == 8 and done["outputs"] == ["poses.jsonl"]
    assert done["options"] == {"smooth": {"method": "incremental", "config": str(recordings / "estimator.toml")}}
    assert set(done["inputs"]) == {"rig", "detections", "config"} and done["steps"]["smooth"]["seconds"] > 0
    capsys.readouterr()

    assert main(["batch", "--manifest", manifest, "--out", str(out), "--jobs", "2"]) == 1
    assert _statuses(capsys.readouterr().out) == {"a": "skipped", "b": "skipped", "c": "failed"}
    a_done = (out / "a" / "done.json").read_bytes()

    _manifest(recordings, 'robust_kernel = "cauchy"\n')  # b's config changes: b alone runs again
    assert main(["batch", "--manifest", manifest, "--out", str(out), "--jobs", "2"]) == 1
    assert _statuses(capsys.readouterr().out) == {"a": "skipped", "b": "done", "c": "failed"}
    assert (out / "a" / "done.json").read_bytes() == a_done


@pytest.mark.parametrize(
    "table, needle",
    [
        ('detections = "rec0/nothere.jsonl"', "recording 'x': detections: "),
        ('detections = "rec0/detections.jsonl"\nfoo = 1', "recording 'x': foo: not an option of handgraph detect or handgraph smooth"),
        ('detections = "rec0/detections.jsonl"\nmethod = "fast"', "recording 'x': method: argument --method: invalid choice: 'fast'"),
        ('detections = "rec0/detections.jsonl"\npeople = 2', "recording 'x': people: an option of handgraph detect"),
        ('detections = "rec0/detections.jsonl"\nconfig = "none.toml"', "recording 'x': config: "),
        ('videos = ["rec0/rig.toml"]\nno_redetect = "yes"', "recording 'x': no_redetect: the option takes no value"),
        ('detections = "rec0/detections.jsonl"\nout = "elsewhere.jsonl"', "recording 'x': out: set by handgraph batch itself"),
        ('detections = "rec0/detections.jsonl"\n[[recording]]\nname = "x"\nrig = "rec0/rig.toml"\ndetections = "rec0/detections.jsonl"', "name: also the name of recording number 1"),
    ],
)
def test_a_mistake_in_the_manifest_is_one_line_naming_recording_and_field_before_any_work(recordings, tmp_path, table, needle, capsys):
    manifest = recordings / f"bad-{abs(hash(table))}.toml"
    manifest.write_text(f'[[recording]]\nname = "x"\nrig = "rec0/rig.toml"\n{table}\n')
    assert main(["batch", "--manifest", str(manifest), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("handgraph batch: error: ") and needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


def test_a_recording_may_not_take_the_name_of_a_file_the_run_writes(recordings, tmp_path, capsys):
    manifest = recordings / "reserved-name.toml"
    manifest.write_text('[[recording]]\nname = "ray-messages.log"\nrig = "rec0/rig.toml"\ndetections = "rec0/detections.jsonl"\n')
    assert main(["batch", "--manifest", str(manifest), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "recording number 1: name: 'ray-messages.log' is the name of a file the run writes into --out" in err, err
    assert err.count("\n") == 1 and not (tmp_path / "out").exists()

def test_videos_go_through_detect_then_smooth_as_the_two_commands_would(bus_photo_path, models, tmp_path, capsys):
    from handgraph.clients.frontend.sample_clip import load_photo, write_sample_clip

    clip = write_sample_clip(tmp_path / "clip", 3, photo=load_photo())
    videos = [str(v.relative_to(clip.folder)) for v in clip.videos]
    manifest = clip.folder / "recordings.toml"
    manifest.write_text(f'[[recording]]\nname = "clip"\nrig = "{clip.rig.name}"\nvideos = {json.dumps(videos)}\nmethod = "dlt"\nmax_frames = 2\n')
    out = tmp_path / "out"
    assert main(["batch", "--manifest", str(manifest), "--out", str(out), "--jobs", "1"]) == 0
    assert _statuses(capsys.readouterr().out) == {"clip": "done"}

    detections, poses = tmp_path / "detections.jsonl", tmp_path / "poses.jsonl"
    assert main(["detect", "--videos", *map(str, clip.videos), "--rig", str(clip.rig), "--out", str(detections), "--max-frames", "2"]) == 0
    assert main(["smooth", "--rig", str(clip.rig), "--detections", str(detections), "--out", str(poses), "--method", "dlt"]) == 0
    assert (out / "clip" / "detections.jsonl").read_bytes() == detections.read_bytes()
    assert (out / "clip" / "poses.jsonl").read_bytes() == poses.read_bytes()
    done = json.loads((out / "clip" / "done.json").read_text())
    assert list(done["steps"]) == ["detect", "smooth"] and done["options"]["detect"] == {"max-frames": 2}
    assert done["options"]["smooth"] == {"method": "dlt"} and len(done["inputs"]["videos"]["sha256"]) == 4

    # Smooth alone: the earlier detections are among its inputs, and a second time it is skipped.
    for status in ("done", "skipped"):
        assert main(["batch", "--manifest", str(manifest), "--out", str(out), "--steps", "smooth"]) == 0
        assert _statuses(capsys.readouterr().out) == {"clip": status}
    assert json.loads((out / "clip" / "done.json").read_text())["inputs"]["detections"]["path"] == str(out / "clip" / "detections.jsonl")
    assert (out / "clip" / "poses.jsonl").read_bytes() == poses.read_bytes()


@pytest.mark.parametrize(
    "options, needle",
    [(["--steps", "detect,fit"], "--steps must be a comma-separated list of detect, smooth"), (["--jobs", "0"], "--jobs must be 1 or more")],
)
def test_bad_options_are_one_line(recordings, tmp_path, options, needle, capsys):
    manifest = _manifest(recordings, "")
    assert main(["batch", "--manifest", manifest, "--out", str(tmp_path / "out"), *options]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err


def test_a_recording_that_kills_its_worker_fails_alone(recordings, bus_photo_path, tmp_path, monkeypatch, capsys):
    """detect imports --tracker's module: this one ends its process, as a crash or the OOM killer would."""
    from handgraph.clients.frontend.sample_clip import load_photo, write_sample_clip

    (tmp_path / "process_killer.py").write_text("import os\n\nos._exit(9)\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # the workers are forked: they see it too
    clip = write_sample_clip(tmp_path / "clip", 2, photo=load_photo())
    manifest = tmp_path / "recordings.toml"
    manifest.write_text(
        f'[[recording]]\nname = "crash"\nrig = "{clip.rig}"\nvideos = {json.dumps([str(v) for v in clip.videos])}\ntracker = "process_killer:tracker"\n'
        + "".join(
            f'[[recording]]\nname = "{name}"\nrig = "{recordings}/rec{i}/rig.toml"\ndetections = "{recordings}/rec{i}/detections.jsonl"\n'
            for i, name in enumerate("ab")
        )
    )
    assert main(["batch", "--manifest", str(manifest), "--out", str(tmp_path / "out"), "--jobs", "2"]) == 1
    stdout = capsys.readouterr().out
    assert _statuses(stdout) == {"crash": "failed", "a": "done", "b": "done"}, stdout
    assert "it killed its worker process, twice" in stdout


@pytest.mark.ray
def test_ray_local_gives_the_local_processes_outcomes_and_files(recordings, tmp_path, capsys):
    pytest.importorskip("ray")
    manifest = _manifest(recordings, 'robust_kernel = "huber"\n')
    for folder, runner in (("processes", []), ("ray", ["--ray", "local"])):
        assert main(["batch", "--manifest", manifest, "--out", str(tmp_path / folder), "--jobs", "2", *runner]) == 1
        assert _statuses(capsys.readouterr().out) == {"a": "done", "b": "done", "c": "failed"}
    for name in ("a", "b"):
        assert (tmp_path / "ray" / name / "poses.jsonl").read_bytes() == (tmp_path / "processes" / name / "poses.jsonl").read_bytes()


def test_ray_without_ray_says_how_to_get_it(recordings, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray then fails
    assert main(["batch", "--manifest", _manifest(recordings, ""), "--out", str(tmp_path / "out"), "--ray", "local"]) == 2
    assert capsys.readouterr().err.strip() == "handgraph batch: error: --ray local: Ray is not installed: pip install 'handgraph[cluster]'"


@pytest.mark.ray
def test_ray_holds_at_most_the_window_of_recordings_in_flight(recordings, tmp_path):
    """With a window of two on three CPUs, never more than two recordings run at once, each one's
    time from its step's start to its done.json: while a long recording runs, the short ones go
    one at a time (a window that let each finished one in with a new pair would run three). All
    end as in the sequential run."""
    from datetime import datetime

    from handgraph.clients.archive.manifest import read_manifest
    from handgraph.clients.archive.ray_runner import run_archive_on_ray
    from handgraph.clients.archive.steps import process_recording

    manifest = _manifest(recordings, "")
    a, b = (r for r in read_manifest(manifest) if r.name in ("a", "b"))
    assert main(["simulate", "--level", "L0", "--frames", "150", "--seed", "5", "--out", str(tmp_path / "long")]) == 0
    long = dataclasses.replace(a, name="long", rig=tmp_path / "long" / "rig.toml", detections=tmp_path / "long" / "detections.jsonl")
    copies = [long] + [dataclasses.replace(recording, name=f"{recording.name}{i}") for i, recording in enumerate((a, b, a, b))]
    outcomes, messages = run_archive_on_ray(copies, tmp_path / "ray", ("smooth",), "local", 3, window=2)
    assert [o.status for o in outcomes] == ["done"] * len(copies) and messages.summary() == []
    spans = []  # (started, done.json written) of each recording, in seconds since the epoch
    for recording in copies:
        done = tmp_path / "ray" / recording.name / "done.json"
        started = datetime.fromisoformat(json.loads(done.read_text())["steps"]["smooth"]["started"]).timestamp()
        spans.append((started, done.stat().st_mtime))
    running = [sum(start <= moment < end for start, end in spans) for moment, _ in spans]
    assert max(running) <= 2, spans
    # The sequential run, in this process (a process pool forked after Ray ran here would inherit its threads).
    local = [process_recording(recording, tmp_path / "sequential", ("smooth",)) for recording in copies]
    assert [o.status for o in local] == ["done"] * len(copies), local
    for recording in copies:
        assert (tmp_path / "ray" / recording.name / "poses.jsonl").read_bytes() == (tmp_path / "sequential" / recording.name / "poses.jsonl").read_bytes()
