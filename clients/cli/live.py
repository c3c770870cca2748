"""`handgraph live`: cameras in, 3D hands out while they move (docs/live.md).

Each camera source is read by its own thread; frame sets are grouped by capture time, the
causal front end finds each set's 2D hands, and the 3D estimate runs in-process (an
IncrementalSmoother) or on a server (``--server``). The figures are printed every
``--report-every`` seconds on stderr and once at the end on stdout.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from handgraph.clients.frontend.errors import FrontEndInputError
from handgraph.clients.frontend.model_store import ModelStoreError
from handgraph.clients.frontend.quantize import PRECISIONS
from handgraph.clients.live.causal import HAND_PRECISION as LIVE_HAND_PRECISION
from handgraph.clients.live.causal import warm_up
from handgraph.clients.live.figures import format_figures
from handgraph.clients.live.pipeline import LiveRun, LiveSettings, LocalEstimator, PosesWriter, RemoteEstimator, revisions_path
from handgraph.clients.live.sources import STALL_S, ReplayClock, open_source
from handgraph.clients.liveview import LiveView
from handgraph.estimators.config import EstimatorConfig, load_config
from handgraph.estimators.io import read_rig

from .detect import add_model_arguments, front_end_warnings, front_end_from_args
from .errors import EXIT_UNAVAILABLE, UsageError, flag_usage_error
from .estimate import add_remote_arguments, check_server, connect
from .options import positive_number
from .outputs import check_output

def add_parser(sub) -> None:
    parser = sub.add_parser(
        "live",
        help="live 3D hands from cameras (devices, network streams, or videos played in real time)",
        description=(
            "Read every camera at once, group their frames by capture time, find the 2D hands causally (tracking forward, "
            "re-detecting when a track fails) and estimate 3D hands as the frames come, in-process or on a server "
            "(--server). Overload drops whole frame sets, newest first kept. Ctrl-C ends the run (docs/live.md)."
        ),
    )
    parser.add_argument(
        "--cameras", nargs="+", required=True, metavar="SRC",
        help="one source per camera, in the rig's order: a device (/dev/video0 or an index), a stream URL "
        "(rtsp://, http://; OpenCV's FFmpeg) or a video file",
    )  # fmt: skip
    parser.add_argument("--rig", required=True, help="calibration: anipose/Pose2Sim/caliscope .toml or OpenCV .yaml/.json")
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.add_argument("--out", help="3D poses as they come, one JSON line per frame set (.jsonl); refined frames go to OUT's name + .revisions.jsonl")
    parser.add_argument("--realtime", action="store_true", help="play video files at their own frame rate, as cameras would deliver them")
    parser.add_argument("--loop", action="store_true", help="play video files over and over (with --realtime: a soak run or a demo)")
    parser.add_argument("--fps", type=positive_number, help="the cameras' frame rate for grouping (default: the sources', else 30)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N frame sets")
    parser.add_argument("--duration", type=positive_number, metavar="S", help="stop after S seconds")
    parser.add_argument("--stall-timeout", type=positive_number, default=STALL_S, metavar="S", help=f"reconnect a camera that delivers nothing for S seconds (default: {STALL_S:g})")
    parser.add_argument("--report-every", type=float, default=5.0, metavar="S", help="print the live figures every S seconds on stderr (0: only at the end; default: 5)")
    parser.add_argument("--figures-out", metavar="JSON", help="write the final figures there as JSON")
    parser.add_argument(
        "--view-port", type=int, metavar="PORT",
        help="serve a live view in the browser on this port (0: any free port): each camera's latest frame with its 2D hands, "
        "the 3D hands and the figures",
    )  # fmt: skip
    parser.add_argument(
        "--view-host", default="127.0.0.1",
        help="address the live view listens on (default: 127.0.0.1; the view has no authentication, so open it wider only on a trusted network)",
    )  # fmt: skip
    parser.add_argument("--min-confidence", type=float, default=0.1, help="drop joints less confident than this (default: 0.1)")
    parser.add_argument(
        "--people", type=int, default=1, metavar="N",
        help="find up to N people per view (the offline `detect --people N` pass, forward only) and associate their hands "
        "across views and time in the 3D stage (in-process, or an association session with --server); the output's hands "
        "carry person (default 1: the most confident person, hands left and right)",
    )  # fmt: skip
    parser.add_argument(
        "--views-per-set", type=int, metavar="N",
        help="run the models on N of each frame set's cameras only, taken in turn (round robin), the others left out of "
        "that set as a missing camera's: fewer model calls a set, each view refreshed every C/N sets (default: every camera)",
    )  # fmt: skip
    parser.add_argument("--config", help="estimator configuration, .toml or .json (see EstimatorConfig)")
    add_model_arguments(parser, threads_default="1: the cameras, the front end and the 3D stage share the cores")
    parser.add_argument(
        "--hand-precision", choices=PRECISIONS, default=LIVE_HAND_PRECISION,
        help="MediaPipe's hand model in fp32, or int8 (statically quantised, built and cached on first use; faster on the CPU, "
        f"keypoints a little off fp32's: docs/live.md) (default: {LIVE_HAND_PRECISION}; offline detect is always fp32)",
    )  # fmt: skip
    add_remote_arguments(parser)
    parser.set_defaults(func=run_live)


def _check(args) -> None:
    if args.max_frames is not None and args.max_frames < 1:
        raise UsageError(f"--max-frames must be 1 or more, got {args.max_frames}")
    if not 0.0 <= args.min_confidence <= 1.0:
        raise UsageError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    if args.people < 1:
        raise UsageError(f"--people must be 1 or more, got {args.people}")
    if args.report_every < 0:
        raise UsageError(f"--report-every must be 0 or more, got {args.report_every}")
    if args.view_port is not None and not 0 <= args.view_port <= 65535:
        raise UsageError(f"--view-port must be a port number, 0-65535 (0: any free port), got {args.view_port}")
    if args.out is not None:
        out = Path(args.out)
        if out.suffix.lower() != ".jsonl":
            raise UsageError(f"--out must end in .jsonl (written as the frames come), got {out.name!r}")
        inputs = [args.rig, *args.cameras, args.config, args.person_model, args.pose_model, args.hand_model, args.token_file]
        check_output(out, inputs)
        check_output(revisions_path(out), inputs, option="--out (its revisions)", outputs={"--out": out})
    if args.figures_out is not None:
        check_output(Path(args.figures_out), [args.rig, *args.cameras], option="--figures-out", outputs={"--out": args.out} if args.out else None)
    check_server(args)


def open_view(args) -> LiveView | None:
    """The live view of ``--view-port``, listening (its address said on stderr), or None."""
    if args.view_port is None:
        return None
    try:
        view = LiveView(args.view_host, args.view_port)
    except OSError as error:
        raise UsageError(f"--view-port {args.view_port}: {error}") from None
    print(f"handgraph live: the live view is at {view.url}", file=sys.stderr, flush=True)
    return view


def run_live(args) -> int:
    _check(args)
    rig = read_rig(args.rig, units=args.units)
    if len(args.cameras) != len(rig):
        raise UsageError(f"--cameras: {len(args.cameras)} sources for a rig of {len(rig)} cameras ({', '.join(rig.names)}); give one per camera, in that order")
    config = load_config(args.config) if args.config else EstimatorConfig()
    if args.views_per_set is not None and not 1 <= args.views_per_set <= len(rig):
        raise UsageError(f"--views-per-set must be from 1 to the rig's {len(rig)} cameras, got {args.views_per_set}")
    if args.views_per_set is not None and args.people > 1:
        raise UsageError("--views-per-set applies to the one-person front end; --people N runs every view of every set")
    if args.people > config.max_people:
        raise UsageError(f"--people {args.people}: the estimator follows at most max_people = {config.max_people} people (raise it with --config)")
    try:
        clock = ReplayClock()  # the files replayed play in sync
        openers = [open_source(text, realtime=args.realtime, clock=clock, loop=args.loop) for text in args.cameras]
    except FrontEndInputError as error:
        raise flag_usage_error(error) from None
    client = connect(args) if args.server or args.servers else None
    view = None
    try:
        view = open_view(args)  # first: a busy port is refused before the models load
        with front_end_warnings("live"):
            if args.threads is None:
                # One onnxruntime thread per model: the readers, the front end and the 3D stage
                # share the cores, and pools that spin for them were 3x slower here (0.6-0.8 s
                # against 0.2 s per 4-camera set, docs/live.md).
                args.threads = 1
            try:
                front = front_end_from_args(args, args.hand_precision)  # before the cameras start: loading takes seconds
                warm_up(front)
            except ModelStoreError as error:
                print(f"handgraph live: error: {error}", file=sys.stderr)
                return EXIT_UNAVAILABLE
            settings = LiveSettings(
                period_s=1.0 / args.fps if args.fps else None, max_sets=args.max_frames, duration_s=args.duration,
                report_every_s=args.report_every or None, stall_s=args.stall_timeout, min_confidence=args.min_confidence,
                side_check=not args.no_side_check, people=args.people, views_per_set=args.views_per_set,
            )  # fmt: skip
            writer = PosesWriter(Path(args.out)) if args.out else None
            if client is not None:
                estimator = lambda fitted, figures: RemoteEstimator(client, fitted, config, figures, people=args.people)  # noqa: E731
            else:
                estimator = lambda fitted, figures: LocalEstimator(fitted, config, people=args.people)  # noqa: E731
            run = LiveRun(rig, openers, args.cameras, front, settings, estimator, writer, view=view)
            try:
                figures = run.run()
            except FrontEndInputError as error:
                raise flag_usage_error(error) from None
    finally:
        if client is not None:
            client.close()
        if view is not None:
            view.close()
    print(f"handgraph live: {format_figures(figures)}")
    if args.out:
        print(f"{args.out}: {figures['sets_estimated']} frame sets; {figures['revisions']} revisions")
    if args.figures_out:
        Path(args.figures_out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.figures_out).write_text(json.dumps(figures, indent=2) + "\n")
    return 0
