"""`handgraph simulate`: write a simulated operating-room recording with its ground truth."""

from __future__ import annotations

import tomllib

from handgraph.estimators.simulation import LEVELS, level, simulate_operating_room, write_sequence

from .errors import UsageError
from .outputs import check_output


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "simulate",
        help="simulate an operating-room recording at a complexity level, with ground truth",
        description=(
            "Simulate a surgeon's two hands (L0-L2) or a crew of up to three people (L3-L5) filmed by "
            "12 GoPro-class 4K cameras, with a realistic 2D detector error model (docs/simulation.md). "
            "Writes rig.toml, detections.jsonl (L3-L5: without identities), truth.jsonl (3D, L3-L5: "
            "each hand with its person), truth_2d.jsonl and scene.json."
        ),
    )
    parser.add_argument("--level", choices=sorted(LEVELS), default="L1", help="complexity level (default L1)")
    parser.add_argument("--frames", type=int, default=300, help="frames at 30 fps (default 300)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--distortion", action="store_true", help="give the cameras wide-angle lens distortion")
    parser.add_argument(
        "--model", help="TOML with [scene], [detector] (and for L3-L5 [crew]) overrides of the level's parameters"
    )
    parser.add_argument("--out", required=True, help="output folder (created; files of the same names are replaced)")
    parser.set_defaults(func=run)


def run(args) -> int:
    if args.frames < 2:
        raise UsageError(f"--frames must be at least 2, got {args.frames}")
    out = check_output(args.out, [args.model], kind="folder")
    try:
        spec = level(args.level, args.model)
    except tomllib.TOMLDecodeError as error:
        raise UsageError(f"--model {args.model}: not valid TOML ({error})") from None
    except ValueError as error:  # level()'s check of the --model file's sections and fields, naming the file
        raise UsageError(str(error)) from None
    sequence = simulate_operating_room(spec, args.frames, seed=args.seed, distortion=args.distortion)
    paths = write_sequence(sequence, out)
    info = sequence.info
    people = f"{info['people']} people, " if "people" in info else ""
    print(
        f"{args.out}: {args.level} ({spec.description}), {people}{args.frames} frames; "
        f"{info['hidden_share'] * 100:.0f}% of joint views occluded, {info['observed_share'] * 100:.0f}% detected; "
        f"wrist speed median {info['wrist_speed_p50_mps']:.2f} m/s, max {info['wrist_speed_max_mps']:.2f} m/s; "
        f"wrote {', '.join(p.name for p in paths.values())}"
    )
    return 0
