"""Pose graph: loop closure convergence, covariance weighting and order, ISAM2 increments,
robust kernels, noise model clamping."""

from __future__ import annotations

import logging
from pathlib import Path

import gtsam
import numpy as np
import pytest

from mapping.config import PoseGraphConfig
from mapping.noise import between_noise, clamp_covariance
from mapping.pose_graph import FactorKind, PoseGraph
from odom.errors import MappingError
from odom.trajectory import invert, rotation_angle_deg

ODO_SIG = np.array([0.02, 0.02, 0.02, 0.15, 0.15, 0.15])  # [rot rad, trans m]
LOOP_SIG = np.array([0.002, 0.002, 0.002, 0.02, 0.02, 0.02])


@pytest.fixture
def isams(monkeypatch: pytest.MonkeyPatch) -> list[gtsam.ISAM2]:
    """Every ISAM2 made from here on, in order: the last one is the graph's current ISAM2."""
    made: list[gtsam.ISAM2] = []

    class RecordedISAM2(gtsam.ISAM2):
        def __init__(self, *args) -> None:
            super().__init__(*args)
            made.append(self)

    monkeypatch.setattr(gtsam, "ISAM2", RecordedISAM2)
    return made


def step(yaw_deg: float, forward_m: float) -> np.ndarray:
    return gtsam.Pose3(gtsam.Rot3.Yaw(np.radians(yaw_deg)), np.array([forward_m, 0.0, 0.0])).matrix()


def hexagon() -> np.ndarray:
    """(6, 4, 4) poses on a hexagon of side 5 m; pose 6 would coincide with pose 0."""
    S = step(60.0, 5.0)
    poses = [np.eye(4)]
    for _ in range(5):
        poses.append(poses[-1] @ S)
    return np.stack(poses)


def perturb(T: np.ndarray, sig: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """T @ Exp(xi), xi ~ N(0, diag(sig^2)) in [rot, trans] order (GTSAM's convention)."""
    return T @ gtsam.Pose3.Expmap(rng.normal(0.0, sig)).matrix()


def rel(Ta: np.ndarray, Tb: np.ndarray) -> np.ndarray:
    return invert(Ta) @ Tb


def chain_graph(poses: np.ndarray, config: PoseGraphConfig, odo: list[np.ndarray] | None = None,
                sig: np.ndarray = ODO_SIG) -> PoseGraph:
    """Prior on pose 0, odometry between consecutive poses; initial values by dead reckoning."""
    graph = PoseGraph(config)
    odo = odo if odo is not None else [rel(poses[k - 1], poses[k]) for k in range(1, len(poses))]
    graph.add_pose(0, poses[0])
    graph.add_prior(0, poses[0])
    T = poses[0]
    for k, T_odo in enumerate(odo, start=1):
        T = T @ T_odo
        graph.add_pose(k, T)
        graph.add_between(k - 1, k, T_odo, np.diag(sig**2), FactorKind.ODOMETRY)
    graph.update()
    return graph


def position_errors(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    return np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)


HEX_ODO_SIG = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])


