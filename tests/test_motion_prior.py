"""The smooth-motion factor: exact on its own motion, correct Jacobians, and in a pose graph it
removes alternating odometry jitter without biasing a steady acceleration."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from mapping.config import MotionPriorConfig, PoseGraphConfig
from mapping.motion_prior import motion_prior_terms, twist_combination
from mapping.noise import CovarianceAverage
from mapping.pose_graph import FactorKind, PoseGraph
from odom.errors import MappingError
from odom.metrics import relative_pose_errors
from odom.trajectory import invert

# A screw motion: 1 m forward, 1.5 deg yaw, 0.2 deg roll and 2 cm up per unit of "arc" s.
XI = np.array([np.radians(0.2), 0.0, np.radians(1.5), 1.0, 0.0, 0.02])


def screw_poses(s: np.ndarray) -> list[gtsam.Pose3]:
    """X(s) = Exp(s * XI): twists along one axis commute, so between(X(a), X(b)) = Exp((b - a) XI)."""
    return [gtsam.Pose3.Expmap(v * XI) for v in s]


@pytest.mark.parametrize("model, n", [("velocity", 3), ("acceleration", 4)])
def test_jacobians_match_finite_differences(model: str, n: int) -> None:
    rng = np.random.default_rng(3)
    poses = [gtsam.Pose3.Expmap(rng.normal(size=6)) for _ in range(n)]
    coeffs, _ = motion_prior_terms(model, rng.uniform(0.08, 0.12, n - 1), 1.0, 1.0)
    e, H = twist_combination(poses, coeffs, jacobians=True)
    for k in range(n):
        numeric = np.zeros((6, 6))
        for a in range(6):
            d = np.zeros(6)
            d[a] = 1e-6
            moved = list(poses)
            moved[k] = poses[k].retract(d)
            numeric[:, a] = (twist_combination(moved, coeffs)[0] - e) / 1e-6
        np.testing.assert_allclose(H[k], numeric, atol=2e-5 * np.abs(H[k]).max())


def test_each_model_is_exact_on_its_motion_with_uneven_intervals() -> None:
    t = np.array([0.0, 0.1, 0.23, 0.31])  # uneven frame times
    dts = np.diff(t)
    steady = screw_poses(10.0 * t)  # constant velocity, s' = 10
    accel = screw_poses(10.0 * t + 0.5 * 4.0 * t**2)  # s'' = 4
    c_vel, _ = motion_prior_terms("velocity", dts[:2], 1.0, 1.0)
    c_acc, _ = motion_prior_terms("acceleration", dts, 1.0, 1.0)
    assert np.abs(twist_combination(steady[:3], c_vel)[0]).max() < 1e-9
    assert np.abs(twist_combination(steady, c_acc)[0]).max() < 1e-8
    assert np.abs(twist_combination(accel, c_acc)[0]).max() < 1e-8
    # The velocity model sees the acceleration: v_1 - v_0 = s'' * (midpoint spacing) * XI.
    e = twist_combination(accel[:3], c_vel)[0]
    np.testing.assert_allclose(e, 4.0 * 0.5 * (dts[0] + dts[1]) * XI, rtol=1e-9, atol=1e-12)


def test_sigmas_scale_with_the_interval() -> None:
    _, s_vel = motion_prior_terms("velocity", [0.1, 0.1], 1.7, np.radians(18.0))
    np.testing.assert_allclose(s_vel, [np.radians(1.8)] * 3 + [0.17] * 3)
    _, s_acc = motion_prior_terms("acceleration", [0.1, 0.1, 0.1], 29.0, 1.0)
    np.testing.assert_allclose(s_acc[3:], [2.9] * 3)
    with pytest.raises(MappingError, match="positive frame intervals"):
        motion_prior_terms("velocity", [0.1, 0.0], 1.0, 1.0)
    with pytest.raises(MappingError, match="needs 3 intervals"):
        motion_prior_terms("acceleration", [0.1, 0.1], 1.0, 1.0)


def _jittered_chain(truth: np.ndarray, jitter_m: float, config: PoseGraphConfig, sigma_x_m: float,
                    dt: float = 0.1) -> np.ndarray:
    """Odometry with alternating +-jitter_m along x (scan-to-map ICP on a highway), trusted to
    sigma_x_m along x, and the motion prior; returns the batch-optimised poses."""
    graph = PoseGraph(config)
    sig = np.array([0.0005] * 3 + [sigma_x_m, 0.01, 0.01])  # rot rad, trans m
    graph.add_pose(0, truth[0])
    graph.add_prior(0, truth[0])
    measured = [truth[0]]  # each measured pose off by +-jitter_m along its x axis, alternating
    for k in range(1, len(truth)):
        offset = np.eye(4)
        offset[0, 3] = jitter_m * (1 if k % 2 else -1)
        measured.append(truth[k] @ offset)
    T = truth[0]
    for k in range(1, len(truth)):
        T_odo = invert(measured[k - 1]) @ measured[k]
        T = T @ T_odo
        graph.add_pose(k, T)
        graph.add_between(k - 1, k, T_odo, np.diag(sig**2), FactorKind.ODOMETRY)
        graph.add_motion_prior(list(range(max(k - 3, 0), k + 1)), [dt * i for i in range(max(k - 3, 0), k + 1)])
        graph.update()
    graph.optimize_batch()
    return graph.estimates()


@pytest.mark.parametrize("model", ["velocity", "acceleration"])
def test_prior_removes_alternating_jitter(model: str) -> None:
    truth = np.stack([p.matrix() for p in screw_poses(np.arange(40, dtype=float))])
    on = PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=True, model=model))
    off = PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=False))
    _, trans_off = relative_pose_errors(truth, _jittered_chain(truth, 0.05, off, 0.05))
    _, trans_on = relative_pose_errors(truth, _jittered_chain(truth, 0.05, on, 0.05))
    assert trans_off.mean() > 0.04  # the jitter is there without the prior
    assert trans_on.mean() < 0.25 * trans_off.mean()


def test_acceleration_model_keeps_a_steady_acceleration() -> None:
    """Braking at 3 m/s^2 from 15 m/s, measured without error but trusted to 5 cm only: the
    acceleration model leaves the truth alone, the velocity model pulls the last frames."""
    t = np.arange(40) * 0.1
    s = 15.0 * t - 0.5 * 3.0 * t**2
    truth = np.stack([p.matrix() for p in screw_poses(s)])

    def max_error(model: str) -> float:
        est = _jittered_chain(truth, 0.0, PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=True, model=model)), 0.05)
        return float(np.abs(est[:, :3, 3] - truth[:, :3, 3]).max())

    assert max_error("acceleration") < 1e-6
    assert max_error("velocity") > 0.01


def test_no_factor_across_a_gap_or_when_disabled() -> None:
    graph = PoseGraph(PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=True, model="velocity")))
    for k in range(4):
        graph.add_pose(k, np.eye(4))
    assert not graph.add_motion_prior([0, 1], [0.0, 0.1])  # too few poses for the model
    assert graph.add_motion_prior([0, 1, 2, 3], [0.0, 0.1, 0.2, 0.3])  # the last 3 of them
    assert not graph.add_motion_prior([0, 1, 2], [0.0, 0.1, 0.5])  # 0.4 s after 0.1 s: a dropped scan
    assert graph.add_motion_prior([1, 2, 3], [0.1, 0.2, 0.31])
    assert graph.factor_counts().motion_prior == 2
    with pytest.raises(MappingError, match="must increase"):
        graph.add_motion_prior([0, 1, 2], [0.0, 0.1, 0.1])
    disabled = PoseGraph(PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=False)))
    for k in range(3):
        disabled.add_pose(k, np.eye(4))
    assert not disabled.add_motion_prior([0, 1, 2], [0.0, 0.1, 0.2])
    assert disabled.factor_counts().motion_prior == 0


def _looped_chain(config: PoseGraphConfig, n: int = 300) -> tuple[PoseGraph, np.ndarray]:
    """A noisy odometry chain with the motion prior, closed by an exact loop factor at frame n - 1
    and driven 20 frames on. Returns the graph, batch-optimised, and its online estimates before."""
    rng = np.random.default_rng(5)
    step = screw_poses(np.array([0.0, 1.0]))[1].matrix()
    noise = np.array([3e-4, 3e-4, 5e-4, 0.03, 0.01, 0.01])
    graph = PoseGraph(config)
    T = np.eye(4)
    graph.add_pose(0, T)
    graph.add_prior(0, T)
    for k in range(1, n + 20):
        meas = step @ gtsam.Pose3.Expmap(rng.normal(0.0, noise)).matrix()
        T = T @ meas
        graph.add_pose(k, T)
        graph.add_between(k - 1, k, meas, np.diag(noise**2), FactorKind.ODOMETRY)
        first = max(k - 3, 0)
        graph.add_motion_prior(list(range(first, k + 1)), [0.1 * i for i in range(first, k + 1)])
        if k == n - 1:
            graph.add_between(0, k, np.linalg.matrix_power(step, k), np.diag([1e-6] * 3 + [1e-4] * 3),
                              FactorKind.LOOP_CLOSURE)
        graph.update()
    online = graph.estimates()
    graph.optimize_batch()
    return graph, online


def test_the_prior_enters_the_batch_optimisation_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """ISAM2 never holds the motion-prior factors (four-pose factors widen its cliques along every
    loop): its online estimates equal the prior-less run's, and the batch optimisation smooths."""
    isams: list[gtsam.ISAM2] = []

    class RecordedISAM2(gtsam.ISAM2):
        def __init__(self, *args) -> None:
            super().__init__(*args)
            isams.append(self)

    monkeypatch.setattr(gtsam, "ISAM2", RecordedISAM2)
    with_prior, online = _looped_chain(PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=True)))
    isam = isams[-1]  # with_prior's, re-seeded by its batch optimisation
    without, online_without = _looped_chain(PoseGraphConfig(motion_prior=MotionPriorConfig(enabled=False)))
    np.testing.assert_array_equal(online, online_without)
    counts = with_prior.factor_counts()
    assert counts.motion_prior == 317 and without.factor_counts().motion_prior == 0
    assert isam.getFactorsUnsafe().nrFactors() == counts.prior + counts.odometry + counts.loop_closure
    truth = np.stack([p.matrix() for p in screw_poses(np.arange(320, dtype=float))])
    _, trans_with = relative_pose_errors(truth, with_prior.estimates())
    _, trans_without = relative_pose_errors(truth, without.estimates())
    assert trans_with.mean() < 0.8 * trans_without.mean()


