"""Synthetic town sequence: determinism, cache, ground truth, sensor model, kiss-icp on it."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from odom.datasets.synthetic import (
    LidarSimulator,
    SyntheticConfig,
    _streams,
    beam_elevations_deg,
    build_town,
    ensure_synthetic,
    generate_path,
    kitti_tr,
    manifest_path,
    plan_drive,
    random_terrain,
)
from odom.errors import DatasetError
from odom.trajectory import camera_to_lidar, invert, read_kitti_poses, relative, rotation_angle_deg

TINY = dict(length_m=30.0, azimuth_steps=400, max_frames=4)


def _digest(root: Path, name: str) -> str:
    h = hashlib.sha256()
    for f in sorted((root / "sequences" / name / "velodyne").glob("*.bin")):
        h.update(f.read_bytes())
    h.update((root / "poses" / f"{name}.txt").read_bytes())
    return h.hexdigest()


def _scan(root: Path, name: str, k: int) -> np.ndarray:
    return np.fromfile(root / "sequences" / name / "velodyne" / f"{k:06d}.bin", np.float32).reshape(-1, 4)


@pytest.fixture(scope="module")
def town(tmp_path_factory) -> tuple[Path, str, SyntheticConfig]:
    """30 frames of the full 2000-step HDL-64E model."""
    root = tmp_path_factory.mktemp("synthetic")
    config = SyntheticConfig(length_m=60.0, max_frames=30)
    ensure_synthetic(root, "town", config)
    return root, "town", config


def test_same_seed_same_bytes_other_seed_differs(tmp_path: Path) -> None:
    digests = []
    for sub, seed in (("a", 7), ("b", 7), ("c", 8)):
        ensure_synthetic(tmp_path / sub, "s", SyntheticConfig(seed=seed, **TINY))
        digests.append(_digest(tmp_path / sub, "s"))
    assert digests[0] == digests[1]
    assert digests[0] != digests[2]


def test_seed_derived_from_name(tmp_path: Path) -> None:
    config = SyntheticConfig(**TINY)
    ensure_synthetic(tmp_path / "a", "alpha", config)
    ensure_synthetic(tmp_path / "b", "alpha", config)
    ensure_synthetic(tmp_path / "c", "beta", config)
    assert _digest(tmp_path / "a", "alpha") == _digest(tmp_path / "b", "alpha")
    assert _digest(tmp_path / "a", "alpha") != _digest(tmp_path / "c", "beta")


def test_cache_reused_regenerated_when_stale(tmp_path: Path) -> None:
    calls: list[int] = []
    config = SyntheticConfig(seed=1, **TINY)
    ensure_synthetic(tmp_path, "s", config, progress=lambda i, n: calls.append(i))
    assert calls == [1, 2, 3, 4]
    calls.clear()
    ensure_synthetic(tmp_path, "s", config, progress=lambda i, n: calls.append(i))
    assert calls == []  # same config: reused
    ensure_synthetic(tmp_path, "s", config.model_copy(update={"max_frames": 3}),
                     progress=lambda i, n: calls.append(i))
    assert calls == [1, 2, 3]  # different config: regenerated, old frames gone
    assert len(list((tmp_path / "sequences" / "s" / "velodyne").glob("*.bin"))) == 3
    calls.clear()
    manifest_path(tmp_path, "s").unlink()  # what an interrupted generation leaves
    ensure_synthetic(tmp_path, "s", config, progress=lambda i, n: calls.append(i))
    assert calls == [1, 2, 3, 4]


def _generate_counting(cache: str, out: str) -> None:
    """In a child process: cached_synthetic of TINY seed 2, the frames it generated written to `out`."""
    from odom.datasets.synthetic_cache import cached_synthetic

    calls: list[int] = []
    cached_synthetic(Path(cache), "s", SyntheticConfig(seed=2, **TINY), progress=lambda i, n: calls.append(i))
    Path(out).write_text(str(len(calls)))


def test_cache_keeps_one_folder_per_settings_and_generates_under_a_lock(tmp_path: Path) -> None:
    import multiprocessing

    from odom.datasets.synthetic_cache import cached_synthetic, synthetic_root

    full, short = SyntheticConfig(seed=1, **TINY), SyntheticConfig(seed=1, **dict(TINY, max_frames=3))
    calls: list[int] = []
    a = cached_synthetic(tmp_path, "s", full, progress=lambda i, n: calls.append(i))
    digest = _digest(a, "s")
    b = cached_synthetic(tmp_path, "s", short, progress=lambda i, n: calls.append(i))
    assert a != b and a == synthetic_root(tmp_path, "s", full) and b.parent == a.parent == tmp_path
    assert calls == [1, 2, 3, 4, 1, 2, 3]
    # the short run did not touch the full run's scans, and the full one is still cached
    assert _digest(a, "s") == digest and len(list((a / "sequences" / "s" / "velodyne").glob("*.bin"))) == 4
    calls.clear()
    assert cached_synthetic(tmp_path, "s", full, progress=lambda i, n: calls.append(i)) == a and calls == []
    # two processes asking for one new setting at once: one generates, the other waits and reuses it
    ctx = multiprocessing.get_context("spawn")
    jobs = [ctx.Process(target=_generate_counting, args=(str(tmp_path), str(tmp_path / f"n{k}"))) for k in range(2)]
    for job in jobs:
        job.start()
    for job in jobs:
        job.join(timeout=300)
        assert job.exitcode == 0
    assert sorted(int((tmp_path / f"n{k}").read_text()) for k in range(2)) == [0, 4]


def test_cache_adopts_a_flat_layout_cache_without_generating(tmp_path: Path) -> None:
    from odom.datasets.synthetic_cache import cached_synthetic

    config = SyntheticConfig(seed=3, **TINY)
    ensure_synthetic(tmp_path, "s", config)  # CACHE/sequences/s: one folder per name
    digest = _digest(tmp_path, "s")
    calls: list[int] = []
    root = cached_synthetic(tmp_path, "s", config, progress=lambda i, n: calls.append(i))
    assert calls == [] and root != tmp_path and _digest(root, "s") == digest
    assert not (tmp_path / "sequences" / "s").exists() and not (tmp_path / "poses" / "s.txt").exists()


def test_ground_truth_matches_drive(town) -> None:
    root, name, config = town
    Tr = kitti_tr()
    gt = camera_to_lidar(read_kitti_poses(root / "poses" / f"{name}.txt"), Tr)
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-9)
    path, terrain = plan_drive(name, config)
    expected = invert(path.poses[0]) @ path.poses
    np.testing.assert_allclose(gt, expected, atol=1e-6)
    dt = 1.0 / config.rate_hz
    steps = np.array([np.linalg.norm(relative(gt[i], gt[i + 1])[:3, 3]) for i in range(len(gt) - 1)])
    mean_speed = 0.5 * (path.speeds[1:] + path.speeds[:-1])
    np.testing.assert_allclose(steps, mean_speed * dt, rtol=0.01)
    assert np.all(steps / dt >= config.speed_min_mps * 0.99)
    assert np.all(steps / dt <= config.speed_max_mps * 1.01)
    # Sensor rides 1.73 m above the terrain and tilts with it.
    xy = path.poses[:, :2, 3]
    np.testing.assert_allclose(path.poses[:, 2, 3] - terrain.height(xy), config.sensor_height_m, atol=1e-9)
    grad = terrain.gradient(xy)
    normal = np.c_[-grad, np.ones(len(xy))] / np.linalg.norm(np.c_[-grad, np.ones(len(xy))], axis=1, keepdims=True)
    np.testing.assert_allclose(path.poses[:, :3, 2], normal, atol=1e-9)
    # times.txt: 0.1 s spacing, one line per frame.
    times = np.loadtxt(root / "sequences" / name / "times.txt")
    np.testing.assert_allclose(times, np.arange(len(gt)) * dt, atol=1e-9)


def test_default_trajectory_is_1km_with_turns_and_revisit() -> None:
    config = SyntheticConfig()
    rng = np.random.default_rng(0)
    poses = generate_path(config, rng, random_terrain(config, rng)).poses
    pos = poses[:, :3, 3]
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert 950.0 < steps.sum() < 1020.0
    assert 700 <= len(poses) <= 1100
    speed = steps * config.rate_hz
    assert speed.min() >= config.speed_min_mps * 0.99 and speed.max() <= config.speed_max_mps * 1.01
    # Smooth speed: accelerations below 3 m/s^2.
    assert np.abs(np.diff(speed)).max() * config.rate_hz < 3.0
    yaw = np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    assert yaw.max() - yaw.min() > 1.8 * np.pi  # a full circuit
    gap_frames = int(30 * config.rate_hz)
    d = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=2)
    i, j = np.nonzero(d < 5.0)
    assert np.any(np.abs(i - j) > gap_frames)
    # Pitch/roll follow the terrain: the sensor is not always level.
    assert np.degrees(np.arccos(poses[:, 2, 2])).max() > 0.3


def test_scans_look_like_hdl64(town) -> None:
    root, name, config = town
    elev = beam_elevations_deg(config)
    for k in (0, 15, 29):
        scan = _scan(root, name, k)
        assert 40_000 < len(scan) < config.beams * config.azimuth_steps
        r = np.linalg.norm(scan[:, :3], axis=1)
        assert r.max() <= config.max_range_m
        el = np.degrees(np.arcsin(scan[:, 2] / r))
        nearest = np.abs(el[:, None] - elev[None]).min(axis=1)
        assert nearest.max() < 0.01  # every point on one of the 64 laser cones
        assert len(np.unique(np.abs(el[:, None] - elev[None]).argmin(axis=1))) >= 56
        assert scan[:, 3].min() >= 0.0 and scan[:, 3].max() <= 1.0 and scan[:, 3].std() > 0.03
        # Ground just in front of the car lies 1.73 m below the sensor.
        front = (scan[:, 0] > 4) & (scan[:, 0] < 8) & (np.abs(scan[:, 1]) < 1.5)
        assert abs(np.median(scan[front, 2]) + config.sensor_height_m) < 0.1
        # Structure: plenty of points above the ground (buildings, trees, poles, cars).
        assert (scan[:, 2] > -1.0).sum() > 8000


def test_kiss_icp_tracks_synthetic_frames(town) -> None:
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    root, name, config = town
    gt = camera_to_lidar(read_kitti_poses(root / "poses" / f"{name}.txt"), kitti_tr())
    kiss_config = load_config(None)
    kiss_config.data.max_range = 100.0
    kiss_config.data.deskew = False  # scans are instantaneous
    kiss_config.mapping.voxel_size = 1.0
    kiss = KissICP(kiss_config)
    est = []
    for k in range(len(gt)):
        points = _scan(root, name, k)[:, :3].astype(np.float64)
        kiss.register_frame(points, timestamps=np.zeros(len(points)))
        est.append(kiss.last_pose.copy())
    est = np.asarray(est)
    err = [invert(relative(gt[k], gt[k + 1])) @ relative(est[k], est[k + 1]) for k in range(len(gt) - 1)]
    err = np.asarray(err)
    rot = rotation_angle_deg(err[:, :3, :3])
    trans = np.linalg.norm(err[:, :3, 3], axis=1)
    # Mean per-frame RPE, as reported for kiss-icp on real KITTI 01 (0.047 deg, 3.8 cm).
    assert rot.mean() < 0.1, rot
    assert trans.mean() < 0.05, trans
    assert rot.max() < 0.3 and trans.max() < 0.12, (rot.max(), trans.max())


def test_pykitti_reads_sequence(town) -> None:
    import pykitti

    root, name, config = town
    data = pykitti.odometry(str(root), name)
    assert len(data) == 30
    np.testing.assert_allclose(data.calib.T_cam0_velo, kitti_tr(), atol=1e-12)
    np.testing.assert_allclose(data.poses[0], np.eye(4), atol=1e-9)
    velo = data.get_velo(3)
    np.testing.assert_array_equal(velo, _scan(root, name, 3))


def test_path_from_kitti_poses(tmp_path: Path, kitti_gt_poses_dir: Path) -> None:
    src = kitti_gt_poses_dir / "00.txt"  # 00-02 share the default Tr
    config = SyntheticConfig(azimuth_steps=400, max_frames=40)
    ensure_synthetic(tmp_path, "k00", config, path_from=src)
    cam = read_kitti_poses(src)[:40]
    written = read_kitti_poses(tmp_path / "poses" / "k00.txt")
    # Same motion as the source (town frame = first scan).
    lidar = camera_to_lidar(cam, kitti_tr())
    expected = invert(lidar[0]) @ lidar
    np.testing.assert_allclose(camera_to_lidar(written, kitti_tr()), expected, atol=1e-4)  # source has 7 digits
    scan = _scan(tmp_path, "k00", 20)  # mid-path: the ground follows the driven path
    front = (scan[:, 0] > 4) & (scan[:, 0] < 8) & (np.abs(scan[:, 1]) < 1.5)
    assert len(scan) > 10_000 and abs(np.median(scan[front, 2]) + 1.73) < 0.15
    # the cache is keyed by the file's content: the same poses under another path are not regenerated
    stamp = (tmp_path / "sequences" / "k00" / "velodyne" / "000020.bin").stat().st_mtime_ns
    copy = tmp_path / "elsewhere" / "00.txt"
    copy.parent.mkdir()
    shutil.copy(src, copy)
    ensure_synthetic(tmp_path, "k00", config, path_from=copy)
    assert (tmp_path / "sequences" / "k00" / "velodyne" / "000020.bin").stat().st_mtime_ns == stamp


def test_bad_path_from_raises(tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    with pytest.raises(DatasetError, match="bad.txt"):
        ensure_synthetic(tmp_path, "x", SyntheticConfig(**TINY), path_from=bad)
    with pytest.raises(DatasetError, match="missing.txt"):
        ensure_synthetic(tmp_path, "x", SyntheticConfig(**TINY), path_from=tmp_path / "missing.txt")


def test_default_town_is_a_street_with_one_open_stretch() -> None:
    """Dense frontage along the 1 km default, one 60-80 m degenerate stretch, road-like ground."""
    config = SyntheticConfig()
    path, terrain = plan_drive("town", config)
    s = np.arange(len(path.centerline)) * 0.5
    open_s = s[path.open_mask]
    assert 60.0 <= open_s[-1] - open_s[0] + 0.5 <= 80.0
    assert open_s[0] >= 60.0  # the first ~60 m are structured
    _, rng_scene, rng_sensor = _streams("town", config)
    scene = build_town(path, terrain, config, rng_scene)
    assert scene.counts["building"] + scene.counts["house"] >= 40 and scene.counts["car"] >= 60
    assert scene.counts["pole"] >= 40 and scene.counts["tree"] >= 40
    lidar = LidarSimulator(scene, config)
    # Frames by where they are: well inside the open stretch, or in town.
    nearest = cKDTree(path.centerline).query(path.poses[:, :2, 3])[1]
    mid = np.abs(s[nearest] - 0.5 * (open_s[0] + open_s[-1])) < 10.0
    town = cKDTree(path.centerline[path.open_mask]).query(path.poses[:, :2, 3])[0] > 60.0
    fractions: dict[str, list[float]] = {}
    near_counts: dict[str, list[int]] = {}
    for label, frames in (("open", np.nonzero(mid)[0][::5][:3]), ("town", np.nonzero(town)[0][::150][:5])):
        assert len(frames) >= 2
        for k in frames:
            scan = lidar.scan(path.poses[k], rng_sensor)
            above = scan[:, 2] > -config.sensor_height_m + 0.3
            # Above the guard rail (0.75 m), which constrains only across the road.
            near = (scan[:, 2] > -config.sensor_height_m + 1.0) & (np.linalg.norm(scan[:, :2], axis=1) < 20.0)
            fractions.setdefault(label, []).append(above.mean())
            near_counts.setdefault(label, []).append(int(near.sum()))
            # Road-like ground ahead: a plane to a few cm over 4-12 m.
            road = (scan[:, 0] > 4) & (scan[:, 0] < 12) & (np.abs(scan[:, 1]) < 1.5) & ~above
            A = np.c_[scan[road, :2], np.ones(road.sum())]
            resid = scan[road, 2] - A @ np.linalg.lstsq(A, scan[road, 2], rcond=None)[0]
            assert np.percentile(np.abs(resid), 95) < 0.05, (k, resid)
    # Town: structure near the road, like a KITTI residential drive; open: little near it.
    assert min(fractions["town"]) > 0.25 and min(near_counts["town"]) > 12_000, (fractions, near_counts)
    assert max(fractions["open"]) < 0.2 and max(near_counts["open"]) < 7_000, (fractions, near_counts)


def test_path_tr_follows_the_kitti_sequence_number() -> None:
    from odom.datasets.synthetic import KITTI_04_10_TR, path_tr_values

    assert path_tr_values(Path("gt/08.txt"), SyntheticConfig()) == KITTI_04_10_TR
    assert path_tr_values(Path("gt/04.txt"), SyntheticConfig()) == KITTI_04_10_TR
    assert path_tr_values(Path("gt/01.txt"), SyntheticConfig()) is None  # kitti_tr(None): 00-02
    own = [1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]
    assert path_tr_values(Path("gt/08.txt"), SyntheticConfig(path_tr=own)) == own
    # the two calibrations really differ (by a fraction of a degree)
    assert np.abs(kitti_tr(KITTI_04_10_TR) - kitti_tr()).max() > 1e-3


def test_sparse16_preset_gives_16_beam_scans(tmp_path: Path) -> None:
    from odom.config import load_config

    repo = Path(__file__).resolve().parents[1]
    cfg = load_config(repo / "configs" / "sparse16.yaml")
    assert cfg.data.synthetic.beams == 16 and cfg.data.synthetic.azimuth_steps == 1000
    config = cfg.data.synthetic.model_copy(update={"length_m": 30.0, "max_frames": 2})
    ensure_synthetic(tmp_path, "town16", config)
    scan = _scan(tmp_path, "town16", 0)
    r = np.linalg.norm(scan[:, :3], axis=1)
    el = np.degrees(np.arcsin(scan[:, 2] / r))
    rings = np.abs(el[:, None] - beam_elevations_deg(config)[None]).argmin(axis=1)
    assert len(np.unique(rings)) <= 16 and len(np.unique(rings)) >= 12
    assert len(scan) <= 16 * 1000


def test_a_sweep_from_one_pose_is_the_scan_and_deskews_with_the_true_motion() -> None:
    """The moving sensor: each column is cast from its instant's pose and kept in that instant's
    frame. kiss-icp's deskewing with the true motion of the sweep puts the points back on the
    static scan from the sweep's end; without it (or reversed) they lie off it."""
    from odom.config import KissIcpConfig
    from odom.kiss import KissOdometry

    config = SyntheticConfig(length_m=100.0, azimuth_steps=1000, speed_min_mps=14.0, speed_max_mps=15.0,
                             revisit=False)
    path, terrain = plan_drive("sweep", config)
    lidar = LidarSimulator(build_town(path, terrain, config, _streams("sweep", config)[1]), config)
    T0, T1 = path.poses[29], path.poses[30]
    static = lidar.scan(T1, np.random.default_rng(1))
    still, frac = lidar.sweep(T1, T1, np.random.default_rng(1))
    np.testing.assert_array_equal(still, static)  # no motion: the same rays, the same draws
    assert 0.0 <= frac.min() < 0.01 and 0.99 < frac.max() < 1.0

    step = invert(T0) @ T1
    assert np.linalg.norm(step[:3, 3]) > 1.3  # ~14 m/s at 10 Hz
    sweep, frac = lidar.sweep(T0, T1, np.random.default_rng(2))
    tree = cKDTree(static[:, :3])
    kiss = KissOdometry(KissIcpConfig(max_range_m=120.0))
    p90 = {}
    for name, delta in (("true", step), ("none", np.eye(4)), ("reversed", invert(step))):
        kiss._kiss.last_delta = delta
        d, _ = tree.query(kiss.preprocess(sweep[:, :3].astype(np.float64), frac).full)
        p90[name] = float(np.quantile(d, 0.9))
    # measured: 0.17, 0.52 and 0.86 m
    assert p90["true"] < 0.25 and p90["none"] > 2 * p90["true"] and p90["reversed"] > p90["none"]


