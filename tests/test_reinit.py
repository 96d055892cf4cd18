"""Re-initialisation where the prediction cannot be trusted (odom.reinit): a start at speed taken
at a low rate, a gap in mid-sequence, and the per-frame schedule of RIENet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from odom.config import load_config
from odom.datasets import FrameSelection, get_sequence
from odom.datasets.synthetic import SyntheticConfig
from odom.frontend import get_frontend
from odom.metrics import Trigger
from odom.pipeline import frame_view
from odom.trajectory import relative

WEIGHTS = Path(__file__).resolve().parents[1] / "registration" / "weights"


def _run(selection: FrameSelection, method: str, weights: str = "default", keyframes: bool = False,
         schedule: str = "every_frame", sweep: bool = True):
    """(per-step translation errors [m], end error [m], estimates, front end) of `method`."""
    cfg = load_config(None)
    cfg.odometry.reinit.sweep.enabled = sweep
    cfg.odometry.method = method
    cfg.odometry.rienet_weights = weights
    cfg.odometry.rienet_schedule = schedule
    cfg.odometry.keyframes.enabled = keyframes
    cfg.mapping.loop_closure.enabled = False
    fe = get_frontend(cfg)
    est = [fe.process(selection[k]) for k in range(len(selection))]
    gt, poses = selection.gt_poses, np.array([e.pose for e in est])
    steps = np.array([np.linalg.norm(relative(relative(gt[i], gt[i + 1]), relative(poses[i], poses[i + 1]))[:3, 3])
                      for i in range(len(est) - 1)])
    return steps, float(np.linalg.norm(relative(gt[-1], poses[-1])[:3, 3])), est, fe


@pytest.fixture(scope="module")
def fast_start_every_4th(tmp_path_factory) -> FrameSelection:
    """150 m at 15 m/s from the first scan, every 4th scan (2.5 Hz, 6 m apart)."""
    syn = SyntheticConfig(length_m=150, speed_min_mps=15, speed_max_mps=15, azimuth_steps=1000)
    seq = get_sequence("synthetic/fast15", synthetic_config=syn, cache_dir=tmp_path_factory.mktemp("cache"))
    return FrameSelection(seq, range(0, len(seq), 4))


@pytest.mark.slow
def test_a_start_at_speed_at_a_low_rate_recovers_where_kiss_icp_does_not(fast_start_every_4th) -> None:
    sel = fast_start_every_4th
    assert len(sel) == 26
    kiss, kiss_end, _, _ = _run(sel, "kiss-icp")
    # zero velocity to start with, and ICP never leaves it: each 6 m step is lost (5.96-6.09 m measured)
    assert np.median(kiss) > 5.5 and kiss_end > 100.0
    fpfh, fpfh_end, fpfh_est, _ = _run(sel, "kiss-icp+fpfh")
    assert fpfh.max() < 0.15 and fpfh_end < 1.0  # 0.10 m and 0.45 m measured
    assert [e.reinit for e in fpfh_est[1:4]] == [Trigger.START, Trigger.LOW_RATE, Trigger.LOW_RATE]
    # the speed sweep's arcs start ICP near the 6 m moves from the first scan on
    learned, learned_end, _, fe = _run(sel, "rienet", weights=str(WEIGHTS / "fast_teacher.pt"))
    assert learned.max() < 0.15 and learned_end < 1.0  # 0.09 m and 0.44 m measured
    assert fe.summary().reinitialisations.start == 1 and fe.summary().reinitialisations.low_rate == 2


@pytest.mark.slow
def test_without_the_speed_sweep_rienets_global_regime_loses_the_start(fast_start_every_4th) -> None:
    learned, learned_end, _, _ = _run(fast_start_every_4th, "rienet", weights=str(WEIGHTS / "fast_teacher.pt"), sweep=False)
    # RIENet's estimate from no guess does not reach the 6 m moves: the first steps are lost
    assert learned[:2].min() > 3.0 and learned_end > 5.0


@pytest.mark.slow
def test_a_start_at_speed_at_every_8th_scan_is_tracked(tmp_path_factory) -> None:
    """12 m between scans: beyond FPFH's and RIENet's global estimates' reach, within the sweep's."""
    syn = SyntheticConfig(length_m=150, speed_min_mps=15, speed_max_mps=15, azimuth_steps=1000)
    seq = get_sequence("synthetic/fast15", synthetic_config=syn, cache_dir=tmp_path_factory.mktemp("cache"))
    sel = FrameSelection(seq, range(0, len(seq), 8))
    kiss, kiss_end, _, _ = _run(sel, "kiss-icp")
    assert np.median(kiss) > 11.0 and kiss_end > 100.0  # 12.0 m a step, 135.5 m measured
    learned, learned_end, _, _ = _run(sel, "rienet")
    assert np.median(learned) < 0.1 and learned[:4].max() < 0.1 and learned_end < 30.0  # 0.048, 0.064, 25.0 m measured


@pytest.fixture(scope="module")
def gap_of_ten(tmp_path_factory) -> FrameSelection:
    """80 m at 8-12 m/s with frames 30-39 dropped: a ~10 m jump between two scans."""
    syn = SyntheticConfig(length_m=80, speed_min_mps=8, speed_max_mps=12, azimuth_steps=1000)
    seq = get_sequence("synthetic/gapped", synthetic_config=syn, cache_dir=tmp_path_factory.mktemp("cache"))
    return FrameSelection(seq, [i for i in range(len(seq)) if not 30 <= i < 40])


@pytest.mark.slow
@pytest.mark.parametrize("method", ["rienet", "kiss-icp+fpfh"])
def test_a_gap_triggers_reinitialisation_and_the_pose_after_it_holds(gap_of_ten, method: str) -> None:
    steps, _, est, _ = _run(gap_of_ten, method)
    assert (30, Trigger.GAP) in [(e.index, e.reinit) for e in est]
    assert steps[29] < 0.1  # the step across the gap: 0.027-0.029 m measured
    assert np.delete(steps, 29).max() < 0.25  # and every other step (0.17 m measured)


@pytest.mark.slow
def test_kiss_icp_alone_loses_the_gap(gap_of_ten) -> None:
    steps, _, _, _ = _run(gap_of_ten, "kiss-icp")
    assert steps[29] > 5.0  # 8.6 m measured: one period's motion predicted across ten


@pytest.mark.parametrize("schedule", ["triggers", "every_frame"])
def test_the_schedule_runs_rienet_on_triggers_and_keyframes_only(tmp_path: Path, schedule: str) -> None:
    syn = SyntheticConfig(length_m=40, speed_min_mps=8, speed_max_mps=10, azimuth_steps=1000)
    seq = get_sequence("synthetic/sched", synthetic_config=syn, cache_dir=tmp_path / "cache")
    cfg = load_config(None)
    cfg.odometry.rienet_schedule = schedule
    cfg.odometry.reinit.global_fit_m = None  # the start's global pass runs (at 10 Hz it is skipped where ICP fits)
    cfg.mapping.loop_closure.enabled = False
    fe = get_frontend(cfg)
    calls: list[int] = []
    register = fe.registrar.register
    fe.registrar.register = lambda *a, **k: (calls.append(frame), register(*a, **k))[1]
    prepared: list[int] = []  # the frames whose scan got RIENet's input
    prepare = fe.registrar.prepare
    fe.registrar.prepare = lambda *a, **k: (prepared.append(frame), prepare(*a, **k))[1]
    est = []
    for frame in range(len(seq)):
        est.append(fe.process(seq[frame]))
    triggered = {e.index for e in est if e.reinit is not None}
    keyframes = {e.index for e in est if e.is_keyframe} - {0}
    assert triggered == {1} and len(keyframes) >= 5
    if schedule == "triggers":
        assert set(calls) == triggered | keyframes
        assert len(calls) == len(triggered) + len(keyframes)  # one RIENet pass each
        # RIENet's input only where it runs (the others' fit covariance is odom.fit_covariance's); once each
        assert sorted(prepared) == sorted({0, 1} | keyframes)
        # the inlier map shown live: the re-initialisation's match, and each keyframe's against the one before
        assert {e.index for e in est if e.inlier_weights is not None} == triggered | keyframes
        starts = sorted({0} | keyframes)
        for e in est:
            if e.index in keyframes - triggered:  # matched against the keyframe before it, whose frame holds the targets
                assert e.pseudo_target_frame == max(k for k in starts if k < e.index)
                assert e.inlier_points.shape == e.pseudo_targets.shape == (len(e.inlier_weights), 3)
        online = [e.pose for e in est]
        k = min(keyframes - triggered)
        assert frame_view(est[k], online, None).pseudo_target_pose is online[est[k].pseudo_target_frame]
        assert est[1].pseudo_target_frame is None  # the re-initialisation matched the previous scan
    else:
        assert set(range(1, len(seq))) <= set(calls)  # every frame after the first
        assert len(calls) > len(seq)  # and the keyframe matches besides
        assert prepared == list(range(len(seq)))


class _ScriptedIcp:
    """A stand-in for kiss-icp's ICP on its local map that lands on one pose (4, 4) from any start."""

    def __init__(self, lands_at: np.ndarray) -> None:
        self.lands_at = lands_at

    def align(self, source: np.ndarray, initial_guess: np.ndarray, max_iterations: int | None = None) -> np.ndarray:
        return self.lands_at.copy()


