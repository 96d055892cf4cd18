"""kiss-icp as a component: the baseline odometry, and the map-based refinement of an external estimate."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from kiss_icp.config import load_config as kiss_load_config
from kiss_icp.kiss_icp import KissICP
from kiss_icp.registration import Registration

from odom.config import KissIcpConfig
from odom.trajectory import orthonormalize, se3_power


def get_kiss_config(config: KissIcpConfig):
    kcfg = kiss_load_config(None)
    kcfg.data.max_range = config.max_range_m
    kcfg.data.min_range = config.min_range_m
    kcfg.data.deskew = config.deskew
    kcfg.mapping.voxel_size = config.voxel_size_m or config.max_range_m / 100.0
    kcfg.mapping.max_points_per_voxel = config.max_points_per_voxel
    kcfg.adaptive_threshold.initial_threshold = config.initial_threshold_m
    kcfg.adaptive_threshold.min_motion_th = config.min_motion_th_m
    return kcfg


@dataclass
class Preprocessed:
    """One scan after kiss-icp's preprocessing, sensor frame."""

    full: np.ndarray  # (N, 3) range-cropped, deskewed scan
    map_points: np.ndarray  # (m, 3) down-sampled at voxel/2: what enters the local map
    source: np.ndarray  # (n, 3) down-sampled at 1.5 voxel: what ICP aligns


@dataclass
class KissStep:
    pose: np.ndarray  # (4, 4) T_odom_sensor after ICP
    initial_guess: np.ndarray  # (4, 4) what ICP started from
    source: np.ndarray  # (n, 3) points ICP used, sensor frame
    frame: np.ndarray  # (m, 3) preprocessed, lightly down-sampled scan, sensor frame


