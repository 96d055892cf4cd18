"""Visualisation: the rerun recording holds every entity, and a run without rerun never loads it."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from odom.errors import ConfigError
from odom.frontend import FrameEstimate
from odom.metrics import FallbackReason, Trigger
from odom.visualize import FrameView, NoopVisualizer, VisualizationConfig, get_visualizer
from conftest import ISSUE_ENTITY_PATHS as EXPECTED_PATHS

REPO = Path(__file__).resolve().parents[1]
N_FRAMES = 10


def _pose(i: int) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(0.05 * i), np.sin(0.05 * i)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [1.5 * i, 0.2 * i, 0.0]
    return T


def _views(n: int = N_FRAMES) -> list[FrameView]:
    rng = np.random.default_rng(1)
    views = []
    for i in range(n):
        src = rng.uniform(-10, 10, (64, 3))
        gt = _pose(i)
        gt[0, 3] += 0.1
        est = FrameEstimate(
            index=i,
            timestamp=0.1 * i,
            pose=_pose(i),
            scan_local=rng.uniform(-40, 40, (5000, 3)),
            runtime_ms=50.0 + i,
            inlier_points=src,
            inlier_weights=rng.uniform(0, 1, 64),
            pseudo_targets=src + 0.02,
            mean_inlier_weight=0.5,
            inlier_ratio=0.4,
            fallback_reason={3: FallbackReason.OFF_MOTION_MODEL, 5: FallbackReason.NO_BETTER_FIT}.get(i),
            fallback_detail="disagrees with the motion model by 2.00 m / 0.10 deg" if i == 3 else None,
            is_keyframe=i % 3 == 0,
            reinit=Trigger.START if i == 1 else None,
        )
        views.append(FrameView(estimate=est, gt_pose=gt, trans_err_m=0.1, rot_err_deg=0.05 * i))
    return views


@pytest.fixture(scope="module")
def rrd_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("viz") / "run.rrd"
    cfg = VisualizationConfig(
        mode="save", save_path=path, scan_max_points=1000, top_correspondences=16, trajectory_every_n=4
    )
    viz = get_visualizer(cfg)
    keyframes = []
    for view in _views():
        viz.log_frame(view)
        if view.estimate.is_keyframe:
            keyframes.append(view.estimate.pose)
            viz.log_keyframes(np.stack(keyframes))
            viz.log_map(np.random.default_rng(2).uniform(-50, 50, (3000, 3)))
    viz.log_loop_closures(np.stack([_pose(0), _pose(2)]), np.stack([_pose(9), _pose(7)]))
    viz.log_loop_closures(_pose(1)[None], _pose(8)[None])  # one withdrawn, another in its place
    viz.close()
    return path


def _chunks(path: Path, entity: str) -> list:
    from rerun.chunk import RrdReader

    return [c for c in RrdReader(path).store().stream().to_chunks() if c.entity_path == "/" + entity]


def test_recording_has_every_entity(rrd_file: Path) -> None:
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd_file)
    logged = {c.entity_path.lstrip("/") for c in reader.store().schema().component_columns()}
    expected = set(EXPECTED_PATHS)
    assert expected <= logged, f"missing: {sorted(expected - logged)}"
    assert len(reader.blueprints()) == 1  # the default layout travels with the file


def test_one_sample_per_frame(rrd_file: Path) -> None:
    ego_rows = sum(c.num_rows for c in _chunks(rrd_file, "world/ego"))
    assert ego_rows == N_FRAMES
    runtime_rows = sum(c.num_rows for c in _chunks(rrd_file, "metrics/runtime_ms"))
    assert runtime_rows == N_FRAMES


def _last_strip(path: Path, entity: str) -> np.ndarray:
    rows = []
    for chunk in _chunks(path, entity):
        batch = chunk.to_record_batch()
        frames = batch.column("frame").to_pylist()
        strips = batch.column("LineStrips3D:strips").to_pylist()
        rows += list(zip(frames, strips))
    frame, strips = max(rows, key=lambda r: r[0])
    return np.asarray(strips[0], dtype=np.float64)  # (F, 3)


def test_final_strips_hold_every_frame(rrd_file: Path) -> None:
    est = _last_strip(rrd_file, "world/trajectory/estimate")
    assert est.shape == (N_FRAMES, 3)
    np.testing.assert_allclose(est, np.stack([_pose(i)[:3, 3] for i in range(N_FRAMES)]), atol=1e-5)
    gt = _last_strip(rrd_file, "world/trajectory/ground_truth")
    assert gt.shape == (N_FRAMES, 3)
    assert gt[5, 0] == pytest.approx(_pose(5)[0, 3] + 0.1, abs=1e-5)


def test_loop_closures_are_redrawn_as_a_whole(rrd_file: Path) -> None:
    logged = []
    for chunk in _chunks(rrd_file, "world/loop_closures"):
        logged += chunk.to_record_batch().column("LineStrips3D:strips").to_pylist()
    sets = [s for s in logged if s]  # the empty first log aside
    assert [len(s) for s in sets] == [2, 1]
    np.testing.assert_allclose(np.asarray(sets[-1][0]), np.stack([_pose(1)[:3, 3], _pose(8)[:3, 3]]), atol=1e-6)


def test_fallback_reasons_are_logged_as_text(rrd_file: Path) -> None:
    from odom.rerun_viz import FALLBACK_LOG

    rows = []
    for chunk in _chunks(rrd_file, FALLBACK_LOG):
        batch = chunk.to_record_batch()
        rows += zip(batch.column("frame").to_pylist(), batch.column("TextLog:text").to_pylist(),
                    batch.column("TextLog:level").to_pylist())
    rows = [(f, t[0], lv[0]) for f, t, lv in sorted(rows)]
    assert rows == [
        (3, "frame 3: off_motion_model (disagrees with the motion model by 2.00 m / 0.10 deg)", "WARN"),
        (5, "frame 5: no_better_fit", "INFO"),
    ]
    fallback = []
    for chunk in _chunks(rrd_file, "metrics/fallback"):
        batch = chunk.to_record_batch()
        fallback += zip(batch.column("frame").to_pylist(), batch.column("Scalars:scalars").to_pylist())
    assert [f for f, v in sorted(fallback) if v[0] == 1.0] == [3, 5]


def test_strip_is_not_resent_every_frame(rrd_file: Path) -> None:
    # every_n = 4 over 10 frames: full strips at frames 0, 4, 8 and the final flush at 9.
    rows = sum(c.num_rows for c in _chunks(rrd_file, "world/trajectory/estimate"))
    assert rows == 4


def test_weight_colors_red_to_green() -> None:
    from odom.rerun_viz import weight_colors

    low, high = weight_colors(np.array([0.0, 1.0]))
    assert low[0] > 150 and low[1] < 80  # red
    assert high[1] > 100 and high[0] < 80  # green


def test_save_without_path_is_a_config_error() -> None:
    with pytest.raises(ConfigError):
        get_visualizer(VisualizationConfig(mode="save"))
    with pytest.raises(ConfigError):
        VisualizationConfig(mode="save", save_path=Path("x.txt"))


def test_none_mode_does_not_import_rerun() -> None:
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(REPO)!r})
        import numpy as np
        from odom.frontend import FrameEstimate
        from odom.visualize import FrameView, NoopVisualizer, VisualizationConfig, get_visualizer
        viz = get_visualizer(VisualizationConfig())
        assert isinstance(viz, NoopVisualizer), type(viz)
        for i in range(5):
            est = FrameEstimate(index=i, timestamp=0.1 * i, pose=np.eye(4), scan_local=np.zeros((10, 3)), runtime_ms=1.0)
            viz.log_frame(FrameView(estimate=est))
        viz.log_keyframes(np.eye(4)[None])
        viz.log_map(np.zeros((3, 3)), force=True)
        viz.close()
        loaded = sorted(m for m in sys.modules if m == "rerun" or m.startswith(("rerun.", "rerun_")))
        print("LOADED", loaded)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "LOADED []" in out.stdout, out.stdout


def test_noop_satisfies_protocol() -> None:
    from odom.visualize import Visualizer

    assert isinstance(NoopVisualizer(), Visualizer)


def _at_frame(path: Path, entity: str, column: str, frame: int) -> np.ndarray:
    for chunk in _chunks(path, entity):
        batch = chunk.to_record_batch()
        frames = batch.column("frame").to_pylist()
        if frame in frames:
            return np.asarray(batch.column(column).to_pylist()[frames.index(frame)], dtype=np.float64)
    raise AssertionError(f"{entity} has no row at frame {frame}")


def test_scan_and_inliers_are_in_the_world_frame(rrd_file: Path) -> None:
    view = _views()[7].estimate
    scan = _at_frame(rrd_file, "world/scan", "Points3D:positions", 7)
    expected = view.scan_local[::5] @ view.pose[:3, :3].T + view.pose[:3, 3]  # 5000 -> 1000 points
    np.testing.assert_allclose(scan, expected, atol=1e-4)
    inliers = _at_frame(rrd_file, "world/inliers", "Points3D:positions", 7)
    np.testing.assert_allclose(inliers, view.inlier_points @ view.pose[:3, :3].T + view.pose[:3, 3], atol=1e-4)
    segments = _at_frame(rrd_file, "world/inliers/correspondences", "LineStrips3D:strips", 7)
    assert segments.shape == (16, 2, 3)  # top_correspondences


def test_frame_view_adds_ground_truth_and_the_motion_error() -> None:
    from odom.pipeline import frame_view

    online = [_pose(0), _pose(1)]
    gt = np.stack([_pose(0), _pose(1)])
    gt[1, 1, 3] += 0.3  # the ground truth moved 0.3 m further sideways
    first = frame_view(FrameEstimate(0, 0.0, online[0], np.zeros((0, 3)), 1.0), online[:1], gt)
    assert first.pseudo_target_pose is None and first.trans_err_m is None
    np.testing.assert_array_equal(first.gt_pose, gt[0])
    est = FrameEstimate(1, 0.1, online[1], np.zeros((0, 3)), 1.0)
    view = frame_view(est, online, gt)
    assert view.estimate is est
    np.testing.assert_array_equal(view.pseudo_target_pose, online[0])  # RIENet's target: the previous frame
    assert view.trans_err_m == pytest.approx(0.3, abs=1e-9) and view.rot_err_deg == pytest.approx(0.0, abs=1e-6)
    assert frame_view(est, online, None).trans_err_m is None
