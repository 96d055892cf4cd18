"""How well a scan pins ICP (odom.degeneracy): the point-to-plane information of planes, a corridor
and a room, and ICP's correction remapped onto the directions a degenerate scan constrains."""

from __future__ import annotations

import numpy as np
import pytest

from odom.config import DegeneracyConfig
from odom.degeneracy import DegeneracyCheck, scan_constraint

RNG = np.random.default_rng(7)


def _ground(n: int = 3000, radius: float = 40.0) -> np.ndarray:
    r, a = radius * np.sqrt(RNG.random(n)), RNG.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, -1.7)], axis=1)  # (n, 3) a flat road


def _walls(n: int = 3000, half_width: float = 6.0) -> np.ndarray:
    side = np.where(RNG.random(n) < 0.5, -half_width, half_width)
    return np.stack([RNG.uniform(-40.0, 40.0, n), side, RNG.uniform(-1.7, 3.0, n)], axis=1)  # along x


def _cross_walls(n: int = 3000) -> np.ndarray:
    side = np.where(RNG.random(n) < 0.5, -20.0, 20.0)
    return np.stack([side, RNG.uniform(-40.0, 40.0, n), RNG.uniform(-1.7, 3.0, n)], axis=1)  # along y


def _pose(t=(0.0, 0.0, 0.0), yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def test_a_flat_road_pins_height_roll_and_pitch_only() -> None:
    c = scan_constraint(_ground())
    assert c.weak_directions(5.0) == 3
    np.testing.assert_allclose(c.eigenvalues[:3], 0.0, atol=1e-6)
    assert c.eigenvalues[3] > 500.0  # 3000 points on the plane: height pinned by all of them
    weak = c.eigenvectors[:, :3]  # x, y and yaw: tangent rows 2, 3, 4 = [L rz, tx, ty]
    np.testing.assert_allclose(np.linalg.norm(weak[[2, 3, 4]], axis=0), 1.0, atol=1e-9)


def test_a_corridor_leaves_its_axis_alone_and_a_room_pins_everything() -> None:
    corridor = scan_constraint(np.concatenate([_ground(), _walls()]))
    assert corridor.weak_directions(5.0) == 1
    axis = corridor.eigenvectors[:, 0]
    assert abs(axis[3]) > 0.999  # tx, along the walls
    room = scan_constraint(np.concatenate([_ground(), _walls(), _cross_walls()]))
    assert room.weak_directions(5.0) == 0
    assert room.eigenvalues[0] > 100.0


def test_the_information_counts_points_not_the_sample() -> None:
    """The subsample's information is scaled to the whole scan: twice the points, twice the evidence."""
    small, large = _ground(1500), _ground(3000)
    ratio = scan_constraint(large).eigenvalues[3:] / scan_constraint(small).eigenvalues[3:]
    np.testing.assert_allclose(ratio, 2.0, rtol=0.15)


def test_remapping_keeps_the_start_along_the_directions_a_road_does_not_pin() -> None:
    c = scan_constraint(_ground())
    start = _pose((1.0, 0.5, 0.0), 10.0)
    icp = start @ _pose((2.0, -1.0, 0.3), 4.0)  # ICP slid 2.2 m and turned 4 deg on a plane, and rose 0.3 m
    out = c.remap(start, icp, 5.0)
    np.testing.assert_allclose(out, start @ _pose((0.0, 0.0, 0.3)), atol=1e-9)


def _never(start: np.ndarray) -> np.ndarray:
    raise AssertionError("ICP ran on a scan whose start is held")


@pytest.mark.parametrize("response", ["hold", "remap"])
def test_the_check_acts_on_degenerate_scans_only(response: str) -> None:
    check = DegeneracyCheck(DegeneracyConfig(response=response))
    start, icp = _pose((1.0, 0.0, 0.0)), _pose((1.8, 0.1, 0.05), 1.0)
    corridor = np.concatenate([_ground(), _walls()])  # 1 weak direction
    pose, degenerate = check(corridor, start, lambda s: icp)
    assert not degenerate
    np.testing.assert_array_equal(pose, icp)
    if response == "hold":
        pose, degenerate = check(_ground(), start, _never)
        assert degenerate
        np.testing.assert_array_equal(pose, start)
    else:
        pose, degenerate = check(_ground(), start, lambda s: icp)
        assert degenerate
        np.testing.assert_allclose(pose, start @ _pose((0.0, 0.0, 0.05)), atol=1e-9)


def test_the_check_disabled_keeps_icp() -> None:
    start, icp = _pose((1.0, 0.0, 0.0)), _pose((1.8, 0.1, 0.05), 1.0)
    pose, degenerate = DegeneracyCheck(DegeneracyConfig(enabled=False))(_ground(), start, lambda s: icp)
    assert not degenerate
    np.testing.assert_array_equal(pose, icp)


@pytest.mark.parametrize("n", [0, 5])
def test_a_scan_too_small_for_normals_pins_nothing(n: int) -> None:
    c = scan_constraint(_ground(n) if n else np.zeros((0, 3)))
    assert c.weak_directions(5.0) == 6
