"""An archive of recordings through `handgraph batch`: sequential, local processes, Ray, and a
3-node Ray cluster that loses a node, in one run, the outputs checked identical.

    python bench/bench_archive.py                 # 8 recordings of 300 frames (a few minutes)
    python bench/bench_archive.py --no-write      # print only

The recordings are simulated detections files (`handgraph simulate`, level --level), so each goes
through smooth only: detection from videos runs the MediaPipe models on the CPU at tens of ms an
image (3.9 frames/s for 4 cameras at 1080p, bench_frontend.py: about 77 s per 300-frame recording,
so 8 of them take 10 minutes sequentially here), and the real recording in shared/data has its
detections but no videos. The same recordings then run:

- sequential: :func:`process_recording` one after the other in this process, as a loop of
  `handgraph smooth` would;
- processes: `run_archive` with --jobs CPUs (local worker processes);
- Ray local: a local Ray cluster of --jobs CPUs (`connected`); the tasks alone once one worker
  process per CPU has started and made its imports, and each fixed cost around them timed on its
  own (import ray, ray.init, the workers' start and imports, the stop: :func:`ray_breakdown`);
  the scheduling overhead per recording (:func:`slot_overhead`) beside the local processes';
- whole commands: `handgraph batch --jobs 1` (sequential, one worker process) and
  `handgraph batch --ray local`, each a process of its own timed from its start to its exit
  (Python's start, the imports, Ray's start and stop included);
- lost node: `handgraph batch --ray` on a LocalCluster (a head without CPUs and two worker nodes
  of one CPU each, each its own `ray start`), worker-2 killed while it runs a recording
  (`batch_losing_a_node`).

Each run writes into a fresh folder; every poses.jsonl is compared with the sequential run's. The
machine is shared: the load average (`uptime`) is printed beside the figures. It prints a table
and rewrites its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.clients.archive.local_cluster import LocalCluster, batch_losing_a_node  # noqa: E402
from handgraph.clients.archive.manifest import read_manifest  # noqa: E402
from handgraph.clients.archive.ray_runner import connected, import_ray, run_chains  # noqa: E402
from handgraph.clients.archive.runner import run_archive  # noqa: E402
from handgraph.clients.archive.steps import POSES, process_recording  # noqa: E402
from handgraph.clients.cli.batch import RAY_LOG  # noqa: E402
from handgraph.clients.cli.main import main as handgraph  # noqa: E402

STEPS = ("smooth",)


def simulate_archive(root: Path, recordings: int, frames: int, level: str) -> Path:
    """``recordings`` simulated recordings (seeds 0..) and their manifest."""
    tables = []
    for seed in range(recordings):
        folder = root / f"rec{seed}"
        assert handgraph(["simulate", "--level", level, "--frames", str(frames), "--seed", str(seed), "--out", str(folder)]) == 0
        tables.append(f'[[recording]]\nname = "r{seed}"\nrig = "{folder}/rig.toml"\ndetections = "{folder}/detections.jsonl"\n')
    manifest = root / "recordings.toml"
    manifest.write_text("\n".join(tables))
    return manifest


def _import_handgraph() -> None:
    """On a Ray worker: the imports (handgraph, GTSAM) its first step would otherwise pay."""
    import handgraph.clients.cli.main  # noqa: F401


def ray_breakdown(recordings, out: Path, jobs: int) -> tuple[dict[str, float], float, list]:
    """A --ray local run with each of its parts timed: seconds by part, the whole, the outcomes."""
    started = time.perf_counter()
    import_ray()
    parts = {"import ray (driver)": time.perf_counter() - started}
    mark = time.perf_counter()
    with connected("local", jobs) as ray:
        parts["ray.init: the local cluster's processes"] = time.perf_counter() - mark
        mark = time.perf_counter()
        warm_up = ray.remote(num_cpus=1)(_import_handgraph)
        ray.get([warm_up.remote() for _ in range(jobs)])  # one worker process per CPU, its imports done
        parts["workers' start and imports (one per CPU, at once)"] = time.perf_counter() - mark
        mark = time.perf_counter()
        outcomes = run_chains(ray, recordings, out, STEPS)
        parts["tasks"] = time.perf_counter() - mark
        mark = time.perf_counter()
    parts["ray.shutdown"] = time.perf_counter() - mark
    return parts, time.perf_counter() - started, outcomes


def whole_command(manifest: Path, out: Path, runner: list[str]) -> float:
    """Seconds of `handgraph batch` in a process of its own, from its start to its exit."""
    command = [str(Path(sys.executable).with_name("handgraph")), "batch", "--manifest", str(manifest), "--out", str(out), *runner]
    started = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def slot_overhead(wall: float, slots: int, outcomes) -> float:
    """Seconds per recording that the CPU slots spent on something else than the steps
    themselves: slots x wall clock, minus the steps' own seconds, over the recordings (an
    upper bound on the runner's overhead: the idle slots of an uneven end count too)."""
    return (wall * slots - sum(o.seconds for o in outcomes)) / len(outcomes)


