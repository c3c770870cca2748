"""An archive of recordings through `handgraph batch`: sequential, local processes, Ray, and a
3-node Ray cluster that loses a node, in one run, the outputs checked identical.

    python bench/bench_archive.py                 # 8 recordings of 300 frames (a few minutes)
    python bench/bench_archive.py --no-write      # print only
    python bench/bench_archive.py --detect        # from videos: detect + smooth (20-25 minutes)
    python bench/bench_archive.py --detect --recordings 2 --frames 20 --size 640x360 --no-write  # a quick look

Without --detect the recordings are simulated detections files (`handgraph simulate`, level
--level), so each goes through smooth only (about 6 s a recording on a quiet machine, against
--ray local's fixed cost of about 9 s: docs/archive.md). The same recordings then run:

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
and rewrites its section of docs/benchmarks.md ("An archive on Ray").

--detect measures issue 15's target workload instead: recordings of videos through detect and
smooth, where detection (the MediaPipe models on the CPU, about 77 s per 300-frame 4-camera
recording at 1080p: docs/benchmarks.md "Front end") amortises Ray's fixed cost. It renders
--recordings recordings of --frames frames (:func:`render_archive`: the sample clip's scene, the
man by the bus on a plane swinging in front of --cameras cameras of --size pixels, default 4 at
1920x1080, the HD resolution of the room and ceiling cameras of operating rooms, and the size the
front end's figures are for), once, into a temporary folder that both runs read and that is
removed at the end (at full size about 2 minutes and 320 MB of mp4v). Then the two whole
commands, each a process of its own timed from its start to its exit, one after the other on the
same files:

- `handgraph batch --manifest M --out D1 --jobs 1` (sequential: one worker process);
- `handgraph batch --manifest M --out D2 --ray local --jobs J` (J = --jobs, default one per
  core; the local cluster's start and stop included).

Every recording's manifest entry sets `threads = --threads` (default 1): onnxruntime's intra-op
threads per model of the detect step (`handgraph detect --threads`). Without it detect takes
onnxruntime's default, one thread per core per model, in every worker: the two Ray workers would
then run 2 x 2 threads on 2 cores, and the sequential run would get a second core for its models
that the Ray run's workers cannot have, so neither side would measure what it would with the
setting `live` measured fastest here (one thread per model, docs/benchmarks.md "Live"). Both runs
get the same setting; `--threads 2` measures the sequential run with two.

Both runs' detections.jsonl and poses.jsonl are compared byte for byte, recording by recording.
It prints a table (wall clock, the detect and smooth steps' own seconds from done.json, the
recordings done, the outputs differing, the load average before and after), the speed-up of the whole --ray local
command over the whole sequential one against the target (1.8x), and the --ray local command's
own summary (recordings, and steps by node); it rewrites its own section of docs/benchmarks.md
("An archive on Ray, from videos").

Run it on a quiet machine: --ray local's two workers gain only from cores no other work holds.
In a trial here (4 recordings of 60 frames at 1080p) with another process busy on one of the 2
cores, one detect step alone took 28 s (103 % of a core) and two at once 50 s each (53 % each),
and the --ray local command was 0.77x the sequential one.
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
from handgraph.clients.archive.steps import DETECTIONS, POSES, process_recording  # noqa: E402
from handgraph.clients.archive.manifest import RAY_MESSAGES_LOG  # noqa: E402
from handgraph.clients.cli.main import main as handgraph  # noqa: E402
from handgraph.clients.frontend.sample_clip import SWING, load_photo, render_views, scene_rig, write_video  # noqa: E402
from handgraph.estimators.camera import Rig  # noqa: E402
from handgraph.estimators.io import read_detections, write_rig_toml  # noqa: E402

STEPS = ("smooth",)
DETECT_STEPS = ("detect", "smooth")
VIDEO_FPS = 30.0
PHASE_STEP = 3  # frames of the scene's swing between one recording's first frame and the next's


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


def frame_size(text: str) -> tuple[int, int]:
    """--size's WIDTHxHEIGHT as (width, height) pixels."""
    width, cross, height = text.lower().partition("x")
    if not (cross and width.isdigit() and height.isdigit() and int(width) >= 64 and int(height) >= 64):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, each 64 or more (e.g. 1920x1080), got {text!r}")
    return int(width), int(height)


