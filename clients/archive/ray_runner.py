"""The recordings of an archive as chains of Ray tasks, one task per step, on a local Ray cluster
started for the run (``--ray local``) or on a running one (``auto``, or its address). Ray is the
optional extra ``cluster``.

A recording's chain is one task per step (:func:`.steps.run_step`), each taking the one
before's result as its argument, so that Ray runs them in order, each where its resources are
(:func:`step_resources`: detect on a GPU when the cluster has one), a bounded window of recordings
in flight at once (:func:`run_chains`). The first task also makes
the key and checks done.json (:func:`.steps.start_recording`), the last writes done.json. A task
lost with its worker or node runs again elsewhere (:data:`RETRIES` times); a step's own failure
(a bad input) is an Outcome, not an exception, so it is reported and never retried. The outputs,
the progress bar and the outcomes are those of :func:`.runner.run_archive`.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Sequence
from pathlib import Path

from .manifest import Recording
from .ray_messages import RayMessages
from .runner import ArchiveProgress
from .steps import Outcome, Underway, run_step, start_recording

RETRIES = 2  # a task whose worker or node died runs again this many times before its recording fails
EXTRA_HINT = "pip install 'handgraph[cluster]'"
LOOPBACK = "127.0.0.1"
# Recordings in flight per CPU or GPU of the cluster: enough queued that no slot waits for the
# driver to submit, few enough that each wait of the driver is over a short list.
WINDOW_PER_SLOT = 4


class RayMissing(ImportError):
    """Ray is not installed: the message says how to get it."""


def import_ray():
    """The ray module; RayMissing if it is not installed."""
    try:
        import ray
    except ImportError:
        raise RayMissing(f"Ray is not installed: {EXTRA_HINT}") from None
    return ray


def step_resources(step: str, cluster: dict[str, float]) -> dict[str, float]:
    """The Ray resources a task of ``step`` asks for, given the cluster's totals
    (``ray.cluster_resources()``): detect a GPU where the cluster has one (its models on the
    GPU, video decoding on its CPU), one CPU otherwise; smooth one CPU (GTSAM)."""
    if step == "detect" and cluster.get("GPU", 0) >= 1:
        return {"num_cpus": 1, "num_gpus": 1}
    return {"num_cpus": 1}


def _step_task(recording: Recording, out: Path, steps: tuple[str, ...], step: str, previous: Underway | Outcome | None) -> Underway | Outcome:
    """One step on a Ray worker: the chain's first (previous None) starts the recording too."""
    import ray

    state = start_recording(recording, out, steps) if previous is None else previous
    return run_step(recording, out, state, step, ray.get_runtime_context().get_node_id())


def run_archive_on_ray(
    recordings: Sequence[Recording], out: Path, steps: tuple[str, ...], address: str, cpus: int, window: int | None = None
) -> tuple[list[Outcome], RayMessages]:
    """Every recording's outcome, in the manifest's order, computed by Ray tasks on the cluster
    :func:`connected` to ``address`` (``cpus``: a local cluster's size; ``window``: see
    :func:`run_chains`), and what Ray printed meanwhile."""
    messages = RayMessages()
    with connected(address, cpus, messages) as ray:
        return run_chains(ray, recordings, out, steps, window), messages


@contextlib.contextmanager
def connected(address: str, cpus: int, messages: RayMessages | None = None):
    """The ray module, connected: "local" (a new local cluster of ``cpus`` CPUs, stopped at the
    end), "auto" (the cluster this machine is part of) or a cluster's address. What Ray prints on
    stdout meanwhile goes to ``messages`` (a new RayMessages where None)."""
    ray = import_ray()
    local = address == "local"
    # A cluster on this machine talks over the loopback interface only: Ray would otherwise name
    # each node by the host's own network address and send its traffic there.
    loopback = {"_node_ip_address": LOOPBACK} if local or address.rsplit(":", 1)[0] in (LOOPBACK, "localhost") else {}
    with (messages or RayMessages()).captured():
        ray.init(
            address=address, num_cpus=cpus if local else None, include_dashboard=False, log_to_driver=False,
            logging_level=logging.WARNING, **loopback,
        )  # fmt: skip
        try:
            yield ray
        finally:
            ray.shutdown()


def default_window(cluster: dict[str, float]) -> int:
    """Recordings in flight at once on a cluster of these totals (``ray.cluster_resources()``)."""
    return max(1, int(cluster.get("CPU", 0) + cluster.get("GPU", 0))) * WINDOW_PER_SLOT


def run_chains(ray, recordings: Sequence[Recording], out: Path, steps: tuple[str, ...], window: int | None = None) -> list[Outcome]:
    """Every recording's chain of step tasks on the connected cluster; the outcomes in the
    manifest's order. At most ``window`` recordings are in flight (their chains submitted, their
    last step not back; :func:`default_window` where None): a new chain is submitted as one
    finishes, so the driver waits on a bounded list of tasks however long the archive. Ctrl-C
    cancels the tasks in flight (their commands remove their partial files) and starts no other."""
    cluster = ray.cluster_resources()
    window = window or default_window(cluster)
    tasks = {step: ray.remote(max_retries=RETRIES, **step_resources(step, cluster))(_step_task) for step in ("detect", "smooth")}
    waiting = iter(recordings)
    pending: dict = {}  # ObjectRef -> (recording, whether its chain's last step)

    def submit(progress: ArchiveProgress) -> None:
        """Chains of the next recordings until ``window`` are in flight (their last step pending)."""
        count = sum(last for _, last in pending.values())
        while count < window and (recording := next(waiting, None)) is not None:
            chain = recording.steps(steps)
            if not chain:  # nothing to run: start_recording says so without reading a file
                progress.finished(start_recording(recording, out, steps))
                continue
            previous = None
            for index, step in enumerate(chain):
                previous = tasks[step].remote(recording, out, steps, step, previous)
                pending[previous] = (recording.name, index == len(chain) - 1)
            count += 1

    with ArchiveProgress(len(recordings)) as progress:
        try:
            submit(progress)
            while pending:
                for ref in _ready(ray, list(pending)):
                    name, last = pending.pop(ref)
                    try:
                        state = ray.get(ref)
                    except ray.exceptions.RayError as error:  # the chain's last step fails with its steps' errors
                        if last:
                            progress.finished(Outcome(name, "failed", reason=_task_failure(ray, error)))
                        continue
                    if last:
                        progress.finished(state)
                    elif isinstance(state, Underway):
                        progress.ran(name, state.runs)
                submit(progress)
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref)
            raise
    return [progress.outcomes[recording.name] for recording in recordings]


def _ready(ray, refs: list) -> list:
    """The tasks of ``refs`` that have ended, once one has: every one ready by then, in two
    waits over the list (not one wait per task)."""
    ready, _ = ray.wait(refs, num_returns=1)
    if len(refs) > 1:
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
    return ready


def _task_failure(ray, error: Exception) -> str:
    """The reason of a recording whose task raised: a bug in a step (never retried), or its
    worker or node lost more times than the retries."""
    if isinstance(error, ray.exceptions.RayTaskError):
        return f"{type(error.cause).__name__}: {error.cause} (a bug in a step, not retried)"
    return f"a Ray task of it was lost {RETRIES + 1} times ({type(error).__name__}); rerun to finish it"