def test_sweep_distortion_writes_timed_ply_scans_and_keeps_old_caches_valid(tmp_path: Path) -> None:
    from odom.datasets import get_sequence
    from odom.datasets.synthetic import generation_key

    assert "sweep_distortion" not in generation_key("s", SyntheticConfig(**TINY), None)["config"]
    config = SyntheticConfig(sweep_distortion=True, **TINY)
    assert generation_key("s", config, None)["config"]["sweep_distortion"] is True
    ensure_synthetic(tmp_path, "s", config)
    velodyne = tmp_path / "sequences" / "s" / "velodyne"
    assert len(list(velodyne.glob("*.ply"))) == 4 and not list(velodyne.glob("*.bin"))
    seq = get_sequence("synthetic/s", cache_dir=tmp_path / "via-spec", synthetic_config=config)
    frame = seq[2]
    assert frame.point_times is not None and frame.point_times.shape == (len(frame.points),)
    assert 0.0 <= frame.point_times.min() < 0.001 and 0.099 < frame.point_times.max() < 0.1  # one 10 Hz sweep
    mtime = (velodyne / "000002.ply").stat().st_mtime_ns
    ensure_synthetic(tmp_path, "s", config)  # fresh: not regenerated
    assert (velodyne / "000002.ply").stat().st_mtime_ns == mtime