def _hexagon_run(seed: int) -> tuple[np.ndarray, np.ndarray, PoseGraph]:
    """(odometry-only position errors (6,), optimised errors (6,), graph) for one noise draw."""
    gt = hexagon()
    rng = np.random.default_rng(seed)
    odo = [perturb(rel(gt[k - 1], gt[k]), HEX_ODO_SIG, rng) for k in range(1, 6)]
    dead_reckoning = [gt[0]]
    for T in odo:
        dead_reckoning.append(dead_reckoning[-1] @ T)
    graph = chain_graph(gt, PoseGraphConfig(), odo=odo, sig=HEX_ODO_SIG)
    np.testing.assert_allclose(graph.estimates(), np.stack(dead_reckoning), atol=1e-6)  # a tree: no change
    T_5_0 = perturb(rel(gt[5], gt[0]), LOOP_SIG, rng)
    graph.add_between(5, 0, T_5_0, np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
    graph.update()
    errors = graph.optimize_batch()
    assert errors.after <= errors.before + 1e-9
    return position_errors(np.stack(dead_reckoning), gt), position_errors(graph.estimates(), gt), graph


def rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def test_hexagon_loop_closure_converges() -> None:
    odo_err, est_err, graph = _hexagon_run(seed=3)
    # measured: odometry max 1.44 m / RMSE 0.98 m -> optimised max 0.47 m / RMSE 0.28 m
    assert odo_err.max() > 1.0  # the drift is real
    assert est_err.max() < 0.6
    assert rmse(est_err) < 0.4
    assert rmse(est_err) < 0.5 * rmse(odo_err)
    assert est_err[5] < 0.2 < odo_err[5]  # the loop closure pins the last pose to the first
    assert graph.loop_closure_pairs() == [(5, 0)]
    closure, = graph.loop_closures()  # the measurement as added: noisy, not optimised
    T = closure.T_i_j
    err = rel(rel(hexagon()[5], hexagon()[0]), T)
    assert (closure.i, closure.j) == (5, 0) and 0 < np.linalg.norm(err[:3, 3]) < 5 * np.linalg.norm(LOOP_SIG[3:])
    stored = T[0, 3]
    T[0, 3] += 1.0  # a copy
    assert graph.loop_closures()[0].T_i_j[0, 3] == stored
    counts = graph.factor_counts()
    assert (counts.prior, counts.odometry, counts.keyframe, counts.loop_closure) == (1, 5, 0, 1)


def _hexagon_with_closures(wrong_first: bool) -> tuple[PoseGraph, int, int]:
    """The noisy hexagon with a right closure 5 -> 0 and a wrong one 5 -> 0 (2 m off, as confident),
    in either order; (graph, right id, wrong id)."""
    gt = hexagon()
    rng = np.random.default_rng(3)
    odo = [perturb(rel(gt[k - 1], gt[k]), HEX_ODO_SIG, rng) for k in range(1, 6)]
    graph = chain_graph(gt, PoseGraphConfig(robust_kinds=[]), odo=odo, sig=HEX_ODO_SIG)
    right = perturb(rel(gt[5], gt[0]), LOOP_SIG, rng)
    wrong = right @ step(0.0, 2.0)
    ids = {}
    for name, T in (("wrong", wrong), ("right", right)) if wrong_first else (("right", right), ("wrong", wrong)):
        ids[name] = graph.add_between(5, 0, T, np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
        graph.update()
    return graph, ids["right"], ids["wrong"]


@pytest.mark.parametrize("wrong_first", [False, True])
def test_a_withdrawn_loop_closure_leaves_the_graph_online_and_in_batch(wrong_first: bool) -> None:
    gt = hexagon()
    graph, right, wrong = _hexagon_with_closures(wrong_first)
    assert {right, wrong} == {0, 1} and graph.factor_counts().loop_closure == 2
    both = position_errors(graph.estimates(), gt)
    graph.set_loop_active(wrong, False)  # ISAM2 drops it at the next update
    graph.set_loop_active(wrong, False)  # idempotent
    graph.update()
    alone = position_errors(graph.estimates(), gt)
    assert both[5] > 0.5 > alone[5]  # the wrong closure had pulled pose 5 by about a metre
    assert graph.loop_closure_pairs() == [(5, 0)] and graph.factor_counts().loop_closure == 1
    assert [c.active for c in graph.loop_closures(include_withdrawn=True)] == [right < wrong, right > wrong]
    assert [c.active for c in graph.loop_closures()] == [True]
    # the batch optimisation and its error: as a graph that never had the wrong closure
    errors = graph.optimize_batch()
    rng = np.random.default_rng(3)
    odo = [perturb(rel(gt[k - 1], gt[k]), HEX_ODO_SIG, rng) for k in range(1, 6)]
    clean = chain_graph(gt, PoseGraphConfig(robust_kinds=[]), odo=odo, sig=HEX_ODO_SIG)
    clean.add_between(5, 0, graph.loop_closures()[0].T_i_j, np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
    clean_errors = clean.optimize_batch()
    np.testing.assert_allclose(graph.estimates(), clean.estimates(), atol=1e-4)  # LM stops within 1e-5
    assert errors.after == pytest.approx(clean_errors.after, rel=1e-3, abs=1e-6)
    # restored: back to both
    graph.set_loop_active(wrong, True)
    graph.update()
    assert graph.factor_counts().loop_closure == 2
    assert position_errors(graph.estimates(), gt)[5] > 0.5
    with pytest.raises(MappingError, match="unknown loop closure 7"):
        graph.set_loop_active(7, False)


def test_a_loop_closure_withdrawn_before_any_update_never_reaches_isam2(isams: list[gtsam.ISAM2]) -> None:
    gt = hexagon()
    graph = chain_graph(gt, PoseGraphConfig())
    before = graph.estimates()
    lid = graph.add_between(5, 0, rel(gt[5], gt[0]) @ step(0.0, 2.0), np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
    graph.set_loop_active(lid, False)
    graph.update()
    np.testing.assert_allclose(graph.estimates(), before, atol=1e-9)
    assert isams[-1].getFactorsUnsafe().size() == 6  # prior + 5 odometry


def test_hexagon_loop_closure_helps_for_every_draw() -> None:
    ratios = []
    for seed in range(8):
        odo_err, est_err, _ = _hexagon_run(seed)
        ratios.append(rmse(est_err) / rmse(odo_err))
    assert max(ratios) < 0.9  # measured 0.28..0.83
    assert float(np.mean(ratios)) < 0.6  # measured 0.53


def _pull(loop_sig: np.ndarray, kernel: str = "none", offset_m: float = 1.0,
          odo_sig: np.ndarray = ODO_SIG) -> float:
    """Displacement of pose 3 when a loop factor T_0_3 disagrees with exact odometry by offset_m."""
    gt = hexagon()[:4]
    graph = chain_graph(gt, PoseGraphConfig(robust_kernel=kernel), sig=odo_sig)
    T_0_3 = rel(gt[0], gt[3]) @ step(0.0, offset_m)
    graph.add_between(0, 3, T_0_3, np.diag(loop_sig**2), FactorKind.LOOP_CLOSURE)
    graph.update()
    graph.optimize_batch()
    return float(np.linalg.norm(graph.estimate(3)[:3, 3] - gt[3][:3, 3]))


def test_low_weight_factor_moves_solution_less() -> None:
    strong = _pull(np.array([0.01] * 3 + [0.05] * 3))
    weak = _pull(np.array([0.01] * 3 + [5.0] * 3))
    assert strong > 0.8  # a confident factor wins over 3 odometry steps of 0.15 m
    assert weak < 0.05
    assert weak < 0.1 * strong


def test_fallback_scale_downweights() -> None:
    gt = hexagon()[:4]
    moves = []
    for scale in (1.0, 100.0):
        graph = chain_graph(gt, PoseGraphConfig(robust_kernel="none"))
        T_0_3 = rel(gt[0], gt[3]) @ step(0.0, 1.0)
        sig = np.array([0.01] * 3 + [0.1] * 3)
        graph.add_between(0, 3, T_0_3, np.diag(sig**2), FactorKind.KEYFRAME, scale=scale)
        graph.update()
        moves.append(np.linalg.norm(graph.estimate(3)[:3, 3] - gt[3][:3, 3]))
    assert moves[1] < 0.25 * moves[0]
    with pytest.raises(MappingError):
        graph.add_between(0, 1, np.eye(4), np.eye(6), FactorKind.ODOMETRY, scale=0.0)


def test_covariance_order_rotation_first() -> None:
    """A factor certain in rotation, loose in translation: a conflicting isotropic factor
    moves the solution's translation almost fully and its rotation hardly at all."""
    cfg = PoseGraphConfig(robust_kernel="none", min_sigma_rot=1e-5, max_sigma_trans=10.0)
    T01 = step(10.0, 2.0)
    conflict = T01 @ gtsam.Pose3.Expmap(np.array([0.0, 0.0, 0.05, 0.5, -0.3, 0.2])).matrix()
    graph = PoseGraph(cfg)
    graph.add_pose(0, np.eye(4))
    graph.add_prior(0, np.eye(4))
    graph.add_pose(1, T01)
    sig_a = np.array([0.001] * 3 + [1.0] * 3)  # certain rotation, uncertain translation
    graph.add_between(0, 1, T01, np.diag(sig_a**2), FactorKind.ODOMETRY)
    sig_b = np.array([0.02] * 3 + [0.02] * 3)
    graph.add_between(0, 1, conflict, np.diag(sig_b**2), FactorKind.KEYFRAME)
    graph.update()
    graph.optimize_batch()
    sol = graph.estimate(1)

    rot_follow = rotation_angle_deg(T01[:3, :3].T @ sol[:3, :3]) / rotation_angle_deg(T01[:3, :3].T @ conflict[:3, :3])
    trans_follow = np.linalg.norm(sol[:3, 3] - T01[:3, 3]) / np.linalg.norm(conflict[:3, 3] - T01[:3, 3])
    assert rot_follow < 0.05  # expected 0.001^2 / (0.001^2 + 0.02^2) = 0.0025
    assert trans_follow > 0.95  # expected 1 / (1 + 0.02^2) = 0.9996


def test_noise_model_whitening_order_and_clamp() -> None:
    cfg = PoseGraphConfig(robust_kernel="none")
    cov = np.diag([0.01**2] * 3 + [0.5**2] * 3)
    model = between_noise(cov, cfg)
    w = model.whiten(np.array([0.01, 0, 0, 0, 0, 0]))
    assert w[0] == pytest.approx(1.0, rel=1e-6)
    w = model.whiten(np.array([0, 0, 0, 0, 0, 0.5]))
    assert np.abs(w).max() == pytest.approx(1.0, rel=1e-6)
    # clamping: a singular / huge covariance ends up inside the configured sigma ranges
    bad = np.diag([0.0, 1e-12, 10.0, 0.0, 100.0, -1.0])
    bad[0, 3] = bad[3, 0] = 0.5
    C = clamp_covariance(bad, cfg)
    sig_rot = np.sqrt(np.linalg.eigvalsh(C[:3, :3]))
    sig_trans = np.sqrt(np.linalg.eigvalsh(C[3:, 3:]))
    assert sig_rot.min() >= cfg.min_sigma_rot * (1 - 1e-6) and sig_rot.max() <= cfg.max_sigma_rot * (1 + 1e-6)
    assert sig_trans.min() >= cfg.min_sigma_trans * (1 - 1e-6) and sig_trans.max() <= cfg.max_sigma_trans * (1 + 1e-6)
    assert np.linalg.eigvalsh(C).min() > 0
    # an in-range covariance with correlation is unchanged
    good = np.diag([0.01**2] * 3 + [0.2**2] * 3)
    good[2, 3] = good[3, 2] = 0.3 * 0.01 * 0.2
    np.testing.assert_allclose(clamp_covariance(good, cfg), good, rtol=1e-9, atol=1e-15)
    with pytest.raises(MappingError):
        clamp_covariance(np.eye(5), cfg)


def test_isam2_incremental_updates(caplog: pytest.LogCaptureFixture, isams: list[gtsam.ISAM2]) -> None:
    S = step(5.0, 1.0)
    truth = [np.eye(4)]
    for _ in range(29):
        truth.append(truth[-1] @ S)
    rng = np.random.default_rng(0)
    graph = PoseGraph(PoseGraphConfig())
    graph.add_pose(0, truth[0])
    graph.add_prior(0, truth[0])
    graph.update()
    assert len(isams) == 1 and isams[0].getFactorsUnsafe().size() == 1
    T = truth[0]
    for j in range(1, 30):
        T_odo = perturb(rel(truth[j - 1], truth[j]), ODO_SIG, rng)
        T = graph.estimate(j - 1) @ T_odo
        graph.add_pose(j, T)
        graph.add_between(j - 1, j, T_odo, np.diag(ODO_SIG**2), FactorKind.ODOMETRY)
        if j >= 3 and j % 3 == 0:  # frame-to-keyframe factor
            T_kf = perturb(rel(truth[j - 3], truth[j]), ODO_SIG, rng)
            graph.add_between(j - 3, j, T_kf, np.diag(ODO_SIG**2), FactorKind.KEYFRAME)
        graph.update()
        # ISAM2 holds each factor once: update() passed only the new ones
        counts = graph.factor_counts()
        assert isams[-1].getFactorsUnsafe().size() == counts.prior + counts.odometry + counts.keyframe
        assert graph.estimates().shape == (j + 1, 4, 4)
        assert np.linalg.norm(graph.estimate(j)[:3, 3] - truth[j][:3, 3]) < 3.0
    graph.update()  # nothing new: no change
    assert isams[-1].getFactorsUnsafe().size() == 1 + 29 + 9

    loop = perturb(rel(truth[29], truth[0]), LOOP_SIG, rng)
    graph.add_between(29, 0, loop, np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
    graph.update()
    counts = graph.factor_counts()
    assert (counts.prior, counts.odometry, counts.keyframe, counts.loop_closure) == (1, 29, 9, 1)
    assert len(isams) == 1 and isams[0].getFactorsUnsafe().size() == 40
    with caplog.at_level(logging.INFO, logger="mapping"):
        errors = graph.optimize_batch()
    assert errors.after <= errors.before + 1e-9
    assert any("batch optimisation" in r.getMessage() for r in caplog.records)
    # ISAM2 is re-seeded with the whole graph at the batch result
    assert len(isams) == 2 and isams[-1].getFactorsUnsafe().size() == 40
    assert graph.optimize_batch().before == pytest.approx(errors.after, rel=1e-6, abs=1e-9)
    # ISAM2 keeps working after the batch re-seed
    graph.add_pose(30, graph.estimate(29) @ S)
    graph.add_between(29, 30, S, np.diag(ODO_SIG**2), FactorKind.ODOMETRY)
    graph.update()
    assert isams[-1].getFactorsUnsafe().size() == 41


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_robust_kernel_rejects_gross_outlier(kernel: str) -> None:
    """A loop closure 20 m off with an over-confident 0.1 m sigma against KITTI-like
    frame-to-frame odometry (0.3 deg, 5 cm)."""
    loop_sig = np.array([0.01] * 3 + [0.1] * 3)
    odo_sig = np.array([0.005] * 3 + [0.05] * 3)
    robust_move = _pull(loop_sig, kernel=kernel, offset_m=20.0, odo_sig=odo_sig)
    plain_move = _pull(loop_sig, kernel="none", offset_m=20.0, odo_sig=odo_sig)
    # measured: none 9.5 m, huber 0.29 m, cauchy 0.004 m
    assert plain_move > 5.0
    assert robust_move < 0.5
    assert robust_move < 0.05 * plain_move
    # a small, consistent disagreement is treated almost like least squares
    robust_small = _pull(loop_sig, kernel=kernel, offset_m=0.3, odo_sig=odo_sig)
    plain_small = _pull(loop_sig, kernel="none", offset_m=0.3, odo_sig=odo_sig)
    assert robust_small > 0.5 * plain_small


def test_misuse_raises() -> None:
    graph = PoseGraph(PoseGraphConfig())
    graph.add_pose(0, np.eye(4))
    with pytest.raises(MappingError):
        graph.add_pose(0, np.eye(4))
    with pytest.raises(MappingError):
        graph.add_between(0, 1, np.eye(4), np.eye(6) * 1e-2, FactorKind.ODOMETRY)
    with pytest.raises(MappingError):
        graph.estimate(7)
    with pytest.raises(MappingError):
        graph.add_prior(3, np.eye(4))
    graph.add_pose(1, np.eye(4))
    graph.add_between(0, 1, np.eye(4), np.eye(6) * 1e-2, FactorKind.ODOMETRY)
    with pytest.raises(MappingError):  # no prior: the system is not anchored
        graph.update()


def test_disconnected_pose_raises_mapping_error() -> None:
    graph = PoseGraph(PoseGraphConfig())
    graph.add_pose(0, np.eye(4))
    graph.add_prior(0, np.eye(4))
    for i in (1, 2):
        graph.add_pose(i, np.eye(4))
    graph.add_between(1, 2, np.eye(4), np.eye(6) * 1e-2, FactorKind.ODOMETRY)  # not tied to 0
    with pytest.raises(MappingError, match="ISAM2"):
        graph.update()


def test_failed_isam2_update_is_recovered_by_a_batch_resolve(caplog: pytest.LogCaptureFixture,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """An ISAM2 exception on one update (ill-conditioned factors) re-solves the full graph and restarts
    ISAM2 from it instead of ending the run; the estimate is then the same as an undisturbed graph's."""

    class FlakyISAM2(gtsam.ISAM2):
        fail_next = False

        def update(self, *args):
            if FlakyISAM2.fail_next:
                FlakyISAM2.fail_next = False
                raise RuntimeError("Indeterminant linear system detected while working near variable x5")
            return super().update(*args)

    monkeypatch.setattr(gtsam, "ISAM2", FlakyISAM2)
    gt = hexagon()
    ref = chain_graph(gt, PoseGraphConfig())
    graph = chain_graph(gt[:5], PoseGraphConfig())
    T45 = rel(gt[4], gt[5])
    ref.add_between(5, 0, rel(gt[5], gt[0]), np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
    FlakyISAM2.fail_next = True  # the next update fails inside ISAM2
    graph.add_pose(5, graph.estimate(4) @ T45)
    graph.add_between(4, 5, T45, np.diag(ODO_SIG**2), FactorKind.ODOMETRY)
    graph.add_between(5, 0, rel(gt[5], gt[0]), np.diag(LOOP_SIG**2), FactorKind.LOOP_CLOSURE)
    with caplog.at_level(logging.WARNING, logger="mapping"):
        graph.update()
    assert graph.recoveries == 1 and "re-solving the full graph" in caplog.text
    ref.update()
    np.testing.assert_allclose(graph.estimates(), ref.estimates(), atol=1e-6)
    # ISAM2 works again afterwards: a new pose is added incrementally
    graph.add_pose(6, graph.estimate(5) @ T45)
    graph.add_between(5, 6, T45, np.diag(ODO_SIG**2), FactorKind.ODOMETRY)
    graph.update()
    np.testing.assert_allclose(graph.estimate(6), graph.estimate(5) @ T45, atol=1e-9)


def _recorded_chain(config: PoseGraphConfig) -> tuple[PoseGraph, np.ndarray]:
    """The first 395 odometry factors of the learned front end on synthetic/08 (its relative poses and
    scaled covariances, tests/data/synthetic08_chain395.npz), added and updated frame by frame."""
    data = np.load(Path(__file__).parent / "data" / "synthetic08_chain395.npz")
    graph = PoseGraph(config)
    graph.add_pose(0, np.eye(4))
    graph.add_prior(0, np.eye(4))
    graph.update()
    chain = [np.eye(4)]
    for k, (T, cov) in enumerate(zip(data["T"], data["cov"]), start=1):
        chain.append(chain[-1] @ T)
        graph.add_pose(k, chain[-1])
        graph.add_between(k - 1, k, T, cov, FactorKind.ODOMETRY)
        graph.update()
    return graph, np.stack(chain)


def test_qr_factorisation_solves_the_chain_that_broke_cholesky() -> None:
    # With ISAM2's Cholesky this chain (Hessian condition ~7e13) is "indeterminate" at its last
    # factor, at zero error, and the batch re-solve cannot restart a Cholesky ISAM2 either.
    with pytest.raises(MappingError, match="Indeterminate"):
        _recorded_chain(PoseGraphConfig(factorization="cholesky"))
    graph, chain = _recorded_chain(PoseGraphConfig())  # QR, the default
    assert graph.recoveries == 0 and len(graph) == 396
    np.testing.assert_allclose(graph.estimates(), chain, atol=1e-6)  # a tree: the estimate is the chain


def test_measurement_error_in_degrees_metres_and_its_own_covariance() -> None:
    from scipy.spatial.transform import Rotation

    from mapping.measurement import measurement_error

    true = np.eye(4)
    true[:3, :3] = Rotation.from_euler("xyz", [3.0, -2.0, 40.0], degrees=True).as_matrix()
    true[:3, 3] = [12.0, -3.0, 0.5]
    cov = np.diag([0.01**2, 0.02**2, 0.005**2, 0.1**2, 0.2**2, 0.05**2])
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.01]).as_matrix()  # 0.01 rad about the sensor's z
    err = measurement_error(true @ turn, true, cov)
    assert err.rot_deg == pytest.approx(np.degrees(0.01), rel=1e-9)
    assert err.trans_m == pytest.approx(0.0, abs=1e-12)
    assert err.mahalanobis2 == pytest.approx((0.01 / 0.005) ** 2, rel=1e-9)  # z is the tight rotation axis
    shift = np.eye(4)
    shift[:3, 3] = [0.3, 0.0, 0.0]  # along the sensor's x
    err = measurement_error(true @ shift, true, cov)
    assert err.rot_deg == pytest.approx(0.0, abs=1e-9)
    assert err.trans_m == pytest.approx(0.3, rel=1e-9)
    assert err.mahalanobis2 == pytest.approx((0.3 / 0.1) ** 2, rel=1e-9)
    assert measurement_error(true, true, cov).mahalanobis2 == pytest.approx(0.0, abs=1e-18)


def test_loop_closures_keep_the_covariance_the_factor_uses() -> None:
    config = PoseGraphConfig()
    graph = PoseGraph(config)
    for i in range(3):
        graph.add_pose(i, np.eye(4))
    graph.add_prior(0, np.eye(4))
    huge = np.diag([1.0] * 3 + [100.0] * 3)  # beyond the clamp's maximum sigmas
    graph.add_between(2, 0, np.eye(4), huge, FactorKind.LOOP_CLOSURE, scale=2.0)
    closure, = graph.loop_closures()
    expected = np.diag([config.max_sigma_rot**2] * 3 + [config.max_sigma_trans**2] * 3) * 2.0
    np.testing.assert_allclose(closure.covariance, expected, rtol=1e-9)
    assert (closure.i, closure.j) == (2, 0)
