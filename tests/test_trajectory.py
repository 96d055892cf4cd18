"""odom.trajectory: pose file round trips, frame changes, PoseWriter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from odom.errors import DatasetError
from odom.trajectory import (
    PoseWriter,
    camera_to_lidar,
    cumulative_distance,
    invert,
    lidar_to_camera,
    read_kitti_poses,
    relative,
    rotation_angle_deg,
    se3_power,
    write_kitti_poses,
)

# KITTI Tr (velodyne -> cam0) of sequences 04-10, from ../shared/data/README.md
TR_04_10 = np.eye(4)
TR_04_10[:3, :4] = np.array(
    [
        -1.857739385241e-03, -9.999659513510e-01, -8.039975204516e-03, -4.784029760483e-03,
        -6.481465826011e-03, 8.051860151134e-03, -9.999466081774e-01, -7.337429464231e-02,
        9.999773098287e-01, -1.805528627661e-03, -6.496203536139e-03, -3.339968064433e-01,
    ]
).reshape(3, 4)  # fmt: skip


def tum_poses(path: Path) -> np.ndarray:
    """(F, 4, 4) poses of a TUM file ('stamp tx ty tz qx qy qz qw' lines)."""
    data = np.loadtxt(path, ndmin=2)
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(data[:, 4:8]).as_matrix()
    poses[:, :3, 3] = data[:, 1:4]
    return poses


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.uniform(-500.0, 500.0, size=(n, 3))
    return poses


def test_kitti_write_read_round_trip(tmp_path: Path) -> None:
    poses = random_poses(50)
    write_kitti_poses(tmp_path / "poses.txt", poses)
    back = read_kitti_poses(tmp_path / "poses.txt")
    assert back.shape == (50, 4, 4)
    np.testing.assert_allclose(back, poses, rtol=0, atol=1e-6)  # 10 significant digits on 500 m
    np.testing.assert_array_equal(back[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (50, 1)))


def test_read_kitti_errors_name_file_and_line(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not found"):
        read_kitti_poses(tmp_path / "missing.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text(" ".join(["0"] * 12) + "\n" + " ".join(["0"] * 11) + "\n")
    with pytest.raises(DatasetError, match=rf"{bad}:2: expected 12 values, got 11"):
        read_kitti_poses(bad)
    bad.write_text(" ".join(["0"] * 11) + " x\n")
    with pytest.raises(DatasetError, match=rf"{bad}:1: not a number"):
        read_kitti_poses(bad)
    empty = tmp_path / "empty.txt"
    empty.write_text("\n")
    with pytest.raises(DatasetError, match="no poses"):
        read_kitti_poses(empty)


def test_invert_and_relative() -> None:
    poses = random_poses(20, seed=2)
    inv = invert(poses)
    np.testing.assert_allclose(inv @ poses, np.tile(np.eye(4), (20, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(invert(poses[3]), np.linalg.inv(poses[3]), atol=1e-12)
    T_a_b = relative(poses[0], poses[1])
    np.testing.assert_allclose(poses[0] @ T_a_b, poses[1], atol=1e-9)


def test_camera_lidar_round_trip() -> None:
    poses_cam = random_poses(10, seed=3)
    poses_cam[0] = np.eye(4)
    lidar = camera_to_lidar(poses_cam, TR_04_10)
    np.testing.assert_allclose(lidar[0], np.eye(4), atol=1e-12)  # world = first scan in both frames
    np.testing.assert_allclose(lidar_to_camera(lidar, TR_04_10), poses_cam, atol=1e-9)
    np.testing.assert_allclose(lidar[4], np.linalg.inv(TR_04_10) @ poses_cam[4] @ TR_04_10, atol=1e-9)
    # A conjugation keeps rotation angles.
    np.testing.assert_allclose(
        rotation_angle_deg(lidar[:, :3, :3]), rotation_angle_deg(poses_cam[:, :3, :3]), atol=1e-5
    )


def test_rotation_angle_and_cumulative_distance() -> None:
    R = Rotation.from_rotvec([0.0, 0.0, np.radians(30.0)]).as_matrix()
    assert rotation_angle_deg(R) == pytest.approx(30.0, abs=1e-9)
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, 3] = [[0, 0, 0], [3, 4, 0], [3, 4, 2], [3, 4, 2]]
    np.testing.assert_allclose(cumulative_distance(poses), [0.0, 5.0, 7.0, 7.0])


def test_pose_writer_is_incremental_and_rewrites(tmp_path: Path) -> None:
    kitti, tum = tmp_path / "poses.txt", tmp_path / "poses.tum"
    poses_lidar = random_poses(5, seed=4)
    writer = PoseWriter(kitti, tum, TR_04_10)
    try:
        for i, T in enumerate(poses_lidar):
            writer.write(0.1 * i, T)
            # Readable before close: an interrupted run keeps every pose so far.
            on_disk = read_kitti_poses(kitti)
            assert len(on_disk) == i + 1
            np.testing.assert_allclose(on_disk[i], lidar_to_camera(T[None], TR_04_10)[0], atol=1e-6)
            assert len(tum.read_text().splitlines()) == i + 1
        new = random_poses(3, seed=5)
        writer.rewrite(np.array([0.0, 0.1, 0.2]), new)
        np.testing.assert_allclose(read_kitti_poses(kitti), lidar_to_camera(new, TR_04_10), atol=1e-6)
        back = tum_poses(tum)
        assert len(back) == 3
        np.testing.assert_allclose(back, lidar_to_camera(new, TR_04_10), atol=1e-6)
    finally:
        writer.close()


def test_pose_writer_without_calibration_writes_lidar_poses(tmp_path: Path) -> None:
    kitti, tum = tmp_path / "poses.txt", tmp_path / "poses.tum"
    poses = random_poses(2, seed=6)
    writer = PoseWriter(kitti, tum, None)
    for i, T in enumerate(poses):
        writer.write(float(i), T)
    writer.close()
    np.testing.assert_allclose(read_kitti_poses(kitti), poses, atol=1e-6)


def test_orthonormalize_projects_near_rotations_and_keeps_exact_ones() -> None:
    from scipy.spatial.transform import Rotation

    from odom.trajectory import orthonormalize

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [30.0, -5.0, 2.0], degrees=True).as_matrix()
    T[:3, 3] = [1.0, 2.0, 3.0]
    exact = orthonormalize(T)
    np.testing.assert_array_equal(exact, T)  # already orthonormal: bit-identical
    noisy = T.copy()
    noisy[:3, :3] += np.array([[0.0, 8e-9, -1e-9], [8e-9, 0.0, 1.3e-9], [-1e-9, 1.3e-9, 0.0]])  # a KITTI GT product
    fixed = orthonormalize(noisy)
    assert np.abs(fixed[:3, :3].T @ fixed[:3, :3] - np.eye(3)).max() < 1e-14
    assert np.abs(fixed - T).max() < 1e-8 and np.abs(noisy[:3, :3].T @ noisy[:3, :3] - np.eye(3)).max() > 1e-9
    np.testing.assert_array_equal(fixed[:3, 3], T[:3, 3])


def test_kiss_refinement_accepts_a_slightly_non_orthonormal_guess() -> None:
    # Sophus (inside kiss-icp) aborts the whole process on such a matrix; the wrapper projects it.
    from odom.config import KissIcpConfig
    from odom.kiss import KissOdometry, ScanMatcher

    rng = np.random.default_rng(0)
    pts = rng.uniform(-20, 20, (5000, 3))
    kiss = KissOdometry(KissIcpConfig())
    guess = np.eye(4)
    guess[:3, :3] += np.array([[0.0, 8e-9, 0.0], [8e-9, 0.0, 0.0], [0.0, 0.0, 0.0]])
    guess[0, 3] = 0.05
    kiss.commit(pts, np.eye(4))
    pose = kiss.align(pts, guess)
    assert np.abs(pose[:3, 3]).max() < 0.05  # ICP pulled the 5 cm offset back towards zero
    kiss.commit(pts, guess)
    T = ScanMatcher(kiss, pts).align(pts, guess, max_distance_m=1.0)
    assert np.abs(T[:3, 3]).max() < 0.05


def test_quaternion_of_a_degraded_rotation_is_that_of_its_nearest_rotation() -> None:
    from scipy.spatial.transform import Rotation

    from odom.trajectory import rotation_to_quaternion_xyzw

    R = Rotation.from_euler("zyx", [30.0, 5.0, -3.0], degrees=True).as_matrix()
    q = Rotation.from_matrix(R).as_quat()
    # a pose written while far off SO(3) (here scaled to 1e-3) is written as its rotation, not a crash
    for bad in (R * 1e-3, R * (1 + 1e-6)):
        np.testing.assert_allclose(np.abs(rotation_to_quaternion_xyzw(bad)), np.abs(q), atol=1e-9)
    # the (near-singular) rotation that crashed the synthetic/08 rienet-only run before the chain was projected
    crashed = np.array([[-3.34266276e-06, 2.93445183e-05, 1.55815594e-06],
                        [-9.65426530e-05, 8.47528856e-04, 4.50026626e-05],
                        [-3.95970584e-07, 3.47693289e-06, 1.84609774e-07]])
    assert np.linalg.det(crashed) <= 0 or np.linalg.det(crashed) < 1e-15
    assert abs(np.linalg.norm(rotation_to_quaternion_xyzw(crashed)) - 1.0) < 1e-9


def test_se3_power_holds_the_body_twist() -> None:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.01, -0.02, 0.3]).as_matrix()
    T[:3, 3] = [1.2, -0.3, 0.05]
    np.testing.assert_allclose(se3_power(T, 1.0), T, atol=1e-12)
    np.testing.assert_allclose(se3_power(T, 2.0), T @ T, atol=1e-12)
    np.testing.assert_allclose(se3_power(T, 3.0), T @ T @ T, atol=1e-12)
    half = se3_power(T, 0.5)
    np.testing.assert_allclose(half @ half, T, atol=1e-12)
    np.testing.assert_allclose(se3_power(T, 0.0), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3_power(T, -1.0), invert(T), atol=1e-12)
    # a pure translation, and a rotation below the series threshold
    P = np.eye(4)
    P[:3, 3] = [2.0, 0.0, 0.0]
    np.testing.assert_allclose(se3_power(P, 2.5)[:3, 3], [5.0, 0.0, 0.0], atol=1e-12)
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 1e-8]).as_matrix()
    S[:3, 3] = [1.0, 0.0, 0.0]
    np.testing.assert_allclose(se3_power(S, 2.0), S @ S, atol=1e-12)
    # near a half turn
    R = np.eye(4)
    R[:3, :3] = Rotation.from_rotvec([0.0, 3.0, 0.0]).as_matrix()
    R[:3, 3] = [0.5, 1.0, -2.0]
    np.testing.assert_allclose(se3_power(se3_power(R, 0.5), 2.0), R, atol=1e-9)
