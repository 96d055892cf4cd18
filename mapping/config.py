"""Config models of the mapping back end (pose graph, loop closure, global map).

Defaults are sized for KITTI-scale driving: 10 Hz scans, ~1 m per frame, sequences of a
few kilometres and a few thousand frames.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

FactorKindName = Literal["odometry", "keyframe", "loop_closure", "motion_prior"]


class MotionPriorConfig(BaseModel):
    """The smooth-motion factor on consecutive poses (mapping.motion_prior), in the final batch
    optimisation only: ISAM2's online estimates are without it. Opt-in: it lowers the per-frame
    errors but raises the drift on long paths (docs/decisions.md)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = False  # opt-in (docs/decisions.md)
    # velocity: penalise velocity changes (three poses); acceleration: penalise acceleration
    # changes (four poses), which leaves a steady acceleration free.
    model: Literal["velocity", "acceleration"] = "acceleration"
    # Isotropic per-axis sigmas from the KITTI ground-truth paths 00 and 02-10 at 10 Hz: the 90th percentile
    # over sequences of the largest per-axis std of the change of velocity (or of acceleration).
    accel_sigma_mps2: float = Field(1.7, gt=0.0)  # velocity model
    angular_accel_sigma_dps2: float = Field(18.0, gt=0.0)
    jerk_sigma_mps3: float = Field(29.0, gt=0.0)  # acceleration model
    angular_jerk_sigma_dps3: float = Field(216.0, gt=0.0)
    # With the prior on, odometry factors carry a running average of the registration covariances
    # (mapping.noise.CovarianceAverage), this weight on the latest; 1: each frame's own (docs/decisions.md).
    odometry_covariance_average: float = Field(0.01, gt=0.0, le=1.0)
    # No factor across an interval this many times longer or shorter than its neighbour
    # (dropped scans): the smooth-motion assumption does not span a gap.
    max_interval_ratio: float = Field(3.0, ge=1.0)


class PoseGraphConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    robust_kernel: Literal["huber", "cauchy", "none"] = "huber"
    # Threshold on the whitened residual norm: a right 6-DoF factor's is about sqrt(6) = 2.45,
    # so k=3 leaves it quadratic.
    robust_k: float = Field(3.0, gt=0.0)
    # The factor kinds with the robust kernel (priors never); odometry stays quadratic (docs/decisions.md).
    robust_kinds: list[FactorKindName] = Field(default_factory=lambda: ["keyframe", "loop_closure", "motion_prior"])
    prior_sigma_rot: float = Field(1e-4, gt=0.0)  # rad, anchors the first pose
    prior_sigma_trans: float = Field(1e-4, gt=0.0)  # m
    # Clamps on the per-axis sigmas (eigenvalues of each 3x3 block) of measured covariances, which
    # can be over-confident (many inliers) or near singular (a tunnel, a highway).
    min_sigma_rot: float = Field(1e-4, gt=0.0)  # rad (~0.006 deg)
    max_sigma_rot: float = Field(0.5, gt=0.0)  # rad (~29 deg)
    min_sigma_trans: float = Field(1e-3, gt=0.0)  # m
    max_sigma_trans: float = Field(5.0, gt=0.0)  # m
    # QR, not ISAM2's default Cholesky, which declares long well-posed chains indeterminate
    # (docs/decisions.md).
    factorization: Literal["qr", "cholesky"] = "qr"
    isam_relinearize_threshold: float = Field(0.01, gt=0.0)
    isam_relinearize_skip: int = Field(1, ge=1)
    # Extra ISAM2 iterations after an update that carried a loop closure: one Gauss-Newton
    # step does not absorb a large correction.
    isam_extra_updates_on_loop: int = Field(2, ge=0)
    motion_prior: MotionPriorConfig = Field(default_factory=MotionPriorConfig)
    batch_optimize: bool = True  # run Levenberg-Marquardt on the full graph at the end
    batch_max_iterations: int = Field(100, ge=1)

    @model_validator(mode="after")
    def _check_ranges(self) -> PoseGraphConfig:
        if self.min_sigma_rot > self.max_sigma_rot:
            raise ValueError("min_sigma_rot must be <= max_sigma_rot")
        if self.min_sigma_trans > self.max_sigma_trans:
            raise ValueError("min_sigma_trans must be <= max_sigma_trans")
        return self


class LoopClosureConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    radius_m: float = Field(10.0, gt=0.0)  # search radius in the current estimate
    # A candidate must be both this far apart in time and in frames (10 Hz -> 300 frames).
    min_time_gap_s: float = Field(30.0, ge=0.0)
    min_frame_gap: int = Field(100, ge=0)
    max_candidates: int = Field(3, ge=1)  # radius candidates per query
    # Verification targets (RIENet input, kiss-icp map, plane normals) of this many recent
    # candidates are kept: in a revisit the same old keyframes are candidates of query after query.
    verification_cache: int = Field(8, ge=0)
    # The coarse kiss-icp stage of a verification aligns the query scan down-sampled to this many
    # kiss-icp voxels (1.5: the source resolution kiss-icp registers its own frames at); the
    # point-to-plane stage after it uses the query's 0.3 m voxels.
    coarse_source_voxels: float = Field(1.5, gt=0.0)
    # Gates applied to the registration of a candidate pair.
    min_inlier_ratio: float = Field(0.3, ge=0.0, le=1.0)
    min_mean_weight: float = Field(0.3, ge=0.0, le=1.0)
    max_rmse_m: float = Field(0.5, gt=0.0)
    # RIENet and the ICP that refines it must agree; repetitive streets fool either one alone.
    max_consensus_m: float = Field(1.0, gt=0.0)
    max_consensus_deg: float = Field(3.0, gt=0.0)
    # ICP, started from RIENet's estimate, may instead end within those bounds of the odometry
    # guess: two starts reaching one alignment (docs/decisions.md).
    guess_consensus: bool = True
    # A closure may correct the estimate by at most this + drift_frac * path since the candidate.
    min_correction_bound_m: float = Field(1.0, ge=0.0)
    max_drift_frac: float = Field(0.03, ge=0.0)
    # Pairwise consistency: two closures whose old ends and whose recent ends are each within
    # consistency_window_frames, composed with the odometry between them, must agree within
    # consistency_max_m / _deg + consistency_odometry_sigmas standard deviations of that odometry +
    # consistency_drift_frac of its path. Of closures that disagree the largest agreeing set stays;
    # a tie withdraws them all until a later closure decides (docs/decisions.md).
    consistency_check: bool = True
    consistency_window_frames: int = Field(40, ge=1)
    consistency_max_m: float = Field(0.15, gt=0.0)
    consistency_max_deg: float = Field(0.3, gt=0.0)
    consistency_odometry_sigmas: float = Field(1.0, ge=0.0)
    consistency_drift_frac: float = Field(0.0, ge=0.0)
    # Scan-context descriptor: finds revisits that drift has moved outside radius_m.
    use_descriptor: bool = True
    descriptor_rings: int = Field(20, ge=2)
    descriptor_sectors: int = Field(60, ge=4)
    descriptor_max_radius_m: float = Field(80.0, gt=0.0)
    # Added to z so that ground returns are positive (KITTI velodyne is 1.73 m above ground).
    descriptor_height_offset_m: float = Field(2.0)
    descriptor_max_distance: float = Field(0.25, ge=0.0, le=2.0)  # cosine distance, 0..2
    descriptor_ring_key_candidates: int = Field(10, ge=1)  # pre-selected by the ring key
    descriptor_max_candidates: int = Field(1, ge=0)  # added on top of the radius candidates


class MapConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    voxel_size_m: float = Field(0.5, gt=0.0)  # output map resolution
    keyframe_voxel_m: float = Field(1.0, gt=0.0)  # stored copy of each keyframe
    max_range_m: float = Field(80.0, gt=0.0)  # drop far, sparse returns from keyframes
    max_points_per_keyframe: int = Field(20_000, ge=1)
    # Bound on all stored points (float32: 12 B each -> 8e6 points = 96 MB); when exceeded
    # every stored keyframe is thinned by half.
    max_points: int = Field(8_000_000, ge=1)
    seed: int = 0  # for the per-keyframe random cap


class MappingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    pose_graph: PoseGraphConfig = Field(default_factory=PoseGraphConfig)
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    map: MapConfig = Field(default_factory=MapConfig)