def render_archive(root: Path, recordings: int, frames: int, cameras: int, size: tuple[int, int], threads: int) -> Path:
    """``recordings`` recordings of videos and their manifest: the sample clip's scene
    (clients/frontend/sample_clip.py) filmed by ``cameras`` cameras of ``size`` (width, height),
    the 1.2 m tall plane filling 90 % of their height at 2.5 m; ``frames`` frames at VIDEO_FPS,
    one rig.toml for all. Each manifest entry has ``threads`` (detect's onnxruntime threads).

    The scene repeats every 2 * SWING frames, so each camera's views of one period are rendered
    once ([2 * SWING] images of [height, width, 3]) and recording r's videos are those views from
    phase PHASE_STEP * r on: the recordings differ (up to 2 * SWING of them), and the rendering
    costs one period per camera; writing the videos is the rest."""
    width, height = size
    rig = scene_rig(cameras, size, focal_px=0.9 * height * 2.5 / 1.2)
    write_rig_toml(rig, root / "rig.toml")
    photo = load_photo()
    period = 2 * SWING
    videos: list[list[str]] = [[] for _ in range(recordings)]
    for camera in rig:  # one camera's period in memory at a time
        views = render_views(photo, Rig((camera,)), period)[0]
        for r in range(recordings):
            (root / f"rec{r}").mkdir(exist_ok=True)
            clip = [views[(PHASE_STEP * r + t) % period] for t in range(frames)]
            videos[r].append(str(write_video(root / f"rec{r}" / f"{camera.name}.mp4", clip, fps=VIDEO_FPS).relative_to(root)))
    tables = [f'[[recording]]\nname = "r{r}"\nrig = "rig.toml"\nvideos = {json.dumps(paths)}\nthreads = {threads}\n' for r, paths in enumerate(videos)]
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


def whole_command(manifest: Path, out: Path, runner: list[str]) -> tuple[float, str]:
    """`handgraph batch` in a process of its own: its seconds from its start to its exit, and
    its stdout (the summary). Its progress bar goes to this process's stderr; a run that does
    not end with status 0 stops the benchmark with its summary."""
    command = [str(Path(sys.executable).with_name("handgraph")), "batch", "--manifest", str(manifest), "--out", str(out), *runner]
    started = time.perf_counter()
    result = subprocess.run(command, stdout=subprocess.PIPE, text=True)
    seconds = time.perf_counter() - started
    if result.returncode != 0:
        sys.exit(f"{' '.join(command)}: exit status {result.returncode}\n{result.stdout}")
    return seconds, result.stdout


def slot_overhead(wall: float, slots: int, outcomes) -> float:
    """Seconds per recording that the CPU slots spent on something else than the steps
    themselves: slots x wall clock, minus the steps' own seconds, over the recordings (an
    upper bound on the runner's overhead: the idle slots of an uneven end count too)."""
    return (wall * slots - sum(o.seconds for o in outcomes)) / len(outcomes)


