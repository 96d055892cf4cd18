"""The RIENet config fields a checkpoint pins (plain Python: no pydantic needed to read them)."""

from __future__ import annotations

# Fields that change the network's parameters or what it was trained to see; a checkpoint
# stores them and refuses to load into a config that differs in any of them.
MODEL_FIELDS: tuple[str, ...] = (
    "emb_dims",
    "conv_channels",
    "edge_conv",
    "k",
    "k2",
    "alpha",
    "refine_matching",
    "inlier_module",
    "kernel_size",
    "edge_channels",
    "attention_channels",
    "weight_hidden",
    "voxel_size",
    "voxel_method",
    "coord_scale",
)

# Model fields added after checkpoints were first shipped: the value a checkpoint without them implies.
MODEL_FIELD_DEFAULTS: dict[str, object] = {"voxel_method": "centroid", "edge_conv": "static"}
