"""Peak memory of the bone learner's camera-set DLT, in one pass and in chunks of frames.

    OPENBLAS_NUM_THREADS=1 python bench/memory_camera_sets.py [--frames 6000] [--cameras 12]

Prepares a simulated recording (bench_core.py's noise), then runs
shape_noise.split_triangulations with every frame at once and with its SPLIT_CHUNK_FRAMES, and
prints each one's peak traced memory (tracemalloc) and the size of its result. Prints only.
"""

from __future__ import annotations

import argparse
import tracemalloc

from handgraph.estimators import shape_noise
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.prepare import prepare_recording
from handgraph.estimators.simulation import hand_motion, observe, ring_rig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=6000)
    parser.add_argument("--cameras", type=int, default=12)
    args = parser.parse_args()
    rig = ring_rig(args.cameras)
    detections = observe(rig, hand_motion(args.frames, seed=1), noise_px=2.0, seed=1)
    prepared = prepare_recording(rig, detections, EstimatorConfig())
    arguments = (rig, prepared.observations.pixels, prepared.observations.confidence, prepared.triangulation)
    chunk = shape_noise.SPLIT_CHUNK_FRAMES
    for label, frames in (("one pass", args.frames), (f"chunks of {chunk} frames", chunk)):
        shape_noise.SPLIT_CHUNK_FRAMES = frames
        tracemalloc.start()
        result = shape_noise.split_triangulations(*arguments)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        size = sum(part.nbytes for part in result)
        print(f"{args.frames} frames x {args.cameras} cameras, {label}: peak {peak / 2**20:.0f} MiB, result {size / 2**20:.0f} MiB")
    shape_noise.SPLIT_CHUNK_FRAMES = chunk


if __name__ == "__main__":
    main()