def _covariance(sigmas: np.ndarray, corr: float = 0.0) -> np.ndarray:
    """(6, 6) with these sigmas and correlation `corr` between rz and tx."""
    R = np.eye(6)
    R[2, 3] = R[3, 2] = corr
    return R * np.outer(sigmas, sigmas)


def test_covariance_average_is_a_geometric_mean_of_variances() -> None:
    base = np.array([1e-3, 2e-3, 5e-4, 0.02, 0.03, 0.01])
    avg = CovarianceAverage(0.01)
    np.testing.assert_allclose(avg.update(_covariance(base, 0.5)), _covariance(base, 0.5), rtol=1e-12)
    # the second update weighs 1/2 (warm-up): variances 4x and 1/4x -> the geometric mean
    out = avg.update(_covariance(4.0 * base, -0.3))
    np.testing.assert_allclose(np.sqrt(np.diag(out)), 2.0 * base, rtol=1e-12)
    assert out[2, 3] / np.sqrt(out[2, 2] * out[3, 3]) == pytest.approx(0.1, abs=1e-12)
    # units: the same covariances in centimetres give the same average, rescaled
    cm = np.diag([1.0] * 3 + [100.0] * 3)
    avg_cm = CovarianceAverage(0.01)
    avg_cm.update(cm @ _covariance(base, 0.5) @ cm)
    np.testing.assert_allclose(avg_cm.update(cm @ _covariance(4.0 * base, -0.3) @ cm), cm @ out @ cm, rtol=1e-12)


