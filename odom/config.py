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
Method = Literal["rienet", "rienet-only", "kiss-icp", "kiss-icp+fpfh"]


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
    # Deskew scans with per-point times (.pcd/.ply with a t/timestamp/time field, synthetic scans
    # with data.synthetic.sweep_distortion) by the constant-velocity motion; KITTI .bin scans have none.
    deskew: bool = True
    voxel_size_m: float | None = None  # None: max_range / 100, as kiss-icp does
    max_points_per_voxel: int = 20
    initial_threshold_m: float = 2.0
    min_motion_th_m: float = 0.1


class KeyframeConfig(StrictModel):
    enabled: bool = True
    distance_m: float = 4.0
    rotation_deg: float = 10.0
    min_inlier_ratio: float = 0.25  # the next keyframe begins when the keyframe match's inlier ratio drops below this
    voxel_size_m: float = 0.5  # stored down-sampled scan
    refine: bool = True  # kiss-icp's point-to-point ICP of the scan on the keyframe's points
    max_icp_dev_m: float = 0.3  # refinement moving the odometry guess by more: no factor
    max_icp_dev_deg: float = 1.0
    # Register to the keyframe every n-th frame after it, and always on the frame that becomes the
    # next keyframe (the keyframe-to-keyframe factor); 1 = every frame (docs/decisions.md).
    match_every: int = Field(4, ge=1)


class FallbackConfig(StrictModel):
    """When RIENet's estimate, or ICP's result, may replace the constant-velocity prediction."""

    min_mean_weight: float = 0.15  # RIENet's mean inlier weight below this: fallback
    # Bound on the weighted RMS of RIENet's residuals ||T p_i - q'_i||, a sanity bound: guided, the
    # residual is about the sample spacing, 1.1-1.8 m (docs/decisions.md).
    max_rmse_m: float = 2.5
    # Use RIENet's estimate only when its point-to-plane fit to the target scan's voxels
    # (Registrar.fit_error) is below this fraction of its guess's; None: no fit check (docs/decisions.md).
    better_fit_ratio: float | None = Field(0.8, gt=0.0)
    # RIENet's accepted estimate seeds ICP only where it departs from the prediction by more than this
    # many kiss-icp adaptive thresholds (in kiss-icp's model error); otherwise ICP starts from the
    # prediction. The factor keeps RIENet's inlier weights either way. None: every accepted estimate
    # seeds ICP (docs/decisions.md).
    seed_icp_beyond_thresholds: float | None = Field(3.0, ge=0.0)
    max_prediction_dev_m: float = 1.5  # bounds of RIENet's estimate and ICP's result around the prediction
    max_prediction_dev_deg: float = 5.0
    # The sensor period those bounds are set for: at a longer period (a low rate) they widen by the
    # period in whole multiples of this, as the constant-velocity model's error grows; None: fixed
    bounds_period_s: float | None = Field(0.1, gt=0.0)
    # ICP beyond those bounds still stands when its point-to-plane fit to the previous scan is below
    # this fraction of the prediction's; None: it is always rejected (docs/decisions.md).
    icp_beyond_bounds_fit_ratio: float | None = Field(0.8, gt=0.0)
    max_icp_dev_m: float = 0.5  # ICP moving RIENet's estimate by more: the factor is trusted less
    max_icp_dev_deg: float = 2.0
    # Sigmas of a motion-model fallback factor: the constant-velocity model's own per-frame
    # uncertainty, not a scaled registration covariance (docs/decisions.md).
    motion_sigma_rot_rad: float = 0.05
    motion_sigma_trans_m: float = 0.5
    # covariance scale of a frame whose ICP from the prediction held without RIENet's estimate: its
    # check failed, or on the triggers schedule it did not run
    icp_downweight: float = 4.0


