"""How the command line fails: the exit statuses and the errors that mean "bad input".

A bad argument or input file is one line on stderr and exit status 2. Only the error types in
:data:`INPUT_ERRORS` count as bad input: each is raised where our code checks what the user
gave it, with a message naming the file or option. Any other exception, a plain ValueError from
our own code included, is a bug and shows its traceback (exit status 1, by Python).
"""

from __future__ import annotations

from handgraph.clients.archive.manifest import ManifestError
from handgraph.clients.frontend.errors import FrontEndInputError
from handgraph.clients.replicas import ReplicaError
from handgraph.estimators.camera import CalibrationError
from handgraph.estimators.config import ConfigError
from handgraph.estimators.io import FormatError
from handgraph.estimators.kinematics import KinematicsError
from handgraph.service.auth import TokenFileError
from handgraph.service.config import ServerConfigError

EXIT_USAGE = 2  # a bad argument or input file
EXIT_REMOTE = 1  # the server refused or failed the call
EXIT_UNAVAILABLE = 1  # models or the sample photo could not be had (no registry access, for example)
EXIT_FAILED_RECORDINGS = 1  # handgraph batch: some recording failed (the others are done)
EXIT_INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT


class UsageError(Exception):
    """A bad argument or input file, found by a command itself: reported in one line, exit status 2."""


# FileNotFoundError is not here: main() reports it as bad input too, by the missing file's name.
INPUT_ERRORS: tuple[type[Exception], ...] = (
    UsageError,
    CalibrationError,
    ConfigError,
    FormatError,
    FrontEndInputError,  # VideoError, ModelFileError
    KinematicsError,
    ManifestError,
    ReplicaError,  # --servers: a replica without a name, two of one name, a session of none
    ServerConfigError,
    TokenFileError,
)


def flag_usage_error(error: FrontEndInputError) -> Exception:
    """The front end's error worded for the command line: a message that starts with the
    parameter at fault starts with the option of the same name instead (``max_frames`` ->
    ``--max-frames``). Errors about a file come back as they are."""
    if error.parameter is None or not str(error).startswith(error.parameter):
        return error
    flag = "--" + error.parameter.replace("_", "-")
    return UsageError(flag + str(error)[len(error.parameter) :])
