"""The pipeline config: nested pydantic models, loaded from YAML and dumped into every results folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from mapping.config import MappingConfig
from odom.datasets.synthetic import SyntheticConfig
from odom.errors import ConfigError
from odom.yamlio import read_yaml_mapping
from odom.visualize import VisualizationConfig
from registration.config import RIENetConfig, load_rienet_config

REPO_ROOT = Path(__file__).resolve().parents[1]
Method = Literal["rienet", "rienet-only", "kiss-icp"]


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DataConfig(StrictModel):
    cache_dir: Path | None = None  # synthetic cache; default <repo>/.cache or $LIDAR_ODOM_CACHE
    correct_kitti_scan: bool = True  # KITTI's vertical-angle fix, as kiss-icp applies it
    synthetic: SyntheticConfig = Field(default_factory=SyntheticConfig)


class KissIcpConfig(StrictModel):
    """kiss-icp settings used by the baseline and by the refinement step."""

    max_range_m: float = 100.0
    min_range_m: float = 0.0
    # kiss-icp deskews only scans with per-point times: .pcd/.ply scans with a t/timestamp/time field
    # (as kiss-icp's generic loader reads them) and synthetic sequences with data.synthetic.sweep_distortion.
    # KITTI .bin scans carry none (kiss-icp's own KITTI loader passes none either).
    deskew: bool = True
    voxel_size_m: float | None = None  # None: max_range / 100, as kiss-icp does
    max_points_per_voxel: int = 20
    initial_threshold_m: float = 2.0
    min_motion_th_m: float = 0.1


class KeyframeConfig(StrictModel):
    enabled: bool = True
    distance_m: float = 4.0
    rotation_deg: float = 10.0
    min_inlier_ratio: float = 0.25  # a new keyframe when the keyframe match degrades below this
    voxel_size_m: float = 0.5  # stored down-sampled scan
    refine: bool = True  # kiss-icp's point-to-point ICP of the scan on the keyframe's points
    max_icp_dev_m: float = 0.3  # refinement moving the odometry guess by more: no factor
    max_icp_dev_deg: float = 1.0
    # Register to the keyframe every n-th frame after it, and always on the frame that becomes
    # the next keyframe (the keyframe-to-keyframe factor); 1 = every frame.
    match_every: int = Field(4, ge=1)


class FallbackConfig(StrictModel):
    min_mean_weight: float = 0.15
    # Weighted RMS of RIENet's own residuals ||T p_i - q'_i||: a sanity bound. Guided pseudo-targets
    # average a point's 8 nearest sampled target points, so the residual is about the sample spacing
    # (1.1-1.8 m on KITTI 01 and the synthetic town); 0.6 m rejected every guided estimate.
    max_rmse_m: float = 2.5
    # Use RIENet's estimate only when its point-to-plane fit to the target scan's voxels
    # (Registrar.fit_error) is below this fraction of the fit of the guess it started from: on
    # smooth motion ICP keeps starting from the motion model, and RIENet replaces the guess where
    # the motion model breaks. 0.8 was set a priori, not tuned on a benchmark. None: no fit check.
    better_fit_ratio: float | None = Field(0.8, gt=0.0)
    # A gate on ICP's start: RIENet's accepted estimate seeds ICP only where it departs from the
    # constant-velocity prediction by more than this many kiss-icp adaptive thresholds (kiss-icp's
    # model error: translation plus the rotation's chord at max range; the threshold is kiss-icp's
    # running estimate of its motion model's error). The factor keeps RIENet's inlier weights either
    # way. 3: ICP's correspondences reach 3 thresholds, so within that ICP from the prediction finds
    # the same match. On 912 such seeded frames of nine held-out synthetic runs, ICP from RIENet's
    # start ended +0.027 +- 0.010 cm further from the truth (translation) than ICP from the
    # prediction, and no different in rotation; the 27 beyond 3 kept their rescues (docs/results.md,
    # session 22). None: every accepted estimate seeds ICP.
    seed_icp_beyond_thresholds: float | None = Field(3.0, ge=0.0)
    max_prediction_dev_m: float = 1.5  # RIENet vs constant-velocity prediction
    max_prediction_dev_deg: float = 5.0
    # ICP beyond the bounds above (from the prediction) still stands when its point-to-plane fit to
    # the previous scan (Registrar.fit_error) is below this fraction of the prediction's: the scan
    # itself then says the motion changed (a start while moving, a dropped frame, a hard brake).
    # Without it a start at 2 m per frame (KITTI 01 at every second frame) kept the zero-velocity
    # prediction for good: 4.7 deg / 2.0 m per frame against kiss-icp's 0.063 deg / 3.2 cm
    # (docs/results.md, session 16). None: ICP beyond the bounds is always rejected.
    icp_beyond_bounds_fit_ratio: float | None = Field(0.8, gt=0.0)
    max_icp_dev_m: float = 0.5  # ICP refinement moving the RIENet estimate by more than this
    max_icp_dev_deg: float = 2.0
    # A motion-model fallback factor gets the constant-velocity model's own per-frame
    # uncertainty, not a scaled registration covariance: scaling an already clamped
    # covariance by 100 gave radians of rotation sigma and an indeterminate ISAM2 system
    # (synthetic/08, frame 26).
    motion_sigma_rot_rad: float = 0.05
    motion_sigma_trans_m: float = 0.5
    icp_downweight: float = 4.0  # covariance scale when RIENet failed but ICP from the prediction held


class StartupConfig(StrictModel):
    """Odometry covariances while a start from a zero-velocity prediction settles (odom.startup)."""

    # Off: every factor carries its registration covariance from the first frame on.
    enabled: bool = True
    # The constant-velocity model has settled once ICP moved its prediction by at most settle_m on
    # settle_frames frames in a row; until then each odometry factor's covariance is raised by that
    # correction squared per axis (angle and length). 0.1 m is above the 95th percentile of the
    # steady-state corrections on synthetic/05 and 06 (0.058, 0.063 m) and KITTI 01 (0.084 m)
    # (docs/results.md, session 21).
    settle_m: float = Field(0.1, gt=0.0)
    settle_frames: int = Field(5, ge=1)


class OdometryConfig(StrictModel):
    method: Method = "rienet"
    refine: bool = True
    # "default": the shipped registration/weights/<preset>.pt; a path; or "none" (random init, tests only)
    rienet_weights: str = "default"
    # Frame-to-frame and frame-to-keyframe RIENet matches each point among only its this many
    # nearest target points once the motion-model guess is applied (guided matching; None: all
    # 2048). On validation pairs from a 0.25 m / 0.8 deg guess: 0.21 m / 0.40 deg against the dense
    # map's 2.5 m / 2.3 deg, at 16 against 44 ms (registration/weights/MODEL_CARD.md).
    guided_candidates: int | None = Field(8, ge=1)
    # Predict the motion since the last scan over as many sensor periods as the timestamps say have
    # passed (odom.kiss.FrameIntervals), not one scan's: a dropped frame doubles it. KITTI 01 with 3
    # of every 10 frames dropped: 0.0595 -> 0.0550 deg per frame (docs/results.md, session 16).
    # The kiss-icp baseline keeps kiss-icp's per-scan model.
    interval_aware_prediction: bool = True
    kiss_icp: KissIcpConfig = Field(default_factory=KissIcpConfig)
    keyframes: KeyframeConfig = Field(default_factory=KeyframeConfig)
    fallback: FallbackConfig = Field(default_factory=FallbackConfig)
    startup: StartupConfig = Field(default_factory=StartupConfig)


class PipelineConfig(StrictModel):
    data: DataConfig = Field(default_factory=DataConfig)
    odometry: OdometryConfig = Field(default_factory=OdometryConfig)
    registration: RIENetConfig = Field(default_factory=lambda: load_rienet_config("fast"))
    mapping: MappingConfig = Field(default_factory=MappingConfig)
    visualization: VisualizationConfig = Field(default_factory=VisualizationConfig)

    @field_validator("registration", mode="before")
    @classmethod
    def _registration_preset(cls, value: Any) -> Any:
        # `registration: {preset: paper, n_iters: 2}` starts from the preset file, then applies overrides.
        if isinstance(value, dict):
            preset = value.get("preset", "fast")
            base = load_rienet_config(preset).model_dump()
            base.update(value)
            return base
        return value


def apply_run_options(
    config: PipelineConfig,
    method: Method | None = None,
    refine: bool = True,
    keyframes: bool = True,
    loop_closure: bool = True,
) -> PipelineConfig:
    """The command-line method and ablation switches (--method, --no-refine, --no-keyframes,
    --no-loop-closure), applied to `config` in place; `rienet-only` never refines."""
    odo = config.odometry
    if method is not None:
        odo.method = method
    if odo.method == "rienet-only" or not refine:
        odo.refine = False
    if not keyframes:
        odo.keyframes.enabled = False
    if not loop_closure:
        config.mapping.loop_closure.enabled = False
    return config


def load_config(path: str | Path | None = None) -> PipelineConfig:
    """Defaults, overridden by a YAML file when given."""
    if path is None:
        return PipelineConfig()
    path = Path(path)
    data = read_yaml_mapping(path)
    try:
        return PipelineConfig(**data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"{path}: {where}: {first['msg']} ({exc.error_count()} error(s))") from exc


def dump_config(config: PipelineConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))
