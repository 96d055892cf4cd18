"""The learned pipeline end to end: KITTI 01 for every method, a garbage scan, loop closure."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import start_at_speed
from odom.frontend import FrontendSummary
from odom.trajectory import read_kitti_poses

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "run_sequence.py"


def run_tool(*args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, str(TOOL), *args, "--no-progress"], capture_output=True, text=True,
                          timeout=1800, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def kiss_and_rienet(tmp_path: Path, *args: str) -> tuple[dict, dict, Path]:
    """(kiss-icp's metrics, rienet's metrics, rienet's results folder) of run_sequence with `args`."""
    outs = {}
    for method in ("kiss-icp", "rienet"):
        outs[method] = tmp_path / method
        run_tool(*args, "--method", method, "--output", str(outs[method]))
    return metrics(outs["kiss-icp"]), metrics(outs["rienet"]), outs["rienet"]


@pytest.fixture(scope="module")
def kitti_runs(kitti_root: Path, tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("kitti01")
    outs = {}
    for method in ("kiss-icp", "rienet", "rienet-only"):
        outs[method] = base / method
        run_tool("kitti/01", "--data-root", str(kitti_root), "--method", method, "--output", str(outs[method]))
    return outs


def test_every_method_writes_its_outputs(kitti_runs: dict[str, Path]) -> None:
    for method, out in kitti_runs.items():
        for name in ("poses_kitti.txt", "poses_tum.txt", "metrics.json", "config.yaml", "report.md",
                     "trajectory.png", "errors.png", "inliers.png"):
            assert (out / name).is_file(), f"{method}: {name}"
        assert read_kitti_poses(out / "poses_kitti.txt").shape == (40, 4, 4)
        assert metrics(out)["method"] == method
    for method in ("rienet", "rienet-only"):
        m = metrics(kitti_runs[method])
        assert m["keyframes"] >= 1 and 0.0 < m["mean_inlier_weight"] <= 1.0
        assert 0 <= m["fallbacks"] <= 39 and m["loop_closures"] == 0
        assert (kitti_runs[method] / "map.ply").is_file()
    # 39 m of driving with keyframes every 4 m (or on an inlier-ratio drop).
    assert metrics(kitti_runs["rienet"])["keyframes"] >= 8
    # No frame-to-keyframe estimate fits clearly better than the odometry here (measured: 0 of 10),
    # so none enters the graph; kiss-icp keeps no graph.
    assert metrics(kitti_runs["rienet"])["keyframe_factors"] == 0
    assert metrics(kitti_runs["kiss-icp"])["keyframe_factors"] is None
    # every 1 m step is within the motion model's bounds, the first (1.3 m from zero motion) too
    assert metrics(kitti_runs["rienet"])["icp_beyond_motion_model"] == 0
    for method, out in kitti_runs.items():
        m = metrics(out)
        assert sum(m["fallback_reasons"].values()) == m["fallbacks"], method
    assert metrics(kitti_runs["kiss-icp"])["fallbacks"] == 0  # its only fallback is an unusable scan
    # The default schedule (triggers) runs RIENet frame to frame only on re-initialisations: here the
    # start alone, where ICP from zero motion fits. ICP from the prediction stands on every other frame,
    # none beyond the motion model's bounds, so there is no fallback of any kind (the
    # every-frame tests below check the fallbacks of RIENet's own estimate).
    ours = metrics(kitti_runs["rienet"])
    assert ours["fallbacks"] == 0 and set(ours["fallback_reasons"].values()) == {0}
    assert ours["reinitialisations"]["start"] == 1 and ours["reinitialisations"]["global_runs"] == 0
    assert sum(ours["reinitialisations"][k] for k in ("low_rate", "gap", "icp_health")) == 0
    assert metrics(kitti_runs["rienet-only"])["icp_beyond_motion_model"] is None
    # ICP's corrections to the prediction stay below 0.1 m from frame 9 on (measured: 0.144 m at
    # frame 8, then 0.051-0.072 m), so the start settles after 14 frames; kiss-icp keeps no factors.
    assert metrics(kitti_runs["rienet"])["startup_frames"] == 14
    assert metrics(kitti_runs["kiss-icp"])["startup_frames"] is None
    # Every odometry factor against the ground truth. Measured: mean Mahalanobis^2 4.08 (6 when
    # calibrated), NEES 0.48 (rotation) and 0.21 (translation), 0.087 over the 14 start-up factors.
    rows = (kitti_runs["rienet"] / "odometry_factors.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(1, 40))
    assert sum(int(r.split(",")[3]) for r in rows) == 14
    errors = metrics(kitti_runs["rienet"])["odometry_factor_errors"]
    assert errors["count"] == 39 and errors["startup_count"] == 14
    assert 2.5 < errors["mean_mahalanobis2"] < 9.0
    assert errors["translation_nees"] < 0.5 and errors["startup_translation_nees"] < 0.2
    assert metrics(kitti_runs["kiss-icp"])["odometry_factor_errors"] is None
    assert not (kitti_runs["kiss-icp"] / "odometry_factors.csv").exists()


def test_rienet_reinitialises_its_kitti01_start_and_keeps_kiss_icp_accuracy(kitti_runs: dict[str, Path]) -> None:
    kiss, ours = metrics(kitti_runs["kiss-icp"]), metrics(kitti_runs["rienet"])
    # What RIENet adds at full rate: the start (a zero-velocity prediction) is re-initialised, with
    # its global estimate among the hypotheses. Here zero motion fits best (KITTI 01 moves ~1 m a
    # frame, within ICP's reach), so the global estimate is not kept; the low-rate runs
    # (test_rienet_tracks_kitti01_at_every_second_frame, tests/test_reinit.py) are where it counts.
    reinit = ours["reinitialisations"]
    assert reinit["start"] == 1 and reinit["kept_global"] == 0
    assert reinit["low_rate"] == reinit["gap"] == 0  # 10 Hz, no frame missing
    # and per-frame RPE no worse than kiss-icp's in the same run (measured 0.047733 deg / 3.8209 cm both)
    assert ours["rpe_rot_deg"] <= kiss["rpe_rot_deg"] * (1 + 1e-9)
    assert ours["rpe_trans_m"] <= kiss["rpe_trans_m"] * (1 + 1e-9)
    assert ours["ate_rmse_m"] < 0.05


def test_rienet_tracks_kitti01_at_every_second_frame(kitti_root: Path, tmp_path: Path) -> None:
    # 2 m per frame from a zero-motion first prediction, with the frames' real timestamps. Measured:
    # rienet 0.0612 deg / 3.31 cm, ATE 0.042 m (its start from one of the speed sweep's arcs, an ICP
    # noise draw of its own: kiss-icp+fpfh 0.0608 deg / 3.32 cm); kiss-icp 0.0634 deg / 3.24 cm.
    # Without ICP beyond the motion bounds standing on its fit: 4.67 deg / 1.98 m per frame, ATE 10.6 m.
    kiss, ours, out = kiss_and_rienet(tmp_path, "kitti/01", "--data-root", str(kitti_root), "--frames", "0:40:2")
    assert ours["frames"] == kiss["frames"] == 20
    assert read_kitti_poses(out / "gt_poses_kitti.txt").shape == (20, 4, 4)
    assert ours["rpe_rot_deg"] <= kiss["rpe_rot_deg"] * 1.05 and ours["rpe_trans_m"] <= kiss["rpe_trans_m"] * 1.05
    assert ours["ate_rmse_m"] < 0.06
    # the start is re-initialised: the first motion, and the next two at this 5 Hz rate
    assert ours["reinitialisations"]["start"] == 1 and ours["reinitialisations"]["low_rate"] == 2
    assert kiss["icp_beyond_motion_model"] is None


def test_rienet_tracks_kitti01_at_every_eighth_frame_where_kiss_icp_is_lost(kitti_root: Path, tmp_path: Path) -> None:
    # ~8 m and ~21 deg of turn between scans (1.25 Hz). Measured: kiss-icp 8.97 deg / 4.83 m per
    # motion, ATE 6.05 m; rienet 0.0876 deg / 6.45 cm, ATE 0.036 m, its start re-initialised from
    # the speed sweep's arcs (odom.speed_sweep). Without the sweep rienet was kiss-icp's, lost.
    kiss, ours, _ = kiss_and_rienet(tmp_path, "kitti/01", "--data-root", str(kitti_root), "--frames", "0:40:8")
    assert ours["frames"] == kiss["frames"] == 5
    assert kiss["rpe_trans_m"] > 3.0
    assert ours["rpe_trans_m"] < 0.08 and ours["rpe_rot_deg"] < 0.12 and ours["ate_rmse_m"] < 0.06


def test_rienet_only_tracks_kitti01_with_guided_matching(kitti_runs: dict[str, Path]) -> None:
    m = metrics(kitti_runs["rienet-only"])
    # Measured 2026-12-14: RPE 0.253 deg / 9.5 cm per frame, ATE 0.448 m, 29 motion-model frames.
    # With dense matching every estimate was rejected: RPE 0.995 m, ATE 10.8 m (zero velocity kept).
    assert m["rpe_trans_m"] < 0.13 and m["rpe_rot_deg"] < 0.35
    assert m["ate_rmse_m"] < 0.6
    assert m["fallbacks"] < 39  # RIENet's estimate was used on some frames


def _odometry_only_frontend(kitti_root: Path, refine: bool = True, interval_aware: bool = True, startup: bool = True,
                            **fallback):
    """(learned front end without keyframes, loop closure or motion prior, so that its graph is the
    odometry chain; KITTI 01) with `fallback` config overrides, on the every-frame schedule: RIENet's
    frame-to-frame estimate and its checks run on each frame."""
    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.learned import LearnedFrontend

    cfg = load_config(None)
    cfg.odometry.refine = refine
    cfg.odometry.interval_aware_prediction = interval_aware
    cfg.odometry.startup.enabled = startup
    cfg.odometry.rienet_schedule = "every_frame"
    for key, value in fallback.items():
        setattr(cfg.odometry.fallback, key, value)
    cfg.odometry.keyframes.enabled = False
    cfg.mapping.loop_closure.enabled = False
    cfg.mapping.pose_graph.motion_prior.enabled = False
    cfg.odometry.reinit.enabled = False  # the fallback path alone (re-initialisation: test_reinit.py)
    return LearnedFrontend(cfg), get_sequence("kitti/01", kitti_root)


def _first_ten_frames(kitti_root: Path, **fallback) -> tuple[np.ndarray, FrontendSummary]:
    """Optimised poses and summary of the odometry-only learned front end on KITTI 01 frames 0-9."""
    fe, seq = _odometry_only_frontend(kitti_root, **fallback)
    for k in range(10):
        fe.process(seq[k])
    return fe.finalize(), fe.summary()


def _kiss_icp_first_ten_frames(kitti_root: Path) -> np.ndarray:
    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.frontend import KissIcpFrontend

    seq = get_sequence("kitti/01", kitti_root)
    kiss = KissIcpFrontend(load_config(None))
    for k in range(10):
        kiss.process(seq[k])
    return kiss.finalize()


def test_the_fit_check_decides_when_rienet_replaces_the_prediction(kitti_root: Path) -> None:
    # RIENet would need a 1e9 times better fit: ICP always starts from the prediction
    # (every accepted estimate seeding ICP, so that the check alone decides)
    never, never_summary = _first_ten_frames(kitti_root, better_fit_ratio=1e-9, seed_icp_beyond_thresholds=None)
    assert never_summary.fallbacks == 9 == never_summary.fallback_reasons.no_better_fit
    np.testing.assert_allclose(never, _kiss_icp_first_ten_frames(kitti_root), atol=1e-6)  # then the chain is kiss-icp's
    default, default_summary = _first_ten_frames(kitti_root, better_fit_ratio=0.8, seed_icp_beyond_thresholds=None)
    # the prediction of frame 1 is zero motion: RIENet fits ~1.3 m of driving far better
    assert default_summary.fallbacks < 9
    assert np.abs(default - never).max() > 1e-7  # and ICP started from it


def test_the_seeding_gate_starts_icp_from_rienet_only_beyond_kiss_icps_threshold(kitti_root: Path) -> None:
    always, always_summary = _first_ten_frames(kitti_root, seed_icp_beyond_thresholds=None)
    gated, gated_summary = _first_ten_frames(kitti_root, seed_icp_beyond_thresholds=1.0)
    default, default_summary = _first_ten_frames(kitti_root)  # 3 thresholds
    never, never_summary = _first_ten_frames(kitti_root, seed_icp_beyond_thresholds=1e9)
    fallbacks = always_summary.fallbacks
    # the same RIENet estimates pass the checks in every run (measured: 7 fallbacks of 9)
    assert fallbacks == gated_summary.fallbacks == default_summary.fallbacks == never_summary.fallbacks < 9
    # Without the gate every estimate that passes the checks seeds ICP: the 2 kept ones and one that
    # ICP then moved too far (a fallback). At 1.0 only frame 1's, whose prediction is zero motion
    # while the car drove 1.3 m and turned 1.5 deg (1.53 of kiss-icp's initial 2 m thresholds).
    assert always_summary.icp_seeded_by_rienet == 9 - fallbacks + 1
    assert gated_summary.icp_seeded_by_rienet == 1
    assert default_summary.icp_seeded_by_rienet == never_summary.icp_seeded_by_rienet == 0
    kiss = _kiss_icp_first_ten_frames(kitti_root)
    np.testing.assert_allclose(never, kiss, atol=1e-6)  # no seed: kiss-icp's chain
    np.testing.assert_allclose(default, kiss, atol=1e-6)
    assert np.abs(gated - never).max() > 1e-7 and np.abs(always - gated).max() > 1e-7


def test_the_seeding_gate_is_kiss_icps_model_error_in_thresholds(kitti_root: Path) -> None:
    fe, seq = _odometry_only_frontend(kitti_root)
    for k in range(3):
        fe.process(seq[k])
    sigma = fe.kiss.threshold
    assert sigma > 0.1  # measured 3.40 m after the start
    predicted = np.eye(4)
    predicted[:3, 3] = [1.0, 0.02, 0.0]
    for along, departs in ((2.9, False), (3.1, True)):
        estimate = predicted.copy()
        estimate[:3, 3] += along * sigma * np.array([0.6, 0.8, 0.0])  # a unit direction
        assert fe.frame_to_frame.departs_from_prediction(estimate, predicted) is departs
    # a rotation counts by the chord it sweeps at max range
    max_range = fe.kiss.config.data.max_range
    for chords, departs in ((2.9, False), (3.1, True)):
        a = 2 * np.arcsin(chords * sigma / (2 * max_range))
        turned = predicted.copy()
        turned[:3, :3] = [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
        assert fe.kiss.model_error(np.linalg.inv(predicted) @ turned) == pytest.approx(chords * sigma, rel=1e-9)
        assert fe.frame_to_frame.departs_from_prediction(turned, predicted) is departs


def test_icp_beyond_the_bounds_stands_only_where_the_scan_fits_it(kitti_root: Path) -> None:
    from odom.trajectory import relative

    fe, seq = _odometry_only_frontend(kitti_root)
    for k in range(3):
        fe.process(seq[k])  # the previous scan is now frame 2
    true_rel = relative(seq.gt_poses[2], seq.gt_poses[3])  # ~1 m forward
    scan = fe.registrar.prepare(seq[3].points)
    noise = np.random.default_rng(0).uniform(-40, 40, (30000, 3))
    garbage = fe.registrar.prepare(noise)
    assert fe.frame_to_frame.fits_better(true_rel, np.eye(4), scan, fe._prev.get())  # the true motion against a zero-motion guess
    assert not fe.frame_to_frame.fits_better(np.eye(4), true_rel, scan, fe._prev.get())  # and not the other way round
    assert not fe.frame_to_frame.fits_better(true_rel, np.eye(4), garbage, fe._prev.get())  # uniform noise fits neither
    fe.config.odometry.fallback.icp_beyond_bounds_fit_ratio = None
    assert not fe.frame_to_frame.fits_better(true_rel, np.eye(4), scan, fe._prev.get())  # switched off


def test_the_odometry_chain_stays_on_so3(kitti_root: Path) -> None:
    """synthetic/08 rienet-only crashed at frame 121 on a singular rotation: the chain composes with
    rigid inverses (R^T), which double a rotation's deviation from SO(3) every motion-model frame."""
    # rienet-only, with the motion model on every frame
    fe, seq = _odometry_only_frontend(kitti_root, refine=False, better_fit_ratio=1e-9)
    for k in range(3):
        fe.process(seq[k])
    seeded = fe.backend.odom[-1].copy()
    seeded[:3, :3] *= 1 + 1e-7  # off SO(3) by 2e-7, as a composed float32 estimate can be
    fe.backend.odom[-1] = seeded
    estimates = [fe.process(seq[k]).pose for k in range(3, 15)]

    def off_so3(T: np.ndarray) -> float:
        return float(np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max())

    # without the projection: 2e-7 * 2^12 = 8e-4 after these 12 frames
    assert max(off_so3(T) for T in fe.backend.odom[3:]) < 1e-12
    assert max(off_so3(T) for T in estimates) < 1e-9
    assert max(off_so3(T) for T in fe.finalize()) < 1e-9


def _short_synthetic(tmp: Path, name: str, yaml_extra: str = "") -> Path:
    cfg = tmp / f"{name}.yaml"
    # correct_kitti_scan off: the copy below is synthetic data in the KITTI layout, not a real HDL-64E.
    cfg.write_text(f"data:\n  cache_dir: {tmp / 'cache'}\n  correct_kitti_scan: false\n  synthetic:\n    length_m: 50\n    azimuth_steps: 1000\n"
                   + yaml_extra)
    return cfg


def test_garbage_scan_midway_falls_back(tmp_path: Path) -> None:
    cfg = _short_synthetic(tmp_path, "g")
    first = tmp_path / "first"
    run_tool("synthetic/garbage", "--config", str(cfg), "--frames", "0:2", "--method", "kiss-icp",
             "--output", str(first))
    (cached,) = (tmp_path / "cache" / "synthetic").glob("garbage-*")  # the settings' own cache folder
    seq_dir = cached / "sequences" / "garbage"
    # A copy in the KITTI layout with scan 20 replaced by uniform noise (a valid file, garbage content).
    root = tmp_path / "kitti"
    shutil.copytree(seq_dir, root / "sequences" / "00")
    (root / "poses").mkdir()
    shutil.copy(cached / "poses" / "garbage.txt", root / "poses" / "00.txt")
    noise = np.random.default_rng(0).uniform(-40, 40, (30000, 4)).astype(np.float32)
    noise.tofile(root / "sequences" / "00" / "velodyne" / "000020.bin")
    out = tmp_path / "out"
    run_tool("kitti/00", "--data-root", str(root), "--frames", "0:40", "--config", str(cfg), "--output", str(out))
    m = metrics(out)
    assert m["frames"] == 40
    assert m["fallbacks"] >= 1
    assert sum(m["fallback_reasons"].values()) == m["fallbacks"]
    assert m["fallbacks"] > m["fallback_reasons"]["no_better_fit"]  # the noise scan failed a check
    assert m["rpe_trans_m"] < 0.15 and m["rpe_rot_deg"] < 0.5


def _end_error(out: Path) -> float:
    est = read_kitti_poses(out / "poses_kitti.txt")
    gt = read_kitti_poses(out / "gt_poses_kitti.txt")
    return float(np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3]))


LOOP_MAX_TRANS_M, LOOP_MAX_ROT_DEG = 0.07, 0.2  # measured: 11 closures, at most 0.047 m and 0.114 deg


@pytest.mark.slow
def test_loop_closure_lowers_the_end_error(tmp_path: Path) -> None:
    # A ~350 m circuit that drives past its start again (the smallest loop the generator builds),
    # seen by a sparse 16-beam sensor so that odometry drifts by metres and closures matter.
    cfg = tmp_path / "loop.yaml"
    cfg.write_text(
        f"data:\n  cache_dir: {tmp_path / 'cache'}\n  synthetic:\n    length_m: 350\n    corner_length_m: 25\n"
        "    speed_min_mps: 9\n    speed_max_mps: 15\n    azimuth_steps: 1000\n    beams: 16\n"
    )
    with_lc, without = tmp_path / "lc", tmp_path / "no-lc"
    run_tool("synthetic/loop", "--config", str(cfg), "--output", str(with_lc))
    run_tool("synthetic/loop", "--config", str(cfg), "--no-loop-closure", "--output", str(without))
    m_lc, m_no = metrics(with_lc), metrics(without)
    assert m_lc["loop_closures"] >= 1 and m_no["loop_closures"] == 0
    assert _end_error(with_lc) < 0.7 * _end_error(without)
    assert m_lc["ate_rmse_m"] < m_no["ate_rmse_m"]
    # every closure is listed and scored against the ground truth
    header, *rows = (with_lc / "loop_closures.csv").read_text().splitlines()
    column = header.split(",").index("err_trans_m")
    errors = m_lc["loop_closure_errors"]
    assert len(rows) == m_lc["loop_closures"] == errors["count"]
    assert max(float(r.split(",")[column]) for r in rows) == pytest.approx(errors["max_trans_m"], rel=1e-4)
    assert errors["max_trans_m"] < LOOP_MAX_TRANS_M and errors["max_rot_deg"] < LOOP_MAX_ROT_DEG
    assert (without / "loop_closures.csv").read_text().splitlines()[1:] == [] and m_no["loop_closure_errors"] is None


def with_loops(frontend, cls):
    """`frontend` with its loop closer replaced by an instance of `cls` (a LoopCloser subclass)."""
    kf = frontend.keyframes
    frontend.loops = cls(frontend.config, frontend.registrar, frontend.kiss, frontend.backend, kf, kf.detector)
    return frontend


@pytest.mark.slow
def test_loop_closure_recovers_from_a_wrong_learned_estimate(tmp_path: Path) -> None:
    """Every loop candidate's RIENet estimate is moved 2.5 m and 8 deg off. ICP started from it
    converges back to the odometry guess: with loop_closure.guess_consensus the closures are
    still accepted, each within a few cm of the ground truth; without it, none is."""
    from scipy.spatial.transform import Rotation

    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.learned import LearnedFrontend
    from odom.loops import LoopCloser
    from odom.trajectory import relative, rotation_angle_deg

    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_euler("z", 8.0, degrees=True).as_matrix()
    offset[:3, 3] = [2.5, 0.0, 0.0]

    class MisledLoops(LoopCloser):
        def close(self, j: int):
            register = self.registrar.register

            def wrong(*args, **kwargs):
                res = register(*args, **kwargs)
                res.transform = res.transform @ offset
                return res

            self.registrar.register = wrong
            try:
                return super().close(j)
            finally:
                self.registrar.register = register

    cfg = load_config(None)
    syn = cfg.data.synthetic  # the circuit of test_loop_closure_lowers_the_end_error
    syn.length_m, syn.corner_length_m, syn.speed_min_mps, syn.speed_max_mps = 350, 25, 9, 15
    syn.azimuth_steps, syn.beams = 1000, 16
    seq = get_sequence("synthetic/loop", None, synthetic_config=syn, cache_dir=tmp_path / "cache")
    gt = seq.gt_poses
    closures = {}
    for guess_consensus in (True, False):
        cfg.mapping.loop_closure.guess_consensus = guess_consensus
        frontend = with_loops(LearnedFrontend(cfg), MisledLoops)
        for i in range(len(seq)):
            frontend.process(seq[i])
        closures[guess_consensus] = frontend.backend.graph.loop_closures()
    assert len(closures[False]) == 0
    assert len(closures[True]) >= 8  # 11 measured
    for c in closures[True]:
        err = relative(relative(gt[c.i], gt[c.j]), c.T_i_j)
        assert np.linalg.norm(err[:3, 3]) < 0.06  # 0.047 m at most, measured
        assert rotation_angle_deg(err[:3, :3]) < 0.15  # 0.114 deg at most

@pytest.mark.slow
def test_a_wrong_closure_that_passes_the_gates_is_withdrawn_by_the_consistency_check(tmp_path: Path) -> None:
    """The third verified closure of the 16-beam circuit is moved 0.5 m sideways after its gates
    (as synthetic/08's two wrong closures were off): the closures around it disagree with it, so it
    leaves the graph and the run ends as the clean run does."""
    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.learned import LearnedFrontend
    from odom.loops import LoopCloser

    offset = np.eye(4)
    offset[1, 3] = 0.5

    class OneWrongClosure(LoopCloser):
        added = 0

        def _add(self, i, j, T_i_j, covariance):
            self.added += 1
            return super()._add(i, j, T_i_j @ offset if self.added == 3 else T_i_j, covariance)

    cfg = load_config(None)
    syn = cfg.data.synthetic  # the circuit of test_loop_closure_lowers_the_end_error
    syn.length_m, syn.corner_length_m, syn.speed_min_mps, syn.speed_max_mps = 350, 25, 9, 15
    syn.azimuth_steps, syn.beams = 1000, 16
    seq = get_sequence("synthetic/loop", None, synthetic_config=syn, cache_dir=tmp_path / "cache")
    runs = {}
    for cls in (LoopCloser, OneWrongClosure):
        frontend = with_loops(LearnedFrontend(cfg), cls)
        for i in range(len(seq)):
            frontend.process(seq[i])
        runs[cls] = (frontend, frontend.finalize())
    clean, clean_poses = runs[LoopCloser]
    misled, misled_poses = runs[OneWrongClosure]
    assert clean.loops.consistency.withdrawn() == []  # no right closure is lost (11 measured)
    assert misled.loops.consistency.withdrawn() == [2]
    assert misled.loops.consistency.conflicts(2)  # it disagreed with its neighbours
    closures = misled.backend.graph.loop_closures(include_withdrawn=True)
    assert [c.active for c in closures] == [k != 2 for k in range(len(closures))]
    assert len(closures) == len(clean.backend.graph.loop_closures()) >= 8
    assert misled.summary().loop_closures_withdrawn == 1
    # Without its pull the trajectory is as good as the clean run's (measured RMS position error
    # 0.4618 against 0.4629 m; the later closures start from other guesses, so poses differ by cm).
    def rms_error(poses: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((poses[:, :3, 3] - seq.gt_poses[:, :3, 3]) ** 2, axis=1))))

    assert rms_error(misled_poses) == pytest.approx(rms_error(clean_poses), abs=0.01)