class _FixedGlobal:
    def __init__(self, T: np.ndarray) -> None:
        self.T = T
        self.calls = 0

    def estimate(self, scan) -> np.ndarray:
        self.calls += 1
        return self.T


def _street(truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(current, previous) (n, 3) sensor-frame scans of a walled street with poles, the current one
    taken at T_{j-1, j} = truth."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-30.0, 30.0, 3000)
    walls = np.stack([x, np.where(rng.random(3000) < 0.5, -6.0, 6.0), rng.uniform(0.0, 4.0, 3000)], axis=1)
    poles = np.stack([np.repeat(np.arange(-25.0, 26.0, 5.0), 40), np.full(440, 3.0),
                      np.tile(np.linspace(0.0, 4.0, 40), 11)], axis=1)
    previous = np.concatenate([walls, poles])  # (k, 3) the previous scan, its sensor frame
    return previous @ truth[:3, :3] - truth[:3, 3] @ truth[:3, :3], previous  # the same scene from the new pose


def _gap_reinit(icp_lands_at: np.ndarray, prediction: np.ndarray, bounded: bool):
    """A gap re-initialisation of a walled street scan moved 2 m forward, with a scripted ICP."""
    from odom.reinit import Reinitialiser, ScanPair

    truth = _translation(2.0, 0.0)  # T_{j-1, j}
    current, previous = _street(truth)
    cfg = load_config(None)
    bounds = cfg.odometry.fallback if bounded else None
    global_ = _FixedGlobal(_translation(0.0, 9.0))
    reinit = Reinitialiser(cfg.odometry.reinit, _ScriptedIcp(icp_lands_at), global_, bounds)
    return reinit.run(Trigger.GAP, np.eye(4), prediction, ScanPair(current, current, previous)), truth


def _translation(x: float, y: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, 3] = (x, y)
    return T


def test_a_gap_keeps_the_prediction_where_its_icp_leaves_the_bounds_for_no_better_fit() -> None:
    """ICP from a right prediction diverges 3 m along the street (a degenerate scene): held to the
    motion model's bounds, the prediction itself is kept, unbounded the diverged ICP."""
    held, truth = _gap_reinit(_translation(5.0, 0.0), _translation(2.0, 0.0), bounded=True)
    assert held.best.name == "motion_model"
    np.testing.assert_allclose(held.best.pose, truth, atol=1e-12)
    assert held.best.fit_m < 0.01
    free, _ = _gap_reinit(_translation(5.0, 0.0), _translation(2.0, 0.0), bounded=False)
    assert free.best.name == "prediction"
    assert abs(free.best.pose[0, 3] - 5.0) < 1e-12


def test_a_gap_keeps_icp_beyond_the_bounds_where_it_fits_clearly_better() -> None:
    """A prediction 3 m short whose ICP reaches the true motion: the scan's evidence stands."""
    out, truth = _gap_reinit(_translation(2.0, 0.0), _translation(-1.0, 0.0), bounded=True)
    assert out.best.name == "prediction"
    np.testing.assert_allclose(out.best.pose, truth, atol=1e-12)


@pytest.mark.parametrize("interval_s, icp_off_m, global_fit_m, runs", [
    (0.1, 0.0, 0.5, False),  # 10 Hz, ICP from the prediction fits: the global pass is skipped
    (0.1, 1.5, 0.5, True),  # 10 Hz, no hypothesis fits within 0.5 m
    (0.1, 0.0, None, True),  # the global pass on every re-initialisation
    (0.4, 0.0, 0.5, True),  # a low rate: always
    (None, 0.0, 0.5, True),  # an unknown interval: always
])
def test_the_global_registration_runs_only_where_no_hypothesis_fits(interval_s, icp_off_m, global_fit_m,
                                                                     runs: bool) -> None:
    from odom.reinit import Reinitialiser, ScanPair

    truth = _translation(1.0, 0.0)
    current, previous = _street(truth)
    cfg = load_config(None)
    cfg.odometry.reinit.global_fit_m = global_fit_m
    cfg.odometry.reinit.sweep.enabled = False
    global_ = _FixedGlobal(_translation(0.0, 9.0))
    reinit = Reinitialiser(cfg.odometry.reinit, _ScriptedIcp(_translation(1.0, icp_off_m)), global_)
    out = reinit.run(Trigger.START, np.eye(4), np.eye(4), ScanPair(current, current, previous, interval_s=interval_s))
    assert out.ran_global is runs and global_.calls == int(runs)
    assert (out.global_ms > 0.0) is runs  # its wall time, timed only where it ran
    assert ("global" in [h.name for h in out.hypotheses]) is runs
    assert out.best.fit_m == pytest.approx(0.0, abs=1e-9) if icp_off_m == 0.0 else out.best.fit_m > 0.5


class _StubRegistrar:
    """Registrar.register's stand-in: a fixed transform with the given consensus inlier count."""

    def __init__(self, inliers: int | None) -> None:
        from types import SimpleNamespace

        self.result = SimpleNamespace(transform=_translation(4.0, 0.0), consensus_inliers=inliers)

    def register(self, source, target):
        return self.result


@pytest.mark.parametrize("inliers, kept", [(24, False), (25, True), (260, True), (0, False), (None, True)])
def test_a_weak_consensus_is_no_global_hypothesis(inliers: int | None, kept: bool) -> None:
    """RIENet's global estimate from a consensus of fewer than min_consensus_inliers inliers (0: none
    fitted) is refused; the SVD's (None: no consensus ran) always stands as a hypothesis."""
    from types import SimpleNamespace

    from odom.reinit import Reinitialiser, RienetGlobal, ScanPair

    cfg = load_config(None)
    assert cfg.odometry.reinit.min_consensus_inliers == 25
    global_ = RienetGlobal(_StubRegistrar(inliers), cfg.odometry.reinit.min_consensus_inliers)
    scan = SimpleNamespace(current=None, previous=None)
    assert (global_.estimate(scan) is not None) is kept
    truth = _translation(1.0, 0.0)
    current, previous = _street(truth)
    cfg.odometry.reinit.sweep.enabled = False
    cfg.odometry.reinit.global_fit_m = None  # the global registration on every re-initialisation
    reinit = Reinitialiser(cfg.odometry.reinit, _ScriptedIcp(_translation(1.0, 1.5)), global_)
    prepared = SimpleNamespace(get=lambda: None)  # the stub registrar reads no RIENet input
    pair = ScanPair(current, current, previous, prepared, prepared, interval_s=0.1)
    out = reinit.run(Trigger.START, np.eye(4), np.eye(4), pair)
    assert out.ran_global and out.refused_global is not kept
    assert ("global" in [h.name for h in out.hypotheses]) is kept


def test_refused_global_estimates_are_counted() -> None:
    from odom.metrics import ReinitCounts

    counts = ReinitCounts()
    counts.add(Trigger.START, kept_global=False, ran_global=True, global_ms=10.0, refused_global=True)
    counts.add(Trigger.LOW_RATE, kept_global=True, ran_global=True, global_ms=30.0)
    assert (counts.global_runs, counts.global_refused, counts.kept_global, counts.ms_per_global_run) == (2, 1, 1, 20.0)
    assert counts.summary() == "start 1, low_rate 1 (global kept 1, refused 1)"
    counts.global_refused = 0
    assert counts.summary() == "start 1, low_rate 1 (global kept 1)"  # as without the gate


class _RecordingIcp(_ScriptedIcp):
    """The scripted ICP, recording each call's iteration limit."""

    def __init__(self, lands_at: np.ndarray) -> None:
        super().__init__(lands_at)
        self.limits: list[int | None] = []

    def align(self, source: np.ndarray, initial_guess: np.ndarray, max_iterations: int | None = None) -> np.ndarray:
        self.limits.append(max_iterations)
        return super().align(source, initial_guess, max_iterations)


@pytest.mark.parametrize("trigger, interval_s, sweep, limit", [
    (Trigger.START, 0.4, True, 10),  # a start at a low rate: the sweep's arcs, every hypothesis at 10
    (Trigger.LOW_RATE, 0.8, True, 10),
    (Trigger.START, 0.1, True, 30),  # 10 Hz: no sweep
    (Trigger.GAP, 0.4, True, 30),  # a gap: no arcs
    (Trigger.START, 0.4, False, 30),  # the sweep off
])
def test_the_sweeps_hypotheses_stop_after_fewer_icp_iterations(trigger, interval_s, sweep: bool, limit: int) -> None:
    """Where the speed sweep adds its arcs, every hypothesis's ICP stops after
    reinit.sweep_hypothesis_icp_iterations, elsewhere after hypothesis_icp_iterations; the winner's
    runs on to convergence (no limit) either way."""
    from odom.reinit import Reinitialiser, ScanPair

    truth = _translation(4.0, 0.0)
    current, previous = _street(truth)
    cfg = load_config(None)
    cfg.odometry.reinit.sweep.enabled = sweep
    icp = _RecordingIcp(truth)
    reinit = Reinitialiser(cfg.odometry.reinit, icp, _FixedGlobal(_translation(0.0, 9.0)))
    out = reinit.run(trigger, np.eye(4), np.eye(4), ScanPair(current, current, previous, interval_s=interval_s))
    assert (cfg.odometry.reinit.sweep_hypothesis_icp_iterations, cfg.odometry.reinit.hypothesis_icp_iterations) == (10, 30)
    assert len(icp.limits) == len(out.hypotheses) + 1 and icp.limits[:-1] == [limit] * len(out.hypotheses)
    assert icp.limits[-1] is None  # the winner's convergence
    assert ("sweep" in [h.name for h in out.hypotheses]) is (limit == 10)


def test_a_10_hz_start_skips_the_global_pass_and_keeps_the_same_trajectory(tmp_path: Path) -> None:
    """Where ICP from zero motion fits at the start, the global estimate could not have won: the
    trajectory is the one with the global pass, without RIENet running on the start frame."""
    syn = SyntheticConfig(length_m=30, speed_min_mps=8, speed_max_mps=10, azimuth_steps=1000)
    seq = get_sequence("synthetic/sched", synthetic_config=syn, cache_dir=tmp_path / "cache")
    runs = {}
    for limit in (0.5, None):
        cfg = load_config(None)
        cfg.odometry.rienet_schedule = "triggers"
        cfg.odometry.keyframes.enabled = False
        cfg.odometry.reinit.global_fit_m = limit
        cfg.mapping.loop_closure.enabled = False
        fe = get_frontend(cfg)
        calls: list[int] = []
        register = fe.registrar.register
        fe.registrar.register = lambda *a, **k: (calls.append(1), register(*a, **k))[1]
        est = [fe.process(seq[k]) for k in range(len(seq))]
        runs[limit] = (np.array([e.pose for e in est]), len(calls), fe.summary().reinitialisations)
    (lazy, lazy_calls, lazy_counts), (full, full_calls, full_counts) = runs[0.5], runs[None]
    assert lazy_counts.start == full_counts.start == 1
    assert (lazy_counts.global_runs, full_counts.global_runs) == (0, 1)
    assert lazy_counts.ms_per_global_run is None and full_counts.ms_per_global_run == full_counts.global_ms > 0.0
    assert (lazy_calls, full_calls) == (0, 1)
    np.testing.assert_allclose(lazy, full, atol=1e-9)