class StartupConfig(StrictModel):
    """Odometry covariances while a start from a zero-velocity prediction settles (odom.startup)."""

    # Off: every factor carries its registration covariance from the first frame on.
    enabled: bool = True
    # Settled once ICP moved the prediction by at most settle_m on settle_frames frames in a row; until
    # then each odometry factor's covariance is raised by that correction squared per axis (docs/decisions.md).
    settle_m: float = Field(0.1, gt=0.0)
    settle_frames: int = Field(5, ge=1)


class SpeedSweepConfig(StrictModel):
    """Arcs tried where a low sensor rate leaves the motion unknown (odom.speed_sweep): a start at
    speed puts scans metres apart, beyond ICP's basin from zero motion, and a turn begun between two
    scans puts them degrees off the constant-velocity prediction."""

    enabled: bool = True
    max_speed_mps: float = Field(35.0, gt=0.0)  # the longest arc tried, per second of interval
    step_m: float = Field(1.0, gt=0.0)  # spacing of the lengths, within ICP's basin on the local map
    max_yaw_rate_dps: float = Field(30.0, gt=0.0)  # the widest turn tried, per second of interval
    yaw_step_deg: float = Field(2.0, gt=0.0)
    sample_points: int = Field(512, ge=16)  # the scan's points that score each arc
    starts: int = Field(3, ge=1)  # the best local minima of the fit that ICP refines
    # coarse to fine: the fit on every coarse_step-th length and turn, then each minimum's neighbours
    # on the full grid (at every 8th frame of KITTI 01: 725 arcs, at most 219 so); 1: every arc
    coarse_step: int = Field(2, ge=1)
    # On the other frames at a low rate, arcs around the prediction's own (its length +-around_length_m
    # by around_step_m, its turn +-max_yaw_rate_dps x the interval by around_yaw_step_deg) replace it
    # where one fits below reinit.switch_fit_ratio of its fit: a turn begun or ended between two scans
    around_prediction: bool = True
    around_length_m: float = Field(2.0, gt=0.0)
    around_step_m: float = Field(0.5, gt=0.0)
    around_yaw_step_deg: float = Field(1.0, gt=0.0)


class ReinitConfig(StrictModel):
    """Re-initialisation where the constant-velocity prediction cannot be trusted (odom.reinit):
    the scan is registered to the previous one from no guess (RIENet's global regime, or
    FPFH+RANSAC for kiss-icp+fpfh), and ICP on the local map refines each hypothesis (zero motion,
    the prediction, the global estimate); the best fit to the previous scan decides."""

    enabled: bool = True
    start_frames: int = Field(1, ge=0)  # the first frames after the first scan (zero-velocity prediction)
    low_rate_period_s: float = Field(0.15, gt=0.0)  # a sensor period above this is a low rate,
    low_rate_start_frames: int = Field(3, ge=0)  # where the start lasts this many frames
    gap_periods: int = Field(2, ge=2)  # a timestamp gap of at least this many sensor periods
    # ICP's health: a correction of its start beyond this many kiss-icp adaptive thresholds
    # (kiss-icp's model error); None: not checked
    max_correction_thresholds: float | None = Field(3.0, gt=0.0)
    max_fit_m: float | None = Field(None, gt=0.0)  # ICP's mean truncated residual to the previous scan
    fit_max_distance_m: float = Field(2.0, gt=0.0)  # residual truncation of the fit [m]
    # Each hypothesis's ICP stops after this many iterations and only the winner's runs on to
    # convergence: from a wrong start kiss-icp spends its 500 iterations (seconds a scan) in vain.
    # None: every hypothesis to convergence.
    hypothesis_icp_iterations: int | None = Field(30, ge=1)
    # Where the speed sweep runs (a start or a low rate with scans more than low_rate_period_s apart)
    # its arcs make up to six hypotheses, most of them wrong: each stops after this many (docs/decisions.md)
    sweep_hypothesis_icp_iterations: int | None = Field(10, ge=1)
    # Another hypothesis replaces the default one (ICP's own result on an ICP-health trigger, else
    # the prediction) only with a fit below this fraction of the default's: where the scene is
    # degenerate, fits barely differ and the default stands
    switch_fit_ratio: float = Field(0.8, gt=0.0, le=1.0)
    # A hypothesis that turns more than this from the prediction is implausible for a vehicle between
    # two scans, however well it fits: a symmetric street fits a scan turned ~160 deg
    max_turn_deg: float = Field(30.0, gt=0.0)
    # start and low-rate triggers with scans more than low_rate_period_s apart (at 10 Hz ICP converges
    # from zero motion): arcs along the heading as further hypotheses
    sweep: SpeedSweepConfig = Field(default_factory=SpeedSweepConfig)
    # With scans at most low_rate_period_s apart the global registration (RIENet's or FPFH's) runs only
    # where no other hypothesis fits the previous scan within this [m]: where ICP from the prediction
    # or from zero motion already fits, it could not win. Right fits are 0.26-0.45 m at 10 Hz on the
    # town, the city scans and KITTI 01, wrong ones 0.88-1.35 m (docs/decisions.md). None: always.
    global_fit_m: float | None = Field(0.5, gt=0.0)
    # RIENet's global estimate from a consensus over its matches (registration.global_estimator:
    # ransac) becomes a hypothesis only with at least this many inliers: on the validation packs at
    # 2048 points the right ones had 29-268 (the highway the fewest); wrong ones in a climbing
    # synthetic start, where no fit tells the hypotheses apart, 4 and 18 (docs/decisions.md)
    min_consensus_inliers: int = Field(25, ge=0)


