"""Model checkpoints: the state_dict plus the config fields that fix the architecture."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from registration.errors import CheckpointError
from registration.fields import MODEL_FIELD_DEFAULTS, MODEL_FIELDS

if TYPE_CHECKING:
    from registration.config import RIENetConfig

FORMAT = "rienet-checkpoint/1"


def save_checkpoint(path: str | Path, model: nn.Module, config: "RIENetConfig", extra: dict[str, Any] | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": FORMAT,
            "state_dict": model.state_dict(),
            "model_config": config.model_fields_dict(),
            "config": config.model_dump(),
            "extra": extra or {},
        },
        path,
    )


def _read(path: Path) -> dict[str, Any]:
    """The torch dict at path; CheckpointError naming the file where it is missing or no dict."""
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types on a non-torch file
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: not a RIENet checkpoint (got {type(data).__name__})")
    return data


def stored_config(path: str | Path) -> dict[str, Any]:
    """The RIENet config fields a weight file or a pack-training state was saved with, to build
    its model from; CheckpointError naming the file where it holds none."""
    path = Path(path)
    data = _read(path)
    if "config" not in data:
        raise CheckpointError(f"{path}: no stored RIENet config in this checkpoint")
    return dict(data["config"])


def load_checkpoint(path: str | Path, config: "RIENetConfig", ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    """Read and check a checkpoint; returns its dict (state_dict, model_config, config, extra).

    Raises CheckpointError naming the file when it is missing, not a checkpoint, or was saved
    with model fields that differ from `config` (other than those in `ignore`).
    """
    path = Path(path)
    data = _read(path)
    missing = [key for key in ("format", "state_dict", "model_config") if key not in data]
    if missing:
        raise CheckpointError(f"{path}: not a RIENet checkpoint (missing keys: {', '.join(missing)})")
    saved = data["model_config"]
    expected = config.model_fields_dict()
    saved = {**MODEL_FIELD_DEFAULTS, **saved}
    diffs = [
        f"{name} (checkpoint {saved.get(name)!r}, config {expected[name]!r})"
        for name in MODEL_FIELDS
        if name not in ignore and saved.get(name) != expected[name]
    ]
    if diffs:
        raise CheckpointError(f"{path}: checkpoint was trained with another config: {'; '.join(diffs)}")
    return data


def load_model_weights(
    path: str | Path, model: nn.Module, config: "RIENetConfig", ignore: tuple[str, ...] = ()
) -> dict[str, Any]:
    """load_checkpoint + load_state_dict (strict); key mismatches raise CheckpointError."""
    data = load_checkpoint(path, config, ignore)
    try:
        model.load_state_dict(data["state_dict"], strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{Path(path)}: state_dict does not fit the model ({exc})") from exc
    return data
