"""`handgraph batch --ray ADDRESS` on a 3-node Ray cluster on this machine (a head without CPUs
and two worker nodes of one CPU, each `ray start` its own process group): a recording's steps as
a chain of tasks, and a worker node killed mid-run losing nothing."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from handgraph.clients.archive.local_cluster import LocalCluster, batch_losing_a_node
from handgraph.clients.archive.ray_runner import step_resources
from handgraph.clients.archive.manifest import RAY_MESSAGES_LOG
from handgraph.clients.cli.main import main
from handgraph.estimators.io.atomic import PART_SUFFIX

RECORDINGS = 6  # enough that worker-2, its first recording done, takes another
FRAMES = 60

pytestmark = pytest.mark.cluster


def test_detect_asks_for_a_gpu_where_the_cluster_has_one_and_smooth_for_a_cpu():
    assert step_resources("detect", {"CPU": 16.0, "GPU": 2.0}) == {"num_cpus": 1, "num_gpus": 1}
    assert step_resources("detect", {"CPU": 16.0}) == {"num_cpus": 1}
    assert step_resources("detect", {"CPU": 16.0, "GPU": 0.0}) == {"num_cpus": 1}
    assert step_resources("smooth", {"CPU": 16.0, "GPU": 2.0}) == {"num_cpus": 1}


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """RECORDINGS simulated recordings of FRAMES frames from detections files, their manifest,
    and what the sequential run (one local process) wrote for them."""
    root = tmp_path_factory.mktemp("archive")
    tables = []
    for seed in range(RECORDINGS):
        assert main(["simulate", "--level", "L0", "--frames", str(FRAMES), "--seed", str(seed), "--out", str(root / f"rec{seed}")]) == 0
        tables.append(f'[[recording]]\nname = "r{seed}"\nrig = "rec{seed}/rig.toml"\ndetections = "rec{seed}/detections.jsonl"\n')
    manifest = root / "recordings.toml"
    manifest.write_text("\n".join(tables))
    assert main(["batch", "--manifest", str(manifest), "--out", str(root / "sequential"), "--jobs", "1"]) == 0
    return manifest, root / "sequential"


@pytest.fixture(scope="module")
def cluster():
    """One cluster for the module: the test that kills a node comes last."""
    with LocalCluster(workers=2, cpus=1) as running:
        yield running


def _done(out: Path) -> dict[str, dict]:
    """recording -> its done.json."""
    return {path.parent.name: json.loads(path.read_text()) for path in out.glob("*/done.json")}


def test_a_detect_task_then_a_smooth_task_as_in_local_processes_and_a_bad_input_reported(cluster, bus_photo_path, models, tmp_path, capsys):
    from handgraph.clients.frontend.sample_clip import load_photo, write_sample_clip

    clip = write_sample_clip(tmp_path / "clip", 3, photo=load_photo())
    videos = [str(v.relative_to(clip.folder)) for v in clip.videos]
    # and a recording whose rig does not name its detections' cameras: a step's own failure, reported
    assert main(["simulate", "--level", "L0", "--frames", "4", "--out", str(tmp_path / "bad")]) == 0
    (tmp_path / "bad" / "rig.toml").write_text(re.sub(r'name = "([^"]+)"', r'name = "other-\1"', (tmp_path / "bad" / "rig.toml").read_text()))
    manifest = clip.folder / "recordings.toml"
    manifest.write_text(
        f'[[recording]]\nname = "clip"\nrig = "{clip.rig.name}"\nvideos = {json.dumps(videos)}\nmethod = "dlt"\nmax_frames = 2\n'
        f'[[recording]]\nname = "bad"\nrig = "{tmp_path}/bad/rig.toml"\ndetections = "{tmp_path}/bad/detections.jsonl"\n'
    )
    for folder, runner in (("processes", ["--jobs", "1"]), ("ray", ["--ray", cluster.address])):
        assert main(["batch", "--manifest", str(manifest), "--out", str(tmp_path / folder), *runner]) == 1
        stdout = capsys.readouterr().out
        assert "2 recordings: 1 done, 0 skipped, 1 failed" in stdout and "smooth: " in stdout and "is not in the rig" in stdout, stdout
    for output in ("detections.jsonl", "poses.jsonl"):
        assert (tmp_path / "ray" / "clip" / output).read_bytes() == (tmp_path / "processes" / "clip" / output).read_bytes(), output
    steps = json.loads((tmp_path / "ray" / "clip" / "done.json").read_text())["steps"]
    assert list(steps) == ["detect", "smooth"] and steps["detect"]["frames"] == steps["smooth"]["frames"] == 2
    workers = {cluster.node_ids["worker-1"], cluster.node_ids["worker-2"]}
    assert {steps["detect"]["node"], steps["smooth"]["node"]} <= workers  # Ray nodes' ids, not the head (no CPU)


def test_a_worker_node_killed_mid_run_loses_nothing(archive, cluster, tmp_path):
    manifest, sequential = archive
    out = tmp_path / "out"
    victim, survivor = cluster.node_ids["worker-2"], cluster.node_ids["worker-1"]
    run = batch_losing_a_node(cluster, manifest, out, node="worker-2")
    assert run.returncode == 0, run.stderr
    assert run.done_at_kill <= RECORDINGS - 2  # the node died mid-run, a recording on each worker
    done = _done(out)
    assert sorted(done) == [f"r{seed}" for seed in range(RECORDINGS)], run.stdout
    for name in done:
        assert (out / name / "poses.jsonl").read_bytes() == (sequential / name / "poses.jsonl").read_bytes(), name
    nodes = {d["steps"]["smooth"]["node"] for d in done.values()}
    assert nodes == {victim, survivor}, nodes  # spread across both workers, the head ran none
    assert not list(out.glob(f"*/.*{PART_SUFFIX}*")), "a temporary file of a lost task was left behind"
    assert f"{RECORDINGS} recordings: {RECORDINGS} done, 0 skipped, 0 failed" in run.stdout
    # Ray's own messages are off our output, summed up under the tables, in full in a log file.
    assert "(raylet)" not in run.stdout + run.stderr, run.stdout
    # Which of Ray's messages about the lost node reach the driver before it disconnects is Ray's
    # timing (one run printed the node's death but not the task's retry, another neither, and
    # then wrote no log): each that does is summed up, in full in the log.
    log_path = out / RAY_MESSAGES_LOG
    log = log_path.read_text() if log_path.exists() else ""
    if "retries remaining" in log:
        assert "Ray retried 1 task whose worker or node was lost" in run.stdout, run.stdout
    if "marked dead" in log:
        assert f"Ray lost node worker-2 ({victim[:12]})" in run.stdout, run.stdout
    table = run.stdout[run.stdout.index("node  "):].splitlines()
    assert sorted(row.split()[0] for row in table[1:]) == sorted(node[:12] for node in nodes), run.stdout