class DegeneracyConfig(StrictModel):
    """ICP where the scan's own geometry pins too few directions (odom.degeneracy): "hold" keeps
    ICP's start (the prediction, or RIENet's accepted estimate); "remap" keeps ICP's correction
    only along the directions the scan constrains (solution remapping, docs/decisions.md)."""

    enabled: bool = True
    response: Literal["hold", "remap"] = "hold"
    # A direction is weak below this many points' worth of planar evidence (rotations at lever_m)
    min_information: float = Field(5.0, gt=0.0)
    # The scan is degenerate with more weak directions than this (of 6): a corridor (1) or a road
    # between walls (2) still holds ICP on the local map; an open field with a few poles does not.
    max_weak_directions: int = Field(2, ge=0, le=5)
    lever_m: float = Field(10.0, gt=0.0)
    sample_points: int = Field(256, ge=16)  # the scan's points whose normals enter the information


class OdometryConfig(StrictModel):
    method: Method = "rienet"
    refine: bool = True
    # "default": the shipped registration/weights/<preset>.pt; a path; or "none" (random init, tests only)
    rienet_weights: str = "default"
    # Frame-to-frame and frame-to-keyframe RIENet matches each point among only its this many nearest
    # target points once the guess is applied (guided matching); None: all 2048 (docs/decisions.md).
    guided_candidates: int | None = Field(8, ge=1)
    # Predict over as many sensor periods as the timestamps say have passed (odom.kiss.FrameIntervals),
    # not one scan's; the kiss-icp baseline keeps kiss-icp's per-scan model (docs/decisions.md).
    interval_aware_prediction: bool = True
    kiss_icp: KissIcpConfig = Field(default_factory=KissIcpConfig)
    keyframes: KeyframeConfig = Field(default_factory=KeyframeConfig)
    fallback: FallbackConfig = Field(default_factory=FallbackConfig)
    startup: StartupConfig = Field(default_factory=StartupConfig)
    reinit: ReinitConfig = Field(default_factory=ReinitConfig)
    degeneracy: DegeneracyConfig = Field(default_factory=DegeneracyConfig)
    # Where RIENet's frame-to-frame estimate runs: only on re-initialisations (the ICP from the
    # prediction stands elsewhere) and keyframes, or on every frame (docs/decisions.md).
    rienet_schedule: Literal["every_frame", "triggers"] = "triggers"

    @property
    def rienet_every_frame(self) -> bool:
        """Whether RIENet runs on every frame: its schedule says so, or nothing refines its estimate
        (rienet-only, --no-refine), where it is the odometry."""
        return self.rienet_schedule == "every_frame" or not self.refine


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
