"""Trajectory metrics: KITTI devkit t_rel/r_rel, ATE after SE(3) alignment, per-frame RPE.

Every function takes ground truth and estimate as (F, 4, 4) T_world_sensor stacks of the
same frame and length. The devkit part follows the official KITTI odometry devkit
(``evaluate_odometry.cpp``): segments of 100..800 m measured along the ground-truth path,
a new start every 10 frames, the end of a segment being the first frame whose cumulative
distance exceeds (strictly, as in the devkit) the start's distance plus the length.
"""

from __future__ import annotations

import json
import resource
import sys
import warnings
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from mapping.factor_errors import LoopClosureErrors, OdometryFactorErrors  # noqa: F401  (re-exported)
from odom.errors import DatasetError
from odom.trajectory import cumulative_distance, invert, rotation_angle_deg

if TYPE_CHECKING:  # odom.frontend imports this module
    from odom.frontend import FrontendSummary

KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP_FRAMES = 10
# The devkit's error-vs-speed plots: bins at 2, 4, ..., 24 m/s, each taking the segments within
# +-2 m/s (so neighbouring bins overlap), drawn only with at least 3 segments.
KITTI_SPEEDS_MPS = tuple(float(v) for v in range(2, 25, 2))
KITTI_SPEED_HALF_WIDTH_MPS = 2.0
KITTI_MIN_PLOTTED_SEGMENTS = 3
KITTI_FRAME_PERIOD_S = 0.1  # the devkit's 10 Hz, which a segment's speed assumes


@dataclass
class SegmentError:
    """Devkit errors averaged over all segments of one length."""

    length_m: float
    t_rel_pct: float
    r_rel_deg_per_100m: float
    count: int


@dataclass
class SpeedBinError:
    """Devkit errors averaged over the segments driven at speed_mps +- 2 m/s (the devkit's
    error-vs-speed plots). A segment's speed is its length over the time from its first frame to
    its last plus one frame period: at 10 Hz the devkit's length over 0.1 s per frame."""

    speed_mps: float
    t_rel_pct: float
    r_rel_deg_per_100m: float
    count: int

    @property
    def plotted(self) -> bool:
        """Whether the devkit draws this bin: at least 3 segments."""
        return self.count >= KITTI_MIN_PLOTTED_SEGMENTS


@dataclass
class DevkitResult:
    """Devkit errors: None with a reason when the path is too short for any segment."""

    t_rel_pct: float | None
    r_rel_deg_per_100m: float | None
    reason: str | None
    segments: list[SegmentError]
    speed_bins: list[SpeedBinError] = field(default_factory=list)  # every bin with a segment


@dataclass
class TrajectoryMetrics:
    """All metrics of one estimate against ground truth. Per-frame arrays are numpy."""

    frames: int
    path_m: float
    kitti_t_rel_pct: float | None
    kitti_r_rel_deg_per_100m: float | None
    kitti_reason: str | None
    segments: list[SegmentError]
    ate_rmse_m: float
    rpe_rot_deg: float
    rpe_trans_m: float
    end_error_m: float  # position error of the last frame, first poses coincident (no alignment)
    path_lengths_m: np.ndarray  # (F,) cumulative GT distance
    ate_per_frame_m: np.ndarray  # (F,) position error after alignment
    rpe_rot_deg_per_frame: np.ndarray  # (F-1,) error of the motion frame i -> i+1
    rpe_trans_m_per_frame: np.ndarray  # (F-1,)
    alignment: np.ndarray  # (4, 4) rigid transform taking the estimate onto the GT world
    speed_bins: list[SpeedBinError] = field(default_factory=list)  # devkit errors by driving speed


