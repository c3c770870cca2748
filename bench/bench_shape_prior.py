"""The bone-length and palm priors' strength: learnt from the data against fixed values (issue 12,
deliverable 2).

Batch, with its learnt motion noise (the default), on the scenes of bench_motion_noise.py (L0-L2
at half, their own and twice their speed, and the detector variants) and on scenes whose bones
are not rigid (``SceneModel.bone_variation``: a real detector's joint centres stretch a hand's
bones by a few per cent), with ``bone_sigma`` and ``palm_sigma`` both at each fixed value of a
sweep and both null (learnt per hand and pair: shape_noise.py). Then the real caliscope
recording's held-out-camera error (bench_single_view.py's) and bone spread (bench_eval.py's) for
each, and where the learner's persistent part comes from there (:func:`camera_halves`). It
prints, and writes to docs/benchmarks.md, the MPJPE of each, the learnt sigmas, and learnt
against the best fixed value and against the old default (4 mm).

    python bench/bench_shape_prior.py --frames 150
    python bench/bench_shape_prior.py --real-only   # the real recording's part alone (no write)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_eval import bone_spread_mm  # noqa: E402
from bench_motion_noise import SPEEDS, mpjpe_mm, scenes  # noqa: E402
from bench_single_view import CALISCOPE, held_out  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import DEFAULT_BONE_SIGMA, DEFAULT_SIGMA_ACCELERATION, EstimatorConfig  # noqa: E402
from handgraph.estimators.io import read_caliscope_holistic, read_rig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.prepare import estimate_hand_profiles, prepare_observations, triangulate_observations  # noqa: E402
from handgraph.estimators.shape_noise import _MAD_TO_SIGMA, TRIM_SIGMAS, hand_shape_sigmas, profile_samples, variation_and_noise  # noqa: E402
from handgraph.estimators.skeleton import BONES, pair_distances  # noqa: E402
from handgraph.estimators.simulation import level, simulate_operating_room  # noqa: E402

SIGMAS_MM = (2.0, 4.0, 8.0)
OLD_DEFAULT_MM = DEFAULT_BONE_SIGMA * 1000
# Scenes whose bones vary (at the level's speed and detector): name, level, bone_variation.
BONE_VARIANTS = (("L1 bones 3%", "L1", 0.03), ("L1 bones 6%", "L1", 0.06), ("L2 bones 3%", "L2", 0.03))
TARGET = 1.05  # learnt within 5% of the best fixed value


def all_scenes(frames: int, seed: int):
    yield from scenes(("L0", "L1", "L2"), SPEEDS, frames, seed, detectors=True)
    for name, level_name, variation in BONE_VARIANTS:
        spec = level(level_name)
        spec = dataclasses.replace(spec, scene=dataclasses.replace(spec.scene, bone_variation=variation))
        yield name, simulate_operating_room(spec, frames=frames, seed=seed)


def learner_seconds(sequence, config: EstimatorConfig) -> float:
    """The learner's own time on a scene (its inputs prepared first, untimed)."""
    observations = prepare_observations(sequence.rig, sequence.detections, config)
    tri = triangulate_observations(sequence.rig, observations.pixels, observations.confidence, config)
    bones, palms = estimate_hand_profiles(tri.points, tri.valid, tri.views, observations.detections.hands, config)
    started = time.perf_counter()
    hand_shape_sigmas(sequence.rig, observations.pixels, observations.confidence, tri, bones, palms, config)
    return time.perf_counter() - started


def fixed(sigma_mm: float) -> EstimatorConfig:
    return EstimatorConfig(bone_sigma=sigma_mm / 1000, palm_sigma=sigma_mm / 1000)


def real_recording() -> list[str]:
    rig = read_rig(CALISCOPE / "calibration.toml")
    detections = read_caliscope_holistic(CALISCOPE / "detections_holistic.csv", rig.names)
    lines = [
        "| bone and palm sigma | held-out px per camera | median | bone spread mm (all 4 cameras) | bone sigma mm (median, per hand) |",
        "|---|---|---:|---:|---|",
    ]
    old_defaults = dataclasses.replace(fixed(OLD_DEFAULT_MM), sigma_acceleration=DEFAULT_SIGMA_ACCELERATION)
    rows = [(f"{s:g} mm", fixed(s)) for s in SIGMAS_MM] + [("learnt", EstimatorConfig()), ("4 mm, sigma_acceleration 5 (the old defaults)", old_defaults)]
    for name, config in rows:
        per_camera, _ = held_out(rig, detections, config)
        poses = estimate(rig, detections, "batch", config)
        sigmas = "; ".join(f"{1000 * np.median(b):.1f}" for b in poses.info["bone_sigmas"])
        lines.append(
            f"| {name} | " + " / ".join(f"{v:.2f}" for v in per_camera) + f" | {np.median(per_camera):.2f} | {bone_spread_mm(poses):.2f} | {sigmas} |"
        )
        print(lines[-1], flush=True)
    return lines