def test_stage_times_add_up_to_the_frame_time(kitti_runs: dict[str, Path]) -> None:
    m = metrics(kitti_runs["rienet"])
    stages = m["stage_ms"]
    assert set(stages) == {"prepare_ms", "rienet_ms", "refine_ms", "covariance_ms", "keyframe_ms",
                           "loop_closure_ms", "graph_ms", "reinit_ms", "other_ms"}
    # the triggers schedule: no frame-to-frame RIENet (the 10 Hz start's ICP fits, so no global pass
    # either), RIENet's input prepared only for the keyframes' matches
    assert stages["rienet_ms"] == 0.0 and stages["reinit_ms"] > 0
    assert stages["refine_ms"] > 0 and stages["prepare_ms"] > 0 and stages["keyframe_ms"] > 0
    only = metrics(kitti_runs["rienet-only"])["stage_ms"]
    assert only["refine_ms"] == 0.0 and only["rienet_ms"] > 0  # no ICP refinement: RIENet on every frame
    total = sum(stages.values())
    # the front end's own time, a little under the loop's (scan reading, pose writing)
    assert 0.6 * m["seconds_per_frame"] * 1e3 < total <= 1.01 * m["seconds_per_frame"] * 1e3
    assert metrics(kitti_runs["kiss-icp"])["stage_ms"] is None
    # ISAM2 never needed a batch re-solve on these frames; kiss-icp has no graph
    assert m["graph_recoveries"] == 0 and metrics(kitti_runs["kiss-icp"])["graph_recoveries"] is None


