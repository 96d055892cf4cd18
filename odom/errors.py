"""odom/'s exceptions: every error it raises derives from :class:`OdomError`.

registration/ and mapping/ own their bases (``registration.errors.RIENetError``,
``mapping.errors.MappingError``). odom's errors of the same kind also derive from theirs, so
``except registration.errors.ConfigError`` catches a config error from any layer. ``tools/``
catch all three bases (``LIBRARY_ERRORS``), print one line and exit non-zero.
"""

from __future__ import annotations

from mapping.errors import MappingError
from registration import errors as _registration


class OdomError(Exception):
    """Root of every error raised by odom/."""


class ConfigError(OdomError, _registration.ConfigError):
    """A config file or option is invalid."""


class DatasetError(OdomError, _registration.DatasetError):
    """A sequence, scan, calibration or pose file is missing or malformed."""


class BadScanError(DatasetError):
    """One scan of an otherwise readable sequence is unusable (truncated, empty, all NaN)."""


class CheckpointError(OdomError, _registration.CheckpointError):
    """A weights file is missing, corrupt or was trained with another config."""


class RegistrationError(OdomError, _registration.RegistrationError):
    """Registration received invalid input (too few points, wrong shape)."""


# Every library error a tool reports as one line.
LIBRARY_ERRORS: tuple[type[Exception], ...] = (OdomError, _registration.RIENetError, MappingError)

__all__ = ["BadScanError", "CheckpointError", "ConfigError", "DatasetError", "LIBRARY_ERRORS", "MappingError",
           "OdomError", "RegistrationError"]
