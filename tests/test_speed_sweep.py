"""The start-at-speed sweep (odom.speed_sweep) and the motion bounds' widening at a low rate."""

from __future__ import annotations

import numpy as np
import pytest

from odom.checks import bounds_scale, within_motion_bounds
from odom.config import FallbackConfig, SpeedSweepConfig
from odom.reinit import ScanFit
from odom.speed_sweep import SpeedSweep, arc, local_minima
from odom.trajectory import rotation_angle_deg


def test_an_arc_turns_by_its_yaw_and_heads_along_half_of_it() -> None:
    T = arc(10.0, np.deg2rad(20.0))
    assert np.isclose(rotation_angle_deg(T[:3, :3]), 20.0)
    assert np.isclose(np.linalg.norm(T[:3, 3]), 10.0)
    assert np.isclose(np.rad2deg(np.arctan2(T[1, 3], T[0, 3])), 10.0)  # the chord's heading: half the turn
    assert T[2, 3] == 0.0
    np.testing.assert_allclose(arc(0.0, 0.0), np.eye(4))


def test_local_minima_are_the_cells_below_their_neighbours_best_first() -> None:
    errors = np.array([[5.0, 4.0, 5.0, 5.0],
                       [4.0, 1.0, 4.0, 5.0],
                       [5.0, 4.0, 5.0, 2.0]])
    assert local_minima(errors).tolist() == [5, 11]  # (1, 1) then (2, 3)


def test_the_grid_spans_the_interval_at_the_configured_speed_and_turn_rate() -> None:
    sweep = SpeedSweep(SpeedSweepConfig(max_speed_mps=30.0, step_m=1.0, max_yaw_rate_dps=20.0, yaw_step_deg=2.0), 0.15)
    distances, yaws = sweep.grid(0.4)
    np.testing.assert_allclose(distances, np.arange(0.0, 12.5, 1.0))  # 0 to 12 m
    np.testing.assert_allclose(np.rad2deg(yaws), np.arange(-8.0, 8.5, 2.0))  # +-8 deg, zero included


def _street(rng: np.random.Generator) -> np.ndarray:
    """(n, 3) a street: two facades with doors, poles, and a ground plane."""
    x = rng.uniform(-40, 40, 3000)
    walls = np.c_[x, np.where(rng.random(3000) < 0.5, -8.0, 9.0) + 0.3 * np.sin(x), rng.uniform(0, 6, 3000)]
    poles = np.c_[np.repeat(np.arange(-35, 40, 7.0), 40), np.tile([-5.0, 6.0], 440)[:440], np.tile(np.linspace(0, 4, 40), 11)]
    ground = np.c_[rng.uniform(-40, 40, 2000), rng.uniform(-8, 9, 2000), np.full(2000, -1.7)]
    return np.vstack([walls, poles, ground])


def test_the_sweep_finds_a_start_near_an_unknown_arc_beyond_icps_basin() -> None:
    rng = np.random.default_rng(3)
    previous = _street(rng)
    truth = arc(8.0, np.deg2rad(-12.0))  # T_{j-1, j}: 8 m and a 12 deg turn in 0.8 s
    current = (previous - truth[:3, 3]) @ truth[:3, :3]  # the same street seen from the moved sensor
    inside = np.linalg.norm(current[:, :2], axis=1) < 35.0  # what the moved sensor sees
    fit = ScanFit(previous, max_distance_m=2.0)
    starts = SpeedSweep(SpeedSweepConfig(), 0.15).starts(0.8, current[inside], fit)
    assert 1 <= len(starts) <= 3
    best = starts[0]
    assert np.linalg.norm(best[:3, 3] - truth[:3, 3]) < 0.8  # within the grid's spacing
    assert rotation_angle_deg(best[:3, :3].T @ truth[:3, :3]) < 1.5


class _CountingFit:
    def __init__(self, fit: ScanFit) -> None:
        self.fit, self.calls = fit, 0

    def error(self, T: np.ndarray, points: np.ndarray) -> float:
        self.calls += 1
        return self.fit.error(T, points)


def test_coarse_to_fine_finds_the_exhaustive_sweeps_start_from_under_a_third_of_the_arcs() -> None:
    rng = np.random.default_rng(3)
    previous = _street(rng)
    truth = arc(8.0, np.deg2rad(-12.0))
    current = _moved(previous, truth)
    found = {}
    for step in (1, 2):
        fit = _CountingFit(ScanFit(previous, max_distance_m=2.0))
        found[step] = (SpeedSweep(SpeedSweepConfig(coarse_step=step), 0.15).starts(0.8, current, fit), fit.calls)
    assert found[1][1] == 29 * 25  # 0-28 m by 1 m, +-24 deg by 2 deg
    assert found[2][1] <= 15 * 13 + 3 * 8  # every 2nd length and turn, then each minimum's 8 neighbours
    np.testing.assert_allclose(found[2][0][0], found[1][0][0], atol=1e-12)  # the same best start


