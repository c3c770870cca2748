"""The live front end's hand models in fp32 and int8: time per call and keypoint distance on real crops.

    python bench/bench_live_int8.py                      # 4 cameras, 1080p, 30 sets, every 10th frame
    python bench/bench_live_int8.py --no-write --threads 1 2

The crops are the ones a live run gives its models: the causal front end (fp32, one onnxruntime
thread, boxes moved on to each set's capture time) steps through bench_live's clip, every
``--stride``-th frame as a loaded live run takes them, and each hand-model crop (image, box) and
palm-detector window it asks for is kept. Then every variant runs on those same inputs, in
turns (so the machine's load weighs on all alike): fp32, the static int8 copy
(:mod:`handgraph.clients.frontend.quantize`: QDQ, per-channel weights, calibrated on the sample
clip's photo, not on this clip; uint8 activations, the copy offered, and int8 ones) and a dynamic int8 copy (onnxruntime's quantize_dynamic: weights
int8, activations quantised at run time; built here in a scratch folder, not offered). Per
variant: the median ms of one call (one crop), and against fp32 the keypoints' distance in
pixels of the 1080p frame (median, p95, max over the 21 joints of every crop both find a hand
in), hands found by one and not the other (presence 0.5), and for the palm detector (not
offered in int8: its uint8 copy does not load) the palms found and the distance of their hand
boxes' centres. Also the session settings of the hand
model (onnxruntime's graph optimisation level, threads, execution mode): the same calls per
setting, in turns.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_frontend import RESOLUTIONS  # noqa: E402
from bench_live import HALF_LOOP, looping_clip  # noqa: E402
from profile_live import decode  # noqa: E402
from handgraph.clients.frontend.mediapipe_models import HandLandmarker, PalmDetector  # noqa: E402
from handgraph.clients.frontend.model_store import ensure_models  # noqa: E402
from handgraph.clients.frontend.pipeline import build_front_end  # noqa: E402
from handgraph.clients.frontend.quantize import calibration_tensors, ensure_int8_models, quantize_model  # noqa: E402
from handgraph.clients.frontend.runtime import import_onnxruntime  # noqa: E402
from handgraph.clients.frontend.sample_clip import load_photo  # noqa: E402
from handgraph.clients.live.causal import CausalFrontEnd, warm_up  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402


def recorded_inputs(front, rig, frames: list, stride: int) -> tuple[list, list]:
    """The (image, box) hand crops and palm windows the causal front end asks for on ``frames``."""
    crops, windows = [], []
    hand_crops, palm_many = front.hand.estimate_crops, front.palm.detect_many

    def keep_crops(pairs):
        crops.extend(pairs)
        return hand_crops(pairs)

    def keep_windows(images):
        windows.extend(images)
        return palm_many(images)

    front.hand.estimate_crops, front.palm.detect_many = keep_crops, keep_windows
    causal = CausalFrontEnd(front, rig)
    for t, images in enumerate(frames):
        causal.step(images, [t * stride / 30.0] * len(images))
    front.hand.estimate_crops, front.palm.detect_many = hand_crops, palm_many
    return crops, windows


def dynamic_copy(source: Path, target: Path) -> Path:
    import_onnxruntime()
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantize_dynamic(str(source), str(target), weight_type=QuantType.QInt8, per_channel=True)
    return target


def timed_turns(calls: dict, inputs: list, rounds: int) -> dict:
    """Median ms per call of each callable (label -> f(input)), the labels in turns per input."""
    samples = {label: [] for label in calls}
    for _ in range(rounds):
        for item in inputs:
            for label, call in calls.items():
                tick = time.perf_counter()
                call(item)
                samples[label].append((time.perf_counter() - tick) * 1000)
    return {label: float(np.median(values)) for label, values in samples.items()}


def keypoint_distances(reference: list, other: list) -> tuple[np.ndarray, int]:
    """Per-joint px between two models' HandKeypoints where both found a hand; and how many
    crops only one of them found a hand in."""
    distances, disagree = [], 0
    for a, b in zip(reference, other):
        found_a, found_b = np.isfinite(a.keypoints).all(), np.isfinite(b.keypoints).all()
        if found_a and found_b:
            distances.append(np.linalg.norm(a.keypoints - b.keypoints, axis=1))
        elif found_a != found_b:
            disagree += 1
    return (np.concatenate(distances) if distances else np.zeros(0)), disagree


def palm_distances(reference: list, other: list) -> tuple[int, int, np.ndarray]:
    """Palms found by each (summed over windows) and the px between their hand boxes' centres,
    each reference palm to the nearest palm of the other in the same window."""
    found_a = found_b = 0
    distances = []
    for a, b in zip(reference, other):
        found_a, found_b = found_a + len(a), found_b + len(b)
        for palm in a:
            if b:
                distances.append(min(float(np.hypot(*np.subtract(palm.hand_box.centre, q.hand_box.centre))) for q in b))
    return found_a, found_b, np.asarray(distances)


def session_settings(hand_path: Path) -> dict:
    """Hand-model sessions with other onnxruntime settings than `live`'s (one thread, the rest default)."""
    ort = import_onnxruntime()
    level = ort.GraphOptimizationLevel

    def options(**settings):
        made = ort.SessionOptions()
        for name, value in settings.items():
            setattr(made, name, value)
        return made

    variants = {
        "1 thread, all optimisations (live's)": options(intra_op_num_threads=1),
        "1 thread, basic optimisations": options(intra_op_num_threads=1, graph_optimization_level=level.ORT_ENABLE_BASIC),
        "2 threads": options(intra_op_num_threads=2),
        "2 threads, no spinning": options(intra_op_num_threads=2),
        "1 thread, sequential, inter-op 1": options(intra_op_num_threads=1, inter_op_num_threads=1, execution_mode=ort.ExecutionMode.ORT_SEQUENTIAL),
    }
    variants["2 threads, no spinning"].add_session_config_entry("session.intra_op.allow_spinning", "0")
    models = {}
    for label, made in variants.items():
        model = HandLandmarker(hand_path, threads=1)
        model.session = ort.InferenceSession(str(hand_path), sess_options=made, providers=["CPUExecutionProvider"])
        models[label] = model
    return models


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(RESOLUTIONS), default="1080p")
    parser.add_argument("--sets", type=int, default=30)
    parser.add_argument("--stride", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()

    size = RESOLUTIONS[args.size]
    fp32 = ensure_models(["hand_landmark_full", "palm_detection_full"])
    int8 = ensure_int8_models()
    front = build_front_end(threads=1)
    warm_up(front, size)
    with tempfile.TemporaryDirectory(prefix="handgraph-bench-int8-") as scratch:
        rig, videos = looping_clip(size, 4, Path(scratch))
        numbers = [(t * args.stride) % (2 * HALF_LOOP) for t in range(args.sets)]
        clip, _ = decode(videos, set(numbers))
        frames = [clip[n] for n in numbers]
        crops, windows = recorded_inputs(front, rig, frames, args.stride)
        folder = Path(scratch)
        hand_s8, palm_s8 = folder / "hand_s8.onnx", folder / "palm_s8.onnx"
        quantize_model(fp32["hand_landmark_full"], hand_s8, calibration_tensors("hand_landmark_full", load_photo(), fp32), activations="int8")
        quantize_model(fp32["palm_detection_full"], palm_s8, calibration_tensors("palm_detection_full", load_photo(), fp32), activations="int8")
        hands = {
            "fp32": front.hand,
            "int8 static, uint8 activations (offered)": HandLandmarker(int8["hand_landmark_full"], threads=1),
            "int8 static, int8 activations": HandLandmarker(hand_s8, threads=1),
            "int8 dynamic": HandLandmarker(dynamic_copy(fp32["hand_landmark_full"], folder / "hand_dynamic.onnx"), threads=1),
        }
        palms = {
            "fp32": front.palm,
            "int8 static, int8 activations": PalmDetector(palm_s8, threads=1),
            "int8 dynamic": PalmDetector(dynamic_copy(fp32["palm_detection_full"], folder / "palm_dynamic.onnx"), threads=1),
        }
        for model in hands.values():  # a session's first run is slow
            model(*crops[0])
        for model in palms.values():
            model(windows[0])
        hand_ms = timed_turns({label: (lambda crop, m=m: m(*crop)) for label, m in hands.items()}, crops, args.rounds)
        palm_ms = timed_turns({label: (lambda window, m=m: m(window)) for label, m in palms.items()}, windows, args.rounds)
        hand_out = {label: [m(*crop) for crop in crops] for label, m in hands.items()}
        palm_out = {label: [m(window) for window in windows] for label, m in palms.items()}
        settings = session_settings(fp32["hand_landmark_full"])
        settings_ms = timed_turns({label: (lambda crop, m=m: m(*crop)) for label, m in settings.items()}, crops, args.rounds)

    lines = [
        f"## Live: the hand models in int8, per call and against fp32 (4 cameras at {args.size})",
        "",
        (
            f"Command: `{command_line()}` ({machine()}; onnxruntime {import_onnxruntime().__version__}, CPU provider, one thread; "
            f"the crops and palm windows the causal front end asked for on {args.sets} sets of bench_live's clip, every "
            f"{args.stride}th frame: {len(crops)} hand crops, {len(windows)} palm windows; the variants in turns on each input, "
            f"x {args.rounds} rounds; load average {os.getloadavg()[0]:.1f} on 2 shared cores at the end)."
        ),
        "",
        "| hand model | ms per call (median) | x fp32's speed | joint distance to fp32, px: median | p95 | max | crops where only one finds a hand |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label in hands:
        distances, disagree = keypoint_distances(hand_out["fp32"], hand_out[label])
        lines.append(
            f"| {label} | {hand_ms[label]:.2f} | {hand_ms['fp32'] / hand_ms[label]:.2f} | {np.median(distances):.2f} | "
            f"{np.percentile(distances, 95):.2f} | {distances.max():.2f} | {disagree} of {len(crops)} |"
        )
    lines += ["", "| palm detector | ms per call (median) | x fp32's speed | palms found | hand-box centre distance to fp32, px: median | p95 |", "|---|---:|---:|---:|---:|---:|"]
    for label in palms:
        found_a, found_b, distances = palm_distances(palm_out["fp32"], palm_out[label])
        median, p95 = (np.median(distances), np.percentile(distances, 95)) if distances.size else (float("nan"),) * 2
        lines.append(f"| {label} | {palm_ms[label]:.2f} | {palm_ms['fp32'] / palm_ms[label]:.2f} | {found_b} (fp32 {found_a}) | {median:.2f} | {p95:.2f} |")
    base = next(iter(settings_ms.values()))
    lines += ["", "| fp32 hand-model session | ms per call (median) | x live's setting |", "|---|---:|---:|"]
    lines += [f"| {label} | {ms:.2f} | {base / ms:.2f} |" for label, ms in settings_ms.items()]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section(f"bench_live_int8_4x{args.size}", body)


if __name__ == "__main__":
    main()
