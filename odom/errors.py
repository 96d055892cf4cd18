"""The project's exception hierarchy; every library error derives from :class:`OdomError`.

Library code raises these; ``tools/`` catch ``OdomError``, print one line and exit non-zero.
"""

from __future__ import annotations


class OdomError(Exception):
    """Root of every error raised by odom/, registration/ and mapping/."""


class ConfigError(OdomError):
    """A config file or option is invalid."""


class DatasetError(OdomError):
    """A sequence, scan, calibration or pose file is missing or malformed."""


class BadScanError(DatasetError):
    """One scan of an otherwise readable sequence is unusable (truncated, empty, all NaN)."""


class CheckpointError(OdomError):
    """A weights file is missing, corrupt or was trained with another config."""


class RegistrationError(OdomError):
    """Registration received invalid input (too few points, wrong shape)."""


class MappingError(OdomError):
    """The pose graph or map was used inconsistently."""
