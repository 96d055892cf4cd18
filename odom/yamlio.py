"""Reading YAML config files with errors that name the file (odom's ConfigError)."""

from __future__ import annotations

from pathlib import Path

from odom.errors import ConfigError
from registration.yamlio import read_yaml_mapping as _read


def read_yaml_mapping(path: Path, what: str = "config") -> dict:
    """The top-level mapping of a YAML file (empty file: {}); ConfigError on anything else."""
    return _read(path, what, ConfigError)
