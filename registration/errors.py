"""registration/'s exceptions: every error it raises derives from :class:`RIENetError`.

The layers above own their bases (``odom.errors.OdomError``, ``mapping.errors.MappingError``);
the tools catch all three and print one line.
"""

from __future__ import annotations


class RIENetError(Exception):
    """Root of every error raised by registration/."""


class ConfigError(RIENetError):
    """A RIENet or training config is invalid."""


class DatasetError(RIENetError):
    """Training data (a pack, a scan) is missing or malformed."""


class CheckpointError(RIENetError):
    """A weights file is missing, corrupt or was trained with another config."""


class RegistrationError(RIENetError):
    """Registration received invalid input (too few points, wrong shape)."""
