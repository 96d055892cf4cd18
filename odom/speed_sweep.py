"""Hypotheses for a start at speed at a low sensor rate: the vehicle moved along an arc whose
length and turn the zero-velocity prediction does not know.

At 1.25 Hz and 10 m/s two scans lie 8 m apart, beyond the basin of ICP from zero motion. A vehicle
moves along its heading (the sensor's +x axis) and turns about its vertical axis, so between two
scans its motion is close to an arc: a length d and a turn ψ, with the translation d·(cos ψ/2,
sin ψ/2, 0). The sweep scores a grid of arcs (0 to max_speed_mps × the interval, by step_m;
±max_yaw_rate_dps × the interval, by yaw_step_deg) by their fit to the previous scan on a fixed
sample of the scan's points (odom.reinit.ScanFit: a nearest-neighbour query per point, no ICP), and
hands the best local minima of that fit to the re-initialisation as ICP starts. It scores coarse
to fine: every coarse_step-th length and turn, then the full grid's cells about each minimum.

On the frames in between, the constant-velocity prediction repeats the last motion's arc, which a
turn begun or ended since misses by up to max_yaw_rate_dps × the interval. `around` scores arcs
about the prediction's own and returns the best where it fits clearly better (a non-degenerate
scan only: odom.degeneracy)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.ndimage import minimum_filter

from odom.config import SpeedSweepConfig


class Fit(Protocol):
    def error(self, T_prev_cur: np.ndarray, points: np.ndarray) -> float: ...


def arc(distance_m: float, yaw_rad: float) -> np.ndarray:
    """(4, 4) T_{j-1, j}: an arc of length distance_m turning by yaw_rad about the sensor's z axis."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = distance_m * np.cos(yaw_rad / 2), distance_m * np.sin(yaw_rad / 2)
    return T


def local_minima(errors: np.ndarray) -> np.ndarray:
    """Flat indices of the cells of a 2-D error grid no larger than their 8 neighbours, best first."""
    is_min = errors <= minimum_filter(errors, size=3, mode="constant", cval=np.inf)
    idx = np.flatnonzero(is_min)
    return idx[np.argsort(errors.ravel()[idx], kind="stable")]


class SpeedSweep:
    """A grid of arcs scored by their fit; the best few become ICP starts."""

    def __init__(self, config: SpeedSweepConfig, min_interval_s: float) -> None:
        self.config = config
        self.min_interval_s = min_interval_s  # scans at most this far apart get no sweep [s]

    def grid(self, interval_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The arcs' lengths (k,) [m] and turns (l,) [rad] tried for scans interval_s apart."""
        c = self.config
        distances = np.arange(0.0, c.max_speed_mps * interval_s + 0.5 * c.step_m, c.step_m)
        reach = c.max_yaw_rate_dps * interval_s
        half = np.arange(c.yaw_step_deg, reach + 0.5 * c.yaw_step_deg, c.yaw_step_deg)
        return distances, np.deg2rad(np.r_[-half[::-1], 0.0, half])

    def applies(self, interval_s: float | None) -> bool:
        """Whether scans interval_s apart (None: unknown) get arcs: the sweep on, the interval known
        and above min_interval_s."""
        return self.config.enabled and interval_s is not None and interval_s > self.min_interval_s

    def starts(self, interval_s: float | None, source: np.ndarray, fit: Fit) -> list[np.ndarray]:
        """Up to `starts` (4, 4) T_{j-1, j} for the scan's `source` points (n, 3); none where the
        sweep does not apply (`applies`)."""
        if not self.applies(interval_s) or len(source) == 0:
            return []
        distances, yaws = self.grid(interval_s)
        grid = _ArcGrid(distances, yaws, 0.0, self._sample(source), fit)
        best = grid.minima(self.config.coarse_step, self.config.starts)
        return [arc(distances[i], yaws[j]) for i, j in best]

    def around(self, prediction: np.ndarray, interval_s: float | None, source: np.ndarray, fit: Fit,
               switch_ratio: float) -> np.ndarray | None:
        """(4, 4) the arc about the (4, 4) prediction T_{j-1, j} that fits the scan's `source` points
        (n, 3) best, where its fit is below switch_ratio × the prediction's; None otherwise, or where
        the sweep does not apply or around_prediction is off. The prediction's height change is kept."""
        c = self.config
        if not (c.around_prediction and self.applies(interval_s)) or len(source) == 0:
            return None
        sample = self._sample(source)
        length = float(np.linalg.norm(prediction[:2, 3]))
        turn = float(np.arctan2(prediction[1, 0], prediction[0, 0]))
        lengths = length + np.arange(-c.around_length_m, c.around_length_m + 0.5 * c.around_step_m, c.around_step_m)
        lengths = lengths[lengths >= 0.0]
        reach = c.max_yaw_rate_dps * interval_s
        turns = turn + np.deg2rad(np.arange(-reach, reach + 0.5 * c.around_yaw_step_deg, c.around_yaw_step_deg))
        grid = _ArcGrid(lengths, turns, prediction[2, 3], sample, fit)
        (i, j), = grid.minima(c.coarse_step, 1)
        if grid.error(i, j) >= switch_ratio * fit.error(prediction, sample):
            return None
        return _lifted(arc(lengths[i], turns[j]), prediction[2, 3])

    def _sample(self, source: np.ndarray) -> np.ndarray:
        """(s, 3) a fixed random sample of the scan's points that scores each arc."""
        rng = np.random.default_rng(0)
        return source[rng.choice(len(source), min(self.config.sample_points, len(source)), replace=False)]


class _ArcGrid:
    """The fit of arcs on a grid of lengths (k,) [m] and turns (l,) [rad], raised by height_m,
    each scored once, when first asked for."""

    def __init__(self, lengths: np.ndarray, turns: np.ndarray, height_m: float, sample: np.ndarray, fit: Fit) -> None:
        self.lengths, self.turns, self.height_m = lengths, turns, height_m
        self.sample, self.fit = sample, fit
        self._errors: dict[tuple[int, int], float] = {}

    def error(self, i: int, j: int) -> float:
        if (i, j) not in self._errors:
            T = _lifted(arc(self.lengths[i], self.turns[j]), self.height_m)
            self._errors[i, j] = self.fit.error(T, self.sample)
        return self._errors[i, j]

    def minima(self, coarse_step: int, count: int) -> list[tuple[int, int]]:
        """Up to `count` (length, turn) indices, best first: the best local minima of the fit on
        every coarse_step-th length and turn, each moved to the best cell of the full grid within
        coarse_step - 1 cells of it (coarse_step 1: the local minima of the full grid)."""
        rows, cols = np.arange(0, len(self.lengths), coarse_step), np.arange(0, len(self.turns), coarse_step)
        coarse = np.array([[self.error(i, j) for j in cols] for i in rows])  # (k', l')
        found: list[tuple[int, int]] = []
        for flat in local_minima(coarse)[:count]:
            i0, j0 = rows[flat // len(cols)], cols[flat % len(cols)]
            near = [(i, j) for i in range(max(i0 - coarse_step + 1, 0), min(i0 + coarse_step, len(self.lengths)))
                    for j in range(max(j0 - coarse_step + 1, 0), min(j0 + coarse_step, len(self.turns)))]
            best = min(near, key=lambda ij: (self.error(*ij), ij != (i0, j0)))  # ties keep the coarse cell
            if best not in found:
                found.append(best)
        return sorted(found, key=lambda ij: self.error(*ij))


def _lifted(T: np.ndarray, height_m: float) -> np.ndarray:
    """(4, 4) T with its translation's z set to height_m."""
    T[2, 3] = height_m
    return T
