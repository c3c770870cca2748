"""Sessions spread over several `handgraph serve` replicas, each session pinned to one.

    from handgraph.clients.replicas import ReplicaRouter

    with ReplicaRouter(["handgraph-0.handgraph:50051", "handgraph-1.handgraph:50051"], token="...") as router:
        with router.session(rig) as session:        # on the least loaded replica
            for poses in session.stream(frames):     # stream, resume, kinematics, close: that replica
                ...
        router.get_session("handgraph-1.1f0c...")   # where the id says
        poses = router.smooth(rig, detections)       # a whole sequence, on the least loaded replica

Each replica runs with its own name (``handgraph serve --replica-name handgraph-0``) and begins
its session ids with that name and a dot. The router asks each address for its name and load
(GetServer), so the list needs addresses only; a new session goes to the replica with the fewest
open sessions per stream slot, and every later call of a session goes to the replica its id
names: its estimator state and its journal are there. The session's RemoteSession is bound to
that replica's Client, so a stream cut by the replica's death reconnects to the same address
(its own resumption) and goes on once the replica is back on its journal (docs/deployment.md).

A create refused because the replica is full or leaving, or that timed out, is tried on the next
replica; a session the router placed moves to another replica if its first stream is refused at
open for want of room, as long as it holds no frame (:class:`RoutedSession`). From its first
frame on a session is pinned.
"""

from __future__ import annotations

from collections.abc import Sequence

import grpc
from handgraph.estimators.camera import Rig
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.types import Detections, Poses
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import DEFAULT_HANDS

from .client import CREATE_SESSION, Client, RemoteSession, ServiceError, TlsFiles

# Between a replica's name and the rest of its session ids; replica names hold no dot.
SEPARATOR = "."
# How long a replica may take to say its name and load: a dead one is skipped, not waited for.
PROBE_TIMEOUT_S = 5.0
PROBE_SKIPS = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
# Refusals of a new session after which the next replica is tried: the replica is full (its
# session quota) or leaving (draining, or unreachable).
TRY_NEXT = (grpc.StatusCode.RESOURCE_EXHAUSTED, grpc.StatusCode.UNAVAILABLE)


class ReplicaError(ValueError):
    """The replica list does not work as one: a server without a replica name, two with the same."""


class UnknownReplica(ReplicaError):
    """A session id that names no replica of the list."""


def replica_of(session_id: str) -> str:
    """The replica a session id names: what comes before its first dot ("" where it has none)."""
    name, separator, _ = session_id.partition(SEPARATOR)
    return name if separator else ""


