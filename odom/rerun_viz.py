"""Live rerun view of a run (rerun-sdk 0.41). Imported only by ``odom.visualize.get_visualizer``.

Entities (tests and the default blueprint rely on these paths):
  world/trajectory/estimate, world/trajectory/ground_truth   LineStrips3D
  world/trajectory/estimate/tail, .../ground_truth/tail      LineStrips3D, frames since the last full strip
  world/ego                                                  Transform3D of the current pose
  world/scan                                                 Points3D, current scan, world frame
  world/inliers                                              Points3D, RIENet source points by weight
  world/inliers/correspondences                              LineStrips3D, top-weighted pairs
  world/map                                                  Points3D, throttled
  world/keyframes                                            Points3D
  world/loop_closures                                        LineStrips3D
  metrics/{mean_inlier_weight,inlier_ratio,runtime_ms,fallback,trans_err_m,rot_err_deg}  Scalars
  log/fallbacks                                              TextLog, one line per fallback frame: its
                                                             reason and check (WARN for a failed check,
                                                             INFO where the prediction fitted as well)

Cost: re-sending the whole trajectory strip every frame is O(F^2) over a run, so the full strip
goes out every ``trajectory_every_n`` frames and a short tail strip in between. Scans are strided
down to ``scan_max_points``; the map is sent only every ``map_every_n_keyframes`` keyframes or
after a loop closure. ``benchmark_logging`` measures the per-frame cost (see its docstring).
"""

from __future__ import annotations

import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from odom.metrics import FallbackReason
from odom.visualize import FrameView, VisualizationConfig

FALLBACK_LOG = "log/fallbacks"
REINIT_LOG = "log/reinitialisations"
_ESTIMATE_COLOR = (255, 140, 0)
_GT_COLOR = (60, 160, 255)
_SCAN_COLOR = (170, 170, 170)
_MAP_COLOR = (110, 110, 130)
_KEYFRAME_COLOR = (255, 220, 0)
_LOOP_COLOR = (255, 0, 255)


def default_blueprint() -> rrb.Blueprint:
    """Large 3D view of world/ on top, metric time series below."""
    plots = rrb.Horizontal(
        rrb.TimeSeriesView(
            origin="metrics", contents=["metrics/mean_inlier_weight", "metrics/inlier_ratio"], name="inliers"
        ),
        rrb.TimeSeriesView(origin="metrics", contents=["metrics/runtime_ms"], name="runtime (ms)"),
        rrb.TimeSeriesView(origin="metrics", contents=["metrics/fallback"], name="fallback"),
        rrb.TextLogView(origin=FALLBACK_LOG, name="fallback reasons"),
        rrb.TimeSeriesView(
            origin="metrics", contents=["metrics/trans_err_m", "metrics/rot_err_deg"], name="error vs GT"
        ),
    )
    return rrb.Blueprint(
        rrb.Vertical(rrb.Spatial3DView(origin="world", name="world"), plots, row_shares=[3, 1]),
        collapse_panels=True,
    )


def weight_colors(weights: np.ndarray) -> np.ndarray:
    """(n,) weights in [0, 1] -> (n, 3) uint8 on RdYlGn (low = red, high = green)."""
    idx = np.clip((np.nan_to_num(weights) * 255.0).astype(np.int64), 0, 255)
    return _rdylgn_lut()[idx]


_LUT: np.ndarray | None = None


