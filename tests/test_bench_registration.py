"""The shipped weights on real KITTI pairs against no motion and random weights, and the accuracy
benchmark tool's outputs, with the inlier evaluation it scores."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from odom.datasets import get_sequence
from registration.api import Fitness, Registrar, RegistrationResult, Timing
from odom.registration_bench import GuessMethod, RIENetMethod, benchmark_pairs, get_method, markdown_table, score_method
from registration.config import RIENetConfig, load_rienet_config
from registration.metrics import PairErrors, correspondence_right, inlier_metrics, pair_errors
from registration.synthetic import random_transform, synthetic_pair

REPO = Path(__file__).resolve().parents[1]


def _bench_tool():
    """tools/bench_registration.py as a module, so its main(argv) runs in this process."""
    spec = importlib.util.spec_from_file_location("bench_registration_tool", REPO / "tools" / "bench_registration.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


KEYS = {"mae_r_deg", "mae_t_m", "mie_r_deg", "mie_t_m", "ms_per_pair", "pairs", "gap", "inlier_auc", "right_fraction"}

# registration/weights/fast.pt on 5 pairs of consecutive scans (the true motion ~1.0 m and ~2.2 deg
# per pair), each registered with 4 sampling seeds: 20 registrations. One seed alone is not a
# measurement: over four permutations of the same voxels the 5-pair mean ranged 0.55-1.35 m.
# Measured (mean MIE over the 20), against estimating no motion (the identity) and the same
# network with random weights (Registrar(config, weights=None), seeds 0-3):
#
#                      rotation deg   translation m
#   shipped fast.pt        1.95           1.26
#   no motion              2.22           1.01
#   random weights         6.03           1.95
#
# The shipped weights beat no motion in rotation but NOT in translation, where they are 1.25x the
# no-motion error (random weights 1.94x); single registrations reach 5.4 deg and 2.2 m. The issue's
# target (0.2 deg, 10 cm) is missed by these under-trained CPU weights (MODEL_CARD.md).
SEEDS = (0, 1, 2, 3)


def _no_motion(ref: list[np.ndarray]) -> PairErrors:
    """Per-pair errors of estimating the identity against `ref` (4, 4) transforms."""
    return pair_errors(np.repeat(np.eye(4)[None], len(ref), axis=0), np.stack(ref))


def test_shipped_fast_weights_register_kitti_pairs(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    gt = seq.gt_poses
    pairs = benchmark_pairs(len(seq), gap=1, max_pairs=5)
    est, ref = [], []
    for seed in SEEDS:
        cfg = load_rienet_config("fast").model_copy(update={"device": "cpu", "seed": seed})
        registrar = Registrar(cfg, weights="default")
        for i, j in pairs:
            est.append(registrar.register(seq[j].points, seq[i].points).transform)
            ref.append(np.linalg.inv(gt[i]) @ gt[j])
    err, still = pair_errors(np.stack(est), np.stack(ref)), _no_motion(ref)
    assert len(err.mie_r_deg) == len(SEEDS) * 5
    assert err.mie_r_deg.mean() < 0.95 * still.mie_r_deg.mean(), (err.mie_r_deg, still.mie_r_deg)  # 0.88x
    # worse than no motion (1.25x, above); random weights reach 1.94x
    assert err.mie_t_m.mean() < 1.4 * still.mie_t_m.mean(), (err.mie_t_m, still.mie_t_m)


# The same weights from the odometry's situation: a constant-velocity guess (the previous pair's
# true motion, within 8 mm / 0.16 deg here) and guided matching among each point's 8 nearest target
# points, 4 seeds x 5 pairs. There the pose does not tell the shipped weights from random ones:
#
#                      rotation deg (mean, max)   translation m (mean, max)   inlier AUC
#   shipped fast.pt        0.125, 0.229               0.067, 0.115              0.72
#   random weights         0.122, 0.255               0.056, 0.103              0.51
#   the guess itself       0.161, 0.218               0.008, 0.015
#
# Both improve the guess's rotation and neither its translation (the guess is better than 2048
# sampled points resolve): the pose limits below test guided matching from a guess, whatever the
# weights. What the shipped weights add is the inlier evaluation: their weights rank right
# correspondences (pseudo target within 0.6 m of the true position) above wrong ones, random ones
# do not. Dense matching from the same guess: 1.23 deg / 0.78 m.
GUIDED_PAIRS = ((5, 6), (13, 14), (21, 22), (29, 30), (37, 38))


def _guided_registrations(seq, weights) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """(estimates, ground truth, inlier AUC over all correspondences) of the fast preset with
    `weights` on GUIDED_PAIRS from the constant-velocity guess, for every seed."""
    gt = seq.gt_poses
    est, ref, w, right = [], [], [], []
    for seed in SEEDS:
        cfg = load_rienet_config("fast").model_copy(update={"device": "cpu", "seed": seed})
        registrar = Registrar(cfg, weights=weights)
        for i, j in GUIDED_PAIRS:
            guess = np.linalg.inv(gt[i - 1]) @ gt[i]
            T = np.linalg.inv(gt[i]) @ gt[j]
            res = registrar.register(seq[j].points, seq[i].points, init=guess, candidates=8)
            est.append(res.transform)
            ref.append(T)
            w.append(res.inlier_weights)
            right.append(correspondence_right(res.source_points, res.pseudo_targets, T))
    return est, ref, inlier_metrics(np.concatenate(w), np.concatenate(right)).inlier_auc


def test_shipped_fast_weights_guided_from_a_constant_velocity_guess(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    gt = seq.gt_poses
    est, ref, auc = _guided_registrations(seq, "default")
    _, _, auc_random = _guided_registrations(seq, None)
    assert auc > 0.65 and auc > auc_random + 0.1, (auc, auc_random)
    err = pair_errors(np.stack(est), np.stack(ref))
    guess = pair_errors(np.stack([np.linalg.inv(gt[i - 1]) @ gt[i] for i, _ in GUIDED_PAIRS] * len(SEEDS)), np.stack(ref))
    assert err.mie_r_deg.mean() < 0.9 * guess.mie_r_deg.mean() and err.mie_r_deg.max() < 0.35, err.mie_r_deg
    assert err.mie_t_m.max() < 0.16 and err.mie_t_m.mean() < 0.09, err.mie_t_m


def test_benchmark_pairs_and_methods() -> None:
    assert benchmark_pairs(40, 10) == [(i, i + 10) for i in range(30)]
    assert benchmark_pairs(40, 10, max_pairs=3) == [(0, 10), (14, 24), (29, 39)]
    assert get_method("rienet-fast+icp").name == "rienet-fast+icp"
    assert get_method("base=rienet-fast").name == "base"
    guided = get_method("rienet-fast-guided")
    assert guided.name == "rienet-fast-guided" and guided.candidates == 8
    assert get_method("rienet-paper-guided16").candidates == 16 and get_method("rienet-fast").candidates is None
    refined = get_method("rienet-fast-guided4+icp")
    assert refined.name == "rienet-fast-guided4+icp" and refined.coarse.candidates == 4
    assert get_method("rienet-fast").registrar.config.global_estimator == "svd"
    consensus = get_method("rienet-fast-ransac+icp")
    assert consensus.name == "rienet-fast-ransac+icp" and consensus.coarse.registrar.config.global_estimator == "ransac"
    shipped = get_method("rienet@registration/weights/fast.pt-ransac")
    assert shipped.name == "rienet-fast-ransac" and shipped.registrar.config.global_estimator == "ransac"
    from odom.errors import ConfigError

    with pytest.raises(ConfigError):
        get_method("sift")


def test_bench_tool_writes_json_and_table(kitti_root: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench"
    argv = ["kitti/01", "--data-root", str(kitti_root), "--gap", "1", "--max-pairs", "2", "--methods", "rienet-fast,icp,init",
            "--json-dir", str(out)]
    assert _bench_tool().main(argv) == 0
    stdout = capsys.readouterr().out
    rienet, icp, still = (json.loads((out / f"{m}.json").read_text()) for m in ("rienet-fast", "icp", "init"))
    for data in (rienet, icp, still):
        assert KEYS <= data.keys()
        assert data["pairs"] == 2 and data["gap"] == 1
        assert data["mae_r_deg"] <= data["mie_r_deg"] + 1e-9  # |euler| mean <= the angle for small errors
    # consecutive scans (~1 m, 1.9 deg apart; "init" is no motion here): ICP converges. The shipped
    # fast weights beat no motion in rotation only (measured 1.43 vs 1.87 deg; random weights 6.7 deg)
    # and are worse in translation (1.51 vs 1.05 m), which this test leaves to the 20-registration one above.
    assert icp["mie_r_deg"] < 0.5 and icp["mie_t_m"] < 0.3, icp
    assert rienet["mie_r_deg"] < 0.9 * still["mie_r_deg"], (rienet, still)
    assert 0.0 <= rienet["inlier_auc"] <= 1.0 and 0.0 < rienet["right_fraction"] < 1.0, rienet
    assert icp["inlier_auc"] is icp["right_fraction"] is still["inlier_auc"] is still["right_fraction"] is None
    table = (out / "table.md").read_text()
    assert "| rienet-fast |" in table and "| icp |" in table and "MIE(t) m" in table and "| inlier AUC | right |" in table
    assert f"| {rienet['inlier_auc']:.3f} | {rienet['right_fraction']:.3f} |" in table
    assert "| icp |" in stdout and "| - | - |" in stdout


def test_bench_constant_velocity_init_scores_the_guess_and_icp_from_it(kitti_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    argv = ["kitti/01", "--data-root", str(kitti_root), "--gap", "1", "--max-pairs", "4", "--init", "constant-velocity",
            "--methods", "init,icp", "--json-dir", str(out)]
    assert _bench_tool().main(argv) == 0
    guess, icp = (json.loads((out / f"{m}.json").read_text()) for m in ("init", "icp"))
    # max-pairs 4 spreads over i = 0, 13, 25, 38; i = 0 has no previous pair for the guess
    pairs = [(13, 14), (25, 26), (38, 39)]
    assert guess["pairs"] == icp["pairs"] == 3 and guess["init"] == "constant-velocity"
    gt = get_sequence("kitti/01", kitti_root).gt_poses
    cv = np.stack([np.linalg.inv(gt[i - 1]) @ gt[i] for i, _ in pairs])
    truth = np.stack([np.linalg.inv(gt[i]) @ gt[j] for i, j in pairs])
    expected = pair_errors(cv, truth)
    assert guess["mie_t_m"] == pytest.approx(expected.mie_t_m.mean(), rel=1e-9)
    assert guess["mie_r_deg"] == pytest.approx(expected.mie_r_deg.mean(), rel=1e-6)
    assert guess["mie_t_m"] > 0.005  # the car's speed changes a little between frames
    # ICP from the prediction halves its rotation error (measured 0.18 -> 0.088 deg); along this
    # highway its translation does not improve on a guess that is already within 1 cm (-> 1.6 cm).
    assert icp["mie_r_deg"] < 0.7 * guess["mie_r_deg"]
    assert icp["mie_t_m"] < 0.05
    assert "constant velocity" in (out / "table.md").read_text()


def test_bench_tool_rejects_a_sequence_without_ground_truth(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        rng.normal(size=(500, 4)).astype(np.float32).tofile(folder / f"{i:06d}.bin")
    assert _bench_tool().main([str(folder), "--gap", "1", "--methods", "icp"]) == 1
    assert "ground-truth" in capsys.readouterr().out


class _FixedCorrespondences(RIENetMethod):
    """A RIENet method whose results are given: (source (n, 3), pseudo (n, 3), weights (n,)) per pair."""

    def __init__(self, results: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        self.name, self.candidates, self.results, self.calls = "fixed", None, results, 0

    def register_result(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> RegistrationResult:
        src, pseudo, w = self.results[self.calls]
        self.calls += 1
        return RegistrationResult(np.eye(4), src, pseudo, w, Fitness(float(w.mean()), 0.0), Timing(0.0, 0.0, 0.0, 0.0))


def test_bench_feeds_inlier_metrics_the_ground_truth_labels() -> None:
    # Two pairs with different motions (metres, so that the identity or the other pair's motion
    # labels differently). Per pair: 3 right correspondences (the pseudo target 0.2 m from T p) and
    # 5 wrong ones (2 m off), 6/16 right over both pairs.
    rng = np.random.default_rng(4)
    T_gt = np.stack([random_transform(rng, 20.0, 5.0), random_transform(rng, 20.0, 5.0)])  # (2, 4, 4)
    right = np.array([True, False, True, False, False, True, False, False])  # (8,)
    cases = []
    for T in T_gt:
        src = rng.normal(size=(8, 3)) * 10.0  # (8, 3) source frame
        offset = rng.normal(size=(8, 3))
        offset *= np.where(right, 0.2, 2.0)[:, None] / np.linalg.norm(offset, axis=1, keepdims=True)
        cases.append((src, src @ T[:3, :3].T + T[:3, 3] + offset))  # pseudo (8, 3), target frame
    scans = [(np.zeros((1, 3)), np.zeros((1, 3)))] * 2  # not read by the fixed results
    for weights, auc in ((np.where(right, 0.9, 0.1), 1.0), (np.where(right, 0.1, 0.9), 0.0), (np.full(8, 0.7), 0.5)):
        method = _FixedCorrespondences([(src, pseudo, weights) for src, pseudo in cases])
        r = score_method(method, scans, T_gt, [None, None], gap=1, data="constructed")
        assert method.calls == 2
        assert r.inlier_auc == auc and r.right_fraction == 6 / 16, r
    for (src, pseudo), T in zip(cases, T_gt):  # the construction is what correspondence_right labels
        np.testing.assert_array_equal(correspondence_right(src, pseudo, T), right)


SMALL = dict(preset="test", k=8, conv_channels=[8, 8, 16, 16], emb_dims=32, k2=4, num_points=256,
             voxel_size=0.2, n_iters=2, n_iters_with_init=2, device="cpu")


def test_bench_scores_rienet_correspondences_on_synthetic_pairs() -> None:
    """Guided RIENet (random weights, small net) from a guess near the truth: the bench's right
    fraction and AUC are those of the result's own correspondences against the ground truth."""
    rng = np.random.default_rng(0)
    pairs, T_gt, guesses = [], [], []
    for _ in range(2):
        src, tgt, T = synthetic_pair(3000, rng, max_angle_deg=5.0, max_translation=1.0)
        pairs.append((src, tgt))
        T_gt.append(T)
        guesses.append(random_transform(rng, 0.5, 0.1) @ T)
    T_gt = np.stack(T_gt)  # (2, 4, 4) T_target_source
    method = RIENetMethod("rienet-test-guided4", RIENetConfig(**SMALL), weights=None, candidates=4)
    r = score_method(method, pairs, T_gt, guesses, gap=1, data="synthetic", init="constant-velocity")
    assert r.inlier_auc is not None and r.right_fraction is not None
    assert 0.0 <= r.inlier_auc <= 1.0 and 0.0 < r.right_fraction < 1.0, r
    weights, right = [], []
    for (src, tgt), T, guess in zip(pairs, T_gt, guesses):
        res = method.register_result(src, tgt, guess)  # the same sampling: the same result
        weights.append(res.inlier_weights)
        right.append(correspondence_right(res.source_points, res.pseudo_targets, T))
    expected = inlier_metrics(np.concatenate(weights), np.concatenate(right))
    assert r.right_fraction == expected.right_fraction and r.inlier_auc == expected.inlier_auc
    assert r.right_fraction > 0.2  # measured 0.42
    guess = score_method(GuessMethod(), pairs, T_gt, guesses, gap=1, data="synthetic")
    assert guess.inlier_auc is None and guess.right_fraction is None
    table = markdown_table([r, guess])
    assert f"| {r.inlier_auc:.3f} | {r.right_fraction:.3f} |" in table and "| init |" in table and "| - | - |" in table