def test_one_outlier_does_not_inflate_the_covariance_average() -> None:
    """synthetic/08's degenerate start: one frame's rotation sigma 4.5 deg among 0.033 deg ones."""
    base = np.array([np.radians(0.033)] * 3 + [0.01] * 3)
    outlier = base.copy()
    outlier[:3] = np.radians(4.5)
    avg = CovarianceAverage(0.01)
    for k in range(50):
        out = avg.update(_covariance(outlier if k == 5 else base))
    assert avg.count == 50
    ratio = np.sqrt(out[0, 0]) / base[0]
    assert 1.0 < ratio < 1.2  # the arithmetic mean of the matrices: sigma x 19
    np.testing.assert_allclose(np.sqrt(np.diag(out))[3:], base[3:], rtol=1e-12)
    # past the warm-up the newest weighs `rate`
    for _ in range(200):
        out = avg.update(_covariance(base))
    before = out.copy()
    after = avg.update(_covariance(2.0 * base))
    np.testing.assert_allclose(np.sqrt(np.diag(after) / np.diag(before))[3:], 2.0 ** 0.01, rtol=1e-12)


def test_covariance_average_rejects_bad_input() -> None:
    with pytest.raises(MappingError, match="rate"):
        CovarianceAverage(0.0)
    avg = CovarianceAverage(0.1)
    with pytest.raises(MappingError, match="no covariance"):
        _ = avg.value
    with pytest.raises(MappingError, match=r"\(6, 6\)"):
        avg.update(np.eye(3))
    with pytest.raises(MappingError, match="non-positive variance"):
        avg.update(np.diag([1.0, 1.0, 0.0, 1.0, 1.0, 1.0]))