def _rdylgn_lut() -> np.ndarray:
    global _LUT
    if _LUT is None:
        from matplotlib import colormaps

        _LUT = (colormaps["RdYlGn"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)  # (256, 3)
    return _LUT


def _to_world(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points of frame T into the world, float32 for the wire."""
    return (points @ T[:3, :3].T + T[:3, 3]).astype(np.float32)


def _stride(points: np.ndarray, max_points: int) -> np.ndarray:
    # A stride keeps the ring structure of a scan and costs nothing, unlike a voxel filter.
    step = -(-len(points) // max_points)
    return points[::step] if step > 1 else points


class _Strip:
    """A trajectory that grows by one position per frame and is sent in O(F) per run
    amortised: the full strip every n frames, otherwise the tail since the last full strip."""

    def __init__(self, path: str, color: tuple[int, int, int], every_n: int) -> None:
        self.path = path
        self.color = color
        self.every_n = every_n
        self.positions: list[np.ndarray] = []
        self._sent = 0  # number of positions in the last full strip

    def append(self, rec: rr.RecordingStream, position: np.ndarray) -> None:
        self.positions.append(np.asarray(position, dtype=np.float32))
        if len(self.positions) - self._sent >= self.every_n or len(self.positions) == 1:
            self.flush(rec)
        else:
            tail = np.stack(self.positions[max(self._sent - 1, 0) :])  # (t, 3) joins the full strip
            rec.log(f"{self.path}/tail", rr.LineStrips3D([tail], colors=[self.color], radii=[-1.5]))

    def flush(self, rec: rr.RecordingStream) -> None:
        if not self.positions:
            return
        strip = np.stack(self.positions)  # (F, 3)
        rec.log(self.path, rr.LineStrips3D([strip], colors=[self.color], radii=[-1.5]))
        rec.log(f"{self.path}/tail", rr.LineStrips3D([strip[-1:]], colors=[self.color]))
        self._sent = len(self.positions)


class RerunVisualizer:
    """Streams a run to rerun: a viewer (spawn/connect/web) or a .rrd file (save)."""

    def __init__(self, config: VisualizationConfig) -> None:
        self.config = config
        self.rec = rr.RecordingStream(config.application_id, recording_id=uuid.uuid4())
        blueprint = default_blueprint()
        if config.mode == "save":
            if config.save_path is None:
                from odom.errors import ConfigError

                raise ConfigError("visualization.mode 'save' needs visualization.save_path")
            Path(config.save_path).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(config.save_path, default_blueprint=blueprint)
        elif config.mode == "spawn":
            self.rec.spawn(default_blueprint=blueprint)
        elif config.mode == "connect":
            self.rec.connect_grpc(config.connect_url, default_blueprint=blueprint)
        elif config.mode == "web":
            # The servers live as long as this process; close() only flushes in this mode.
            uri = self.rec.serve_grpc(grpc_port=config.grpc_port, default_blueprint=blueprint)
            rr.serve_web_viewer(web_port=config.web_port, open_browser=config.open_browser, connect_to=uri)
        else:
            from odom.errors import ConfigError

            raise ConfigError(f"RerunVisualizer cannot run in mode {config.mode!r}")
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # LiDAR: x fwd, y left, z up
        self._estimate = _Strip("world/trajectory/estimate", _ESTIMATE_COLOR, config.trajectory_every_n)
        self._gt = _Strip("world/trajectory/ground_truth", _GT_COLOR, config.trajectory_every_n)
        self._loops: list[np.ndarray] = []
        # Present from the start, so the entity (and its panel entry) exists before the first closure.
        self.rec.log("world/loop_closures", rr.LineStrips3D([], colors=[_LOOP_COLOR]))
        self._keyframes_since_map = 0
        self._map_due = True
        self._closed = False

    # -- per frame ---------------------------------------------------------------------------
    def log_frame(self, view: FrameView) -> None:
        rec, cfg, est = self.rec, self.config, view.estimate
        rec.set_time("frame", sequence=int(est.index))
        rec.set_time("sensor_time", duration=float(est.timestamp))
        pose = np.asarray(est.pose, dtype=np.float64)

        self._estimate.append(rec, pose[:3, 3])
        if view.gt_pose is not None:
            self._gt.append(rec, np.asarray(view.gt_pose)[:3, 3])
        rec.log("world/ego", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))

        scan = _stride(np.asarray(est.scan_local), cfg.scan_max_points)
        rec.log(
            "world/scan",
            rr.Points3D(_to_world(pose, scan), colors=[_SCAN_COLOR], radii=[cfg.point_radius]),
        )
        self._log_inliers(view, pose)

        if est.is_keyframe:
            self._keyframes_since_map += 1
            if self._keyframes_since_map >= cfg.map_every_n_keyframes:
                self._map_due = True

        self._scalar("mean_inlier_weight", est.mean_inlier_weight)
        self._scalar("inlier_ratio", est.inlier_ratio)
        self._scalar("runtime_ms", est.runtime_ms)
        self._scalar("fallback", 1.0 if est.fallback else 0.0)
        if est.fallback_reason is not None:
            # no_better_fit is the prediction fitting as well as RIENet (smooth motion), not a failure
            failed = est.fallback_reason != FallbackReason.NO_BETTER_FIT
            detail = f" ({est.fallback_detail})" if est.fallback_detail else ""
            text = f"frame {est.index}: {est.fallback_reason.value}{detail}"
            rec.log(FALLBACK_LOG, rr.TextLog(text, level=rr.TextLogLevel.WARN if failed else rr.TextLogLevel.INFO))
        self._scalar("reinit", 1.0 if est.reinit is not None else 0.0)
        if est.reinit is not None:
            rec.log(REINIT_LOG, rr.TextLog(f"frame {est.index}: re-initialised ({est.reinit.value})",
                                           level=rr.TextLogLevel.INFO))
        self._scalar("trans_err_m", view.trans_err_m)
        self._scalar("rot_err_deg", view.rot_err_deg)

    def _log_inliers(self, view: FrameView, pose: np.ndarray) -> None:
        rec, est = self.rec, view.estimate
        if est.inlier_points is None or est.inlier_weights is None:
            # kiss-icp frames have no weights: clear so a stale RIENet frame is not shown.
            rec.log("world/inliers", rr.Clear(recursive=True))
            return
        src = _to_world(pose, np.asarray(est.inlier_points))  # (n, 3)
        weights = np.asarray(est.inlier_weights, dtype=np.float64)  # (n,)
        rec.log("world/inliers", rr.Points3D(src, colors=weight_colors(weights), radii=[-3.0]))
        k = min(self.config.top_correspondences, len(weights))
        if est.pseudo_targets is None or k == 0:
            rec.log("world/inliers/correspondences", rr.Clear(recursive=False))
            return
        target_pose = pose if view.pseudo_target_pose is None else np.asarray(view.pseudo_target_pose)
        top = np.argpartition(-weights, k - 1)[:k]
        dst = _to_world(target_pose, np.asarray(est.pseudo_targets)[top])  # (k, 3)
        segments = np.stack([src[top], dst], axis=1)  # (k, 2, 3)
        rec.log(
            "world/inliers/correspondences",
            rr.LineStrips3D(segments, colors=weight_colors(weights[top]), radii=[-1.0]),
        )

    def _scalar(self, name: str, value: float | None) -> None:
        if value is None or not np.isfinite(value):
            return
        self.rec.log(f"metrics/{name}", rr.Scalars(float(value)))

    # -- back end ----------------------------------------------------------------------------
    def log_keyframes(self, poses: np.ndarray) -> None:
        poses = np.asarray(poses).reshape(-1, 4, 4)  # (K, 4, 4)
        self.rec.log(
            "world/keyframes",
            rr.Points3D(poses[:, :3, 3].astype(np.float32), colors=[_KEYFRAME_COLOR], radii=[-5.0]),
        )

    def log_loop_closures(self, poses_a: np.ndarray, poses_b: np.ndarray) -> None:
        a = np.asarray(poses_a).reshape(-1, 4, 4)[:, :3, 3]  # (K, 3)
        b = np.asarray(poses_b).reshape(-1, 4, 4)[:, :3, 3]
        self._loops = list(np.stack([a, b], axis=1).astype(np.float32))  # K strips of (2, 3)
        self.rec.log("world/loop_closures", rr.LineStrips3D(self._loops, colors=[_LOOP_COLOR], radii=[-3.0]))
        self._map_due = True  # the optimised map moved

    def map_due(self) -> bool:
        return self._map_due

    def log_map(self, points_world: np.ndarray, force: bool = False) -> None:
        if not (force or self._map_due):
            return
        pts = _stride(np.asarray(points_world), self.config.map_max_points).astype(np.float32)
        self.rec.log("world/map", rr.Points3D(pts, colors=[_MAP_COLOR], radii=[self.config.point_radius]))
        self._map_due = False
        self._keyframes_since_map = 0

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        # The last frames must be in the full strips, not only in the tails.
        self._estimate.flush(self.rec)
        self._gt.flush(self.rec)
        self.rec.flush()
        if self.config.mode != "web":
            self.rec.disconnect()


@dataclass
class LoggingCost:
    """Wall time of RerunVisualizer per frame [ms]."""

    ms_per_frame: float  # the frames' logging calls
    ms_per_frame_incl_close: float  # with the final flush spread over the frames


def benchmark_logging(
    frames: int = 300, scan_points: int = 120000, inliers: int = 1024, map_points: int = 300000
) -> LoggingCost:
    """Mean wall time per frame of RerunVisualizer (mode save, to a temp .rrd) on KITTI-sized
    synthetic frames, keyframe every 5th frame and map sent on each keyframe call.

    Run: .venv/bin/python -c "from odom.rerun_viz import benchmark_logging as b; print(b())"
    """
    from odom.frontend import FrameEstimate

    rng = np.random.default_rng(0)
    scan = rng.uniform(-50, 50, (scan_points, 3))
    src = rng.uniform(-30, 30, (inliers, 3))
    weights = rng.uniform(0, 1, inliers)
    world_map = rng.uniform(-200, 200, (map_points, 3))
    with tempfile.TemporaryDirectory() as tmp:
        viz = RerunVisualizer(VisualizationConfig(mode="save", save_path=Path(tmp) / "bench.rrd"))
        keyframes: list[np.ndarray] = []
        start = time.perf_counter()
        for i in range(frames):
            pose = np.eye(4)
            pose[:3, 3] = [i * 1.0, np.sin(i / 20.0), 0.0]
            est = FrameEstimate(
                index=i, timestamp=0.1 * i, pose=pose, scan_local=scan, runtime_ms=100.0, is_keyframe=i % 5 == 0,
                inlier_points=src, inlier_weights=weights, pseudo_targets=src + 0.05,
                mean_inlier_weight=0.6, inlier_ratio=0.5,
            )  # fmt: skip
            viz.log_frame(FrameView(estimate=est, gt_pose=pose, trans_err_m=0.1, rot_err_deg=0.2))
            if est.is_keyframe:
                keyframes.append(pose)
                viz.log_keyframes(np.stack(keyframes))
                viz.log_map(world_map)
        per_frame = (time.perf_counter() - start) / frames * 1000.0
        viz.close()
        total = (time.perf_counter() - start) * 1000.0
    return LoggingCost(ms_per_frame=per_frame, ms_per_frame_incl_close=total / frames)
