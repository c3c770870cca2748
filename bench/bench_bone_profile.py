"""The hand profile without the noise's lengthening, against the plain median (issue 14 item 2:
the hand-shape means' intervals under-cover because every learnt bone is a little long).

    python bench/bench_bone_profile.py                               # L0-L5, seeds 0-2, 150 frames
    python bench/bench_bone_profile.py --levels L1 --seeds 0 --no-write

Batch and incremental take each hand's bone lengths and palm distances from the robust DLT:
per joint pair the median over frames of its distance, which the triangulation's noise makes
s^2 / L long (prepare.noise_lengthening_removed). For each recording (on L3-L5 the detections
associated first, as estimate() does) the bench computes both rules from the same
triangulation: ``old``, the plain median (prepare.pair_medians, the short pairs filled from the
defaults as before), and ``new``, estimate_hand_profiles' (the median less the lengthening), and
reports:
- each profile's error against the truth's lengths (the mean over frames of the true hand's
  distances; on L3-L5 each hand slot's true hand is the one its estimated track is matched to
  in most frames), bones and palm pairs, mean and rms (mm);
- the learnt bone sigmas (shape_noise.hand_shape_sigmas) about each profile: the median and
  the largest ratio new / old;
- batch's estimate with each: joint error (MPJPE, mm), its bones' mean length error (mm, over
  every frame's joints) and the hand-shape metrics' median |v - t| against the truth's
  (grip_aperture_mean in mm, flexion_mean in degrees, each hand over the whole recording). The
  two rules run through EstimatorConfig.bone_lengths (a fixed profile, its palm distances from
  the hand model), so that only the bones differ; ``new, learnt palms`` is estimate() as it
  ships (the new rule's bones and palm distances both learnt).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from bench_kinematics import on_true_hands, track_votes  # noqa: E402
from bench_kinematics_coverage import whole_recording  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.kinematics import KinematicsConfig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.multiperson import assign_detections, config_for_hands, needs_association  # noqa: E402
from handgraph.estimators.prepare import (  # noqa: E402
    _default_palm_distances, _pair_samples, estimate_hand_profiles, lengths_or_defaults, pair_medians,
    prepare_observations, triangulate_observations,
)  # fmt: skip
from handgraph.estimators.shape_noise import choose_profile_samples, hand_shape_sigmas  # noqa: E402
from handgraph.estimators.simulation import simulate_operating_room  # noqa: E402
from handgraph.estimators.skeleton import BONES, DEFAULT_BONE_LENGTHS, NUM_JOINTS, PALM_PAIRS, pair_distances  # noqa: E402

VALUES_ONLY = KinematicsConfig(resamples=0)
RULES = ("old", "new")
ESTIMATES = ("old", "new", "new, learnt palms")
SHAPE_METRICS = ("grip_aperture_mean", "flexion_mean")
SHAPE_UNITS = {"grip_aperture_mean": ("mm", 1e3), "flexion_mean": ("deg", 180.0 / np.pi)}


def plain_profiles(tri, hands, config: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """[H, 20], [H, 6]: the profile's rule before the correction, each pair's plain median over
    the frames estimate_hand_profiles takes (the short pairs from the defaults, scaled)."""
    profiles = []
    for pairs in (BONES, PALM_PAIRS):
        out = np.zeros((len(hands), len(pairs)))
        for h, slot in enumerate(hands):
            defaults = DEFAULT_BONE_LENGTHS if pairs is BONES else _default_palm_distances(slot.side)
            samples, both, strong = _pair_samples(tri.points[:, h], tri.valid[:, h], tri.views[:, h], pairs)
            medians, counts = pair_medians(samples, choose_profile_samples(both, strong, config.min_bone_samples))
            out[h] = lengths_or_defaults(medians, counts >= config.min_bone_samples, defaults)
        profiles.append(out)
    return profiles[0], profiles[1]


def true_lengths(truth, pairs: np.ndarray) -> np.ndarray:
    """[Ht, P] each true hand's mean distance of each pair over the frames it is whole in."""
    lengths = np.full((len(truth.hands), len(pairs)), np.nan)
    for k in range(len(truth.hands)):
        whole = truth.valid[:, k].all(axis=-1)
        if whole.any():
            lengths[k] = pair_distances(truth.joints[whole, k], pairs).mean(axis=0)
    return lengths


def estimate_errors(poses, truth) -> tuple[float, float, dict[str, list[float]]]:
    """(MPJPE mm, the bones' mean length error mm, {shape metric: [|v - t|] per hand and point})
    of an estimate on the truth's hand slots."""
    on_truth = on_true_hands(poses, truth)
    both = on_truth.valid & truth.valid
    mpjpe = float(np.linalg.norm(on_truth.joints - truth.joints, axis=-1)[both].mean() * 1e3)
    bone_error = pair_distances(on_truth.joints, BONES) - pair_distances(truth.joints, BONES)  # [T, H, 20]
    bone_ok = both[..., BONES[:, 0]] & both[..., BONES[:, 1]]
    values, true_values = whole_recording(on_truth, VALUES_ONLY), whole_recording(truth, VALUES_ONLY)
    shape = {metric: [] for metric in SHAPE_METRICS}
    for key, (value, *_) in values.items():
        t = true_values.get(key, (np.nan,))[0]
        if key[3] in SHAPE_METRICS and np.isfinite(value) and np.isfinite(t):
            shape[key[3]].append(abs(value - t) * SHAPE_UNITS[key[3]][1])
    return mpjpe, float(bone_error[bone_ok].mean() * 1e3), shape


