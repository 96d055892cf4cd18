"""Run reports (report.md + plots) and the comparison of several results folders.

A results folder holds metrics.json (``odom.metrics.RunMetrics``), poses_kitti.txt and, when
the sequence has ground truth, gt_poses_kitti.txt (same frame convention as the poses).
Plots use matplotlib's Agg backend: no display is needed.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odom.errors import DatasetError
from odom.metrics import (FallbackCounts, LoopClosureErrors, OdometryFactorErrors, RunMetrics, TrajectoryMetrics,
                          paired_difference, read_rpe_per_frame)
from odom.trajectory import cumulative_distance, read_kitti_poses, rotation_angle_deg

DPI = 100
MIN_DEVKIT_PATH_M = 100.0  # shortest KITTI devkit segment


@dataclass
class ReportData:
    """Everything a run report shows. Poses are (F, 4, 4) T_world_sensor (world = first scan)."""

    method: str
    sequence: str
    est_poses: np.ndarray  # (F, 4, 4)
    timestamps: np.ndarray  # (F,) seconds
    gt_poses: np.ndarray | None = None  # (F, 4, 4)
    keyframe_indices: Sequence[int] = ()  # frame indices
    loop_pairs: Sequence[tuple[int, int]] = ()  # (frame_a, frame_b) of each loop closure
    mean_inlier_weight: np.ndarray | None = None  # (F,) NaN where absent (kiss-icp, fallbacks)
    trajectory_metrics: TrajectoryMetrics | None = None  # None without ground truth
    run_metrics: RunMetrics | None = None  # run-level numbers: seconds_per_frame, peak_rss_mb, the front end's counts
    notes: list[str] = field(default_factory=list)  # free-form lines shown under the tables

    def __post_init__(self) -> None:
        self.est_poses = np.asarray(self.est_poses, dtype=np.float64)
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        if self.est_poses.ndim != 3 or self.est_poses.shape[1:] != (4, 4):
            raise DatasetError(f"report: estimate poses must be (F, 4, 4), got {self.est_poses.shape}")
        if self.gt_poses is not None:
            self.gt_poses = np.asarray(self.gt_poses, dtype=np.float64)
            if self.gt_poses.shape != self.est_poses.shape:
                raise DatasetError(
                    f"report: ground truth {self.gt_poses.shape} does not match the estimate {self.est_poses.shape}"
                )
        if self.mean_inlier_weight is not None:
            self.mean_inlier_weight = np.asarray(self.mean_inlier_weight, dtype=np.float64)

    @property
    def has_inlier_weights(self) -> bool:
        w = self.mean_inlier_weight
        return w is not None and bool(np.isfinite(w).any())


@dataclass
class ReportPaths:
    report_md: Path
    trajectory_png: Path
    errors_png: Path
    inliers_png: Path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fmt(value: float | int | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{value:.{digits}f}"


def _plane_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two axes spanning the top view: drop the one with the smallest extent (up).

    LiDAR-frame poses are z-up, KITTI camera-frame files are y-down; both come out right."""
    extent = np.ptp(positions, axis=0) if len(positions) else np.ones(3)
    up = int(np.argmin(extent))
    a, b = [i for i in range(3) if i != up]
    return a, b


_AXIS = "xyz"


