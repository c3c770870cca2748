"""The estimate a command asks for: in-process, or on a handgraph server (``--server HOST[:PORT]``,
or ``--servers H1:P1,H2:P2`` for the least loaded of several replicas, docs/deployment.md).

Shared by ``handgraph smooth`` and ``handgraph run``: the same options, the same estimate.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from handgraph.clients.client import DEFAULT_PORT, Client, TlsFiles, server_address
from handgraph.clients.replicas import ReplicaRouter
from handgraph.estimators.config import COVARIANCE_KINDS, EstimatorConfig, load_config
from handgraph.estimators.methods import METHODS, estimate
from handgraph.estimators.multiperson import needs_association

from .errors import UsageError

METHODS_EPILOG = "methods:\n" + "\n".join(f"  {name:12s} {text}" for name, text in METHODS.items())


def add_remote_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that send the estimate to a server (``handgraph serve``)."""
    remote = parser.add_argument_group("remote", "run the same estimate on a handgraph server (handgraph serve)")
    remote.add_argument("--server", metavar="HOST[:PORT]", help=f"the server's address (port default: {DEFAULT_PORT}, handgraph serve's)")
    remote.add_argument(
        "--servers", metavar="H1:P1,H2:P2", type=_replica_list,
        help="instead of --server: replicas started with --replica-name; the estimate runs on the least loaded (docs/deployment.md)",
    )
    remote.add_argument("--token-file", help="a file holding the bearer token")
    remote.add_argument("--tls-ca", help="CA certificate that signed the server's (PEM); turns TLS on")
    remote.add_argument("--tls-cert", help="this client's certificate (PEM), for mTLS")
    remote.add_argument("--tls-key", help="this client's private key (PEM), for mTLS")


def _replica_list(text: str) -> list[str]:
    """``--servers``' addresses, as argparse's type: a bad one exits 2 naming the option."""
    targets = [target.strip() for target in text.split(",")]
    try:
        return [server_address(target) for target in targets]
    except ValueError as error:  # server_address's check of the text; its message quotes it
        raise argparse.ArgumentTypeError(str(error)) from None


def check_server(args) -> None:
    """``--server`` with the default port filled in, checked before any work; UsageError if bad."""
    if args.server is not None and args.servers is not None:
        raise UsageError("--server and --servers exclude each other: one server, or a list of replicas")
    if args.server is not None:
        try:
            args.server = server_address(args.server)
        except ValueError as error:  # server_address's check of the text; its message quotes it
            raise UsageError(f"--server {error}") from None


def remote_where(args) -> str:
    """" on ADDRESS" (or the replicas' addresses) where the estimate runs remotely, else ""."""
    if args.servers:
        return f" on {','.join(args.servers)}"
    return f" on {args.server}" if args.server else ""


# The methods whose compute_covariance gives Poses.covariance and lag_covariance (of 2 or more lags).
COVARIANCE_METHODS = ("batch", "incremental")


def add_covariance_argument(parser: argparse.ArgumentParser) -> None:
    """``--covariance``: the estimator's covariances in the poses written (batch, incremental)."""
    parser.add_argument(
        "--covariance", nargs="?", const="posterior", choices=COVARIANCE_KINDS, default=None,
        help="write each joint's covariance and its cross-covariance with itself 1 and 2 frames earlier (1 to 4 for 'sampling' and 'debiased') "
        "(batch and incremental; compute_covariance of the config): the motion metrics' confidence intervals draw from them "
        "(docs/kinematics.md); JSON Lines files grow about 11x, NPZ about 6x (18x and 10x with 'debiased': 4 lags and "
        "the bias). 'posterior' (the default): the factor graph's "
        "marginals; 'sampling' (batch only): the estimate's spread over re-drawn keypoints, whose intervals cover the truth "
        "more often for speeds, path length, derivatives and volumes; 'debiased' (batch only): "
        "also batch's estimate of its own smoothing bias (smoothing_bias), and the covariances of the debiased estimate "
        "joints - smoothing_bias, from which kinematics computes the motion metrics: nearly unbiased peak speeds and "
        "accelerations, at more noise, and intervals that cover positions, speeds, volumes and hand-shape means on "
        "88-94%% of simulated points: the one to ask for motion metrics (docs/kinematics.md)",
    )  # fmt: skip


def estimator_config(args) -> EstimatorConfig:
    """The configuration of ``--config`` (default: EstimatorConfig()) with ``--workers`` and
    ``--covariance`` over it."""
    config = load_config(args.config) if args.config else EstimatorConfig()
    if args.workers is not None:
        config = config.replace(workers=args.workers)
    kind = getattr(args, "covariance", None)
    if kind is not None:
        if args.method not in COVARIANCE_METHODS:
            raise UsageError(f"--covariance: only the batch and incremental methods compute covariances, not --method {args.method}")
        if kind != "posterior" and args.method != "batch":
            raise UsageError(f"--covariance {kind}: only the batch method computes {kind} covariances, not --method {args.method}")
        config = config.replace(compute_covariance=True, covariance_kind=kind)
    return config


def estimate_with_progress(args, rig, detections, config):
    """``args.method`` on the detections, with a progress bar: on the server ``args.server``
    where given (see :func:`add_remote_arguments`), else in-process."""
    # Checked here because the estimator reports this mismatch of two inputs as a plain ValueError.
    if config.bone_lengths is not None:
        if needs_association(detections, config):
            # Which hands the association will find is not known beforehand.
            expected, what = 1, "1 (the detections are associated: one hand's profile serves every hand)"
        else:
            expected = len(detections.hands)
            what = f"{expected}, the detections' hand slots"
        if len(config.bone_lengths) != expected:
            raise UsageError(f"--config {args.config}: bone_lengths has {len(config.bone_lengths)} hands, expected {what}")
    with tqdm(total=len(detections), desc=args.method + remote_where(args), unit="frame", file=sys.stderr, disable=None, leave=False) as bar:
        if args.server or args.servers:
            return smooth_remotely(args, rig, detections, config, bar.update)
        return estimate(rig, detections, method=args.method, config=config, progress=bar.update)


def smooth_remotely(args, rig, detections, config, progress):
    """The same estimate as in-process, computed by a handgraph server (or the least loaded
    replica of ``--servers``).

    args: the parsed options of :func:`add_remote_arguments` and ``method``. A bad token or TLS
    option raises UsageError.
    """
    with connect(args) as client:
        return client.smooth(rig, detections, config, method=args.method, progress=progress)


def connect(args) -> Client | ReplicaRouter:
    """A Client of the server ``args.server``, or a ReplicaRouter over the replicas
    ``args.servers`` (the same calls), with the token and TLS files of
    :func:`add_remote_arguments`; a bad token or TLS option raises UsageError."""
    token = None
    if args.token_file:
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as error:
            raise UsageError(f"--token-file {args.token_file}: cannot read ({error.strerror})") from None
        if not token or len(token.split()) != 1:
            raise UsageError(f"--token-file {args.token_file}: expected one token on one line")
    tls = None
    if args.tls_ca or args.tls_cert or args.tls_key:
        if bool(args.tls_cert) != bool(args.tls_key):
            raise UsageError("--tls-cert and --tls-key go together (the client certificate for mTLS)")
        tls = TlsFiles(ca=args.tls_ca, cert=args.tls_cert, key=args.tls_key)
    return ReplicaRouter(args.servers, token=token, tls=tls) if args.servers else Client(args.server, token=token, tls=tls)
