"""odometry_factors.csv and metrics.json's odometry_factor_errors: each odometry factor against the ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapping.odometry_factors import ODOMETRY_CSV_HEADER, OdometryFactor, write_odometry_factors
from odom.metrics import OdometryFactorErrors


def _pose(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    a = np.radians(yaw_deg)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[0, 3] = x
    return T


def test_each_factor_is_scored_against_the_ground_truth(tmp_path: Path) -> None:
    gt = np.array([_pose(0.0), _pose(1.0), _pose(2.0)])
    # frame 1: 3 cm too far along x; frame 2: exact translation, 0.1 deg of yaw too much
    cov1 = np.diag([1e-6] * 3 + [0.01**2, 0.01**2, 0.02**2])  # sigma 1 cm along x
    cov2 = np.diag([np.radians(0.05) ** 2] * 3 + [1e-4] * 3)
    factors = [OdometryFactor(1, _pose(1.03), cov1, startup=True), OdometryFactor(2, _pose(1.0, 0.1), cov2)]
    path = tmp_path / "odometry_factors.csv"
    errors = write_odometry_factors(path, factors, gt)
    header, *rows = path.read_text().splitlines()
    assert header == ODOMETRY_CSV_HEADER and len(rows) == 2
    f1, f2 = (r.split(",") for r in rows)
    assert f1[0] == "1" and f1[3] == "1" and f2[3] == "0"
    assert float(f1[2]) == pytest.approx(np.sqrt((0.01**2 * 2 + 0.02**2) / 3), rel=1e-5)
    assert float(f1[5]) == pytest.approx(0.03, rel=1e-5) and float(f1[4]) == pytest.approx(0.0, abs=1e-6)
    assert float(f1[6]) == pytest.approx(9.0, rel=1e-4)  # (3 cm / 1 cm)^2
    assert float(f2[4]) == pytest.approx(0.1, rel=1e-5)
    assert float(f2[6]) == pytest.approx(4.0, rel=1e-3)  # (0.1 deg / 0.05 deg)^2
    assert errors.count == 2 and errors.startup_count == 1
    assert errors.mean_mahalanobis2 == pytest.approx(6.5, rel=1e-3)
    # NEES per block: squared error over the block's trace
    assert errors.translation_nees == pytest.approx(0.5 * 0.03**2 / (2 * 0.01**2 + 0.02**2), rel=1e-4)
    assert errors.startup_translation_nees == pytest.approx(0.03**2 / (2 * 0.01**2 + 0.02**2), rel=1e-4)
    assert errors.rotation_nees == pytest.approx(0.5 * np.radians(0.1) ** 2 / (3 * np.radians(0.05) ** 2), rel=1e-3)


def test_without_ground_truth_the_errors_are_blank() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "odometry_factors.csv"
        assert write_odometry_factors(path, [OdometryFactor(1, _pose(1.0), np.eye(6) * 1e-4)], None) is None
        assert path.read_text().splitlines()[1].split(",")[4:] == ["", "", ""]


def test_the_summary_needs_every_field_per_factor() -> None:
    with pytest.raises(ValueError):
        OdometryFactorErrors.from_errors([0.1], [0.1, 0.2], [1.0], [1.0], [1.0], [False])
    e = OdometryFactorErrors.from_errors([0.0], [0.1], [1.0], [1.0], [0.04], [False])
    assert e.startup_count == 0 and e.startup_translation_nees is None and e.translation_nees == pytest.approx(0.25)