def _keyframe_factor_count(kitti_root: Path, frames: int, weights: str = "default", fit_ratio: float | None = None,
                           **keyframes) -> tuple[int, int]:
    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.learned import LearnedFrontend

    cfg = load_config(None)
    cfg.odometry.rienet_weights = weights  # "none": random init, every RIENet estimate fails the checks
    # None: no fit check against the odometry guess (which ICP already fitted)
    cfg.odometry.fallback.better_fit_ratio = fit_ratio
    cfg.mapping.loop_closure.enabled = False
    cfg.odometry.rienet_schedule = "every_frame"  # frame-to-keyframe matches at keyframes.match_every
    for key, value in keyframes.items():
        setattr(cfg.odometry.keyframes, key, value)
    seq = get_sequence("kitti/01", kitti_root)
    fe = LearnedFrontend(cfg)
    for k in range(frames):
        fe.process(seq[k])
    summary = fe.summary()
    assert summary.keyframe_factors == fe.backend.graph.factor_counts().keyframe  # what metrics.json reports
    return summary.keyframe_factors, summary.keyframes


def test_keyframe_factors_cadence(kitti_root: Path) -> None:
    every, kfs = _keyframe_factor_count(kitti_root, 14, match_every=1)
    sparse, kfs_sparse = _keyframe_factor_count(kitti_root, 14, match_every=3)
    unrefined, _ = _keyframe_factor_count(kitti_root, 14, match_every=1, refine=False)
    none, _ = _keyframe_factor_count(kitti_root, 14, weights="none", fit_ratio=0.8, match_every=1)
    # ~1.3 m per frame, a keyframe every 4 m: every non-keyframe frame matches its keyframe
    assert kfs == 4 and every == 13
    # every third frame, plus each frame that becomes a keyframe (the keyframe-to-keyframe factor)
    assert kfs_sparse == kfs and sparse == 6
    assert unrefined == every  # ICP on the keyframe never moved an estimate beyond its bounds here
    assert none == 0  # random weights never fit the keyframe better than the odometry guess


