"""Reading YAML config files with errors that name the file."""

from __future__ import annotations

from pathlib import Path

from registration.errors import ConfigError


def read_yaml_mapping(path: Path, what: str = "config", error: type[Exception] = ConfigError) -> dict:
    """The top-level mapping of a YAML file (empty file: {}); `error` on anything else."""
    import yaml

    if not path.is_file():
        raise error(f"{path}: {what} file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise error(f"{path}: invalid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise error(f"{path}: top level of the {what} file must be a mapping")
    return data