# The paper's protocol (KITTI 01, the 30 pairs (i, i + 10), no guess) with fast_teacher.pt and
# `global_estimator: ransac`, the consensus over the matching maps' mutual best matches. Measured:
#
#                                   MIE(R) deg   MIE(t) m
#   fast_teacher.pt, ransac           0.405        0.289
#   the wide preset (wide.pt)         0.359        0.2125
#   random weights, ransac            23.0         7.24
#   FPFH+RANSAC (docs/results.md)     0.4455       0.3405
#
# The target: at most FPFH+RANSAC's errors on the same pairs (here with a 10 % margin).
FPFH_GAP10 = (0.4455, 0.3405)


def _gap10_consensus(seq, weights) -> PairErrors:
    import torch

    stored = torch.load(REPO / "registration/weights/fast_teacher.pt", map_location="cpu", weights_only=True)["config"]
    registrar = Registrar(RIENetConfig(**{**stored, "device": "cpu", "global_estimator": "ransac"}), weights=weights)
    pairs = benchmark_pairs(len(seq), gap=10)
    est = [registrar.register(seq[j].points, seq[i].points).transform for i, j in pairs]
    return pair_errors(np.stack(est), np.stack([np.linalg.inv(seq.gt_poses[i]) @ seq.gt_poses[j] for i, j in pairs]))