# -- plots -----------------------------------------------------------------------------------
def plot_trajectory(path: Path, data: ReportData) -> None:
    """Top view of the estimate vs ground truth, keyframes and loop closures marked."""
    plt = _pyplot()
    est = data.est_poses[:, :3, 3]
    a, b = _plane_axes(est if data.gt_poses is None else data.gt_poses[:, :3, 3])
    fig, ax = plt.subplots(figsize=(8, 8), dpi=DPI)
    if data.gt_poses is not None:
        gt = data.gt_poses[:, :3, 3]
        ax.plot(gt[:, a], gt[:, b], "-", color="tab:blue", lw=1.5, label="ground truth")
    ax.plot(est[:, a], est[:, b], "-", color="tab:orange", lw=1.5, label=f"estimate ({data.method})")
    kf = np.asarray([i for i in data.keyframe_indices if 0 <= i < len(est)], dtype=int)
    if len(kf):
        ax.scatter(est[kf, a], est[kf, b], s=12, color="gold", edgecolors="k", lw=0.4, zorder=3, label="keyframes")
    for n, (i, j) in enumerate(data.loop_pairs):
        if 0 <= i < len(est) and 0 <= j < len(est):
            ax.plot(
                [est[i, a], est[j, a]], [est[i, b], est[j, b]], "-", color="magenta", lw=1.2,
                label="loop closures" if n == 0 else None,
            )  # fmt: skip
    ax.plot(est[0, a], est[0, b], "ks", ms=6, label="start")
    ax.set_xlabel(f"{_AXIS[a]} [m]")
    ax.set_ylabel(f"{_AXIS[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(f"{data.sequence}: trajectory (top view)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _rotation_errors_deg(data: ReportData) -> np.ndarray:
    """(F,) absolute rotation error after the ATE alignment."""
    assert data.gt_poses is not None and data.trajectory_metrics is not None
    R_align = data.trajectory_metrics.alignment[:3, :3]
    R_est = R_align @ data.est_poses[:, :3, :3]  # (F, 3, 3)
    return rotation_angle_deg(np.swapaxes(data.gt_poses[:, :3, :3], 1, 2) @ R_est)


def plot_errors(path: Path, data: ReportData) -> None:
    """Translation/rotation error over distance, and the devkit's t_rel/r_rel per segment length
    and per driving speed."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(12, 12), dpi=DPI)
    m = data.trajectory_metrics
    if data.gt_poses is None or m is None:
        for ax in axes.flat:
            ax.axis("off")
        axes[0, 0].text(0.0, 0.5, "no ground truth: errors not available", fontsize=14, transform=axes[0, 0].transAxes)
    else:
        dist = m.path_lengths_m
        axes[0, 0].plot(dist, m.ate_per_frame_m, color="tab:red")
        axes[0, 0].set(xlabel="distance travelled [m]", ylabel="position error [m]",
                       title=f"translation error after SE(3) alignment (ATE RMSE {m.ate_rmse_m:.3f} m)")  # fmt: skip
        axes[0, 1].plot(dist, _rotation_errors_deg(data), color="tab:purple")
        for ax in axes[0]:
            ax.ticklabel_format(axis="y", useOffset=False)
        axes[0, 1].set(xlabel="distance travelled [m]", ylabel="rotation error [deg]",
                       title="rotation error after alignment")  # fmt: skip
        _devkit_bars(axes[1, 0], axes[1, 1], m)
        _speed_bars(axes[2, 0], axes[2, 1], m)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{data.sequence} / {data.method}: errors")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _not_available(ax_t, ax_r, what: str, note: str) -> None:
    """Blank t_rel / r_rel axes that say why the devkit breakdown `what` is missing."""
    for ax, name in ((ax_t, "t_rel"), (ax_r, "r_rel")):
        ax.set_xticks([])
        ax.set_yticks([])
        text = f"KITTI {name} per {what} not available: {note}"
        ax.text(0.5, 0.5, textwrap.fill(text, 45), ha="center", va="center", fontsize=11, transform=ax.transAxes)


def _devkit_bars(ax_t, ax_r, m: TrajectoryMetrics) -> None:
    if not m.segments or m.path_m < MIN_DEVKIT_PATH_M:
        note = m.kitti_reason or f"path is {m.path_m:.1f} m, shorter than {MIN_DEVKIT_PATH_M:.0f} m"
        _not_available(ax_t, ax_r, "segment length", note)
        return
    labels = [f"{s.length_m:.0f}" for s in m.segments]
    ax_t.bar(labels, [s.t_rel_pct for s in m.segments], color="tab:blue")
    ax_t.set(xlabel="segment length [m]", ylabel="translation error [%]",
             title=f"KITTI t_rel per segment length (mean {_fmt(m.kitti_t_rel_pct)} %)")  # fmt: skip
    ax_r.bar(labels, [s.r_rel_deg_per_100m for s in m.segments], color="tab:green")
    ax_r.set(xlabel="segment length [m]", ylabel="rotation error [deg/100 m]",
             title=f"KITTI r_rel per segment length (mean {_fmt(m.kitti_r_rel_deg_per_100m)} deg/100 m)")  # fmt: skip


def _speed_bars(ax_t, ax_r, m: TrajectoryMetrics) -> None:
    bins = [b for b in m.speed_bins if b.plotted]
    if not bins:
        _not_available(ax_t, ax_r, "driving speed", m.kitti_reason or "fewer than 3 segments at any speed")
        return
    speeds = [b.speed_mps for b in bins]
    ax_t.plot(speeds, [b.t_rel_pct for b in bins], "o-", color="tab:blue")
    ax_t.set(xlabel="speed [m/s] (segments within +-2 m/s)", ylabel="translation error [%]",
             title="KITTI t_rel per driving speed")  # fmt: skip
    ax_r.plot(speeds, [b.r_rel_deg_per_100m for b in bins], "o-", color="tab:green")
    ax_r.set(xlabel="speed [m/s] (segments within +-2 m/s)", ylabel="rotation error [deg/100 m]",
             title="KITTI r_rel per driving speed")  # fmt: skip


def plot_inliers(path: Path, data: ReportData) -> None:
    """Mean RIENet inlier weight per frame, or a 'not available' note (kiss-icp runs)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 5), dpi=DPI)
    if data.has_inlier_weights:
        w = data.mean_inlier_weight
        assert w is not None
        frames = np.arange(len(w))
        ax.plot(frames, w, ".-", ms=3, lw=0.8, color="tab:green", label="mean inlier weight")
        missing = ~np.isfinite(w)
        if missing.any():
            ax.scatter(frames[missing], np.zeros(missing.sum()), marker="x", color="tab:red", s=15,
                       label="no weights (fallback / not registered)")  # fmt: skip
        ax.set(xlabel="frame", ylabel="mean inlier weight", ylim=(-0.05, 1.05))
        ax.legend(loc="best")
        ax.grid(True, alpha=0.3)
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, f"inlier weights not available for method '{data.method}'\n"
                "(only RIENet registration produces them)",
                ha="center", va="center", fontsize=14, transform=ax.transAxes)  # fmt: skip
    ax.set_title(f"{data.sequence} / {data.method}: RIENet inlier weights")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# -- report.md -------------------------------------------------------------------------------