@pytest.mark.parametrize("schedule", ["every_frame", "triggers"])
def test_motion_model_fallback_gets_the_motion_model_covariance(kitti_root: Path, schedule: str) -> None:
    """When ICP leaves the motion model's bounds and RIENet failed too (or, on the triggers schedule,
    did not run), the pose is the prediction and its factor carries the configured motion-model
    sigmas, not a 100x-scaled registration covariance (which once gave radians of rotation sigma
    and an indeterminate ISAM2 system)."""
    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.learned import LearnedFrontend

    cfg = load_config(None)
    cfg.odometry.rienet_weights = "none"  # random init: RIENet fails the checks
    cfg.odometry.fallback.max_prediction_dev_m = 0.0  # and every ICP result is "too far" from the prediction,
    cfg.odometry.fallback.icp_beyond_bounds_fit_ratio = None  # with no exception for a better fit
    cfg.odometry.reinit.enabled = False  # and no re-initialisation (test_reinit.py)
    cfg.odometry.keyframes.enabled = False
    cfg.odometry.rienet_schedule = schedule
    seq = get_sequence("kitti/01", kitti_root)
    fe = LearnedFrontend(cfg)
    factors = []
    add = fe.backend.graph.add_between
    fe.backend.graph.add_between = lambda i, j, T, cov, kind, scale=1.0: (factors.append((cov, scale)), add(i, j, T, cov, kind, scale))
    for k in range(6):
        fe.process(seq[k])
    assert fe.summary().fallbacks == 5 == fe.summary().fallback_reasons.icp_rejected and len(factors) == 5
    expected = np.diag([0.05**2] * 3 + [0.5**2] * 3)
    for cov, scale in factors:
        np.testing.assert_array_equal(cov, expected)
        assert scale == 1.0
    # zero velocity to start with: the motion model keeps the first pose
    np.testing.assert_allclose(fe.finalize()[-1], np.eye(4), atol=1e-9)