def recording(level: str, frames: int, seed: int) -> dict:
    """One simulated recording's figures: {"profile": {rule: {"bones"/"palms": [errors m]}},
    "sigma_ratio": [new / old], "estimate": {estimate: (mpjpe, bone error, shape)}}."""
    seq = simulate_operating_room(level, frames, seed=seed)
    truth = seq.truth_poses()
    config, detections = EstimatorConfig(), seq.detections
    if needs_association(detections, config):  # as estimate() does
        detections = assign_detections(seq.rig, detections, config)
        config = config_for_hands(config, len(detections.hands)).replace(association="auto")
    observations = prepare_observations(seq.rig, detections, config)
    tri = triangulate_observations(seq.rig, observations.pixels, observations.confidence, config)
    profiles = {
        "old": plain_profiles(tri, detections.hands, config),
        "new": estimate_hand_profiles(tri.points, tri.valid, tri.views, detections.hands, config),
    }
    sigmas = {
        rule: hand_shape_sigmas(seq.rig, observations.pixels, observations.confidence, tri, *profiles[rule], config)
        for rule in RULES
    }  # fmt: skip
    found = {
        "old": estimate(seq.rig, detections, "batch", config.replace(bone_lengths=profiles["old"][0].tolist())),
        "new": estimate(seq.rig, detections, "batch", config.replace(bone_lengths=profiles["new"][0].tolist())),
        "new, learnt palms": estimate(seq.rig, detections, "batch", config),
    }
    # Each slot's true hand: on L0-L2 the slots are the truth's; on L3-L5 the association's tracks.
    votes = track_votes(found["new, learnt palms"], truth)
    owner = np.where(votes.max(axis=1) > 0, votes.argmax(axis=1), -1)
    profile_errors = {rule: {"bones": [], "palms": []} for rule in RULES}
    for name, pairs, index in (("bones", BONES, 0), ("palms", PALM_PAIRS, 1)):
        truth_lengths = true_lengths(truth, pairs)
        for rule in RULES:
            for h, k in enumerate(owner):
                if k >= 0:
                    profile_errors[rule][name].extend(profiles[rule][index][h] - truth_lengths[k])
    return {
        "profile": profile_errors,
        "sigma_ratio": np.concatenate([(sigmas["new"][i] / sigmas["old"][i]).ravel() for i in range(2)]),
        "estimate": {name: estimate_errors(poses, truth) for name, poses in found.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", choices=[f"L{i}" for i in range(6)], default=[f"L{i}" for i in range(6)])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    if args.frames < 3:
        parser.error(f"--frames must be at least 3, got {args.frames}")
    results = {}
    for level in args.levels:
        for seed in args.seeds:
            results[level, seed] = recording(level, args.frames, seed)
            print(f"  {level} seed {seed} done", file=sys.stderr)

    def mm(values) -> str:
        values = np.asarray(values) * 1e3
        return f"{values.mean():+.3f} / {np.sqrt(np.mean(values**2)):.3f}" if len(values) else "n/a"

    profile_lines = [
        "| level | bones old: mean / rms | bones new | palms old | palms new | bone and palm sigmas new/old: median, largest \\|ratio - 1\\| |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    estimate_lines = [
        "| level | estimate | MPJPE | bones' mean length error | grip_aperture_mean median \\|v - t\\| (mm) | flexion_mean median \\|v - t\\| (deg) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for level in args.levels:
        runs = [results[level, seed] for seed in args.seeds]
        cells = [mm([e for r in runs for e in r["profile"][rule][name]]) for name in ("bones", "palms") for rule in RULES]
        ratios = np.concatenate([r["sigma_ratio"] for r in runs])
        profile_lines.append(f"| {level} | " + " | ".join(cells) + f" | {np.median(ratios):.4f}, {np.max(np.abs(ratios - 1)):.4f} |")
        for name in ESTIMATES:
            figures = [r["estimate"][name] for r in runs]
            shape = {m: [v for f in figures for v in f[2][m]] for m in SHAPE_METRICS}
            estimate_lines.append(
                f"| {level} | {name} | {np.mean([f[0] for f in figures]):.3f} | {np.mean([f[1] for f in figures]):+.3f} | "
                + " | ".join(f"{np.median(shape[m]):.3f}" if shape[m] else "n/a" for m in SHAPE_METRICS) + " |"
            )
    body = "\n".join(
        [
            "## The hand profile without the noise's lengthening",
            "",
            f"`{command_line()}` ({machine()}; {args.frames} frames, seeds {', '.join(map(str, args.seeds))}; both rules "
            "from the same triangulation of each recording, bench/bench_bone_profile.py's docstring). The profile: its "
            "lengths minus the truth's (mm), mean / rms over every hand slot's pairs; the learnt sigmas about each profile.",
            "",
            *profile_lines,
            "",
            "Batch's estimate with each rule's bones (a fixed profile, palm distances from the hand model), and as it ships "
            "(new, learnt palms). MPJPE and the bones' mean length error (estimate minus truth, every frame's bones) in mm, "
            "mean over seeds; the hand-shape metrics over each hand's whole recording, median over hands, points and seeds.",
            "",
            *estimate_lines,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bone-profile", body)


if __name__ == "__main__":
    main()