@pytest.mark.parametrize("interval", [None, 0.1, 0.15])
def test_no_sweep_at_full_rate_or_without_timestamps(interval) -> None:
    points = _street(np.random.default_rng(0))
    assert SpeedSweep(SpeedSweepConfig(), 0.15).starts(interval, points, ScanFit(points, 2.0)) == []


def test_no_sweep_when_disabled() -> None:
    points = _street(np.random.default_rng(0))
    assert SpeedSweep(SpeedSweepConfig(enabled=False), 0.15).starts(0.8, points, ScanFit(points, 2.0)) == []


@pytest.mark.parametrize(("period", "scale"), [(None, 1.0), (0.1, 1.0), (0.1036, 1.0), (0.2, 2.0), (0.4, 4.0), (0.8, 8.0)])
def test_the_bounds_widen_with_the_sensor_period_in_whole_multiples(period, scale) -> None:
    assert bounds_scale(FallbackConfig(), period) == scale


def test_fixed_bounds_do_not_widen() -> None:
    assert bounds_scale(FallbackConfig(bounds_period_s=None), 0.8) == 1.0


def test_a_move_beyond_the_bounds_at_10_hz_is_within_them_at_2_5_hz() -> None:
    fb = FallbackConfig()  # 1.5 m / 5 deg at 0.1 s
    moved = arc(4.0, np.deg2rad(15.0))
    assert not within_motion_bounds(fb, np.eye(4), moved, bounds_scale(fb, 0.1))
    assert within_motion_bounds(fb, np.eye(4), moved, bounds_scale(fb, 0.4))  # 6 m / 20 deg


def _moved(previous: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(n, 3) what a sensor moved by T_{j-1, j} = truth sees of the street, within 35 m."""
    current = (previous - truth[:3, 3]) @ truth[:3, :3]
    return current[np.linalg.norm(current[:, :2], axis=1) < 35.0]


def test_around_the_prediction_a_turn_begun_since_the_last_scan_is_found() -> None:
    previous = _street(np.random.default_rng(4))
    truth = arc(6.0, np.deg2rad(9.0))  # 0.4 s at 15 m/s, turning where the last motion went straight
    prediction = arc(6.0, 0.0)
    better = SpeedSweep(SpeedSweepConfig(), 0.15).around(prediction, 0.4, _moved(previous, truth),
                                                         ScanFit(previous, 2.0), switch_ratio=0.8)
    assert better is not None
    assert rotation_angle_deg(better[:3, :3].T @ truth[:3, :3]) < 1.0  # the grid's 1 deg spacing
    assert np.linalg.norm(better[:3, 3] - truth[:3, 3]) < 0.5


def test_around_a_right_prediction_nothing_replaces_it() -> None:
    previous = _street(np.random.default_rng(4))
    truth = arc(6.0, np.deg2rad(2.0))
    sweep = SpeedSweep(SpeedSweepConfig(), 0.15)
    assert sweep.around(truth, 0.4, _moved(previous, truth), ScanFit(previous, 2.0), switch_ratio=0.8) is None


@pytest.mark.parametrize(("config", "interval"), [(SpeedSweepConfig(), 0.1), (SpeedSweepConfig(), None),
                                                  (SpeedSweepConfig(around_prediction=False), 0.4)])
def test_around_the_prediction_only_at_a_low_rate_and_when_enabled(config, interval) -> None:
    previous = _street(np.random.default_rng(4))
    truth = arc(6.0, np.deg2rad(9.0))
    assert SpeedSweep(config, 0.15).around(arc(6.0, 0.0), interval, _moved(previous, truth),
                                           ScanFit(previous, 2.0), switch_ratio=0.8) is None


@pytest.mark.parametrize(("degenerate", "replaced"), [(False, True), (True, False)])
def test_a_degenerate_scan_keeps_its_prediction(degenerate: bool, replaced: bool) -> None:
    from odom.config import ReinitConfig
    from odom.reinit import Reinitialiser, ScanPair

    previous = _street(np.random.default_rng(4))
    truth, prediction = arc(6.0, np.deg2rad(9.0)), arc(6.0, 0.0)
    current = _moved(previous, truth)
    reinit = Reinitialiser(ReinitConfig(), kiss=None, global_registration=None)  # neither is used here
    pair = ScanPair(current, current, previous, interval_s=0.4, period_s=0.4)
    asked = []
    out = reinit.corrected_prediction(prediction, pair, lambda source: asked.append(len(source)) or degenerate)
    assert asked == [len(current)]
    assert (not np.allclose(out, prediction)) == replaced