def _box_scan(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """(n, 3) float32 points on the floor and four walls of a 30 x 20 x 4 m room."""
    u = rng.uniform(0, 1, size=(n, 2))
    face = rng.integers(0, 5, size=n)
    x, y, z = (u[:, 0] - 0.5) * 30, (u[:, 1] - 0.5) * 20, np.zeros(n)
    walls = face > 0
    x = np.where(face == 1, -15.0, np.where(face == 2, 15.0, x))
    y = np.where(face == 3, -10.0, np.where(face == 4, 10.0, y))
    z = np.where(walls, u[:, 1] * 4.0, z)
    y = np.where((face == 1) | (face == 2), (u[:, 0] - 0.5) * 20, y)
    return np.c_[x, y, z].astype(np.float32)


def test_loop_verification_targets_are_cached_least_recent_out() -> None:
    from odom.config import load_config
    from odom.keyframes import Keyframe
    from odom.learned import LearnedFrontend

    rng = np.random.default_rng(21)
    kfs = [Keyframe(i, 150 * i, np.eye(4), _box_scan(rng), None, None) for i in range(3)]
    cfg = load_config(None)
    cfg.odometry.rienet_weights = "none"
    cfg.mapping.loop_closure.verification_cache = 2
    fe = LearnedFrontend(cfg)
    first = fe.loops.target(kfs[0])
    second = fe.loops.target(kfs[1])
    assert fe.loops.target(kfs[0]) is first  # a hit, now the most recent
    fe.loops.target(kfs[2])  # evicts keyframe 1, the least recent
    assert list(fe.loops.targets) == [0, 2]
    assert fe.loops.target(kfs[1]) is not second
    # the cached target is the keyframe's: its own points align onto it at the identity
    T, rmse = first.plane.align(kfs[0].points.astype(np.float64), np.eye(4))
    np.testing.assert_allclose(T, np.eye(4), atol=1e-6)
    assert rmse < 1e-6
    assert first.prepared.points.shape == (cfg.registration.num_points, 3)
    assert np.abs(first.prepared.voxel_points).max() <= 15.0 + 1e-6

    cfg.mapping.loop_closure.verification_cache = 0
    uncached = LearnedFrontend(cfg)
    assert uncached.loops.target(kfs[0]) is not uncached.loops.target(kfs[0])
    assert len(uncached.loops.targets) == 0


@pytest.mark.parametrize("model", ["velocity", "acceleration"])
def test_motion_prior_smooths_kitti01_steps(kitti_root: Path, model: str) -> None:
    """mapping.pose_graph.motion_prior: on KITTI 01's highway kiss-icp's forward
    steps jitter by +-5 cm; the prior on every 3 (4) consecutive poses lowers the per-frame
    translation error against the ground truth. Measured on frames 0-19 (odometry only, with the
    covariance average): 4.79 -> 1.58 cm (velocity), 1.87 cm (acceleration); the rotation
    error rises there, 0.0538 -> 0.0584 and 0.0578 deg (docs/decisions.md)."""
    from odom.metrics import relative_pose_errors

    def run(enabled: bool) -> tuple[np.ndarray, int]:
        fe, seq = _odometry_only_frontend(kitti_root)
        fe.backend.graph.config.motion_prior.enabled = enabled
        fe.backend.graph.config.motion_prior.model = model
        for k in range(20):
            fe.process(seq[k])
        _, trans = relative_pose_errors(seq.gt_poses[:20], fe.finalize())
        return trans, fe.backend.graph.factor_counts().motion_prior

    trans_off, n_off = run(False)
    trans_on, n_on = run(True)
    assert (n_off, n_on) == (0, 20 - (2 if model == "velocity" else 3))
    assert trans_off.mean() > 0.035
    assert trans_on.mean() < 0.6 * trans_off.mean()


def test_motion_prior_averages_the_odometry_covariances(kitti_root: Path) -> None:
    """With the prior on, each odometry factor gets the running average of the clamped
    registration covariances (mapping.noise.CovarianceAverage: a geometric mean of the variances,
    an arithmetic one of the correlations, weight max(rate, 1/n) on the n-th); with it off, each its own."""
    from mapping.noise import clamp_covariance
    from odom.learned import LearnedFrontend

    def factor_covariances(enabled: bool) -> tuple[list[np.ndarray], list[np.ndarray], LearnedFrontend]:
        # without the start-up term (tests/test_startup.py), which is added after the average
        fe, seq = _odometry_only_frontend(kitti_root, startup=False)
        fe.config.mapping.pose_graph.motion_prior.enabled = enabled
        raw, used = [], []
        cov_at, add = fe.registrar.covariance_at, fe.backend.graph.add_between
        fe.registrar.covariance_at = lambda *a, **k: raw.append(cov_at(*a, **k)) or raw[-1]
        fe.backend.graph.add_between = lambda i, j, T, cov, kind, scale=1.0: (used.append(np.array(cov)), add(i, j, T, cov, kind, scale))
        for k in range(6):
            fe.process(seq[k])
        return raw, used, fe

    raw, used, _ = factor_covariances(False)
    assert len(raw) == len(used) == 5
    for r, u in zip(raw, used):
        np.testing.assert_array_equal(u, r)
    raw, used, fe = factor_covariances(True)
    assert len(raw) == len(used) == 5
    rate = fe.config.mapping.pose_graph.motion_prior.odometry_covariance_average
    log_var, corr = np.zeros(6), np.zeros((6, 6))
    for n, (r, u) in enumerate(zip(raw, used), start=1):
        c = clamp_covariance(r, fe.backend.graph.config)
        sd = np.sqrt(np.diag(c))
        w = max(rate, 1.0 / n)
        log_var = (1.0 - w) * log_var + w * np.log(np.diag(c))
        corr = (1.0 - w) * corr + w * c / np.outer(sd, sd)
        np.testing.assert_allclose(u, corr * np.exp(0.5 * (log_var[:, None] + log_var[None, :])), rtol=1e-10, atol=0.0)
    assert np.abs(used[-1] - raw[-1]).max() > 1e-3 * np.abs(raw[-1]).max()  # it did average


def _fast_start_runs(tmp_path: Path, ratio: float | None, schedule: str = "every_frame") -> tuple[float, float, float, int]:
    """(RPE rot deg, RPE trans m, ATE m, frames whose ICP stood beyond the motion bounds) of the odometry-only learned front end on a synthetic drive
    that starts at 2 m per frame, where the first prediction (zero motion) is 2 m off."""
    from odom.metrics import evaluate_trajectory

    def configure(cfg) -> None:
        cfg.odometry.fallback.icp_beyond_bounds_fit_ratio = ratio
        cfg.odometry.reinit.enabled = False  # the motion-bounds path alone (re-initialisation: test_reinit.py)
        cfg.odometry.rienet_schedule = schedule

    fe, seq = start_at_speed(tmp_path / "cache", "fast-start", (20, 22), configure)
    for k in range(25):
        fe.process(seq[k])
    m = evaluate_trajectory(seq.gt_poses[:25], fe.finalize())
    return m.rpe_rot_deg, m.rpe_trans_m, m.ate_rmse_m, fe.summary().icp_beyond_motion_model


def test_icp_beyond_the_motion_bounds_stands_when_it_fits_better(tmp_path: Path) -> None:
    # ICP finds the 2 m of frame 1, beyond fallback.max_prediction_dev_m (1.5 m) from the zero-motion
    # prediction. Measured: accepted on its fit, 0.032 deg / 4.7 cm per frame and ATE 0.17 m, the same
    # as kiss-icp alone; rejected, the prediction stays zero motion for good: 0.94 m per frame, ATE 7.3 m.
    rot, trans, ate, beyond = _fast_start_runs(tmp_path, 0.8)
    assert rot < 0.05 and trans < 0.07 and ate < 0.3
    assert beyond == 1  # frame 1 only: from then on the prediction carries the speed
    _, trans_rejected, ate_rejected, beyond_rejected = _fast_start_runs(tmp_path, None)
    assert trans_rejected > 0.5 and ate_rejected > 3.0 and beyond_rejected == 0


def test_the_triggers_schedule_holds_icp_to_the_same_motion_bounds(tmp_path: Path) -> None:
    # RIENet off the frame-to-frame path, ICP from the prediction meets the same bounds and the same
    # exception for a better fit (its scans are prepared for that fit only)
    rot, trans, ate, beyond = _fast_start_runs(tmp_path, 0.8, "triggers")
    assert rot < 0.05 and trans < 0.07 and ate < 0.3 and beyond == 1
    _, trans_rejected, ate_rejected, beyond_rejected = _fast_start_runs(tmp_path, None, "triggers")
    assert trans_rejected > 0.5 and ate_rejected > 3.0 and beyond_rejected == 0


def test_frame_intervals_count_the_sensor_periods_since_the_last_scan() -> None:
    from odom.kiss import FrameIntervals

    iv = FrameIntervals()
    # 10 Hz with jitter, one frame dropped before 0.5 and two before 0.9
    stamps = [0.0, 0.101, 0.199, 0.302, 0.5, 0.6, 0.9, 1.0, 1.1]
    scales = [iv.scale(t) for t in stamps]
    np.testing.assert_allclose(scales, [1, 1, 1, 1, 2, 0.5, 3, 1 / 3, 1], atol=1e-12)
    assert iv.steps == 1
    steps = []
    iv = FrameIntervals()
    for t in stamps:
        iv.scale(t)
        steps.append(iv.steps)
    assert steps == [1, 1, 1, 1, 2, 1, 3, 1, 1]
    # timestamps that do not increase: the per-scan model, until they do again
    iv2 = FrameIntervals()
    assert [iv2.scale(t) for t in (0.0, 0.1, 0.3, 0.3, 0.4)] == [1.0, 1.0, 2.0, 0.5, 1.0]


def test_a_dropped_frame_scales_the_prediction(kitti_root: Path) -> None:
    """KITTI 01 frames 0-4 then 8: the constant-velocity prediction across the gap covers the four
    sensor periods that the timestamps say have passed, not one."""
    from odom.datasets.base import Frame
    from odom.trajectory import relative

    def run(aware: bool) -> tuple[float, float]:
        fe, seq = _odometry_only_frontend(kitti_root, interval_aware=aware)
        kept = [0, 1, 2, 3, 4, 8]
        for new, old in enumerate(kept[:-1]):
            f = seq[old]
            fe.process(Frame(new, float(seq.timestamps[old]), f.points, f.intensity, f.path))
        fe._set_prediction_scale(float(seq.timestamps[8]))
        predicted = relative(fe.backend.odom[-1], fe.kiss.prediction)
        err = relative(predicted, relative(seq.gt_poses[4], seq.gt_poses[8]))
        return float(np.linalg.norm(err[:3, 3])), fe.kiss.prediction_scale

    err_aware, scale = run(True)
    err_per_scan, scale_per_scan = run(False)
    assert scale == 4.0 and scale_per_scan == 1.0
    # ~1 m per frame: one period's motion is ~3 m short of the four driven
    assert err_per_scan > 2.5 and err_aware < 0.3


def test_after_a_gap_the_next_scan_is_deskewed_by_one_period(kitti_root: Path) -> None:
    """KITTI 01 frames 0-4, 8 and 9: the motion model's last delta spans the four periods 4 -> 8 when
    scan 9 comes, so its deskewing takes a quarter of it (odom.kiss.KissOdometry.delta_periods)."""
    from odom.datasets.base import Frame

    periods = {}
    for aware in (True, False):
        fe, seq = _odometry_only_frontend(kitti_root, interval_aware=aware)
        for new, old in enumerate([0, 1, 2, 3, 4, 8, 9]):
            f = seq[old]
            fe.process(Frame(new, float(seq.timestamps[old]), f.points, f.intensity, f.path))
            periods[(aware, old)] = fe.kiss.delta_periods
    assert periods[(True, 8)] == 1 and periods[(True, 9)] == 4  # scan 8 came after the one-period 3 -> 4
    assert {periods[(False, k)] for k in (8, 9)} == {1}  # kiss-icp's per-scan model


@pytest.mark.slow
def test_dropped_frames_at_speed_do_not_derail_the_learned_front_end(tmp_path: Path) -> None:
    """150 m at 12-15 m/s with 30 % of the frames dropped: kiss-icp predicts one frame's motion across
    each gap and, its adaptive threshold tight after smooth driving, locks on short. Measured:
    kiss-icp ATE 1.55 m and 10.1 cm per motion; the learned front end 0.12 m and 3.1 cm, and
    with interval_aware_prediction off exactly kiss-icp's chain again."""
    from odom.config import load_config
    from odom.datasets import FrameSelection, drop_frames, get_sequence
    from odom.datasets.synthetic import SyntheticConfig
    from odom.frontend import KissIcpFrontend
    from odom.learned import LearnedFrontend
    from odom.metrics import evaluate_trajectory

    syn = SyntheticConfig(length_m=150, speed_min_mps=12, speed_max_mps=15, azimuth_steps=1000)
    seq = get_sequence("synthetic/drops", synthetic_config=syn, cache_dir=tmp_path / "cache")
    sel = FrameSelection(seq, drop_frames(range(len(seq)), 0.3, seed=1))
    cfg = load_config(None)
    cfg.odometry.keyframes.enabled = False
    cfg.mapping.loop_closure.enabled = False
    results = {}
    for name, frontend in (("kiss-icp", KissIcpFrontend(cfg)), ("rienet", LearnedFrontend(cfg))):
        for k in range(len(sel)):
            frontend.process(sel[k])
        results[name] = evaluate_trajectory(sel.gt_poses, frontend.finalize())
    assert results["kiss-icp"].ate_rmse_m > 1.0 and results["kiss-icp"].rpe_trans_m > 0.07
    assert results["rienet"].ate_rmse_m < 0.25 and results["rienet"].rpe_trans_m < 0.045


@pytest.mark.slow
def test_scans_with_point_times_are_deskewed(tmp_path: Path) -> None:
    """A spinning sensor at 14-15 m/s (data.synthetic.sweep_distortion: each point in the frame of its
    own instant, with its time): kiss-icp's deskewing by the constant-velocity motion, in the
    baseline and in the learned front end alike, against the same scans left skewed."""
    synthetic = ("data:\n  cache_dir: {cache}\n  synthetic: {{length_m: 150, azimuth_steps: 1000, "
                 "speed_min_mps: 14, speed_max_mps: 15, revisit: false, sweep_distortion: true}}\n")
    on = tmp_path / "on.yaml"
    on.write_text(synthetic.format(cache=tmp_path / "cache"))
    off = tmp_path / "off.yaml"
    off.write_text(on.read_text() + "odometry:\n  kiss_icp: {deskew: false}\n")
    runs = {}
    for name, cfg, method in (("kiss", on, "kiss-icp"), ("kiss-skewed", off, "kiss-icp"), ("rienet", on, "rienet")):
        run_tool("synthetic/sweep", "--config", str(cfg), "--method", method, "--output", str(tmp_path / name))
        runs[name] = metrics(tmp_path / name)
    # measured: t_rel 0.968 % / r_rel 0.362 deg per 100 m (kiss-icp) and 0.966 / 0.358 (rienet)
    # deskewed, 1.679 / 0.867 skewed; kiss-icp deskewing by the true motion reads 0.862 / 0.319 (a script)
    skewed = runs["kiss-skewed"]
    for name in ("kiss", "rienet"):
        assert skewed["kitti_t_rel_pct"] > 1.5 * runs[name]["kitti_t_rel_pct"], name
        assert skewed["kitti_r_rel_deg_per_100m"] > 2.0 * runs[name]["kitti_r_rel_deg_per_100m"], name
        assert skewed["end_error_m"] > 1.5 * runs[name]["end_error_m"], name
    assert runs["rienet"]["kitti_t_rel_pct"] < 1.05 * runs["kiss"]["kitti_t_rel_pct"]


def test_deskewing_after_a_gap_takes_one_sweeps_share_of_the_motion() -> None:
    """The learned front end's motion model spans two periods after a dropped frame; the sweep itself
    lasts one, so deskewing uses the motion's square root (kiss-icp's own model would use all of it)."""
    from odom.config import KissIcpConfig
    from odom.kiss import KissOdometry
    from scipy.spatial.transform import Rotation

    from odom.trajectory import se3_power

    rng = np.random.default_rng(0)
    points = rng.uniform(-30, 30, (2000, 3))
    times = rng.uniform(0.0, 0.1, 2000)
    two = np.eye(4)
    two[:3, :3] = Rotation.from_euler("z", 4.0, degrees=True).as_matrix()
    two[:3, 3] = [2.8, 0.1, 0.0]  # two periods at 14 m/s
    kiss = KissOdometry(KissIcpConfig())
    kiss._kiss.last_delta = two
    full = kiss.preprocess(points, times).full
    kiss.delta_periods = 2
    halved = kiss.preprocess(points, times).full
    kiss.delta_periods, kiss._kiss.last_delta = 1, se3_power(two, 0.5)
    np.testing.assert_allclose(halved, kiss.preprocess(points, times).full, atol=1e-9)
    assert np.abs(full - halved).max() > 1.0  # the whole two-period motion would skew by over a metre


def test_odometry_legs_carry_the_summed_variance_of_their_factors(kitti_root: Path) -> None:
    """The loop consistency check's odometry legs: the chain's relative pose, path length, and the
    summed covariance traces of exactly the odometry factors between the two frames."""
    from mapping.noise import clamp_covariance
    from mapping.pose_graph import FactorKind
    from odom.trajectory import relative

    fe, seq = _odometry_only_frontend(kitti_root)
    factors = {}
    add = fe.backend.graph.add_between

    def spy(i, j, T, cov, kind, scale=1.0):
        if kind is FactorKind.ODOMETRY:
            factors[j] = clamp_covariance(cov, fe.backend.graph.config) * scale
        return add(i, j, T, cov, kind, scale=scale)

    fe.backend.graph.add_between = spy
    for k in range(12):
        fe.process(seq[k])
    assert sorted(factors) == list(range(1, 12))
    for a, b in ((0, 11), (9, 3), (4, 4)):
        leg = fe.backend.odometry_leg(a, b)
        lo, hi = min(a, b), max(a, b)
        np.testing.assert_allclose(leg.T, relative(fe.backend.odom[a], fe.backend.odom[b]), atol=1e-12)
        steps = [np.linalg.norm(fe.backend.odom[k + 1][:3, 3] - fe.backend.odom[k][:3, 3]) for k in range(lo, hi)]
        assert leg.path_m == pytest.approx(sum(steps))
        assert leg.var_rot_rad2 == pytest.approx(sum(np.trace(factors[k][:3, :3]) for k in range(lo + 1, hi + 1)), abs=1e-15)
        assert leg.var_trans_m2 == pytest.approx(sum(np.trace(factors[k][3:, 3:]) for k in range(lo + 1, hi + 1)), abs=1e-15)
    assert fe.backend.odometry_leg(0, 11).var_trans_m2 > 0.0


@pytest.mark.slow
def test_rienet_keeps_the_kitti08_path_at_every_fourth_scan_through_its_turns(kitti_gt_poses_dir: Path,
                                                                             tmp_path: Path) -> None:
    # The synthetic sensor along KITTI 08's first 400 poses, every 4th scan (2.5 Hz). Measured:
    # kiss-icp t_rel 28.8 %; rienet 1.41 % (8.16 % without the arcs about the prediction, which
    # catch the turns begun between scans: odom.speed_sweep).
    config = tmp_path / "cut.yaml"
    config.write_text("data:\n  synthetic:\n    max_frames: 400\n")
    kiss, ours, _ = kiss_and_rienet(tmp_path, "synthetic/08", "--path-from", str(kitti_gt_poses_dir),
                                    "--config", str(config), "--frames", "::4")
    assert ours["frames"] == kiss["frames"] == 100
    assert kiss["kitti_t_rel_pct"] > 20.0
    assert ours["kitti_t_rel_pct"] < 2.5 and ours["ate_rmse_m"] < 1.5


@pytest.mark.slow
@pytest.mark.parametrize("schedule", ["every_frame", "triggers"])
def test_rienet_neither_stands_nor_seeds_icp_on_a_degenerate_scan(kitti_gt_poses_dir: Path, tmp_path: Path,
                                                                   schedule: str) -> None:
    # The KITTI 08 path's first 40 scans (the 400-scan world): scans 16-24 keep 29-196 registration
    # points. On every frame RIENet's estimate passes its checks on 3 of them, where the fit check
    # means little. Measured: kept there (as the degenerate scan's held ICP start), RPE 0.380 deg per
    # motion; rejected, 0.217 deg. On the triggers schedule RIENet does not run there at all: the
    # 9 scans keep ICP's start, the same 0.217 deg.
    config = tmp_path / "cut.yaml"
    config.write_text(f"data:\n  synthetic:\n    max_frames: 400\nodometry:\n  rienet_schedule: {schedule}\n")
    run_tool("synthetic/08", "--path-from", str(kitti_gt_poses_dir), "--config", str(config), "--frames", "0:40",
             "--output", str(tmp_path / "out"))
    m = metrics(tmp_path / "out")
    assert m["fallback_reasons"]["degenerate_scan"] == (3 if schedule == "every_frame" else 0)
    assert m["icp_seeded_by_rienet"] == 0 and m["icp_degenerate"] == 9
    assert m["rpe_rot_deg"] < 0.3
