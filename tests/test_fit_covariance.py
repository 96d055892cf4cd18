"""The network-free fit covariance of frames where ICP stood alone (odom.fit_covariance): on the
scale of the RIENet-input fit covariance, blind along a corridor's axis, and per frame in a run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from odom.config import load_config
from odom.datasets import get_sequence
from odom.datasets.synthetic import SyntheticConfig
from odom.degeneracy import scan_constraint
from odom.fit_covariance import ScanFitCovariance
from odom.frontend import get_frontend
from mapping.factor_counts import FactorKind
from registration.api import get_registrar
from registration.config import RIENetConfig

RNG = np.random.default_rng(11)


def _room(n: int = 6000, cross_walls: bool = True) -> np.ndarray:
    """(n, 3) a road between walls at y = +-6 m, and with cross walls at x = +-20 m."""
    u = RNG.uniform(0.0, 1.0, (n, 2))
    face = RNG.integers(0, 5 if cross_walls else 3, n)
    x, y = (u[:, 0] - 0.5) * 40.0, (u[:, 1] - 0.5) * 12.0
    z = np.full(n, -1.7)
    wall = face > 0
    y = np.where(face == 1, -6.0, np.where(face == 2, 6.0, y))
    x = np.where(face == 3, -20.0, np.where(face == 4, 20.0, x))
    y = np.where(face >= 3, (u[:, 0] - 0.5) * 12.0, y)
    z = np.where(wall, -1.7 + 4.0 * u[:, 1], z)
    return np.c_[x, y, z] + RNG.normal(0.0, 0.02, (n, 3))


def _motion(tx: float = 0.8, yaw_deg: float = 1.5) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (tx, 0.1, 0.0)
    return T


def _scans(cross_walls: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(previous scan, current scan, T_prev_current): the current scan is the same place seen
    from `rel`, with fresh points and noise."""
    rel = _motion()
    world = _room(cross_walls=cross_walls)
    current = (_room(cross_walls=cross_walls) - rel[:3, 3]) @ rel[:3, :3]  # rel^-1 applied
    return world, current, rel


def test_the_scan_fit_is_on_the_scale_of_the_rienet_input_fit() -> None:
    previous, current, rel = _scans()
    cheap = ScanFitCovariance(2048, RIENetConfig().sigma_floor)(rel, scan_constraint(current[::3]), previous[::2])
    reg = get_registrar(RIENetConfig(), weights=None)
    full = reg.fit_covariance(rel, reg.prepare(current, features=False), reg.prepare(previous, features=False))
    ratio = np.sqrt(np.diag(cheap) / np.diag(full))  # per axis, rx ry rz tx ty tz
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


def _sigma(cross_walls: bool) -> np.ndarray:
    previous, current, rel = _scans(cross_walls)
    return np.sqrt(np.diag(ScanFitCovariance(2048, 0.005)(rel, scan_constraint(current), previous)))


def test_a_corridor_leaves_its_axis_unconstrained() -> None:
    corridor, room = _sigma(cross_walls=False), _sigma(cross_walls=True)
    assert corridor[3] > 10.0 * corridor[4]  # x along the walls against y across them (17x measured)
    assert corridor[3] > 10.0 * corridor[5]
    assert room[3] < 2.0 * room[4]  # the cross walls pin x (0.8x)


def test_the_information_is_scaled_to_the_equivalent_points() -> None:
    previous, current, rel = _scans()
    constraint = scan_constraint(current)
    one = ScanFitCovariance(1024, 0.005)(rel, constraint, previous)
    two = ScanFitCovariance(2048, 0.005)(rel, constraint, previous)
    np.testing.assert_allclose(two, one / 2.0, rtol=1e-9, atol=1e-15)


def test_no_previous_points_close_gives_none() -> None:
    previous, current, rel = _scans()
    fit = ScanFitCovariance(2048, 0.005)
    assert fit(rel, scan_constraint(current), previous + 50.0) is None
    assert fit(rel, scan_constraint(current), np.zeros((0, 3))) is None


def test_triggers_frames_where_icp_stood_alone_carry_their_own_fit_downweighted(tmp_path: Path) -> None:
    """On the triggers schedule each frame without RIENet gets its own fit covariance (never a
    neighbour's), scaled by icp_downweight as where RIENet fails on the every-frame schedule."""
    syn = SyntheticConfig(length_m=40, speed_min_mps=8, speed_max_mps=10, azimuth_steps=1000)
    seq = get_sequence("synthetic/fitcov", synthetic_config=syn, cache_dir=tmp_path / "cache")
    cfg = load_config(None)
    cfg.odometry.rienet_schedule = "triggers"
    cfg.odometry.reinit.global_fit_m = None
    cfg.mapping.loop_closure.enabled = False
    fe = get_frontend(cfg)
    factors: dict[int, tuple[np.ndarray, float]] = {}
    fits: dict[int, np.ndarray] = {}
    add, fit = fe.backend.graph.add_between, fe._scan_fit

    def record(i, j, T, cov, kind, scale=1.0):
        if kind == FactorKind.ODOMETRY:
            factors[j] = (cov, scale)
        return add(i, j, T, cov, kind, scale)

    fe.backend.graph.add_between = record
    fe._scan_fit = lambda *a: fits.setdefault(len(fe.backend.odom), fit(*a))  # keyed by the frame's index
    est = [fe.process(seq[k]) for k in range(len(seq))]
    plain = [e.index for e in est[1:] if e.reinit is None and not e.is_keyframe and e.fallback_reason is None]
    assert len(plain) >= 30 and set(plain) <= set(fits)
    for j in plain:
        cov, scale = factors[j]
        assert scale == cfg.odometry.fallback.icp_downweight == 4.0
        # the fit's own, or raised by the start-up term while the start settles (odom.startup)
        assert np.linalg.eigvalsh(cov - fits[j]).min() > -1e-15
        assert np.sqrt(fits[j][3, 3]) < 0.05  # a fit, metres: the motion model's is 0.5
    np.testing.assert_array_equal(factors[plain[-1]][0], fits[plain[-1]])  # settled by the end
    for a, b in zip(plain, plain[1:]):
        assert not np.array_equal(fits[a], fits[b])  # each frame its own