def test_teacher_weights_with_the_consensus_match_fpfh_ransac_at_gap_10(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    err = _gap10_consensus(seq, REPO / "registration/weights/fast_teacher.pt")
    assert len(err.mie_r_deg) == 30
    assert err.mie_r_deg.mean() < 1.1 * FPFH_GAP10[0], err.mie_r_deg
    assert err.mie_t_m.mean() < 1.1 * FPFH_GAP10[1], err.mie_t_m
    random = _gap10_consensus(seq, None)
    assert random.mie_r_deg.mean() > 10 * err.mie_r_deg.mean() and random.mie_t_m.mean() > 10 * err.mie_t_m.mean()


def test_the_wide_preset_registers_below_fpfh_ransacs_errors_at_gap_10(kitti_root: Path) -> None:
    """The wide preset's shipped weights with its consensus, from no guess: below FPFH+RANSAC in both."""
    from registration import get_registrar, load_rienet_config

    config = load_rienet_config("wide").model_copy(update={"device": "cpu"})
    assert config.global_estimator == "ransac"
    registrar = get_registrar(config)
    seq = get_sequence("kitti/01", kitti_root)
    pairs = benchmark_pairs(len(seq), gap=10)
    est = [registrar.register(seq[j].points, seq[i].points).transform for i, j in pairs]
    err = pair_errors(np.stack(est), np.stack([np.linalg.inv(seq.gt_poses[i]) @ seq.gt_poses[j] for i, j in pairs]))
    assert len(err.mie_r_deg) == 30
    assert err.mie_r_deg.mean() < FPFH_GAP10[0] and err.mie_t_m.mean() < FPFH_GAP10[1], (err.mie_r_deg.mean(), err.mie_t_m.mean())
