"""mapping/'s exceptions: every error it raises is a :class:`MappingError`."""

from __future__ import annotations


class MappingError(Exception):
    """The pose graph, loop closure or global map got invalid input or failed."""
