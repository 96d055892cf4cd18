"""The run loop: one sequence through a front end, with outputs written as the run goes."""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from odom.config import PipelineConfig, dump_config
from odom.datasets import FrameSelection
from odom.datasets.base import Sequence
from odom.errors import BadScanError
from odom.frontend import FrameEstimate, Frontend, FrontendSummary, get_frontend
from odom.metrics import (RunMetrics, TrajectoryMetrics, evaluate_trajectory, peak_rss_mb, timestamps_usable,
                          write_rpe_per_frame)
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
        self.stop_on_interrupt = stop_on_interrupt
        self._stop_requested = False
        self._frames_requested = len(sequence)
        self.config = config
        self.output_dir = Path(output_dir)
        self.progress = progress
        self.visualizer = visualizer or get_visualizer(config.visualization)
        self.frontend: Frontend = get_frontend(config)
        self.method = config.odometry.method
        self._online: list[np.ndarray] = []
        self._drawn_loops: list[tuple[int, int]] = []  # the loop closures the viewer shows
        self._inlier_means: list[float] = []
        self._seconds = 0.0

    def run(self) -> RunResult:
        self._prepare_output()
        self._process_frames()
        self._limit_to_frames_done()
        poses = self._finalise()
        metrics, traj_metrics = self._evaluate(poses)
        self._write_report(poses, metrics, traj_metrics)
        return RunResult(self.output_dir, poses, np.asarray(self._online), metrics, traj_metrics, self._summary,
                         self._frames_requested)

    # -- steps ---------------------------------------------------------------------------------
    def _prepare_output(self) -> None:
        self.output_dir.mkdir(parents=True, exist_ok=True)
        dump_config(self.config, self.output_dir / "config.yaml")
        calib = self.sequence.calibration
        self._Tr = calib.Tr if calib is not None else None
        gt = self.sequence.gt_poses
        if gt is not None:
            self._write_kitti(self.output_dir / "gt_poses_kitti.txt", gt)
        self._writer = PoseWriter(self.output_dir / "poses_kitti.txt", self.output_dir / "poses_tum.txt", self._Tr)

    def _process_frames(self) -> None:
        n = len(self.sequence)
        gt = self.sequence.gt_poses
        bar = tqdm(total=n, desc=f"{self.method} {self.sequence.name}", unit="frame", disable=not self.progress)
        t_start = time.perf_counter()
        try:
            with self._interrupt_stops_the_run():
                for i in range(n):
                    if self._stop_requested:
                        break
                    est = self._process_one(i)
                    self._online.append(est.pose)
                    self._writer.write(est.timestamp, est.pose)
                    self._inlier_means.append(np.nan if est.mean_inlier_weight is None else est.mean_inlier_weight)
                    self.visualizer.log_frame(self._view(est, gt))
                    if est.is_keyframe or est.map_changed:
                        self._log_map_state(est)
                    bar.update(1)
                    elapsed = time.perf_counter() - t_start
                    bar.set_postfix(fps=f"{(i + 1) / max(elapsed, 1e-9):.1f}", ms=f"{est.runtime_ms:.0f}")
        finally:
            bar.close()
            self._seconds = time.perf_counter() - t_start

    @contextmanager
    def _interrupt_stops_the_run(self) -> Iterator[None]:
        """With stop_on_interrupt: the first SIGINT asks the loop to stop between frames (a frame is
        never left half done in the front end); a second raises KeyboardInterrupt at once."""
        if not self.stop_on_interrupt or threading.current_thread() is not threading.main_thread():
            yield
            return

        def request_stop(signum: int, frame: object) -> None:
            if self._stop_requested:
                raise KeyboardInterrupt
            self._stop_requested = True
            log.warning("interrupted: the run ends after the frame in progress and is finished on the frames done "
                        "(Ctrl-C again to abort)")

        previous = signal.signal(signal.SIGINT, request_stop)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)

    def _limit_to_frames_done(self) -> None:
        """After an early stop, the rest of the run (graph, files, metrics, report) is of the frames done."""
        done = len(self._online)
        if done == len(self.sequence):
            return
        if done < 2:
            raise KeyboardInterrupt  # no motion to finish a run on: as an abort
        source = self.sequence.source_indices[:done] if isinstance(self.sequence, FrameSelection) else range(done)
        write_frame_indices(self.output_dir / "frames.txt", source)
        self.sequence = FrameSelection(self.sequence, range(done))
        gt = self.sequence.gt_poses
        if gt is not None:  # a prefix keeps the first frame: the same ground truth, cut
            self._write_kitti(self.output_dir / "gt_poses_kitti.txt", gt)

    def _process_one(self, i: int) -> FrameEstimate:
        try:
            frame = self.sequence[i]
        except BadScanError as exc:
            log.warning("%s; pose taken from the motion model", exc)
            return self.frontend.skip(i, float(self.sequence.timestamps[i]))
        return self.frontend.process(frame)

    def _finalise(self) -> np.ndarray:
        poses = self.frontend.finalize()
        self._summary = self.frontend.summary()
        # The final (optimised) poses replace the online ones in the output files.
        self._writer.rewrite(self.sequence.timestamps, poses)
        self._writer.close()
        map_points = self.frontend.map_points()
        if map_points is not None and len(map_points):
            from mapping.global_map import write_ply

            write_ply(self.output_dir / "map.ply", map_points)
            self.visualizer.log_map(map_points, force=True)
        self.visualizer.close()
        return poses

    def _evaluate(self, poses: np.ndarray) -> tuple[RunMetrics, TrajectoryMetrics | None]:
        gt = self.sequence.gt_poses
        traj = evaluate_trajectory(gt, poses, self._segment_times()) if gt is not None else None
        s = self._summary
        loop_errors = None
        if s.loop_closure_factors is not None:
            from mapping.loop_closure import write_loop_closures, write_pair_checks

            loop_errors = write_loop_closures(self.output_dir / "loop_closures.csv", s.loop_closure_factors, gt)
            write_pair_checks(self.output_dir / "loop_consistency.csv", s.loop_pair_checks or [])
        odometry_errors = None
        if s.odometry_factors is not None:
            from mapping.odometry_factors import write_odometry_factors

            odometry_errors = write_odometry_factors(self.output_dir / "odometry_factors.csv", s.odometry_factors, gt)
        weights = np.asarray(self._inlier_means)
        mean_w = float(np.nanmean(weights)) if np.isfinite(weights).any() else None
        metrics = RunMetrics.from_trajectory_metrics(
            traj,
            method=self.method,
            frames=len(poses),
            seconds_per_frame=self._seconds / max(len(poses), 1),
            peak_rss_mb=peak_rss_mb(),
            keyframes=s.keyframes,
            keyframe_factors=s.keyframe_factors,
            loop_closures=s.loop_closures,
            fallbacks=s.fallbacks,
            fallback_reasons=s.fallback_reasons,
            mean_inlier_weight=mean_w,
            stage_ms=s.stage_ms,
            graph_recoveries=s.graph_recoveries,
            icp_seeded_by_rienet=s.icp_seeded_by_rienet,
            icp_beyond_motion_model=s.icp_beyond_motion_model,
            loop_closure_errors=loop_errors,
            loop_closures_withdrawn=s.loop_closures_withdrawn,
            startup_frames=s.startup_frames,
            odometry_factor_errors=odometry_errors,
        )
        metrics.to_json(self.output_dir / "metrics.json")
        if traj is not None:
            write_rpe_per_frame(self.output_dir / "rpe_per_frame.csv", traj)
        return metrics, traj

    def _write_report(self, poses: np.ndarray, metrics: RunMetrics, traj: TrajectoryMetrics | None) -> None:
        s = self._summary
        data = ReportData(
            method=self.method,
            sequence=self.sequence.name,
            est_poses=poses,
            gt_poses=self.sequence.gt_poses,
            timestamps=self.sequence.timestamps,
            keyframe_indices=list(s.keyframe_indices),
            loop_pairs=list(s.loop_pairs),
            mean_inlier_weight=np.asarray(self._inlier_means),
            trajectory_metrics=traj,
            run_metrics=metrics,
            notes=self._notes(),
        )
        write_report(self.output_dir, data)

    # -- helpers -------------------------------------------------------------------------------
    def _notes(self) -> list[str]:
        s = self._summary
        notes = [f"sequence `{self.sequence.name}`, {len(self.sequence)} frames, method `{self.method}`"]
        if len(self.sequence) < self._frames_requested:
            notes.append(f"**stopped by Ctrl-C after {len(self.sequence)} of {self._frames_requested} frames**: "
                         f"every figure here is of those frames")
        if s.graph_error_before is not None:
            notes.append(f"pose graph error before / after the final batch optimisation: "
                         f"{s.graph_error_before:.4g} / {s.graph_error_after:.4g}")
        return notes

    def _segment_times(self) -> np.ndarray | None:
        """The frames' timestamps for the devkit's segment speeds; None (its 10 Hz) where they do
        not increase (a sequence without times.txt, or a bad one)."""
        stamps = np.asarray(self.sequence.timestamps, dtype=np.float64)
        return stamps if timestamps_usable(stamps, len(self.sequence)) else None

    def _write_kitti(self, path: Path, poses: np.ndarray) -> None:
        out = lidar_to_camera(poses, self._Tr) if self._Tr is not None else poses
        write_kitti_poses(path, out)

    def _view(self, est: FrameEstimate, gt: np.ndarray | None) -> FrameView:
        i = est.index
        gt_pose = gt[i] if gt is not None else None
        trans_err = rot_err = None
        if gt is not None and i > 0:
            d_est = relative(self._online[i - 1], est.pose)
            d_gt = relative(gt[i - 1], gt[i])
            err = relative(d_est, d_gt)
            trans_err = float(np.linalg.norm(err[:3, 3]))
            rot_err = float(rotation_angle_deg(err[:3, :3]))
        return FrameView(
            index=i,
            timestamp=est.timestamp,
            pose=est.pose,
            gt_pose=gt_pose,
            scan_local=est.scan_local,
            inlier_points=est.inlier_points,
            inlier_weights=est.inlier_weights,
            pseudo_targets=est.pseudo_targets,
            pseudo_target_pose=self._online[i - 1] if i > 0 else None,  # RIENet's target: the previous scan
            mean_inlier_weight=est.mean_inlier_weight,
            inlier_ratio=est.inlier_ratio,
            runtime_ms=est.runtime_ms,
            fallback_reason=None if est.fallback_reason is None else est.fallback_reason.value,
            fallback_detail=est.fallback_detail,
            trans_err_m=trans_err,
            rot_err_deg=rot_err,
            is_keyframe=est.is_keyframe,
        )

    def _log_map_state(self, est: FrameEstimate) -> None:
        s = self.frontend.summary()
        if s.keyframe_indices:
            self.visualizer.log_keyframes(np.asarray([self._online[k] for k in s.keyframe_indices]))
        loops = list(s.loop_pairs)  # a consistency check may have withdrawn or restored earlier ones
        if loops != self._drawn_loops:
            self.visualizer.log_loop_closures(np.asarray([self._online[a] for a, _ in loops]).reshape(-1, 4, 4),
                                              np.asarray([self._online[b] for _, b in loops]).reshape(-1, 4, 4))
            self._drawn_loops = loops
        # Building the map walks every keyframe: only do it when the viewer will send it.
        if est.map_changed and self.visualizer.map_due():  # log_loop_closures above marks it due
            points = self.frontend.map_points()
            if points is not None:
                self.visualizer.log_map(points, force=est.loop_closure is not None)
