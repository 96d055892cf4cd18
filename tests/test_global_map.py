"""Global map: bounded storage, poses place the keyframes, .ply round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from mapping.config import MapConfig
from mapping.global_map import GlobalMap, write_ply
from odom.errors import MappingError


def box_scan(rng: np.random.Generator, n: int = 20_000) -> np.ndarray:
    """(n, 3) points in a 20 x 20 x 4 m box around the sensor."""
    return rng.uniform([-10, -10, -2], [10, 10, 2], (n, 3))


def translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def keyframe_sizes(gmap: GlobalMap, n: int) -> list[int]:
    """Points stored for each of keyframes 0..n-1 (box scans), read from the world map with keyframe k
    placed 100 k metres along x and a map voxel far finer than the stored points' spacing."""
    x = gmap.points(lambda k: translation(100.0 * k, 0.0, 0.0))[:, 0]  # (M,)
    return np.bincount(np.round(x / 100.0).astype(int), minlength=n).tolist()


def test_keyframes_are_down_sampled_and_bounded() -> None:
    rng = np.random.default_rng(0)
    gmap = GlobalMap(MapConfig(keyframe_voxel_m=1.0, max_points_per_keyframe=1500, max_points=50_000,
                               voxel_size_m=0.01))
    for k in range(100):
        gmap.add_keyframe(k, box_scan(rng))
        assert keyframe_sizes(gmap, k + 1)[k] <= 1500
    # 1 m voxels in a 20 x 20 x 4 m box: at most 21 * 21 * 5 = 2205 cells before the cap
    sizes = keyframe_sizes(gmap, 100)
    assert len(sizes) == 100 and sum(sizes) <= 50_000
    # thinning halves stored keyframes and the cap for new ones: old and new keep the same
    # density (measured: 375 points each after two halvings of 1500)
    assert min(sizes) >= 300 and max(sizes) <= 2 * min(sizes)
    with pytest.raises(MappingError):
        gmap.add_keyframe(5, box_scan(rng))
    with pytest.raises(MappingError):
        gmap.add_keyframe(200, np.zeros((10, 2)))


def test_max_range_crop() -> None:
    gmap = GlobalMap(MapConfig(keyframe_voxel_m=0.1, max_range_m=5.0))
    pts = np.array([[1.0, 0, 0], [0, 4.0, 0], [6.0, 0, 0], [np.nan, 0, 0]])
    gmap.add_keyframe(0, pts)
    assert len(gmap.points({0: np.eye(4)})) == 2


def test_poses_place_keyframes() -> None:
    rng = np.random.default_rng(1)
    gmap = GlobalMap(MapConfig(keyframe_voxel_m=0.5, voxel_size_m=1.0))
    gmap.add_keyframe(0, box_scan(rng, 5000))
    gmap.add_keyframe(1, box_scan(rng, 5000))
    base = gmap.points({0: np.eye(4), 1: np.eye(4)})
    # a shift by a whole number of voxels keeps the voxel grouping: the map moves exactly
    shifted = gmap.points({0: translation(10.0, -3.0, 2.0), 1: translation(10.0, -3.0, 2.0)})
    assert shifted.shape == base.shape
    key = lambda p: p[np.lexsort(p.T[::-1])]  # noqa: E731
    np.testing.assert_allclose(key(shifted), key(base + [10.0, -3.0, 2.0]), atol=1e-4)
    # moving one keyframe 100 m away splits the map in two clusters of its own points
    split = gmap.points(lambda k: translation(100.0 * k, 0.0, 0.0))
    far = split[:, 0] > 50.0
    assert far.sum() > 0.3 * len(split) and (~far).sum() > 0.3 * len(split)
    assert np.all(np.abs(split[far, 0] - 100.0) <= 10.5)
    with pytest.raises(MappingError):
        gmap.points({0: np.eye(4)})  # no pose for keyframe 1


def test_ply_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    gmap = GlobalMap(MapConfig(keyframe_voxel_m=0.5, voxel_size_m=0.5))
    for k in range(3):
        gmap.add_keyframe(k, box_scan(rng, 3000))
    poses = {k: translation(5.0 * k, 0.0, 0.0) for k in range(3)}
    path = tmp_path / "out" / "map.ply"
    n = write_ply(path, gmap.points(poses))
    back = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    assert n == len(back) > 1000
    np.testing.assert_allclose(back, gmap.points(poses), atol=1e-4)
    assert back[:, 0].max() > 19.0  # the last keyframe sits 10 m along x
