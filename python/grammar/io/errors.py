"""The errors of the Python file readers. Each is a grammar.FileFormatError (the native readers'
error, a ValueError), so `except grammar.FileFormatError` catches a bad file of any kind; the
message names the file, where in it (line, frame, field) and the offending value."""
from __future__ import annotations

from .._native import FileFormatError


class TrackFormatError(FileFormatError):
    """A track or result file that cannot be read: the message names the file and the problem."""


class KeypointFormatError(FileFormatError):
    """A keypoint file that cannot be read: the message names the file, the frame and the problem."""
