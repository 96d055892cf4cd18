"""RIENet configuration: one pydantic model; presets are registration/presets/<preset>.yaml (package data)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from registration import ransac
from registration.errors import ConfigError
from registration.yamlio import read_yaml_mapping
from registration.fields import MODEL_FIELD_DEFAULTS, MODEL_FIELDS  # noqa: F401  (re-exported)

PRESET_DIR = Path(__file__).resolve().parent / "presets"  # package data: works from any install



class GlobalRansacConfig(BaseModel):
    """RANSAC over the matching maps' mutual best matches, where register() has no guess and
    `global_estimator: ransac` (registration.ransac)."""

    model_config = ConfigDict(extra="forbid")

    inlier_m: float = Field(ransac.INLIER_M, gt=0.0)  # a match within this of its target counts for a hypothesis
    samples: int = Field(ransac.SAMPLES, ge=1)  # triplets drawn
    max_hypotheses: int = Field(ransac.MAX_HYPOTHESES, ge=1)  # of those that keep their lengths, fitted and scored


class RIENetConfig(BaseModel):
    """Defaults are the paper's KITTI setting (registration/presets/paper.yaml)."""

    model_config = ConfigDict(extra="forbid")

    preset: str = "paper"
    # DGCNN point features
    k: int = Field(32, ge=2)  # kNN graph on xyz, built once per cloud
    conv_channels: list[int] = [32, 32, 64, 128]  # 1x1 edge convs, concatenated
    # static: each layer on the edge vectors (the paper); propagated: EdgeConv on the previous
    # layer's features over the same graph, a receptive field of one more neighbourhood per layer
    edge_conv: Literal["static", "propagated"] = "static"
    emb_dims: int = Field(512, ge=1)
    # matching map refinement (Eq. 2-3)
    k2: int = Field(8, ge=2)  # neighbourhood of the score S, the edge vectors and L_n
    alpha: float = 0.5
    refine_matching: bool = True
    # inlier evaluation
    inlier_module: Literal["graph", "mlp"] = "graph"
    kernel_size: Literal[1, 3] = 3  # 1x3 EdgeConv (paper) or the 1x1 ablation
    edge_channels: list[int] = [16, 32]  # EdgeConv v
    attention_channels: int = 16  # u: edge_channels[-1] -> 16 -> 16
    weight_hidden: int = 8  # g: 16 -> 8 -> 1
    # iterations
    n_iters: int = Field(3, ge=1)
    n_iters_with_init: int = Field(3, ge=1)  # when the caller gives an initial guess
    reextract_features: bool = True
    # input
    num_points: int = Field(2048, ge=16)
    voxel_size: float = Field(0.3, ge=0.0)  # metres; 0 disables down-sampling
    # centroid: each voxel's mean on open3d's grid (both presets, the shipped weights); first: its
    # first point (kiss-icp's voxeliser), which needs weights trained on it (docs/decisions.md)
    voxel_method: Literal["centroid", "first"] = "centroid"
    coord_scale: float = Field(1.0, gt=0.0)  # metres per network unit (clouds are centred on the target)
    min_points: int = Field(32, ge=3)  # fewer valid input points -> RegistrationError
    # unsupervised loss
    top_k_inliers: int = Field(1024, ge=1)
    huber_beta: float = Field(0.0009, gt=0.0)  # metres^2 (on squared NN distances)
    gamma: float = 1.0
    theta: float = 1.0
    # inference
    inlier_threshold: float = 0.5  # fitness.inlier_ratio = mean(w > threshold)
    # Up to this guess rotation the first iteration reuses the source's cached features instead of
    # re-extracting them at the guess (the DGCNN sees only edge vectors; docs/decisions.md).
    feature_reuse_max_deg: float = Field(2.0, ge=0.0)
    # From no guess: the paper's weighted SVD over the pseudo targets, or a consensus (RANSAC) over
    # each iteration's mutual best matches, the iteration with the most inliers winning.
    global_estimator: Literal["svd", "ransac"] = "svd"
    global_ransac: GlobalRansacConfig = Field(default_factory=GlobalRansacConfig)
    covariance_model: Literal["point_to_plane", "point_to_point"] = "point_to_plane"
    sigma_floor: float = Field(0.01 / 3**0.5, gt=0.0)  # metres; residual std floor of the covariance
    device: Literal["auto", "cpu", "cuda"] = "auto"
    keep_freed_memory: bool = True  # glibc mallopt: reuse freed (N, M) maps (see api.keep_freed_memory)
    seed: int = 0

    @model_validator(mode="after")
    def _check(self) -> "RIENetConfig":
        if not self.conv_channels or any(c < 1 for c in self.conv_channels):
            raise ValueError("conv_channels must be a non-empty list of positive ints")
        if len(self.edge_channels) != 2 or any(c < 1 for c in self.edge_channels):
            raise ValueError("edge_channels must be two positive ints")
        if self.kernel_size == 3 and self.k2 < 3:
            raise ValueError("kernel_size 3 needs k2 >= 3")
        if self.num_points <= max(self.k, self.k2):
            raise ValueError("num_points must exceed k and k2")
        return self

    def model_fields_dict(self) -> dict:
        return {name: getattr(self, name) for name in MODEL_FIELDS}


def load_rienet_config(preset_or_path: str | Path = "paper") -> RIENetConfig:
    """Load a preset name (registration/presets/<preset>.yaml) or a YAML file path."""
    path = Path(preset_or_path)
    if not (path.suffix in (".yaml", ".yml") or path.exists()):
        path = PRESET_DIR / f"{preset_or_path}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))
            raise ConfigError(f"unknown RIENet preset {preset_or_path!r} (known: {', '.join(known)})")
    data = read_yaml_mapping(path, "RIENet config")
    data = data.get("registration", data)  # accept a nested `registration:` section too
    try:
        return RIENetConfig(**data)
    except (ValidationError, TypeError) as exc:
        raise ConfigError(f"{path}: invalid RIENet config: {exc}") from exc