def _metrics_table(data: ReportData) -> list[str]:
    m = data.trajectory_metrics
    rows: list[tuple[str, str]] = [("frames", str(len(data.est_poses)))]
    est_path = float(cumulative_distance(data.est_poses)[-1]) if len(data.est_poses) else 0.0
    rows.append(("estimated path [m]", _fmt(est_path, 1)))
    if m is not None:
        rows += [
            ("ground-truth path [m]", _fmt(m.path_m, 1)),
            ("KITTI t_rel [%]", _fmt(m.kitti_t_rel_pct)),
            ("KITTI r_rel [deg/100 m]", _fmt(m.kitti_r_rel_deg_per_100m)),
            ("ATE RMSE [m]", _fmt(m.ate_rmse_m)),
            ("end position error [m]", _fmt(m.end_error_m)),
            ("RPE rotation [deg/frame]", _fmt(m.rpe_rot_deg, 4)),
            ("RPE translation [m/frame]", _fmt(m.rpe_trans_m, 4)),
        ]
    lines = ["| metric | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]
    if m is None:
        lines.append("")
        lines.append("No ground truth: accuracy metrics not available.")
    elif m.kitti_reason:
        lines.append("")
        lines.append(f"KITTI devkit errors not available: {m.kitti_reason}.")
    return lines


def _segments_table(m: TrajectoryMetrics | None) -> list[str]:
    if m is None or not m.segments:
        return []
    lines = ["| length [m] | t_rel [%] | r_rel [deg/100 m] | segments |", "|---|---|---|---|"]
    lines += [f"| {s.length_m:.0f} | {_fmt(s.t_rel_pct)} | {_fmt(s.r_rel_deg_per_100m)} | {s.count} |" for s in m.segments]
    return lines


def _speed_table(m: TrajectoryMetrics | None) -> list[str]:
    bins = [] if m is None else [b for b in m.speed_bins if b.plotted]
    if not bins:
        return []
    lines = ["| speed [m/s] | t_rel [%] | r_rel [deg/100 m] | segments |", "|---|---|---|---|"]
    lines += [f"| {b.speed_mps:.0f} ± 2 | {_fmt(b.t_rel_pct)} | {_fmt(b.r_rel_deg_per_100m)} | {b.count} |" for b in bins]
    return lines


def _run_table(data: ReportData) -> list[str]:
    w = data.mean_inlier_weight
    mean_w = float(np.nanmean(w)) if data.has_inlier_weights and w is not None else None
    duration = float(data.timestamps[-1] - data.timestamps[0]) if len(data.timestamps) > 1 else 0.0
    run = data.run_metrics
    f = run and run.frontend
    spf = run and run.seconds_per_frame
    rows = [
        ("keyframes", str(len(data.keyframe_indices))),
        ("keyframe factors (frame-to-keyframe estimates in the graph)", _fmt(f and f.keyframe_factors)),
        ("loop closures", str(len(data.loop_pairs))),
        ("loop closures withdrawn as inconsistent with other closures", _fmt(f and f.loop_closures_withdrawn)),
        ("start-up frames (odometry covariance raised until the motion model settled)", _fmt(f and f.startup_frames)),
        ("odometry factors against the ground truth (odometry_factors.csv)",
         _summary(run and run.odometry_factor_errors)),
        ("loop closures against the ground truth (loop_closures.csv)", _summary(run and run.loop_closure_errors)),
        ("fallbacks (RIENet's estimate not used)", _fmt(f and f.fallbacks)),
        ("fallback reasons", _summary(f and f.fallback_reasons)),
        ("ICP seeded by RIENet", _fmt(f and f.icp_seeded_by_rienet)),
        ("ICP beyond the motion model, kept on its fit", _fmt(f and f.icp_beyond_motion_model)),
        ("ICP on degenerate scans (odometry.degeneracy)", _fmt(f and f.icp_degenerate)),
        ("mean inlier weight", _fmt(mean_w)),
        ("seconds per frame", _fmt(spf, 4)),
        ("frames per second", _fmt(1.0 / spf if spf else None, 2)),
        ("total run time [s]", _fmt(spf * len(data.est_poses) if spf is not None else None, 1)),
        ("sequence duration [s]", _fmt(duration, 1)),
        ("peak RSS [MiB]", _fmt(run and run.peak_rss_mb, 0)),
    ]
    return ["| run | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]


def _summary(counts: LoopClosureErrors | OdometryFactorErrors | FallbackCounts | None) -> str:
    """A count summary's one line, n/a without one."""
    return "n/a" if counts is None else counts.summary()


def write_report(out_dir: Path, data: ReportData) -> ReportPaths:
    """Write report.md, trajectory.png, errors.png and inliers.png into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = ReportPaths(
        report_md=out_dir / "report.md",
        trajectory_png=out_dir / "trajectory.png",
        errors_png=out_dir / "errors.png",
        inliers_png=out_dir / "inliers.png",
    )
    plot_trajectory(paths.trajectory_png, data)
    plot_errors(paths.errors_png, data)
    plot_inliers(paths.inliers_png, data)
    lines = [f"# {data.sequence}: {data.method}", "", "## Accuracy", ""] + _metrics_table(data)
    segments = _segments_table(data.trajectory_metrics)
    if segments:
        lines += ["", "### KITTI devkit errors per segment length", ""] + segments
    speeds = _speed_table(data.trajectory_metrics)
    if speeds:
        lines += ["", "### KITTI devkit errors per driving speed", "",
                  "Each segment's speed is its length over its duration; a bin takes the segments within "
                  "±2 m/s of it (neighbouring bins overlap) and is shown with 3 or more, as the devkit plots them.",
                  ""] + speeds
    lines += ["", "## Run", ""] + _run_table(data)
    if data.notes:
        lines += [""] + [f"- {n}" for n in data.notes]
    lines += [
        "",
        "## Plots",
        "",
        f"![trajectory]({paths.trajectory_png.name})",
        "",
        f"![errors]({paths.errors_png.name})",
        "",
        f"![inlier weights]({paths.inliers_png.name})",
        "",
    ]
    paths.report_md.write_text("\n".join(lines))
    return paths


# -- comparison of results folders -----------------------------------------------------------
@dataclass
class ResultRun:
    """One results folder as read back for a comparison."""

    name: str  # folder name
    metrics: RunMetrics
    poses: np.ndarray  # (F, 4, 4) as in poses_kitti.txt
    gt_poses: np.ndarray | None  # (F', 4, 4) from gt_poses_kitti.txt when present
    rpe: tuple[np.ndarray, np.ndarray] | None = None  # per-frame (deg, m) from rpe_per_frame.csv when present


def load_result(result_dir: Path) -> ResultRun:
    result_dir = Path(result_dir)
    if not result_dir.is_dir():
        raise DatasetError(f"{result_dir}: results folder not found")
    metrics = RunMetrics.from_json(result_dir / "metrics.json")
    poses = read_kitti_poses(result_dir / "poses_kitti.txt")
    gt_file = result_dir / "gt_poses_kitti.txt"
    gt = read_kitti_poses(gt_file) if gt_file.is_file() else None
    rpe_file = result_dir / "rpe_per_frame.csv"
    rpe = read_rpe_per_frame(rpe_file) if rpe_file.is_file() else None
    return ResultRun(name=result_dir.name, metrics=metrics, poses=poses, gt_poses=gt, rpe=rpe)


def _label(run: ResultRun, runs: Sequence[ResultRun]) -> str:
    same = sum(r.metrics.method == run.metrics.method for r in runs) > 1
    return f"{run.metrics.method} ({run.name})" if same else run.metrics.method


def comparison_table(runs: Sequence[ResultRun]) -> str:
    """Markdown table, one row per run."""
    header = [
        "method", "result", "frames", "path [m]", "t_rel [%]", "r_rel [deg/100 m]", "ATE RMSE [m]", "end error [m]",
        "RPE rot [deg]", "RPE trans [m]", "s/frame", "peak RSS [MiB]", "keyframes", "loop closures",
        "fallbacks", "mean inlier weight",
    ]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for run in runs:
        m = run.metrics
        f = m.frontend
        cells = [
            m.method, run.name, str(m.frames), _fmt(m.path_m, 1), _fmt(m.kitti_t_rel_pct),
            _fmt(m.kitti_r_rel_deg_per_100m), _fmt(m.ate_rmse_m), _fmt(m.end_error_m), _fmt(m.rpe_rot_deg, 4), _fmt(m.rpe_trans_m, 4),
            _fmt(m.seconds_per_frame, 4), _fmt(m.peak_rss_mb, 0), _fmt(f and f.keyframes), _fmt(f and f.loop_closures),
            _fmt(f and f.fallbacks), _fmt(m.mean_inlier_weight),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    notes = [f"- {r.name}: KITTI devkit n/a: {r.metrics.kitti_reason}" for r in runs if r.metrics.kitti_reason]
    return "\n".join(lines + ([""] + notes if notes else []) + paired_rpe_lines(runs)) + "\n"


def paired_rpe_lines(runs: Sequence[ResultRun]) -> list[str]:
    """Markdown lines: each later run's per-frame RPE minus the first's (rpe_per_frame.csv, the
    errors metrics.json averages), mean +- standard error over the frame pairs."""
    if len(runs) < 2:
        return []
    first = runs[0]
    if first.rpe is None or len(first.rpe[0]) < 2:
        why = "no rpe_per_frame.csv" if first.rpe is None else f"{len(first.rpe[0])} frame pair"
        return ["", f"Per-frame RPE not paired: the first run, {first.name}, has {why}."]
    rows = []
    for run in runs[1:]:
        if run.rpe is None or len(run.rpe[0]) != len(first.rpe[0]):
            why = "no rpe_per_frame.csv" if run.rpe is None else f"{len(run.rpe[0])} against {len(first.rpe[0])} frame pairs"
            rows.append(f"- {_label(run, runs)}: not paired ({why})")
            continue
        d = paired_difference(*first.rpe, *run.rpe)
        rows.append(
            f"- {_label(run, runs)} − {_label(first, runs)}: rotation {d.rot_deg:+.5f} ± {d.rot_se_deg:.5f} deg, "
            f"translation {d.trans_m:+.5f} ± {d.trans_se_m:.5f} m per frame ({d.pairs} frame pairs)"
        )
    return ["", "Per-frame RPE against the first run, paired frame by frame (mean ± standard error; "
            "a difference within about two standard errors is not resolved by these frames):", ""] + rows


def plot_comparison(path: Path, runs: Sequence[ResultRun]) -> None:
    """Overlay of every run's trajectory (top view) and the ground truth when one folder has it."""
    plt = _pyplot()
    gt = next((r.gt_poses for r in runs if r.gt_poses is not None), None)
    ref = gt[:, :3, 3] if gt is not None else np.concatenate([r.poses[:, :3, 3] for r in runs])
    a, b = _plane_axes(ref)
    fig, ax = plt.subplots(figsize=(8, 8), dpi=DPI)
    if gt is not None:
        ax.plot(gt[:, a, 3], gt[:, b, 3], "k--", lw=1.5, label="ground truth")
    for run in runs:
        p = run.poses[:, :3, 3]
        ax.plot(p[:, a], p[:, b], "-", lw=1.3, label=_label(run, runs))
    ax.set_xlabel(f"{_AXIS[a]} [m]")
    ax.set_ylabel(f"{_AXIS[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("trajectories (top view)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_comparison(out_dir: Path, result_dirs: Sequence[Path]) -> tuple[Path, Path]:
    """Read the results folders, write comparison.md and comparison.png; returns both paths."""
    if not result_dirs:
        raise DatasetError("compare: no results folders given")
    runs = [load_result(Path(d)) for d in result_dirs]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md, png = out_dir / "comparison.md", out_dir / "comparison.png"
    plot_comparison(png, runs)
    md.write_text("# Comparison\n\n" + comparison_table(runs) + f"\n![trajectories]({png.name})\n")
    return md, png
