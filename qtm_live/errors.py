"""The exception tree of qtm-live.

QtmLiveError                 anything a user can cause; the CLI prints it as one line
 +-- ConfigError             a bad marker set or pipeline config (names the file and key)
 +-- C3DError                a broken, truncated or unsupported C3D file (names the file)
 +-- ProtocolError           bytes that are not valid QTM RT (names what broke)
 +-- InputFileError          any other unreadable input file (CSV, truth files)
"""

from __future__ import annotations


class QtmLiveError(Exception):
    """Root of every error a user can cause; the CLI shows its message without a traceback."""


class ConfigError(QtmLiveError):
    """A configuration file or value is invalid."""


class C3DError(QtmLiveError):
    """A C3D file cannot be read or written."""


class ProtocolError(QtmLiveError):
    """Bytes received do not follow the QTM RT protocol."""


class InputFileError(QtmLiveError):
    """An input file (CSV, truth) is missing or malformed."""