def load() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recordings", type=int, default=8)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--level", default="L0", help="the simulation's level (default L0: one surgeon, mostly static)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes and Ray local CPUs (default: one per core)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    command = command_line()
    root = Path(tempfile.mkdtemp(prefix="bench-archive-"))
    manifest = simulate_archive(root, args.recordings, args.frames, args.level)
    recordings = read_manifest(manifest)
    rows = []  # (run, wall seconds, step seconds, outcome statuses, load average after)

    def record(run: str, out: Path, wall: float, outcomes) -> None:
        steps = sum(o.seconds for o in outcomes)
        different = [o.name for o in outcomes if (out / o.name / POSES).read_bytes() != (root / "sequential" / o.name / POSES).read_bytes()]
        rows.append((run, wall, steps, sorted({o.status for o in outcomes}), different, load()))
        print(f"{run}: {wall:.1f} s wall, {steps:.1f} s of steps, load {load()}", file=sys.stderr)

    started = time.perf_counter()
    outcomes = [process_recording(recording, root / "sequential", STEPS) for recording in recordings]
    record("sequential (one process)", root / "sequential", time.perf_counter() - started, outcomes)

    started = time.perf_counter()
    outcomes = run_archive(recordings, root / "processes", STEPS, args.jobs)
    record(f"local processes (--jobs {args.jobs})", root / "processes", time.perf_counter() - started, outcomes)
    overheads = {"processes": slot_overhead(rows[-1][1], args.jobs, outcomes)}

    parts, whole, outcomes = ray_breakdown(recordings, root / "ray", args.jobs)
    record(f"--ray local ({args.jobs} CPUs), workers warm: the tasks alone", root / "ray", parts["tasks"], outcomes)
    rows.append((f"--ray local ({args.jobs} CPUs), whole: import ray, the cluster's start, workers' imports, tasks, stop", whole, *rows[-1][2:]))
    overheads["ray"] = slot_overhead(parts["tasks"], args.jobs, outcomes)

    # The two commands a user would run, each a process of its own (outputs compared too).
    commands = {}
    for run, folder, runner in (("sequential", "cmd-sequential", ["--jobs", "1"]), ("ray", "cmd-ray", ["--ray", "local", "--jobs", str(args.jobs)])):
        wall = whole_command(manifest, root / folder, runner)
        done = [json.loads(p.read_text()) for p in sorted((root / folder).glob("*/done.json"))]
        different = [r.name for r in recordings if (root / folder / r.name / POSES).read_bytes() != (root / "sequential" / r.name / POSES).read_bytes()]
        commands[run] = (wall, sum(d["seconds"] for d in done), len(done), different, load())

    with LocalCluster(workers=2, cpus=1) as cluster:
        lost = batch_losing_a_node(cluster, manifest, root / "lost-node")
        ids = cluster.node_ids
    done = {p.parent.name: json.loads(p.read_text()) for p in (root / "lost-node").glob("*/done.json")}
    names = {node_id: name for name, node_id in ids.items()}
    spread = {name: sum(names[d["steps"]["smooth"]["node"]] == name for d in done.values()) for name in ("worker-1", "worker-2")}
    different = [n for n in done if (root / "lost-node" / n / POSES).read_bytes() != (root / "sequential" / n / POSES).read_bytes()]
    steps = sum(d["seconds"] for d in done.values())
    status = ["done"] if len(done) == len(recordings) and lost.returncode == 0 else [f"exit {lost.returncode}, {len(done)} done"]
    rows.append(("3-node cluster, worker-2 killed mid-run", lost.seconds, steps, status, different, load()))

    sequential = rows[0][1]
    lines = [
        "## An archive on Ray: sequential, processes, Ray local, a node lost",
        "",
        f"`{command}` on {machine()}, {os.cpu_count()} cores shared with other work. "
        f"{args.recordings} simulated recordings ({args.level}) of {args.frames} frames from detections files, "
        "through smooth (bench/bench_archive.py's docstring says why not detect). Every run's poses.jsonl "
        "compared byte for byte with the sequential run's. Load average (1, 5, 15 min) after each run.",
        "",
        "| run | wall s | steps' own s | speed-up over sequential | outcomes | outputs differing | load average |",
        "|---|---|---|---|---|---|---|",
    ]
    for run, wall, steps, statuses, different, average in rows:
        lines.append(f"| {run} | {wall:.1f} | {steps:.1f} | {sequential / wall:.2f}x | {', '.join(statuses)} | {len(different)} | {average} |")
    lines += [
        "",
        f"Scheduling overhead per recording ({args.jobs} CPU slots x wall clock, minus the steps' own seconds, over "
        f"{args.recordings} recordings; the idle slot of an uneven end counts too): --ray local with warm workers "
        f"**{overheads['ray']:.2f} s** (target under 0.5 s: {'met' if overheads['ray'] < 0.5 else 'missed'}), local processes "
        f"{overheads['processes']:.2f} s; the workers' start and imports are the difference between the two Ray rows. "
        f"Speed-up of --ray local over sequential, warm workers: **{sequential / rows[2][1]:.2f}x**, whole: "
        f"{sequential / rows[3][1]:.2f}x (target 1.8x).",
        "",
        "The whole --ray local run above, part by part (seconds, one run):",
        "",
        "| part | s |",
        "|---|---|",
        *(f"| {part} | {seconds:.2f} |" for part, seconds in parts.items()),
        f"| **fixed cost (all but the tasks)** | **{whole - parts['tasks']:.2f}** |",
        "",
        "The two commands a user runs, each a process of its own from its start to its exit (Python's start, the "
        "imports, for --ray Ray's start and stop):",
        "",
        "| command | wall s | steps' own s | recordings done | outputs differing | load average |",
        "|---|---|---|---|---|---|",
        *(
            f"| `handgraph batch {'--jobs 1' if run == 'sequential' else f'--ray local --jobs {args.jobs}'}` | {wall:.1f} | {steps:.1f} | {done} | {len(different)} | {average} |"
            for run, (wall, steps, done, different, average) in commands.items()
        ),
        "",
        f"Speed-up of the whole `--ray local` command over the whole sequential one: **{commands['sequential'][0] / commands['ray'][0]:.2f}x** "
        "(target 1.8x).",
        "",
        f"Lost node: worker-2 killed while it ran a recording (it had finished one, and both workers held one); "
        f"{lost.done_at_kill} of {args.recordings} recordings had their done.json then; Ray's own messages summed up "
        f"under the tables (in full in OUT/{RAY_LOG}); the run "
        f"ended with exit status {lost.returncode}, {len(done)} recordings done, {len(different)} outputs differing from the "
        f"sequential run; recordings by node (smooth step): worker-1 {spread['worker-1']}, worker-2 {spread['worker-2']} "
        "(the head has no CPU). The run's summary:",
        "",
        "```",
        lost.stdout.strip(),
        "```",
    ]
    section = "\n".join(lines)
    shutil.rmtree(root)
    print(section)
    if not args.no_write:
        write_section("bench_archive", section)


if __name__ == "__main__":
    main()