def rotation_angle_rad(R: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices (..., 3, 3) in radians (atan2-based, exact for tiny angles)."""
    return np.radians(rotation_angle_deg(R))


def _check_pair(gt_poses: np.ndarray, est_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt = np.asarray(gt_poses, dtype=np.float64)
    est = np.asarray(est_poses, dtype=np.float64)
    for name, poses in (("ground truth", gt), ("estimate", est)):
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise DatasetError(f"{name} poses must be (F, 4, 4), got {poses.shape}")
        if not np.isfinite(poses).all():
            raise DatasetError(f"{name} poses contain NaN or inf")
    if len(gt) != len(est):
        raise DatasetError(f"ground truth has {len(gt)} poses but the estimate has {len(est)}")
    if len(gt) < 2:
        raise DatasetError(f"need at least 2 poses to evaluate, got {len(gt)}")
    return gt, est


def _error_transforms(
    gt: np.ndarray, est: np.ndarray, first: np.ndarray, last: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation angle (rad) and translation norm (m) of E = inv(dT_est) @ dT_gt per pair."""
    d_gt = invert(gt[first]) @ gt[last]  # (S, 4, 4)
    d_est = invert(est[first]) @ est[last]
    E = invert(d_est) @ d_gt
    return rotation_angle_rad(E[:, :3, :3]), np.linalg.norm(E[:, :3, 3], axis=1)


def kitti_devkit_errors(
    gt_poses: np.ndarray,
    est_poses: np.ndarray,
    lengths_m: tuple[float, ...] = KITTI_LENGTHS_M,
    step_frames: int = KITTI_STEP_FRAMES,
    timestamps: np.ndarray | None = None,
) -> DevkitResult:
    """KITTI devkit t_rel (%) and r_rel (deg/100 m), averaged over all segments, per length and
    per driving speed. `timestamps` (F,) [s] time the segments; None: frames 0.1 s apart, as the
    devkit assumes."""
    gt, est = _check_pair(gt_poses, est_poses)
    stamps = _frame_times(timestamps, len(gt))
    dist = cumulative_distance(gt)  # (F,)
    starts = np.arange(0, len(gt), step_frames)  # (S0,)
    lengths = np.asarray(lengths_m, dtype=np.float64)  # (L,)
    # dist is non-decreasing, so side="right" is the first index with dist > dist[start] + len.
    last = np.searchsorted(dist, dist[starts][:, None] + lengths[None, :], side="right")  # (S0, L)
    first = np.broadcast_to(starts[:, None], last.shape)
    seg_len = np.broadcast_to(lengths[None, :], last.shape)
    valid = last < len(gt)
    if not valid.any():
        reason = (
            f"ground-truth path is {dist[-1]:.1f} m, shorter than the shortest KITTI segment "
            f"({lengths.min():.0f} m)"
        )
        return DevkitResult(None, None, reason, [])
    first, last, seg_len = first[valid], last[valid], seg_len[valid]  # (S,)
    r_err, t_err = _error_transforms(gt, est, first, last)
    t_rel = t_err / seg_len  # (S,) fraction
    r_rel = r_err / seg_len  # (S,) rad/m
    segments = []
    for length in lengths:
        sel = seg_len == length
        if sel.any():
            segments.append(
                SegmentError(
                    length_m=float(length),
                    t_rel_pct=float(100.0 * t_rel[sel].mean()),
                    r_rel_deg_per_100m=float(np.degrees(r_rel[sel].mean()) * 100.0),
                    count=int(sel.sum()),
                )
            )
    # The devkit's speed is the length over (last - first + 1) frames of 0.1 s: the time from the
    # first frame to the last plus one period.
    period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else KITTI_FRAME_PERIOD_S
    speed = seg_len / (stamps[last] - stamps[first] + period)  # (S,) m/s
    return DevkitResult(
        t_rel_pct=float(100.0 * t_rel.mean()),
        r_rel_deg_per_100m=float(np.degrees(r_rel.mean()) * 100.0),
        reason=None,
        segments=segments,
        speed_bins=_speed_bins(speed, t_rel, r_rel),
    )


def _speed_bins(speed: np.ndarray, t_rel: np.ndarray, r_rel: np.ndarray) -> list[SpeedBinError]:
    """Per-speed means of the segments' t_rel (fraction) and r_rel (rad/m), every bin with a segment."""
    bins = []
    for v in KITTI_SPEEDS_MPS:
        sel = np.abs(speed - v) < KITTI_SPEED_HALF_WIDTH_MPS
        if sel.any():
            bins.append(SpeedBinError(speed_mps=v, t_rel_pct=float(100.0 * t_rel[sel].mean()),
                                      r_rel_deg_per_100m=float(np.degrees(r_rel[sel].mean()) * 100.0),
                                      count=int(sel.sum())))
    return bins


def timestamps_usable(timestamps: np.ndarray, n: int) -> bool:
    """Whether `timestamps` are n finite, increasing times that can time the devkit's segments."""
    stamps = np.asarray(timestamps, dtype=np.float64)
    return stamps.shape == (n,) and bool(np.isfinite(stamps).all()) and not np.any(np.diff(stamps) <= 0)


def _frame_times(timestamps: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) frame times [s]: the given ones, checked, or the devkit's 10 Hz."""
    if timestamps is None:
        return KITTI_FRAME_PERIOD_S * np.arange(n, dtype=np.float64)
    if not timestamps_usable(timestamps, n):
        raise DatasetError(f"timestamps must be {n} finite, increasing values, got shape {np.shape(timestamps)}")
    return np.asarray(timestamps, dtype=np.float64)


def align_se3(gt_positions: np.ndarray, est_positions: np.ndarray) -> np.ndarray:
    """Umeyama/Kabsch rigid alignment without scale: T (4, 4) minimising sum ||gt - T est||^2."""
    mu_gt = gt_positions.mean(axis=0)
    mu_est = est_positions.mean(axis=0)
    with warnings.catch_warnings():
        # Degenerate (collinear or static) paths leave the rotation about the line free; any is optimal.
        warnings.simplefilter("ignore", UserWarning)
        rot, _ = Rotation.align_vectors(gt_positions - mu_gt, est_positions - mu_est)
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = mu_gt - T[:3, :3] @ mu_est
    return T


def absolute_trajectory_error(gt_poses: np.ndarray, est_poses: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """ATE RMSE (m) of positions after SE(3) alignment, per-frame errors (F,) and the alignment (4, 4)."""
    gt, est = _check_pair(gt_poses, est_poses)
    T = align_se3(gt[:, :3, 3], est[:, :3, 3])
    aligned = est[:, :3, 3] @ T[:3, :3].T + T[:3, 3]  # (F, 3)
    per_frame = np.linalg.norm(aligned - gt[:, :3, 3], axis=1)
    return float(np.sqrt(np.mean(per_frame**2))), per_frame, T


def end_position_error(gt_poses: np.ndarray, est_poses: np.ndarray) -> float:
    """Position error (m) of the last frame once the estimate's first pose is put on the ground
    truth's: the drift accumulated over the run, which ATE's alignment spreads out."""
    gt, est = _check_pair(gt_poses, est_poses)
    anchored = gt[0] @ invert(est[0]) @ est[-1]
    return float(np.linalg.norm(anchored[:3, 3] - gt[-1][:3, 3]))


def relative_pose_errors(gt_poses: np.ndarray, est_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame RPE of the motions i -> i+1: rotation (F-1,) in degrees and translation (F-1,) in m.

    Two-pose stacks give the error of a single new frame (live logging)."""
    gt, est = _check_pair(gt_poses, est_poses)
    idx = np.arange(len(gt) - 1)
    r_err, t_err = _error_transforms(gt, est, idx, idx + 1)
    return np.degrees(r_err), t_err


@dataclass
class PairedRpeDifference:
    """Per-frame RPE of estimate b minus estimate a over the same frame pairs, as mean and its
    standard error: whether a difference of RPE means is larger than the frame-to-frame spread
    explains. Errors common to both (ground-truth noise) cancel in each pair."""

    pairs: int
    rot_deg: float  # mean of (b - a), degrees per frame
    rot_se_deg: float  # standard error of that mean
    trans_m: float  # metres per frame
    trans_se_m: float


def paired_difference(rot_a: np.ndarray, trans_a: np.ndarray, rot_b: np.ndarray, trans_b: np.ndarray) -> PairedRpeDifference:
    """From per-frame RPE arrays (F-1,) of two runs over the same frames."""
    arrays = [np.asarray(x, dtype=np.float64) for x in (rot_a, trans_a, rot_b, trans_b)]
    n = len(arrays[0])
    if any(x.shape != (n,) for x in arrays):
        raise DatasetError(f"paired RPE: per-frame arrays of different lengths {[x.shape for x in arrays]}")
    if n < 2:
        raise DatasetError(f"a paired RPE difference needs at least 2 frame pairs (3 poses), got {n}")

    def mean_se(d: np.ndarray) -> tuple[float, float]:
        return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d)))

    rot, rot_se = mean_se(arrays[2] - arrays[0])
    trans, trans_se = mean_se(arrays[3] - arrays[1])
    return PairedRpeDifference(n, rot, rot_se, trans, trans_se)


RPE_CSV_HEADER = "motion,rpe_rot_deg,rpe_trans_m"


def write_rpe_per_frame(path: str | Path, traj: TrajectoryMetrics) -> None:
    """rpe_per_frame.csv: the per-frame RPE of each motion i -> i+1, as metrics.json's means use them."""
    rows = [RPE_CSV_HEADER] + [f"{i},{r:.9g},{t:.9g}" for i, (r, t) in
                               enumerate(zip(traj.rpe_rot_deg_per_frame, traj.rpe_trans_m_per_frame))]
    Path(path).write_text("\n".join(rows) + "\n")


def read_rpe_per_frame(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(rotation deg, translation m) per motion from a rpe_per_frame.csv."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read per-frame RPE ({exc.strerror})") from exc
    if not lines or lines[0].strip() != RPE_CSV_HEADER:
        raise DatasetError(f"{path}: not a per-frame RPE file (first line must be {RPE_CSV_HEADER!r})")
    rot, trans = [], []
    for k, line in enumerate(lines[1:], start=2):
        parts = line.split(",")
        try:
            if len(parts) != 3 or int(parts[0]) != k - 2:
                raise ValueError
            rot.append(float(parts[1]))
            trans.append(float(parts[2]))
        except ValueError:
            raise DatasetError(f"{path}: line {k}: expected '{k - 2},<deg>,<m>', got {line!r}") from None
    return np.array(rot), np.array(trans)


def evaluate_trajectory(gt_poses: np.ndarray, est_poses: np.ndarray,
                        timestamps: np.ndarray | None = None) -> TrajectoryMetrics:
    """Devkit, ATE and RPE metrics of an estimate against ground truth (same frame, same length);
    `timestamps` (F,) [s] time the devkit's segment speeds (None: 10 Hz)."""
    gt, est = _check_pair(gt_poses, est_poses)
    devkit = kitti_devkit_errors(gt, est, timestamps=timestamps)
    ate, ate_per_frame, T_align = absolute_trajectory_error(gt, est)
    rpe_rot, rpe_trans = relative_pose_errors(gt, est)
    path = cumulative_distance(gt)
    return TrajectoryMetrics(
        frames=len(gt),
        path_m=float(path[-1]),
        kitti_t_rel_pct=devkit.t_rel_pct,
        kitti_r_rel_deg_per_100m=devkit.r_rel_deg_per_100m,
        kitti_reason=devkit.reason,
        segments=devkit.segments,
        ate_rmse_m=ate,
        rpe_rot_deg=float(rpe_rot.mean()),
        rpe_trans_m=float(rpe_trans.mean()),
        end_error_m=end_position_error(gt, est),
        path_lengths_m=path,
        ate_per_frame_m=ate_per_frame,
        rpe_rot_deg_per_frame=rpe_rot,
        rpe_trans_m_per_frame=rpe_trans,
        alignment=T_align,
        speed_bins=devkit.speed_bins,
    )


@dataclass
class KittiSetResult:
    """Devkit errors over several sequences. The KITTI devkit's overall figure averages every segment of
    every sequence alike, so long sequences weigh more; papers' tables often give the plain mean of
    the per-sequence figures instead (KISS-ICP's "mean over 00-10"). Both are here."""

    sequences: list[str]
    frames: int
    path_m: float
    segments: int  # devkit segments in all (0: every path shorter than 100 m)
    t_rel_pct: float | None  # over all segments, the devkit's overall figure
    r_rel_deg_per_100m: float | None
    mean_t_rel_pct: float | None  # mean over the sequences that have segments
    mean_r_rel_deg_per_100m: float | None
    ate_rmse_m: float  # over every frame of every sequence (each aligned on its own)
    rpe_rot_deg: float  # mean over every motion of every sequence
    rpe_trans_m: float
    speed_bins: list[SpeedBinError] = field(default_factory=list)  # over every segment, as the devkit's plots


def combine_sequences(names: list[str], runs: list[RunMetrics]) -> KittiSetResult:
    """The devkit's overall errors (and the per-sequence means) of several sequences' metrics, exact
    from each one's per-length segment means and counts, RMSE and per-frame means."""
    if len(names) != len(runs) or not runs:
        raise DatasetError(f"combine_sequences: {len(names)} names for {len(runs)} results")
    missing = [name for name, r in zip(names, runs) if r.path_m is None]
    if missing:
        raise DatasetError(f"combine_sequences: no ground-truth metrics for {', '.join(missing)}")
    segs = [s for r in runs for s in r.segments]
    count = sum(s.count for s in segs)
    with_segments = [r for r in runs if r.kitti_t_rel_pct is not None]
    frames = sum(r.frames for r in runs)
    motions = sum(r.frames - 1 for r in runs)
    return KittiSetResult(
        sequences=list(names),
        frames=frames,
        path_m=float(sum(r.path_m for r in runs)),
        segments=count,
        t_rel_pct=sum(s.count * s.t_rel_pct for s in segs) / count if count else None,
        r_rel_deg_per_100m=sum(s.count * s.r_rel_deg_per_100m for s in segs) / count if count else None,
        mean_t_rel_pct=float(np.mean([r.kitti_t_rel_pct for r in with_segments])) if with_segments else None,
        mean_r_rel_deg_per_100m=(float(np.mean([r.kitti_r_rel_deg_per_100m for r in with_segments]))
                                 if with_segments else None),
        ate_rmse_m=float(np.sqrt(sum(r.frames * r.ate_rmse_m**2 for r in runs) / frames)),
        rpe_rot_deg=float(sum((r.frames - 1) * r.rpe_rot_deg for r in runs) / motions),
        rpe_trans_m=float(sum((r.frames - 1) * r.rpe_trans_m for r in runs) / motions),
        speed_bins=combine_speed_bins([r.speed_bins for r in runs]),
    )


def combine_speed_bins(per_sequence: list[list[SpeedBinError]]) -> list[SpeedBinError]:
    """The per-speed errors over every segment of several sequences, exact from each bin's mean and count."""
    out = []
    for v in KITTI_SPEEDS_MPS:
        bins = [b for bins in per_sequence for b in bins if b.speed_mps == v]
        n = sum(b.count for b in bins)
        if n:
            out.append(SpeedBinError(v, sum(b.count * b.t_rel_pct for b in bins) / n,
                                     sum(b.count * b.r_rel_deg_per_100m for b in bins) / n, n))
    return out


def format_speed_bins(bins: list[SpeedBinError]) -> list[str]:
    """Plain-text rows of the devkit's error-vs-speed figures (only the bins it plots: >= 3 segments)."""
    shown = [b for b in bins if b.plotted]
    if not shown:
        return []
    lines = [f"{'speed [m/s]':>11}  {'t_rel [%]':>9}  {'r_rel [deg/100 m]':>17}  {'segments':>8}"]
    lines += [f"{b.speed_mps:>11.0f}  {b.t_rel_pct:>9.4f}  {b.r_rel_deg_per_100m:>17.4f}  {b.count:>8d}" for b in shown]
    return lines


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MiB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


@dataclass
class StageTimes:
    """Mean wall time per frame [ms] of the learned front end's stages (they add up to its frame time)."""

    prepare_ms: float = 0.0  # RIENet input of the new scan: voxels, sampling, kNN, target features
    rienet_ms: float = 0.0  # frame-to-frame RIENet and its checks
    refine_ms: float = 0.0  # kiss-icp refinement on its local map, map update
    covariance_ms: float = 0.0  # frame-to-frame factor covariance
    keyframe_ms: float = 0.0  # frame-to-keyframe registration and keyframe creation
    loop_closure_ms: float = 0.0  # candidate search and verification
    graph_ms: float = 0.0  # ISAM2 updates
    reinit_ms: float = 0.0  # re-initialisations: the global registration and its hypotheses' ICP
    other_ms: float = 0.0  # kiss-icp preprocessing, checks, bookkeeping


class FallbackReason(StrEnum):
    """Why a frame's pose did not come from RIENet's estimate (refined by ICP when refining)."""

    LOW_INLIER_WEIGHT = "low_inlier_weight"  # mean inlier weight below fallback.min_mean_weight
    HIGH_RESIDUAL = "high_residual"  # weighted RMS residual above fallback.max_rmse_m
    OFF_MOTION_MODEL = "off_motion_model"  # RIENet beyond the prediction's bounds (max_prediction_dev_*)
    # RIENet passed those checks but did not fit the previous scan below better_fit_ratio x the
    # prediction's fit: the prediction was as good, so it stood (smooth motion, not a failure)
    NO_BETTER_FIT = "no_better_fit"
    ICP_MOVED_ESTIMATE = "icp_moved_estimate"  # ICP moved RIENet's estimate beyond max_icp_dev_*
    # ICP left the prediction's bounds without fitting better: RIENet's estimate or the prediction stood
    ICP_REJECTED = "icp_rejected"
    BAD_SCAN = "bad_scan"  # unreadable or degenerate scan: the motion model alone
    # RIENet passed its checks on a scan that pins too few directions (odom.degeneracy): the fit
    # check means little there, so the estimate neither stands nor seeds ICP
    DEGENERATE_SCAN = "degenerate_scan"


@dataclass
class FallbackCounts:
    """Fallback frames by reason (FallbackReason's values); each frame is counted once, under the
    reason that decided its pose."""

    low_inlier_weight: int = 0
    high_residual: int = 0
    off_motion_model: int = 0
    no_better_fit: int = 0
    icp_moved_estimate: int = 0
    icp_rejected: int = 0
    bad_scan: int = 0
    degenerate_scan: int = 0

    def add(self, reason: FallbackReason) -> None:
        setattr(self, reason.value, getattr(self, reason.value) + 1)

    @property
    def total(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self))

    def summary(self) -> str:
        """'no_better_fit 30, off_motion_model 2', largest first; 'none' without fallbacks."""
        counts = sorted(((getattr(self, f.name), f.name) for f in fields(self)), key=lambda c: -c[0])
        return ", ".join(f"{name} {n}" for n, name in counts if n) or "none"


class Trigger(StrEnum):
    """Why a frame was re-initialised from no guess (odom.reinit)."""

    START = "start"  # one of the first frames: the prediction has no velocity yet
    LOW_RATE = "low_rate"  # the longer start at a low sensor rate (reinit.low_rate_*)
    GAP = "gap"  # a timestamp gap of reinit.gap_periods sensor periods or more
    ICP_HEALTH = "icp_health"  # ICP from the prediction corrected it too far or fitted poorly


@dataclass
class ReinitCounts:
    """Re-initialised frames by trigger (Trigger's values); `kept_global`: those whose pose came
    from the global estimate's hypothesis; `global_runs`: those where the global registration ran
    (odom.config.ReinitConfig.global_fit_m); `global_refused`: runs whose estimate the registration
    itself refused (a consensus below reinit.min_consensus_inliers); `global_ms`: the wall time of
    the runs, summed."""

    start: int = 0
    low_rate: int = 0
    gap: int = 0
    icp_health: int = 0
    kept_global: int = 0
    global_runs: int = 0
    global_ms: float = 0.0
    global_refused: int = 0

    def add(self, trigger: Trigger, kept_global: bool, ran_global: bool, global_ms: float,
            refused_global: bool = False) -> None:
        setattr(self, trigger.value, getattr(self, trigger.value) + 1)
        self.kept_global += kept_global
        self.global_runs += ran_global
        self.global_ms += global_ms
        self.global_refused += refused_global

    @property
    def ms_per_global_run(self) -> float | None:
        """Mean wall time of one global registration [ms] (RIENet from no guess, or FPFH+RANSAC);
        None where none ran."""
        return self.global_ms / self.global_runs if self.global_runs else None

    @property
    def total(self) -> int:
        return self.start + self.low_rate + self.gap + self.icp_health

    def summary(self) -> str:
        """'start 1, gap 2 (global kept 3)', with ', refused N' where the registration refused
        some; 'none' without re-initialisations."""
        parts = [f"{t.value} {getattr(self, t.value)}" for t in Trigger if getattr(self, t.value)]
        refused = f", refused {self.global_refused}" if self.global_refused else ""
        return f"{', '.join(parts)} (global kept {self.kept_global}{refused})" if parts else "none"


# The front end's counts that metrics.json carries, each under its FrontendSummary field's name.
SUMMARY_KEYS = ("keyframes", "keyframe_factors", "loop_closures", "loop_closures_withdrawn", "startup_frames",
                "fallbacks", "fallback_reasons", "icp_seeded_by_rienet", "icp_beyond_motion_model",
                "icp_degenerate", "graph_recoveries", "stage_ms", "reinitialisations")


@dataclass
class RunMetrics:
    """The summary written to a results folder's metrics.json. None = not applicable.

    ``frontend`` is the front end's summary of the run (``odom.frontend.FrontendSummary``):
    metrics.json holds its counts (SUMMARY_KEYS) as top-level keys beside this class's fields,
    every one null when there is none (poses scored by tools/evaluate.py). Read back from a file,
    it holds those counts only."""

    method: str
    frames: int
    path_m: float | None  # None: no ground truth, and so no error metrics
    kitti_t_rel_pct: float | None
    kitti_r_rel_deg_per_100m: float | None
    ate_rmse_m: float | None
    rpe_rot_deg: float | None
    rpe_trans_m: float | None
    seconds_per_frame: float | None = None
    peak_rss_mb: float | None = None
    mean_inlier_weight: float | None = None  # over the frames that have one (RIENet registrations)
    kitti_reason: str | None = None
    segments: list[SegmentError] = field(default_factory=list)
    speed_bins: list[SpeedBinError] = field(default_factory=list)  # devkit errors by driving speed
    end_error_m: float | None = None  # last frame's position error, first poses coincident
    loop_closure_errors: LoopClosureErrors | None = None  # with ground truth and at least one closure
    odometry_factor_errors: OdometryFactorErrors | None = None  # with ground truth (learned methods)
    frontend: FrontendSummary | None = None

    @classmethod
    def from_trajectory_metrics(
        cls,
        metrics: TrajectoryMetrics | None,
        method: str,
        frames: int | None = None,
        frontend: FrontendSummary | None = None,
        seconds_per_frame: float | None = None,
        peak_rss_mb: float | None = None,
        mean_inlier_weight: float | None = None,
        loop_closure_errors: LoopClosureErrors | None = None,
        odometry_factor_errors: OdometryFactorErrors | None = None,
    ) -> RunMetrics:
        """`frames` is required without trajectory metrics (no ground truth); with them it is theirs."""
        if metrics is None and frames is None:
            raise ValueError("frames is required when there are no trajectory metrics")
        run = cls(method, metrics.frames if metrics is not None else frames, None, None, None, None, None, None,
                  seconds_per_frame=seconds_per_frame, peak_rss_mb=peak_rss_mb, mean_inlier_weight=mean_inlier_weight,
                  kitti_reason="no ground truth", loop_closure_errors=loop_closure_errors,
                  odometry_factor_errors=odometry_factor_errors, frontend=frontend)
        if metrics is None:
            return run
        return replace(
            run,
            path_m=metrics.path_m,
            kitti_t_rel_pct=metrics.kitti_t_rel_pct,
            kitti_r_rel_deg_per_100m=metrics.kitti_r_rel_deg_per_100m,
            ate_rmse_m=metrics.ate_rmse_m,
            rpe_rot_deg=metrics.rpe_rot_deg,
            rpe_trans_m=metrics.rpe_trans_m,
            end_error_m=metrics.end_error_m,
            kitti_reason=metrics.kitti_reason,
            segments=list(metrics.segments),
            speed_bins=list(metrics.speed_bins),
        )

    def to_dict(self) -> dict[str, object]:
        """metrics.json's content: this class's fields, the front end's counts (SUMMARY_KEYS) beside them."""
        data = {f.name: _plain(getattr(self, f.name)) for f in fields(self) if f.name != "frontend"}
        s = self.frontend
        data.update({key: None if s is None else _plain(getattr(s, key)) for key in SUMMARY_KEYS})
        return data

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | Path) -> RunMetrics:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise DatasetError(f"{path}: metrics file not found") from exc
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise DatasetError(f"{path}: not a metrics file (top level is not an object)")
        known = {f.name for f in fields(cls)} - {"frontend"}
        try:
            kwargs = {k: v for k, v in data.items() if k in known}
            kwargs["segments"] = [SegmentError(**s) for s in data.get("segments", [])]
            kwargs["speed_bins"] = [SpeedBinError(**b) for b in data.get("speed_bins", [])]  # older files have none
            if data.get("loop_closure_errors") is not None:  # older files have none
                kwargs["loop_closure_errors"] = LoopClosureErrors(**data["loop_closure_errors"])
            if data.get("odometry_factor_errors") is not None:  # older files have none
                kwargs["odometry_factor_errors"] = OdometryFactorErrors(**data["odometry_factor_errors"])
            return cls(**kwargs, frontend=_summary_from_json(data))
        except TypeError as exc:  # a required key missing or a segment malformed
            raise DatasetError(f"{path}: not a metrics file ({exc})") from exc


def _plain(value: object) -> object:
    """A metrics.json value: dataclasses (and lists of them) as plain dicts."""
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return asdict(value) if is_dataclass(value) else value


def _summary_from_json(data: dict) -> FrontendSummary | None:
    """The front end's counts of a metrics.json (keys an older file lacks are None); None when all are null."""
    from odom.frontend import FrontendSummary  # odom.frontend imports this module

    counts = {key: data.get(key) for key in SUMMARY_KEYS}
    if all(v is None for v in counts.values()):
        return None
    if counts["fallback_reasons"] is not None:
        counts["fallback_reasons"] = FallbackCounts(**counts["fallback_reasons"])
    if counts["stage_ms"] is not None:
        counts["stage_ms"] = StageTimes(**counts["stage_ms"])
    if counts["reinitialisations"] is not None:
        counts["reinitialisations"] = ReinitCounts(**counts["reinitialisations"])
    return FrontendSummary(**counts)


def format_metrics_table(run: RunMetrics) -> str:
    """A readable plain-text table of a run's metrics, with the devkit per-length breakdown."""

    def num(value: float | int | None, fmt: str) -> str:
        return "n/a" if value is None else format(value, fmt)

    rows = [
        ("method", run.method),
        ("frames", str(run.frames)),
        ("GT path length [m]", num(run.path_m, ".1f")),
        ("KITTI t_rel [%]", num(run.kitti_t_rel_pct, ".4f")),
        ("KITTI r_rel [deg/100 m]", num(run.kitti_r_rel_deg_per_100m, ".4f")),
        ("ATE RMSE [m]", num(run.ate_rmse_m, ".4f")),
        ("end position error [m]", num(run.end_error_m, ".4f")),
        ("RPE rotation [deg/frame]", num(run.rpe_rot_deg, ".5f")),
        ("RPE translation [m/frame]", num(run.rpe_trans_m, ".5f")),
    ]
    f = run.frontend
    optional = [
        ("seconds per frame", run.seconds_per_frame, ".4f"),
        ("peak RSS [MiB]", run.peak_rss_mb, ".0f"),
        ("keyframes", f and f.keyframes, "d"),
        ("keyframe factors", f and f.keyframe_factors, "d"),
        ("loop closures", f and f.loop_closures, "d"),
        ("loop closures withdrawn (inconsistent)", f and f.loop_closures_withdrawn, "d"),
        ("loop closure errors", run.loop_closure_errors and run.loop_closure_errors.summary(), "s"),
        ("odometry factor errors", run.odometry_factor_errors and run.odometry_factor_errors.summary(), "s"),
        ("start-up frames (covariance raised)", f and f.startup_frames, "d"),
        ("fallbacks", f and f.fallbacks, "d"),
        ("fallback reasons", f and f.fallback_reasons and f.fallback_reasons.summary(), "s"),
        ("re-initialisations", f and f.reinitialisations and f.reinitialisations.summary(), "s"),
        ("ICP seeded by RIENet", f and f.icp_seeded_by_rienet, "d"),
        ("ICP beyond the motion model", f and f.icp_beyond_motion_model, "d"),
        ("ICP on degenerate scans", f and f.icp_degenerate, "d"),
        ("pose graph recoveries", f and f.graph_recoveries, "d"),
        ("mean inlier weight", run.mean_inlier_weight, ".3f"),
    ]
    rows += [(name, num(value, fmt)) for name, value, fmt in optional if value is not None]
    width = max(len(name) for name, _ in rows)
    lines = [f"{name:<{width}}  {value}" for name, value in rows]
    if run.kitti_reason:
        lines.append(f"KITTI devkit not computed: {run.kitti_reason}")
    if run.segments:
        lines += ["", f"{'length [m]':>10}  {'t_rel [%]':>9}  {'r_rel [deg/100 m]':>17}  {'segments':>8}"]
        lines += [
            f"{s.length_m:>10.0f}  {s.t_rel_pct:>9.4f}  {s.r_rel_deg_per_100m:>17.4f}  {s.count:>8d}"
            for s in run.segments
        ]
    speed = format_speed_bins(run.speed_bins)
    if speed:
        lines += ["", "by driving speed (segments within +-2 m/s; the devkit's error-vs-speed plot):", *speed]
    return "\n".join(lines)


def format_sequence_table(names: list[str], runs: list[RunMetrics], overall: KittiSetResult) -> str:
    """A markdown table of several sequences' metrics, with the set's overall errors below it."""

    def num(value: float | None, fmt: str) -> str:
        return "n/a" if value is None else format(value, fmt)

    lines = ["| sequence | frames | path [m] | t_rel [%] | r_rel [deg/100 m] | ATE [m] | RPE rot [deg] | RPE trans [m] |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in zip(names, runs):
        lines.append(f"| {name} | {r.frames} | {num(r.path_m, '.1f')} | {num(r.kitti_t_rel_pct, '.4f')} | "
                     f"{num(r.kitti_r_rel_deg_per_100m, '.4f')} | {num(r.ate_rmse_m, '.4f')} | "
                     f"{num(r.rpe_rot_deg, '.5f')} | {num(r.rpe_trans_m, '.5f')} |")
    o = overall
    lines.append(f"| all ({len(names)}) | {o.frames} | {o.path_m:.1f} | {num(o.t_rel_pct, '.4f')} | "
                 f"{num(o.r_rel_deg_per_100m, '.4f')} | {o.ate_rmse_m:.4f} | {o.rpe_rot_deg:.5f} | {o.rpe_trans_m:.5f} |")
    lines += ["", f"'all': the KITTI devkit's overall errors, every one of the {o.segments} segments weighing alike "
              "(ATE over every frame, each sequence aligned on its own; RPE over every motion).",
              f"Mean of the per-sequence figures: t_rel {num(o.mean_t_rel_pct, '.4f')} %, "
              f"r_rel {num(o.mean_r_rel_deg_per_100m, '.4f')} deg/100 m."]
    speed = format_speed_bins(o.speed_bins)
    if speed:
        lines += ["", "'all' by driving speed (segments within +-2 m/s):", "", "```", *speed, "```"]
    return "\n".join(lines)
