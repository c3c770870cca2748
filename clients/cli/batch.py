"""`handgraph batch`: every recording of a manifest through detect and smooth, in local worker
processes or as a chain of Ray tasks per recording (--ray), resumable (clients/archive/,
docs/archive.md).

A mistake in the manifest is one line and exit status 2 before any work; a recording that fails
is a row of the summary table, the others go on, and the exit status is then 1.
"""

from __future__ import annotations

import os
import time

from handgraph.clients.archive.manifest import RAY_MESSAGES_LOG, STEPS, read_manifest
from handgraph.clients.archive.ray_runner import RayMissing, import_ray, run_archive_on_ray
from handgraph.clients.archive.runner import node_table, run_archive, summary_table

from .errors import EXIT_FAILED_RECORDINGS, UsageError
from .outputs import check_output


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "batch",
        help="an archive of recordings through detect and smooth, resumable",
        description=(
            "Run every recording of a manifest (docs/archive.md) through handgraph detect (where it has videos) and "
            "handgraph smooth, into OUT/<name>/, in local worker processes. A rerun skips the recordings whose "
            "OUT/<name>/done.json matches their inputs and options."
        ),
    )
    parser.add_argument("--manifest", required=True, help="the recordings: a TOML file of [[recording]] tables")
    parser.add_argument("--out", required=True, help="output folder: one folder per recording (created)")
    parser.add_argument("--steps", default=",".join(STEPS), help=f"comma-separated steps to run (default: {','.join(STEPS)})")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes, or --ray local's CPUs (default: one per core)")
    parser.add_argument(
        "--ray",
        metavar="local|auto|ADDRESS",
        help="run each recording's steps as Ray tasks, one per step (detect on a GPU where the cluster has one): on a "
        "local Ray cluster started for the run, the cluster this machine is part of, or the cluster at ADDRESS (needs "
        "the extra: pip install 'handgraph[cluster]')",
    )
    parser.set_defaults(func=run)


def _steps(text: str) -> tuple[str, ...]:
    given = [step.strip() for step in text.split(",") if step.strip()]
    unknown = [step for step in given if step not in STEPS]
    if unknown or not given:
        raise UsageError(f"--steps must be a comma-separated list of {', '.join(STEPS)}, got {text!r}")
    return tuple(step for step in STEPS if step in given)  # in the chain's order


def run(args) -> int:
    steps = _steps(args.steps)
    if args.jobs < 1:
        raise UsageError(f"--jobs must be 1 or more, got {args.jobs}")
    if args.ray is not None:
        try:
            import_ray()
        except RayMissing as error:
            raise UsageError(f"--ray {args.ray}: {error}") from None
    out = check_output(args.out, [args.manifest], kind="folder")
    recordings = read_manifest(args.manifest)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    messages = None
    if args.ray is None:
        outcomes = run_archive(recordings, out.resolve(), steps, args.jobs)
    else:
        outcomes, messages = run_archive_on_ray(recordings, out.resolve(), steps, args.ray, args.jobs)
    wall = time.perf_counter() - started
    print(summary_table(outcomes))
    if messages is not None and (lines := messages.summary()):
        log = out / RAY_MESSAGES_LOG
        with open(log, "a", encoding="utf-8") as stream:  # each run's messages after the earlier runs'
            stream.write(messages.text)
        print("; ".join(lines) + f" (in full: {log})")
    frames = sum(o.frames for o in outcomes if o.status == "done")
    where = f"{args.jobs} jobs" if args.ray is None else f"Ray ({args.ray})"
    print(f"{wall:.1f} s wall clock with {where} ({frames / wall:.1f} frames/s overall)")
    if nodes := node_table(outcomes, wall):
        print(nodes)
    return EXIT_FAILED_RECORDINGS if any(o.status == "failed" for o in outcomes) else 0
