"""The service's failures, each with its gRPC status code and google.rpc error details.

Every failure the service reports on purpose is a :class:`ServiceError`; the servicer turns it
into a status with rich details (BadRequest field violations, QuotaFailure, PreconditionFailure),
so a client can tell which field or which limit is at fault without parsing messages. The wire
conversion's own errors (handgraph.v1.convert) become ServiceErrors in :func:`from_wire`.
docs/service.md has the table of conditions and codes.
"""

from __future__ import annotations

import grpc
from google.protobuf import any_pb2
from google.rpc import code_pb2, error_details_pb2, status_pb2
from grpc_status import rpc_status
from handgraph.v1.convert import FieldViolation, InvalidFields, OverLimit, SequenceGap, WireError, describe

# A status travels in the response's trailing metadata: grpc-message, and the details as
# base64 in grpc-status-details-bin. A default grpcio client accepts 8 KiB of metadata (its soft
# limit; past it calls fail at random, past 16 KiB always, with "received metadata size exceeds
# hard limit" instead of the status). So a status stays well under that: at most 20 violations
# then one saying how many more, each text clipped, and the details at most 3 KiB (4 KiB as
# base64) beside a message of at most 512 characters.
MAX_VIOLATIONS = 20
MAX_TEXT_CHARS = 240
MAX_MESSAGE_CHARS = 512
MAX_DETAILS_BYTES = 3072


def clip(text: str, limit: int = MAX_TEXT_CHARS) -> str:
    """``text`` cut to ``limit`` characters, marked with an ellipsis where it was cut."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ServiceError(Exception):
    """A failure reported to the client with ``code``; ``details`` are google.rpc messages."""

    code: grpc.StatusCode = grpc.StatusCode.INTERNAL
    reason = "internal"  # the label of the rejections metric

    def __init__(self, message: str):
        super().__init__(message)
        self.message = clip(message, MAX_MESSAGE_CHARS)

    def details(self) -> list:
        return []

    def to_status(self) -> grpc.Status:
        status = status_pb2.Status(code=getattr(code_pb2, self.code.name), message=self.message)
        for detail in self.details():
            packed = any_pb2.Any()
            packed.Pack(detail)
            status.details.append(packed)
        return rpc_status.to_status(status)


class InvalidArgument(ServiceError):
    code = grpc.StatusCode.INVALID_ARGUMENT
    reason = "invalid_argument"

    def __init__(self, violations: list[FieldViolation]):
        super().__init__(describe(violations))
        self.violations = list(violations)

    @classmethod
    def of(cls, field: str, description: str) -> InvalidArgument:
        return cls([FieldViolation(field, description)])

    def details(self) -> list:
        """A BadRequest with the first violations that fit (see MAX_VIOLATIONS), then one
        violation counting those left out; ``violations`` keeps them all."""
        bad = error_details_pb2.BadRequest()
        for listed, v in enumerate(self.violations):
            if listed == MAX_VIOLATIONS:
                break
            bad.field_violations.add(field=clip(v.field), description=clip(v.description))
            if bad.ByteSize() > MAX_DETAILS_BYTES - 2 * MAX_TEXT_CHARS:  # leave room for the count
                del bad.field_violations[-1]
                break
        else:
            listed = len(self.violations)
        if listed < len(self.violations):
            rest = self.violations[listed:]
            bad.field_violations.add(field=clip(rest[0].field), description=f"and {len(rest)} more violation{'s' if len(rest) > 1 else ''}, not listed")
        return [bad]


class QuotaExceeded(ServiceError):
    """A limit (sessions, cameras, queue depth, concurrent calls) was reached."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED

    def __init__(self, subject: str, description: str):
        super().__init__(f"{subject}: {description}")
        self.subject = clip(subject)
        self.description = clip(description)
        self.reason = f"quota:{subject}"

    def details(self) -> list:
        return [
            error_details_pb2.QuotaFailure(
                violations=[error_details_pb2.QuotaFailure.Violation(subject=self.subject, description=self.description)]
            )
        ]


class FailedPrecondition(ServiceError):
    code = grpc.StatusCode.FAILED_PRECONDITION

    def __init__(self, kind: str, subject: str, description: str):
        super().__init__(f"{subject}: {description}")
        self.kind, self.subject, self.description = clip(kind), clip(subject), clip(description)
        self.reason = f"precondition:{kind}"

    def details(self) -> list:
        return [
            error_details_pb2.PreconditionFailure(
                violations=[
                    error_details_pb2.PreconditionFailure.Violation(
                        type=self.kind, subject=self.subject, description=self.description
                    )
                ]
            )
        ]


class NotFound(ServiceError):
    code = grpc.StatusCode.NOT_FOUND
    reason = "not_found"


class AlreadyExists(ServiceError):
    code = grpc.StatusCode.ALREADY_EXISTS
    reason = "already_exists"


class Aborted(ServiceError):
    """The call lost a race it cannot win (a newer stream took the session over)."""

    code = grpc.StatusCode.ABORTED
    reason = "aborted"


class Unavailable(ServiceError):
    """Try again: the server is shutting down or a worker is being restarted."""

    code = grpc.StatusCode.UNAVAILABLE
    reason = "unavailable"


class DeadlineExceeded(ServiceError):
    code = grpc.StatusCode.DEADLINE_EXCEEDED
    reason = "deadline"


def from_wire(error: WireError) -> ServiceError:
    """The status a conversion error is reported with: malformed fields are INVALID_ARGUMENT,
    a count over a limit RESOURCE_EXHAUSTED, a sequence gap FAILED_PRECONDITION."""
    if isinstance(error, InvalidFields):
        return InvalidArgument(error.violations)
    if isinstance(error, OverLimit):
        return QuotaExceeded(error.subject, error.description)
    if isinstance(error, SequenceGap):
        return FailedPrecondition("SEQUENCE_GAP", error.field, error.description)
    raise TypeError(f"no status for {type(error).__name__}")