def _bone_deviations(rig, detections, config) -> tuple[np.ndarray, np.ndarray]:
    """[T, H, 20] each bone's robust-DLT length minus its median over the frames, and [T, H, 20]
    the frames the learner takes (profile_samples), from ``rig``'s cameras alone."""
    observations = prepare_observations(rig, detections, config)
    tri = triangulate_observations(rig, observations.pixels, observations.confidence, config)
    lengths = np.stack([pair_distances(tri.points[:, h], BONES) for h in range(tri.points.shape[1])], axis=1)
    ok = np.stack([profile_samples(tri.valid[:, h], tri.views[:, h], BONES, config.min_bone_samples) for h in range(lengths.shape[1])], axis=1)
    return lengths - np.nanmedian(np.where(ok, lengths, np.nan), axis=0), ok


def _trimmed(deviations: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """The deviations where ``ok`` and within TRIM_SIGMAS robust spreads (as the learner), else NaN."""
    r = np.where(ok, deviations, np.nan)
    return np.where(np.abs(r) <= TRIM_SIGMAS * _MAD_TO_SIGMA * np.nanmedian(np.abs(r), axis=0), r, np.nan)


def camera_halves(frames: int, seed: int) -> list[str]:
    """Whether the learner's persistent part lies in the hand's joint centres (seen alike by any
    cameras) or in each camera's detections: the cameras split into two disjoint sets (the real
    recording's 4 in each of its three ways into pairs; a simulated scene's 12 into the even and
    the odd ones), the persistent part (the learner's lag-1 moment) in each set's own DLT, and the
    part the two share (their deviations' covariance in the same frames; independent detector
    errors do not covary), median over bones (mm), per hand. The simulated scenes, whose bones
    are rigid or vary by a known share, show what each reads where the truth is known."""
    config = EstimatorConfig()
    rig = read_rig(CALISCOPE / "calibration.toml")
    recordings = [("caliscope", rig, read_caliscope_holistic(CALISCOPE / "detections_holistic.csv", rig.names), None)]
    for name, level_name, variation in (("L1", "L1", 0.0), BONE_VARIANTS[1]):
        spec = level(level_name)
        sequence = simulate_operating_room(dataclasses.replace(spec, scene=dataclasses.replace(spec.scene, bone_variation=variation)), frames=frames, seed=seed)
        truth = [np.nanmedian(np.nanstd(pair_distances(sequence.truth[:, h], BONES), axis=0)) for h in range(sequence.truth.shape[1])]
        recordings.append((name, sequence.rig, sequence.detections, truth))
    lines = [
        "| recording | cameras A | cameras B | persistent, all cameras | persistent in A | persistent in B | shared by A and B | true bone spread (std) | frames shared |",
        "|---|---|---|---|---|---|---|---|---:|",
    ]
    cell = lambda parts: " / ".join(f"{1000 * np.nanmedian(v):.1f}" for v in parts)  # noqa: E731
    for name, rig, detections, truth in recordings:
        names = list(rig.names)
        splits = [[names[0], partner] for partner in names[1:]] if len(names) == 4 else [names[::2]]
        full, ok = _bone_deviations(rig, detections, config)
        persistent = [variation_and_noise(full[:, h], ok[:, h])[0] for h in range(full.shape[1])]
        for a in splits:
            b = [n for n in names if n not in a]
            (da, oka), (db, okb) = (_bone_deviations(rig.subset(c), detections.select_cameras(c), config) for c in (a, b))
            within = [[variation_and_noise(d[:, h], o[:, h])[0] for h in range(d.shape[1])] for d, o in ((da, oka), (db, okb))]
            ta, tb = _trimmed(da, oka), _trimmed(db, okb)
            both = np.isfinite(ta) & np.isfinite(tb)
            with np.errstate(invalid="ignore", divide="ignore"):
                shared = np.sqrt(np.maximum(np.where(both, ta * tb, 0.0).sum(axis=0) / both.sum(axis=0), 0.0))  # [H, 20]
            sets = (" + ".join(a), " + ".join(b)) if len(names) == 4 else ("even", "odd")
            lines.append(
                f"| {name} | {sets[0]} | {sets[1]} | {cell(persistent)} | {cell(within[0])} | {cell(within[1])} | {cell(shared)} "
                f"| {'unknown' if truth is None else cell(truth)} | {np.median(both.sum(axis=0)):.0f} |"
            )
            print(lines[-1], flush=True)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--real-only", action="store_true", help="the real recording's part alone (no write)")
    args = parser.parse_args()
    if args.real_only:
        real_recording()
        camera_halves(args.frames, args.seed)
        return
    started = time.perf_counter()
    rows = []
    for name, sequence in all_scenes(args.frames, args.seed):
        errors = {s: mpjpe_mm(estimate(sequence.rig, sequence.detections, "batch", fixed(s)), sequence.truth) for s in SIGMAS_MM}
        poses = estimate(sequence.rig, sequence.detections, "batch", EstimatorConfig())
        learnt = mpjpe_mm(poses, sequence.truth)
        sigmas = [f"{1000 * np.median(b):.1f} / {1000 * np.median(p):.1f}" for b, p in zip(poses.info["bone_sigmas"], poses.info["palm_sigmas"])]
        rows.append((name, errors, learnt, sigmas, learner_seconds(sequence, EstimatorConfig())))
        print(f"{name:20s} " + "  ".join(f"{s:g} mm: {e:.3f}" for s, e in errors.items()) + f"  learnt: {learnt:.3f} ({'; '.join(sigmas)})", flush=True)
    head = "| scene | " + " | ".join(f"{s:g} mm" for s in SIGMAS_MM) + " | learnt | learnt sigma mm, bones / palm (median, per hand) | learnt / best | learnt / 4 mm |"
    lines = [head, "|" + "---|" * (len(SIGMAS_MM) + 5)]
    to_best, to_old = [], []
    for name, errors, learnt, sigmas, _ in rows:
        to_best.append(learnt / min(errors.values()))
        to_old.append(learnt / errors[OLD_DEFAULT_MM])
        lines.append(
            f"| {name} | " + " | ".join(f"{errors[s]:.3f}" for s in SIGMAS_MM) + f" | {learnt:.3f} | {'; '.join(sigmas)} | {to_best[-1]:.3f} | {to_old[-1]:.3f} |"
        )
    to_best, to_old = np.array(to_best), np.array(to_old)
    seconds = np.array([r[4] for r in rows])
    summary = (
        f"Learnt against the best fixed value: ratio {to_best.min():.3f} to {to_best.max():.3f}, within {100 * (TARGET - 1):.0f}% on "
        f"{int((to_best <= TARGET).sum())} of {len(rows)} scenes; against the old default ({OLD_DEFAULT_MM:g} mm): {to_old.min():.3f} to "
        f"{to_old.max():.3f}, mean {to_old.mean():.3f}. The learner's own time: {1000 * seconds.mean():.1f} ms per scene (2 hands) on average, "
        f"at most {1000 * seconds.max():.1f} ms."
    )
    table = "\n".join(lines)
    print("\n" + table + "\n\n" + summary, flush=True)
    real = real_recording()
    halves = camera_halves(args.frames, args.seed)
    print(f"{time.perf_counter() - started:.0f} s")
    if args.no_write:
        return
    body = (
        "## Bone-length and palm prior strength\n\n"
        f"`{command_line()}` on {machine()}: {args.frames} frames per scene, seed {args.seed}, the scenes of "
        "bench_motion_noise.py and three whose bones vary (`SceneModel.bone_variation`, relative standard deviation); batch "
        "with its learnt motion noise, `bone_sigma` and `palm_sigma` both at each fixed value, then both null (learnt per "
        "hand and pair, shape_noise.py; the default). MPJPE (mm):\n\n" + table + f"\n\n{summary}\n\n"
        "The real caliscope recording (4 webcams, 267 frames): each camera left out in turn, batch from the other 3 "
        "projected into it, the median distance to its detections (px; bench_single_view.py's held-out error); the bone spread "
        "of batch from all 4 (bench_eval.py's: the median over bones of the interquartile range of each bone's length over "
        "frames); the bone sigmas batch used:\n\n"
        + "\n".join(real)
        + "\n\nWhere the learner's persistent part comes from (`camera_halves`: the cameras split into two disjoint sets, each "
        "set's own DLT; a part the two share lies in the hand's joint centres, a part they do not in each camera's detections; "
        "on that recording and on two simulated scenes, rigid bones and 6% variation), mm, median over bones, per hand:\n\n"
        + "\n".join(halves)
    )
    write_section("bench_shape_prior", body)


if __name__ == "__main__":
    main()