class KissOdometry:
    """kiss-icp's registration against its local voxel map, with an optional external initial guess.

    With ``initial_guess=None`` this is exactly kiss-icp's own pipeline (constant velocity prediction).
    """

    def __init__(self, config: KissIcpConfig) -> None:
        self._kiss = KissICP(get_kiss_config(config))
        self.voxel_size = self._kiss.config.mapping.voxel_size
        # The next scan's motion in units of the last one (FrameIntervals: 2 after a dropped frame).
        # 1 is kiss-icp's own model, which the baseline keeps.
        self.prediction_scale = 1.0
        # Sensor periods the last motion spans (2 after a dropped frame): deskewing takes one sweep's
        # share of it. 1 is kiss-icp's own model.
        self.delta_periods = 1
        self._short: dict[int, Registration] = {}  # registrations with fewer iterations (re-initialisation)

    @property
    def last_pose(self) -> np.ndarray:
        return self._kiss.last_pose

    @property
    def prediction(self) -> np.ndarray:
        """Constant-velocity prediction of the next pose."""
        if self.prediction_scale == 1.0:  # bit for bit kiss-icp's guess (a power of 1 rounds at 1e-16)
            return self._kiss.last_pose @ self._kiss.last_delta
        return self._kiss.last_pose @ se3_power(self._kiss.last_delta, self.prediction_scale)

    def preprocess(self, points: np.ndarray, point_times: np.ndarray | None = None) -> Preprocessed:
        """Range crop and, with per-point times (any unit: kiss-icp normalises them over the scan),
        deskewing to the scan's last instant by the constant-velocity motion of one sweep."""
        delta = self._kiss.last_delta
        if self.delta_periods != 1:
            delta = se3_power(delta, 1.0 / self.delta_periods)
        times = np.empty(0) if point_times is None else np.asarray(point_times, dtype=np.float64)
        frame = self._kiss.preprocessor.preprocess(points, times, delta)
        source, frame_ds = self._kiss.voxelize(frame)
        return Preprocessed(frame, frame_ds, source)

    def step(self, points: np.ndarray, initial_guess: np.ndarray | None = None,
             point_times: np.ndarray | None = None) -> KissStep:
        pre = self.preprocess(points, point_times)
        return self.register(pre.map_points, pre.source, initial_guess)

    def register(self, frame: np.ndarray, source: np.ndarray, initial_guess: np.ndarray | None = None) -> KissStep:
        """ICP of an already preprocessed scan against the local map, then the map update."""
        guess = self.prediction if initial_guess is None else initial_guess
        pose = self._align(source, guess)
        self._commit(frame, pose)
        return KissStep(pose, guess, source, frame)

    def align(self, source: np.ndarray, initial_guess: np.ndarray, max_iterations: int | None = None) -> np.ndarray:
        """ICP against the local map only, for at most max_iterations (None: kiss-icp's own limit);
        call commit() to accept the result."""
        return self._align(source, initial_guess, max_iterations)

    def commit(self, frame: np.ndarray, pose: np.ndarray, reference: np.ndarray | None = None) -> None:
        """Accept a pose for this scan: update the local map, threshold and motion model. The
        threshold learns the deviation of `pose` from `reference` (default the prediction): after
        a re-initialisation, from the hypothesis ICP started at, not from the prediction it replaced."""
        self._commit(frame, pose, reference)

    @property
    def threshold(self) -> float:
        """kiss-icp's adaptive threshold sigma (metres), its running estimate of the motion model's error."""
        return float(self._kiss.adaptive_threshold.get_threshold())

    def model_error(self, delta: np.ndarray) -> float:
        """kiss-icp's size of a pose correction `delta` (4x4), in metres: its translation plus the
        chord its rotation sweeps at max range, the measure the adaptive threshold is built from."""
        cos = np.clip((np.trace(delta[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
        return float(np.linalg.norm(delta[:3, 3]) + 2.0 * self._kiss.config.data.max_range * np.sin(np.arccos(cos) / 2.0))

    @property
    def config(self):
        return self._kiss.config

    def _registration(self, max_iterations: int | None) -> Registration:
        """kiss-icp's registration, or one that stops after max_iterations (kept per limit)."""
        if max_iterations is None:
            return self._kiss.registration
        if max_iterations not in self._short:
            reg = self._kiss.config.registration
            self._short[max_iterations] = Registration(max_iterations, reg.convergence_criterion, reg.max_num_threads)
        return self._short[max_iterations]

    def _align(self, source: np.ndarray, guess: np.ndarray, max_iterations: int | None = None) -> np.ndarray:
        k = self._kiss
        if k.local_map.empty():
            return guess
        sigma = k.adaptive_threshold.get_threshold()
        return self._registration(max_iterations).align_points_to_map(
            points=source,
            voxel_map=k.local_map,
            initial_guess=orthonormalize(guess),  # Sophus aborts the process on a 1e-8 deviation
            max_correspondance_distance=3 * sigma,
            kernel=sigma,
        )

    def _commit(self, frame: np.ndarray, pose: np.ndarray, reference: np.ndarray | None = None) -> None:
        k = self._kiss
        pose = orthonormalize(pose)  # Sophus aborts the process on a non-orthonormal rotation
        # The threshold models deviation from kiss-icp's own prediction, not from ours.
        reference = self.prediction if reference is None else reference
        k.adaptive_threshold.update_model_deviation(np.linalg.inv(reference) @ pose)
        k.local_map.update(frame, pose)
        k.last_delta = np.linalg.inv(k.last_pose) @ pose
        k.last_pose = pose

    def skip(self, pose: np.ndarray) -> None:
        """Advance the motion model without a scan (a bad frame)."""
        k = self._kiss
        k.last_delta = np.linalg.inv(k.last_pose) @ pose
        k.last_pose = pose


class ScanMatcher:
    """kiss-icp point-to-point ICP against one fixed scan (a keyframe or a loop candidate)."""

    def __init__(self, kiss: KissOdometry, target_points: np.ndarray) -> None:
        from kiss_icp.mapping import get_voxel_hash_map
        from kiss_icp.registration import get_registration

        self._map = get_voxel_hash_map(kiss.config)
        self._map.update(target_points, np.eye(4))
        self._registration = get_registration(kiss.config)

    def align(self, source: np.ndarray, initial_guess: np.ndarray, max_distance_m: float) -> np.ndarray:
        """T_target_source starting from initial_guess."""
        return self._registration.align_points_to_map(
            points=source,
            voxel_map=self._map,
            initial_guess=orthonormalize(initial_guess),
            max_correspondance_distance=max_distance_m,
            kernel=max_distance_m / 3.0,
        )


class FrameIntervals:
    """How many sensor periods each scan comes after the previous one, from the scans' timestamps.

    The period is the lower median of the recent intervals, so timestamp jitter rounds away and
    only a gap (a dropped frame) counts: kiss-icp's per-scan constant-velocity model would predict one
    period's motion across it."""

    def __init__(self, window: int = 50) -> None:
        self._intervals: deque[float] = deque(maxlen=window)
        self._stamp: float | None = None
        self._steps = 1

    @property
    def steps(self) -> int:
        """Sensor periods between the last two scans given to scale()."""
        return self._steps

    @property
    def period(self) -> float:
        """The sensor period [s]: the lower median of the recent intervals (a dropped frame only ever
        lengthens an interval)."""
        return float(np.quantile(np.asarray(self._intervals), 0.5, method="lower"))

    @property
    def interval(self) -> float | None:
        """The time between the last two scans given to scale(), in whole sensor periods [s]; None
        before the second scan or with unusable timestamps."""
        return self._steps * self.period if self._intervals else None

    @property
    def timing(self) -> tuple[float | None, float | None]:
        """(interval, period) [s] of the last scan, both None where the interval is unknown."""
        if not self._intervals:
            return None, None
        period = self.period
        return self._steps * period, period

    def scale(self, stamp: float) -> float:
        """The motion to predict for the scan at `stamp`, in units of the previous scan's motion."""
        previous, self._stamp = self._stamp, stamp
        if previous is None:
            return 1.0
        dt = stamp - previous
        if not np.isfinite(dt) or dt <= 0.0:  # unusable timestamps: the per-scan model
            steps = 1
        else:
            self._intervals.append(dt)
            steps = max(1, round(dt / self.period))
        ratio, self._steps = steps / self._steps, steps
        return ratio