def test_path_from_folder_takes_each_names_own_poses(tmp_path: Path) -> None:
    """--path-from FOLDER: synthetic/NAME drives along FOLDER/NAME.txt, so one folder serves 00-10."""
    from odom.datasets import get_sequence, path_for_name

    folder = tmp_path / "poses"
    folder.mkdir()
    for name, step in (("00", 0.5), ("07", 1.25)):  # straight drives, different speeds
        lines = [f"1 0 0 0 0 1 0 0 0 0 1 {k * step:.6f}" for k in range(4)]
        (folder / f"{name}.txt").write_text("\n".join(lines) + "\n")
    assert path_for_name(folder, "07") == folder / "07.txt"
    assert path_for_name(folder / "00.txt", "07") == folder / "00.txt"  # a file is taken as given
    assert path_for_name(None, "07") is None
    config = SyntheticConfig(**TINY)
    seq = get_sequence("synthetic/07", synthetic_config=config, cache_dir=tmp_path / "cache", path_from=folder)
    steps = np.linalg.norm(np.diff(seq.gt_poses[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.25, atol=1e-4)  # 07.txt's speed, not 00.txt's
    with pytest.raises(DatasetError, match=r"poses/05\.txt"):
        get_sequence("synthetic/05", synthetic_config=config, cache_dir=tmp_path / "cache", path_from=folder)