class ReplicaRouter:
    """Client's session calls over several replicas (see the module's docstring).

    targets: the replicas' addresses (:func:`~handgraph.clients.client.server_address` forms),
    in the order that breaks ties between equally loaded replicas. The other arguments are
    Client's, the same for every replica.
    """

    def __init__(
        self,
        targets: Sequence[str],
        token: str | None = None,
        tls: TlsFiles | bool | None = None,
        timeout_s: float = 60.0,
        reconnect_attempts: int = 20,
    ):
        if not targets:
            raise ReplicaError("expected at least one replica address")
        self.clients = [Client(target, token, tls, timeout_s, reconnect_attempts) for target in targets]
        self._by_name: dict[str, Client] = {}  # replica name -> its Client, as learnt from it
        try:
            self._discover()
        except BaseException:
            self.close()  # a refused list leaves no channel open
            raise

    # -- plumbing ---------------------------------------------------------------------------

    def __enter__(self) -> ReplicaRouter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for client in self.clients:
            client.close()

    @property
    def replicas(self) -> dict[str, str]:
        """The replicas learnt so far: name -> address."""
        return {name: client.target for name, client in self._by_name.items()}

    def _discover(self) -> tuple[dict[Client, pb.ServerInfo], ServiceError | None]:
        """Every replica's name and load, asked now: those that answered, and the last failure
        of one that did not (None if all answered). A replica that is down is learnt later."""
        answers: dict[Client, pb.ServerInfo] = {}
        failure = None
        for client in self.clients:
            try:
                info = client.server_info(timeout_s=PROBE_TIMEOUT_S)
            except ServiceError as error:
                if error.code not in PROBE_SKIPS:
                    raise  # a refused token, TLS: every later call would fail the same way
                failure = error
                continue
            if not info.replica:
                raise ReplicaError(f"{client.target} has no replica name: start each replica with handgraph serve --replica-name NAME")
            known = self._by_name.setdefault(info.replica, client)
            if known is not client:
                raise ReplicaError(f"{known.target} and {client.target} are both replica {info.replica!r}: each replica needs its own name")
            answers[client] = info
        return answers, failure

    def client_of(self, session_id: str) -> Client:
        """The Client of the replica that holds ``session_id``; UnknownReplica where the id names
        none of the list (after asking again the replicas not heard from yet)."""
        name = replica_of(session_id)
        if name not in self._by_name:
            self._discover()
        if name not in self._by_name:
            silent = [client.target for client in self.clients if client not in self._by_name.values()]
            raise UnknownReplica(
                f"session {session_id!r} names replica {name!r}, which is none of {sorted(self._by_name)} (at "
                f"{', '.join(c.target for c in self.clients)})" + (f"; not answering now: {', '.join(silent)}" if silent else "")
            )
        return self._by_name[name]

    def _least_loaded(self) -> list[Client]:
        """The replicas that answer, least loaded first: open sessions per stream slot (a
        replica with more workers takes more), ties in the list's order."""
        answers, failure = self._discover()
        if not answers:
            raise failure
        return sorted(answers, key=lambda client: answers[client].open_sessions / max(1, answers[client].stream_capacity))

    def _on_least_loaded(self, call, skip: Sequence[Client] = (), refusal: ServiceError | None = None):
        """``call(client)`` on the least loaded replica but those of ``skip``, or on the next
        where it is full or leaving, or did not answer a create in time (:func:`_try_next`); the
        last refusal (``refusal`` where every replica that answers is skipped) if none takes it."""
        for client in self._least_loaded():
            if client in skip:
                continue
            try:
                return call(client)
            except ServiceError as error:
                if not _try_next(error):
                    raise
                refusal = error
        raise refusal

    # -- sessions ---------------------------------------------------------------------------

    def create_session(
        self,
        rig: Rig,
        config: EstimatorConfig | None = None,
        hands=DEFAULT_HANDS,
        session_id: str = "",
        associate: bool = False,
    ) -> RemoteSession:
        """Client.create_session on the least loaded replica. A ``session_id`` chosen by the
        caller (so that a retried create is recognised) must begin with a replica's name and a
        dot: the session is created there."""
        if session_id:
            return self.client_of(session_id).create_session(rig, config, hands, session_id, associate)
        create = lambda client: client.create_session(rig, config, hands, "", associate)  # noqa: E731
        return RoutedSession(self, self._on_least_loaded(create), create)

    def session(self, rig: Rig, config: EstimatorConfig | None = None, hands=DEFAULT_HANDS, session_id: str = "", associate: bool = False) -> RemoteSession:
        """A new session, for ``with``: it is closed when the block ends."""
        return self.create_session(rig, config, hands, session_id, associate)

    def get_session(self, session_id: str) -> pb.Session:
        return self.client_of(session_id).get_session(session_id)

    def close_session(self, session_id: str) -> pb.Session:
        return self.client_of(session_id).close_session(session_id)

    def resume_session(self, session_id: str, rig: Rig) -> RemoteSession:
        """A handle on an existing session, on its replica (after the client process restarted)."""
        return self.client_of(session_id).resume_session(session_id, rig)

    # -- batch ------------------------------------------------------------------------------

    def smooth(self, rig: Rig, detections: Detections, config: EstimatorConfig | None = None, method: str = "batch", **options) -> Poses:
        """Client.smooth (same options) on the least loaded replica."""
        return self._on_least_loaded(lambda client: client.smooth(rig, detections, config, method=method, **options))


def _try_next(error: ServiceError) -> bool:
    """Whether a refusal of a new session means trying the next replica: it is full or leaving
    (TRY_NEXT), or its create timed out (DEADLINE_EXCEEDED: a replica too busy to answer; if it
    made the session after all, that one expires unused after its idle_timeout_s)."""
    return error.code in TRY_NEXT or (error.code == grpc.StatusCode.DEADLINE_EXCEEDED and error.what == CREATE_SESSION)


class RoutedSession(RemoteSession):
    """A session the router placed (no id chosen by the caller). Until it holds a frame it is
    not yet bound to its replica: a stream refused at open for want of room there
    (RESOURCE_EXHAUSTED: no worker has room for another live stream) moves it to the least
    loaded replica that has not refused it, as a new session (a new id, naming that replica;
    the empty one closed). From its first frame on it is pinned: its estimator and journal are
    on its replica, and a refusal is the caller's, as on Client."""

    def __init__(self, router: ReplicaRouter, placed: RemoteSession, create):
        self._adopt(placed)
        self._router = router
        self._create = create  # client -> a new RemoteSession there, as this one was made

    def _adopt(self, placed: RemoteSession) -> None:
        vars(self).update(vars(placed))  # its client, id, hands, committed sequence, counters

    def stream_messages(self, messages, on_revision=None, window: int = 8):
        source = _Taken(messages)
        refused: list[Client] = []
        while True:
            try:
                yield from super().stream_messages(source, on_revision, window)
                return
            except ServiceError as error:
                # Refused at open, before any frame left here, on a session that holds none: move it.
                if error.code != grpc.StatusCode.RESOURCE_EXHAUSTED or source.taken or self.committed >= 0:
                    raise
                refused.append(self.client)
                self._move(refused, error)

    def _move(self, refused: list[Client], refusal: ServiceError) -> None:
        """To a new session on the least loaded replica not in ``refused``; ``refusal`` if none is left."""
        old_client, old_id = self.client, self.id
        self._adopt(self._router._on_least_loaded(self._create, skip=refused, refusal=refusal))
        try:
            old_client.close_session(old_id)
        except ServiceError:
            pass  # it holds nothing, and expires unused after the replica's idle_timeout_s


class _Taken:
    """An iterator that says whether anything was taken from it."""

    def __init__(self, items):
        self._items = iter(items)
        self.taken = False

    def __iter__(self):
        return self

    def __next__(self):
        item = next(self._items)
        self.taken = True
        return item
