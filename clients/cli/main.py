"""The `handgraph` command line: the parser, built from each command's module, and how it fails.

Every subcommand reports a bad input (:data:`.errors.INPUT_ERRORS`, or an input file that does
not exist) as one line on stderr and exits with status 2, and a refusal of the server with
status 1; the estimation itself shows a progress bar on stderr and a short summary on stdout.
"""

from __future__ import annotations

import argparse
import sys

from handgraph.clients import installed_version
from handgraph.clients.client import ServiceError

from . import batch, demo, detect, evaluate, import_caliscope, import_openpose, kinematics, live, models, render, report, sample_clip, serve, simulate, smooth
from .errors import EXIT_INTERRUPTED, EXIT_REMOTE, EXIT_USAGE, INPUT_ERRORS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handgraph",
        description="Multi-view 3D hand pose estimation with GTSAM factor graphs.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {installed_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    smooth.add_parser(sub)
    import_caliscope.add_parser(sub)
    import_openpose.add_parser(sub)
    demo.add_parser(sub)
    simulate.add_parser(sub)
    evaluate.add_parser(sub)
    kinematics.add_parser(sub)
    report.add_parser(sub)
    serve.add_parser(sub)
    detect.add_parsers(sub)
    live.add_parser(sub)
    render.add_parser(sub)
    models.add_parser(sub)
    sample_clip.add_parser(sub)
    batch.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except INPUT_ERRORS as error:
        print(f"handgraph {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except FileNotFoundError as error:  # an input file: named by the error where it has the name
        print(f"handgraph {args.command}: error: {f'{error.filename}: no such file' if error.filename else error}", file=sys.stderr)
        return EXIT_USAGE
    except ServiceError as error:
        print(f"handgraph {args.command}: {error}", file=sys.stderr)
        return EXIT_REMOTE
    except KeyboardInterrupt:
        print(f"handgraph {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
