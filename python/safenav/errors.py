"""The safenav exception tree. Every error safenav raises on bad input is a
`SafenavError`; the ones caused by a bad argument are also `ValueError`s."""

from __future__ import annotations

__all__ = [
    "CheckpointError",
    "ConfigError",
    "InvalidValueError",
    "RecordingError",
    "SafenavError",
    "ShapeError",
    "SimulationError",
]


class SafenavError(Exception):
    """Base of every error safenav raises deliberately."""


class ConfigError(SafenavError, ValueError):
    """An inconsistent or unknown configuration value (e.g. an unknown layer name)."""


class ShapeError(SafenavError, ValueError):
    """An array of the wrong shape, dtype or memory layout."""


class InvalidValueError(SafenavError, ValueError):
    """A value that is NaN, infinite or outside its valid range."""


class CheckpointError(SafenavError):
    """A checkpoint that cannot be read: truncated, corrupted or incompatible."""


class SimulationError(SafenavError):
    """The simulator could not continue (e.g. a physics blow-up)."""


class RecordingError(SafenavError):
    """A recorded episode that cannot be read: truncated, corrupted or of an unknown
    format version. The message names the file."""
