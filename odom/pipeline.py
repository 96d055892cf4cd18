"""The run loop: one sequence through a front end, with outputs written as the run goes.

``OdometryPipeline`` runs the steps and composes the parts: ``RunOutputs`` owns the files written
while frames are processed, ``LiveView`` feeds the visualizer, ``StopOnInterrupt`` turns a first
Ctrl-C into a stop between frames, and ``evaluate_run`` / ``write_run_report`` score the finished
run (``FinishedRun``) and write its metrics and report.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from odom.config import PipelineConfig, dump_config
from odom.datasets import FrameSelection
from odom.datasets.base import Sequence
from odom.errors import BadScanError
from odom.frontend import FrameEstimate, Frontend, FrontendSummary, get_frontend
from odom.metrics import (LoopClosureErrors, OdometryFactorErrors, RunMetrics, TrajectoryMetrics, evaluate_trajectory,
                          peak_rss_mb, timestamps_usable, write_rpe_per_frame)
from odom.report import ReportData, write_report
from odom.trajectory import (PoseWriter, lidar_to_camera, relative, rotation_angle_deg, write_frame_indices,
                             write_kitti_poses)
from odom.visualize import FrameView, Visualizer, get_visualizer

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    output_dir: Path
    poses: np.ndarray  # (F, 4, 4) final poses, LiDAR frame
    online_poses: np.ndarray  # (F, 4, 4) as estimated frame by frame
    metrics: RunMetrics
    trajectory_metrics: TrajectoryMetrics | None
    summary: FrontendSummary
    frames_requested: int  # the sequence's length; more than len(poses) when the run was stopped early

    @property
    def interrupted(self) -> bool:
        return len(self.poses) < self.frames_requested


@dataclass
class FrameLog:
    """What the loop records frame by frame."""

    online: list[np.ndarray] = field(default_factory=list)  # (4, 4) online pose of each frame done
    inlier_means: list[float] = field(default_factory=list)  # each frame's mean inlier weight, NaN without one
    seconds: float = 0.0  # wall time of the loop

    def add(self, est: FrameEstimate) -> None:
        self.online.append(est.pose)
        self.inlier_means.append(np.nan if est.mean_inlier_weight is None else est.mean_inlier_weight)

    def mean_inlier_weight(self) -> float | None:
        """Over the frames that have one; None when none has."""
        weights = np.asarray(self.inlier_means)
        return float(np.nanmean(weights)) if np.isfinite(weights).any() else None


@dataclass
class FinishedRun:
    """A run after its last frame: what its metrics and report are computed from."""

    method: str
    sequence: Sequence  # the frames done: a prefix of the requested sequence after an early stop
    poses: np.ndarray  # (F, 4, 4) final poses, LiDAR frame
    summary: FrontendSummary
    frames: FrameLog
    frames_requested: int


class RunOutputs:
    """The files of a results folder written as the run goes: config.yaml and the ground truth at
    the start, the poses one line per frame (each line flushed: an abort keeps every pose written),
    the final poses over the online ones and the map at the end. Poses go out in the camera frame
    when the sequence has a calibration (KITTI's files), in the LiDAR frame otherwise."""

    def __init__(self, output_dir: Path, config: PipelineConfig, sequence: Sequence) -> None:
        self.dir = Path(output_dir)
        calib = sequence.calibration
        self._Tr = calib.Tr if calib is not None else None
        self.dir.mkdir(parents=True, exist_ok=True)
        dump_config(config, self.dir / "config.yaml")
        self.write_ground_truth(sequence.gt_poses)
        self._poses = PoseWriter(self.dir / "poses_kitti.txt", self.dir / "poses_tum.txt", self._Tr)

    def write_pose(self, stamp: float, pose: np.ndarray) -> None:
        self._poses.write(stamp, pose)

    def write_ground_truth(self, gt_poses: np.ndarray | None) -> None:
        if gt_poses is not None:
            write_kitti_poses(self.dir / "gt_poses_kitti.txt",
                              lidar_to_camera(gt_poses, self._Tr) if self._Tr is not None else gt_poses)

    def write_frames(self, source_indices: np.ndarray | range) -> None:
        """frames.txt: which scans of the source sequence the poses are of."""
        write_frame_indices(self.dir / "frames.txt", source_indices)

    def write_final_poses(self, stamps: np.ndarray, poses: np.ndarray) -> None:
        """The final (optimised) poses replace the online ones."""
        self._poses.rewrite(stamps, poses)

    def write_map(self, points: np.ndarray) -> None:
        from mapping.global_map import write_ply

        write_ply(self.dir / "map.ply", points)

    def close(self) -> None:
        self._poses.close()


class StopOnInterrupt:
    """With `enabled`, while installed: the first SIGINT sets `requested`, which the loop reads
    between frames (a frame is never left half done in the front end); a second raises
    KeyboardInterrupt at once. Installs nothing outside the main thread."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.requested = False

    @contextmanager
    def installed(self) -> Iterator[None]:
        if not self.enabled or threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)

    def _on_sigint(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        log.warning("interrupted: the run ends after the frame in progress and is finished on the frames done "
                    "(Ctrl-C again to abort)")


def frame_view(est: FrameEstimate, online: list[np.ndarray], gt: np.ndarray | None) -> FrameView:
    """The viewer's record of frame `est.index`; `online` holds the online poses up to it."""
    i = est.index
    previous = online[i - 1] if i > 0 else None
    target = previous if est.pseudo_target_frame is None else online[est.pseudo_target_frame]  # RIENet's target
    view = FrameView(estimate=est, gt_pose=gt[i] if gt is not None else None, pseudo_target_pose=target)
    if gt is not None and previous is not None:
        err = relative(relative(previous, est.pose), relative(gt[i - 1], gt[i]))
        view.trans_err_m = float(np.linalg.norm(err[:3, 3]))
        view.rot_err_deg = float(rotation_angle_deg(err[:3, :3]))
    return view


class LiveView:
    """Feeds the visualizer as the run goes: each frame, and the keyframes, loop closures and map
    when the front end changes them."""

    def __init__(self, visualizer: Visualizer, frontend: Frontend, gt_poses: np.ndarray | None) -> None:
        self.visualizer = visualizer
        self._frontend = frontend
        self._gt = gt_poses
        self._drawn_loops: list[tuple[int, int]] = []  # the loop closures the viewer shows

    def log_frame(self, est: FrameEstimate, online: list[np.ndarray]) -> None:
        self.visualizer.log_frame(frame_view(est, online, self._gt))
        if est.is_keyframe or est.map_changed:
            self._log_map_state(est, online)

    def _log_map_state(self, est: FrameEstimate, online: list[np.ndarray]) -> None:
        s = self._frontend.summary()
        if s.keyframe_indices:
            self.visualizer.log_keyframes(np.asarray([online[k] for k in s.keyframe_indices]))
        loops = list(s.loop_pairs)  # a consistency check may have withdrawn or restored earlier ones
        if loops != self._drawn_loops:
            self.visualizer.log_loop_closures(np.asarray([online[a] for a, _ in loops]).reshape(-1, 4, 4),
                                              np.asarray([online[b] for _, b in loops]).reshape(-1, 4, 4))
            self._drawn_loops = loops
        # Building the map walks every keyframe: only do it when the viewer will send it.
        if est.map_changed and self.visualizer.map_due():  # log_loop_closures above marks it due
            points = self._frontend.map_points()
            if points is not None:
                self.visualizer.log_map(points, force=est.loop_closure is not None)

    def log_final_map(self, points: np.ndarray) -> None:
        self.visualizer.log_map(points, force=True)

    def close(self) -> None:
        self.visualizer.close()


class OdometryPipeline:
    def __init__(
        self,
        sequence: Sequence,
        config: PipelineConfig,
        output_dir: Path,
        progress: bool = True,
        visualizer: Visualizer | None = None,
        stop_on_interrupt: bool = False,
    ) -> None:
        """`stop_on_interrupt`: the first Ctrl-C (SIGINT) ends the run after the frame in progress,
        and the run is finished on the frames done (graph optimised, poses, metrics, report and map
        written; frames.txt lists them); a second Ctrl-C aborts. Only from the main thread."""
        self.sequence = sequence
        self.config = config
        self.output_dir = Path(output_dir)
        self.progress = progress
        self.stop_on_interrupt = stop_on_interrupt
        self.frontend: Frontend = get_frontend(config)
        self.method = config.odometry.method
        self.view = LiveView(visualizer or get_visualizer(config.visualization), self.frontend, sequence.gt_poses)

    def run(self) -> RunResult:
        """Process every frame, then finish the run: outputs, metrics, report. The pose files and the
        viewer are closed however the run ends, keeping what was written."""
        outputs = RunOutputs(self.output_dir, self.config, self.sequence)
        try:
            frames = self._process_frames(outputs)
            run = self._finish(frames, outputs)
        finally:
            outputs.close()
            self.view.close()
        metrics, traj = evaluate_run(self.output_dir, run)
        write_run_report(self.output_dir, run, metrics, traj)
        return RunResult(self.output_dir, run.poses, np.asarray(frames.online), metrics, traj, run.summary,
                         run.frames_requested)

    # -- steps ---------------------------------------------------------------------------------
    def _process_frames(self, outputs: RunOutputs) -> FrameLog:
        frames = FrameLog()
        n = len(self.sequence)
        stop = StopOnInterrupt(self.stop_on_interrupt)
        bar = tqdm(total=n, desc=f"{self.method} {self.sequence.name}", unit="frame", disable=not self.progress)
        t_start = time.perf_counter()
        try:
            with stop.installed():
                for i in range(n):
                    if stop.requested:
                        break
                    est = self._process_one(i)
                    frames.add(est)
                    outputs.write_pose(est.timestamp, est.pose)
                    self.view.log_frame(est, frames.online)
                    bar.update(1)
                    elapsed = time.perf_counter() - t_start
                    bar.set_postfix(fps=f"{(i + 1) / max(elapsed, 1e-9):.1f}", ms=f"{est.runtime_ms:.0f}")
        finally:
            bar.close()
            frames.seconds = time.perf_counter() - t_start
        return frames

    def _process_one(self, i: int) -> FrameEstimate:
        try:
            frame = self.sequence[i]
        except BadScanError as exc:
            log.warning("%s; pose taken from the motion model", exc)
            return self.frontend.skip(i, float(self.sequence.timestamps[i]))
        return self.frontend.process(frame)

    def _finish(self, frames: FrameLog, outputs: RunOutputs) -> FinishedRun:
        """The front end's final poses and map over the frames done, written out."""
        sequence = self._limit_to_frames_done(len(frames.online), outputs)
        poses = self.frontend.finalize()
        summary = self.frontend.summary()
        outputs.write_final_poses(sequence.timestamps, poses)
        map_points = self.frontend.map_points()
        if map_points is not None and len(map_points):
            outputs.write_map(map_points)
            self.view.log_final_map(map_points)
        return FinishedRun(self.method, sequence, poses, summary, frames, len(self.sequence))

    def _limit_to_frames_done(self, done: int, outputs: RunOutputs) -> Sequence:
        """The sequence of the frames done: after an early stop, the rest of the run (graph, files,
        metrics, report) is of that prefix, listed in frames.txt."""
        if done == len(self.sequence):
            return self.sequence
        if done < 2:
            raise KeyboardInterrupt  # no motion to finish a run on: as an abort
        seq = self.sequence
        outputs.write_frames(seq.source_indices[:done] if isinstance(seq, FrameSelection) else range(done))
        prefix = FrameSelection(seq, range(done))
        outputs.write_ground_truth(prefix.gt_poses)  # a prefix keeps the first frame: the same ground truth, cut
        return prefix


# -- evaluation and report -----------------------------------------------------------------------
def evaluate_run(output_dir: Path, run: FinishedRun) -> tuple[RunMetrics, TrajectoryMetrics | None]:
    """Score the run against its ground truth (when it has one) and write metrics.json,
    rpe_per_frame.csv and the back end's factor checks into `output_dir`."""
    gt = run.sequence.gt_poses
    traj = evaluate_trajectory(gt, run.poses, _segment_times(run.sequence)) if gt is not None else None
    loop_errors, odometry_errors = _write_factor_checks(output_dir, run.summary, gt)
    metrics = RunMetrics.from_trajectory_metrics(
        traj,
        method=run.method,
        frames=len(run.poses),
        frontend=run.summary,
        seconds_per_frame=run.frames.seconds / max(len(run.poses), 1),
        peak_rss_mb=peak_rss_mb(),
        mean_inlier_weight=run.frames.mean_inlier_weight(),
        loop_closure_errors=loop_errors,
        odometry_factor_errors=odometry_errors,
    )
    metrics.to_json(output_dir / "metrics.json")
    if traj is not None:
        write_rpe_per_frame(output_dir / "rpe_per_frame.csv", traj)
    return metrics, traj


def _write_factor_checks(output_dir: Path, s: FrontendSummary, gt: np.ndarray | None
                         ) -> tuple[LoopClosureErrors | None, OdometryFactorErrors | None]:
    """loop_closures.csv, loop_consistency.csv and odometry_factors.csv of a method with a pose graph,
    and the factors' errors against the ground truth."""
    loop_errors = odometry_errors = None
    if s.loop_closure_factors is not None:
        from mapping.loop_closure import write_loop_closures, write_pair_checks

        loop_errors = write_loop_closures(output_dir / "loop_closures.csv", s.loop_closure_factors, gt)
        write_pair_checks(output_dir / "loop_consistency.csv", s.loop_pair_checks or [])
    if s.odometry_factors is not None:
        from mapping.odometry_factors import write_odometry_factors

        odometry_errors = write_odometry_factors(output_dir / "odometry_factors.csv", s.odometry_factors, gt)
    return loop_errors, odometry_errors


def _segment_times(sequence: Sequence) -> np.ndarray | None:
    """The frames' timestamps for the devkit's segment speeds; None (its 10 Hz) where they do
    not increase (a sequence without times.txt, or a bad one)."""
    stamps = np.asarray(sequence.timestamps, dtype=np.float64)
    return stamps if timestamps_usable(stamps, len(sequence)) else None


def write_run_report(output_dir: Path, run: FinishedRun, metrics: RunMetrics, traj: TrajectoryMetrics | None) -> None:
    """report.md and its plots."""
    seq = run.sequence
    data = ReportData(
        method=run.method,
        sequence=seq.name,
        est_poses=run.poses,
        gt_poses=seq.gt_poses,
        timestamps=seq.timestamps,
        keyframe_indices=list(run.summary.keyframe_indices),
        loop_pairs=list(run.summary.loop_pairs),
        mean_inlier_weight=np.asarray(run.frames.inlier_means),
        trajectory_metrics=traj,
        run_metrics=metrics,
        notes=_report_notes(run),
    )
    write_report(output_dir, data)


def _report_notes(run: FinishedRun) -> list[str]:
    s, n = run.summary, len(run.sequence)
    notes = [f"sequence `{run.sequence.name}`, {n} frames, method `{run.method}`"]
    if n < run.frames_requested:
        notes.append(f"**stopped by Ctrl-C after {n} of {run.frames_requested} frames**: "
                     f"every figure here is of those frames")
    if s.graph_error_before is not None:
        notes.append(f"pose graph error before / after the final batch optimisation: "
                     f"{s.graph_error_before:.4g} / {s.graph_error_after:.4g}")
    return notes