def load() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def detect_archive(args, command: str) -> str:
    """--detect: the whole sequential and --ray local commands on rendered videos, side by side;
    the section of docs/benchmarks.md."""
    root = Path(tempfile.mkdtemp(prefix="bench-archive-detect-"))
    started = time.perf_counter()
    manifest = render_archive(root, args.recordings, args.frames, args.cameras, args.size, args.threads)
    rendering = time.perf_counter() - started
    print(f"rendered {args.recordings} recordings in {rendering:.1f} s, load {load()}", file=sys.stderr)
    names = [recording.name for recording in read_manifest(manifest)]
    rows = []  # (command, wall seconds, step -> seconds, recordings done, output -> names differing, load averages before, after)
    for run, folder, runner in (
        ("`handgraph batch --jobs 1`", "sequential", ["--jobs", "1"]),
        (f"`handgraph batch --ray local --jobs {args.jobs}`", "ray", ["--ray", "local", "--jobs", str(args.jobs)]),
    ):
        before = load()
        wall, summary = whole_command(manifest, root / folder, runner)
        done = [json.loads((root / folder / name / "done.json").read_text()) for name in names]
        steps = {step: sum(d["steps"][step]["seconds"] for d in done) for step in DETECT_STEPS}
        different = {
            output: [n for n in names if (root / folder / n / output).read_bytes() != (root / "sequential" / n / output).read_bytes()]
            for output in (DETECTIONS, POSES)
        }
        rows.append((run, wall, steps, len(done), different, before, load()))
        print(f"{run}: {wall:.1f} s wall, load {load()}", file=sys.stderr)
    seen = [(read_detections(root / "sequential" / n / DETECTIONS).confidence > 0).any(axis=-1).mean() for n in names]
    shutil.rmtree(root)

    (_, sequential, sequential_steps, *_), (_, ray, *_) = rows
    speed_up = sequential / ray
    width, height = args.size
    lines = [
        "## An archive on Ray, from videos: detect and smooth, the whole commands",
        "",
        f"`{command}` on {machine()}, {os.cpu_count()} cores shared with other work. {args.recordings} recordings of "
        f"{args.frames} frames, {args.cameras} cameras of {width}x{height} at {VIDEO_FPS:.0f} fps (mp4v): the sample clip's "
        f"scene (the man by the bus on a plane swinging in front of the cameras), each recording from another phase of "
        f"the swing; rendered once ({rendering:.1f} s, before and outside the runs) and read by both. Every recording "
        f"through detect (threads = {args.threads}: onnxruntime threads per model, in both runs) and smooth (batch). "
        "Each command a process of its own, timed from its start to its exit (Python's start, the imports, for --ray "
        "the local cluster's start and stop); its detections.jsonl and poses.jsonl compared byte for byte with the "
        "sequential run's. Load average (1, 5, 15 min) before and after each run: the Ray run's two workers only "
        "gain where both cores are free.",
        "",
        "| command | wall s | detect s | smooth s | recordings done | detections differing | poses differing | load before | load after |",
        "|---|---|---|---|---|---|---|---|---|",
        *(
            f"| {run} | {wall:.1f} | {steps['detect']:.1f} | {steps['smooth']:.1f} | {done} | {len(different[DETECTIONS])} | "
            f"{len(different[POSES])} | {before} | {after} |"
            for run, wall, steps, done, different, before, after in rows
        ),
        "",
        f"Speed-up of the whole `--ray local` command over the whole sequential one: **{speed_up:.2f}x** (target 1.8x: "
        f"{'met' if speed_up >= 1.8 else 'missed'}). Steps' own seconds per recording in the sequential run: "
        f"{sum(sequential_steps.values()) / args.recordings:.1f} (detect and smooth); views with a hand (frames x cameras x "
        f"hand slots with a keypoint): {100 * sum(seen) / len(seen):.0f} %. The --ray local command's summary:",
        "",
        "```",
        summary.strip(),
        "```",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recordings", type=int, default=8)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--level", default="L0", help="the simulation's level (default L0: one surgeon, mostly static)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes and Ray local CPUs (default: one per core)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    detect = parser.add_argument_group("--detect", "recordings of videos through detect and smooth, the whole commands side by side")
    detect.add_argument("--detect", action="store_true", help="render videos and run them through detect and smooth (see above)")
    detect.add_argument("--cameras", type=int, default=4, help="cameras per recording (default 4)")
    detect.add_argument("--size", type=frame_size, default=(1920, 1080), metavar="WxH", help="each camera's frame size (default 1920x1080)")
    detect.add_argument("--threads", type=int, default=1, help="onnxruntime threads per model of the detect step, both runs (default 1)")
    args = parser.parse_args()
    for option, least in (("recordings", 1), ("frames", 1), ("jobs", 1), ("cameras", 2), ("threads", 1)):
        if getattr(args, option) < least:
            parser.error(f"--{option} must be {least} or more, got {getattr(args, option)}")
    command = command_line()
    if args.detect:
        section = detect_archive(args, command)
        print(section)
        if not args.no_write:
            write_section("bench_archive_detect", section)
        return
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
        wall, _ = whole_command(manifest, root / folder, runner)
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
        f"under the tables (in full in OUT/{RAY_MESSAGES_LOG}); the run "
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
