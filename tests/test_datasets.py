"""KITTI loader on the real shared sample, folders of scans, and bad-input errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from odom.datasets import FrameRange, FrameSelection, drop_frames, get_sequence, parse_frames
from odom.datasets.kitti import KittiSequence, read_calibration
from odom.datasets.scan_io import read_scan
from odom.errors import BadScanError, DatasetError
from odom.trajectory import lidar_to_camera, read_kitti_poses


def test_kitti_sample_scan_shape_and_gt(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    assert len(seq) == 40
    frame = seq[0]
    assert frame.points.ndim == 2 and frame.points.shape[1] == 3
    assert frame.points.dtype == np.float64 and frame.intensity.dtype == np.float32
    assert 100_000 < len(frame.points) < 140_000
    assert frame.intensity.shape == (len(frame.points),)
    assert seq.timestamps.shape == (40,)
    assert seq.gt_poses.shape == (40, 4, 4)
    # LiDAR-frame GT: first pose is the identity; the car starts along +x and curves right
    # (-y), staying near z = 0 (in the camera frame it would move along +z).
    np.testing.assert_allclose(seq.gt_poses[0], np.eye(4), atol=1e-5)  # the file's precision
    end = seq.gt_poses[-1][:3, 3]
    assert end[0] > 15.0 and end[1] < -15.0 and abs(end[2]) < 2.0
    step = np.linalg.norm(seq.gt_poses[1][:3, 3] - seq.gt_poses[0][:3, 3])
    assert 0.5 < step < 1.5 and seq.gt_poses[1][0, 3] > 0.5


def test_kitti_gt_round_trip_to_camera(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    cam = read_kitti_poses(kitti_root / "poses" / "01.txt")
    back = lidar_to_camera(seq.gt_poses, seq.calibration.Tr)
    np.testing.assert_allclose(back, cam, atol=1e-9)


def test_frame_range_reanchors_gt(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    sub = FrameRange(seq, 10, 20)
    assert len(sub) == 10 and sub[0].index == 0
    np.testing.assert_allclose(sub.gt_poses[0], np.eye(4), atol=1e-12)
    full_step = np.linalg.inv(seq.gt_poses[10]) @ seq.gt_poses[15]
    np.testing.assert_allclose(sub.gt_poses[5], full_step, atol=1e-9)
    assert sub.timestamps[0] == 0.0
    assert parse_frames("5:", 40) == range(5, 40) and parse_frames(":12", 40) == range(0, 12)
    assert parse_frames(None, 40) == range(40) and parse_frames("0:99", 40) == range(40)
    with pytest.raises(DatasetError, match="--frames"):
        parse_frames("9:3", 40)


def test_frame_step_drops_frames(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    frames = parse_frames("3:20:4", len(seq))
    assert list(frames) == [3, 7, 11, 15, 19]
    sub = FrameRange(seq, frames.start, frames.stop, frames.step)
    assert len(sub) == 5 and sub[4].index == 4
    np.testing.assert_array_equal(sub[2].points, seq[11].points)
    np.testing.assert_allclose(sub.gt_poses[3], np.linalg.inv(seq.gt_poses[3]) @ seq.gt_poses[15], atol=1e-9)
    np.testing.assert_allclose(sub.timestamps, seq.timestamps[3:20:4] - seq.timestamps[3], atol=1e-12)
    assert sub[1].timestamp == pytest.approx(seq.timestamps[7] - seq.timestamps[3])
    with pytest.raises(IndexError):
        sub[5]
    assert parse_frames("::2", 7) == range(0, 7, 2)
    for bad in ("0:10:0", "0:10:-1", "0:10:x", "1:2:3:4"):
        with pytest.raises(DatasetError, match="--frames"):
            parse_frames(bad, 40)
    with pytest.raises(DatasetError, match="step"):
        FrameRange(seq, 0, 10, 0)


def _copy_sample(kitti_root: Path, tmp: Path, frames: int = 3) -> Path:
    """A small KITTI-layout copy (3 scans) in tmp, for destructive cases."""
    src = kitti_root / "sequences" / "01"
    dst = tmp / "sequences" / "01"
    (dst / "velodyne").mkdir(parents=True)
    for i in range(frames):
        shutil.copy(src / "velodyne" / f"{i:06d}.bin", dst / "velodyne")
    shutil.copy(src / "calib.txt", dst)
    (dst / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(frames)))
    (tmp / "poses").mkdir()
    lines = (kitti_root / "poses" / "01.txt").read_text().splitlines()[:frames]
    (tmp / "poses" / "01.txt").write_text("\n".join(lines) + "\n")
    return tmp


def test_truncated_bin_names_the_file(kitti_root: Path, tmp_path: Path) -> None:
    root = _copy_sample(kitti_root, tmp_path)
    bad = root / "sequences" / "01" / "velodyne" / "000001.bin"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) - 7])
    seq = KittiSequence(root, "01")
    assert len(seq[0].points) > 1000
    with pytest.raises(BadScanError, match=r"000001\.bin.*multiple of 16"):
        seq[1]


def test_empty_and_nan_scans(tmp_path: Path) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    (folder / "a.bin").write_bytes(b"")
    np.full((10, 4), np.nan, dtype=np.float32).tofile(folder / "b.bin")
    good = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    good.tofile(folder / "c.bin")
    seq = get_sequence(str(folder))
    assert len(seq) == 3 and seq.gt_poses is None
    with pytest.raises(BadScanError, match=r"a\.bin: scan is empty"):
        seq[0]
    with pytest.raises(BadScanError, match=r"b\.bin: every point is NaN"):
        seq[1]
    np.testing.assert_allclose(seq[2].points, good[:, :3].astype(np.float64))


def test_missing_sequence_lists_available(kitti_root: Path) -> None:
    with pytest.raises(DatasetError, match=r"'07' not found.*available.*01"):
        get_sequence("kitti/07", kitti_root)


def test_missing_poses_and_times(kitti_root: Path, tmp_path: Path, caplog) -> None:
    root = _copy_sample(kitti_root, tmp_path)
    (root / "poses" / "01.txt").unlink()
    (root / "sequences" / "01" / "times.txt").unlink()
    seq = KittiSequence(root, "01")
    assert seq.gt_poses is None
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.1, 0.2])
    assert any("assuming 10 Hz" in r.getMessage() for r in caplog.records)


def test_non_increasing_times_name_the_file(kitti_root: Path, tmp_path: Path) -> None:
    root = _copy_sample(kitti_root, tmp_path)
    (root / "sequences" / "01" / "times.txt").write_text("0.0\n0.1\n0.1\n")
    with pytest.raises(DatasetError, match=r"times\.txt: timestamps must be finite and strictly increasing \(line 3\)"):
        KittiSequence(root, "01")


def test_calib_without_tr(tmp_path: Path) -> None:
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DatasetError, match=r"calib\.txt: no 'Tr:' line"):
        read_calibration(calib)


def test_unknown_spec() -> None:
    with pytest.raises(DatasetError, match="unknown sequence"):
        get_sequence("nonsense/xyz")


def test_drop_frames_is_seeded_and_keeps_the_first() -> None:
    a = drop_frames(range(5, 1005), 0.3, seed=1)
    assert a == drop_frames(range(5, 1005), 0.3, seed=1) and a != drop_frames(range(5, 1005), 0.3, seed=2)
    assert a[0] == 5 and all(x < y for x, y in zip(a, a[1:]))
    assert 650 < len(a) < 750  # ~70 % of 1000 kept
    assert drop_frames(range(10), 0.0) == list(range(10))
    assert drop_frames(range(0, 40, 2), 0.99, seed=0)[0] == 0
    for bad in (-0.1, 1.0, 1.5):
        with pytest.raises(DatasetError, match="--drop-frames"):
            drop_frames(range(10), bad)


def test_frame_selection_keeps_the_gaps(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    sel = FrameSelection(seq, [2, 3, 7, 8])
    assert len(sel) == 4 and sel[2].index == 2
    np.testing.assert_array_equal(sel[2].points, seq[7].points)
    np.testing.assert_allclose(sel.timestamps, seq.timestamps[[2, 3, 7, 8]] - seq.timestamps[2], atol=1e-12)
    np.testing.assert_allclose(sel.gt_poses[2], np.linalg.inv(seq.gt_poses[2]) @ seq.gt_poses[7], atol=1e-9)
    assert sel.source_indices.tolist() == [2, 3, 7, 8]
    for bad, match in (([], "no frames"), ([3, 2], "increase"), ([0, 40], "outside"), ([-1, 2], "outside")):
        with pytest.raises(DatasetError, match=match):
            FrameSelection(seq, bad)


def _write_o3d(path: Path, points: np.ndarray, **fields: np.ndarray) -> None:
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(points.astype(np.float32)))
    for name, values in fields.items():
        pcd.point[name] = o3d.core.Tensor(values.astype(np.float32).reshape(-1, 1))
    assert o3d.t.io.write_point_cloud(str(path), pcd)


def test_scan_folders_read_per_point_times(tmp_path: Path) -> None:
    """.pcd/.ply time fields (the names kiss-icp's generic loader takes) reach Frame.point_times."""
    folder = tmp_path / "scans"
    folder.mkdir()
    rng = np.random.default_rng(0)
    pts = rng.uniform(-20, 20, (500, 3))
    times = np.linspace(1000.0, 1000.1, 500)  # absolute stamps: kiss-icp normalises over the scan
    _write_o3d(folder / "000.pcd", pts, t=times - 1000.0, intensity=np.full(500, 0.25))
    _write_o3d(folder / "001.ply", pts, timestamp=times - 1000.0)
    _write_o3d(folder / "002.ply", pts, time=np.full(500, 0.05))  # one instant: nothing to deskew
    nan_pts = pts.copy()
    nan_pts[:10] = np.nan
    bad_times = times - 1000.0
    bad_times[10:20] = np.nan
    _write_o3d(folder / "003.ply", nan_pts, t=bad_times)
    _write_o3d(folder / "004.ply", pts)  # no time field
    seq = get_sequence(str(folder))
    first = seq[0]
    np.testing.assert_allclose(first.points, pts, atol=1e-5)
    np.testing.assert_allclose(first.point_times, times - 1000.0, atol=1e-6)
    np.testing.assert_allclose(first.intensity, 0.25)
    np.testing.assert_allclose(seq[1].point_times, times - 1000.0, atol=1e-6)
    assert seq[2].point_times is None and seq[4].point_times is None
    both = seq[3]  # points with a NaN coordinate or time are dropped together
    assert both.points.shape == (480, 3) and both.point_times.shape == (480,)
    np.testing.assert_allclose(both.point_times, (times - 1000.0)[20:], atol=1e-6)


def test_scan_colours_become_intensity(tmp_path: Path) -> None:
    """8-bit colours (as open3d writes them) read as intensity in [0, 1]: the mean of the channels."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(-5, 5, (50, 3))))
    pcd.colors = o3d.utility.Vector3dVector(np.tile([0.2, 0.5, 0.8], (50, 1)))
    for suffix in (".ply", ".pcd"):
        o3d.io.write_point_cloud(str(tmp_path / f"c{suffix}"), pcd)
        scan = read_scan(tmp_path / f"c{suffix}")
        np.testing.assert_allclose(scan.intensity, 0.5, atol=1 / 255)
        assert scan.times is None


def test_kitti_layout_reads_ply_scans(kitti_root: Path, tmp_path: Path) -> None:
    """A KITTI-layout sequence whose velodyne/ holds .ply scans (synthetic sweeps, converted data)."""
    root = tmp_path / "kitti"
    seq_dir = root / "sequences" / "01"
    (seq_dir / "velodyne").mkdir(parents=True)
    for name in ("calib.txt", "times.txt"):
        shutil.copy(kitti_root / "sequences" / "01" / name, seq_dir / name)
    pts = np.random.default_rng(1).uniform(-20, 20, (300, 3))
    for k in range(3):
        _write_o3d(seq_dir / "velodyne" / f"{k:06d}.ply", pts, t=np.linspace(0.0, 0.1, 300))
    seq = KittiSequence(root, "01", correct_scan=False)
    assert len(seq) == 3 and seq[2].point_times.shape == (300,)
    (seq_dir / "velodyne" / "000000.ply").rename(seq_dir / "velodyne" / "000000.txt")
    for f in (seq_dir / "velodyne").glob("*.ply"):
        f.unlink()
    with pytest.raises(DatasetError, match=r"velodyne: no \.bin, \.ply or \.pcd scans"):
        KittiSequence(root, "01")
