"""The front end's input errors: what a caller gave it (a video, a model file, an argument) is at fault;
and its warning, for an input it accepts but a user should know about.

Each message names the file or the parameter and says what was expected. They subclass
ValueError, as a bad argument to a function does; any other ValueError from the front end is a
bug in it.
"""

from __future__ import annotations


class FrontEndInputError(ValueError):
    """A bad input to the front end. ``parameter``: the name of the function parameter at fault
    (the message then starts with it, so that a caller can name its own option instead), or
    None where a file is at fault (the message then starts with the file)."""

    def __init__(self, message: str, parameter: str | None = None):
        super().__init__(message)
        self.parameter = parameter


class ModelFileError(FrontEndInputError):
    """A model file that onnxruntime cannot load, or whose inputs or outputs are not those of the
    model it was given as."""


class FrontEndWarning(UserWarning):
    """An input the front end goes on with but whose result may be wrong: a video that ends
    before the others (every camera is cut to it), a camera whose detections do not fit its
    calibration (videos in the wrong order). The message names the video or the camera."""
