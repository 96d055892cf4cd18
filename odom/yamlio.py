"""Reading YAML config files with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import yaml

from odom.errors import ConfigError


def read_yaml_mapping(path: Path, what: str = "config") -> dict:
    """The top-level mapping of a YAML file (empty file: {}); ConfigError on anything else."""
    if not path.is_file():
        raise ConfigError(f"{path}: {what} file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level of the {what} file must be a mapping")
    return data
