"""The shipped weights on real KITTI pairs, and the accuracy benchmark tool's outputs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from odom.datasets import get_sequence
from registration.api import Registrar
from registration.bench import benchmark_pairs, get_method
from registration.config import load_rienet_config
from registration.metrics import pair_errors

REPO = Path(__file__).resolve().parents[1]


def _bench_tool():
    """tools/bench_registration.py as a module, so its main(argv) runs in this process."""
    spec = importlib.util.spec_from_file_location("bench_registration_tool", REPO / "tools" / "bench_registration.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


KEYS = {"mae_r_deg", "mae_t_m", "mie_r_deg", "mie_t_m", "ms_per_pair", "pairs", "gap"}

# registration/weights/fast.pt on these 5 pairs, each registered with 4 sampling seeds (20
# registrations; the true motion is ~1.0 m per pair), measured 2026-12-14 (MODEL_CARD.md): rotation
# mean 1.95 deg, max 5.38 deg; translation mean 1.26 m, max 2.23 m, i.e. WORSE than estimating no
# motion at all. One seed alone is not a measurement: over four permutations of the same voxels the
# 5-pair mean ranged 0.55-1.35 m. The target (0.2 deg, 10 cm) is MISSED by these
# under-trained CPU weights. (A retrained candidate reached 1.40 deg / 0.89 m but broke loop closure
# on the demo town and is not shipped: MODEL_CARD.md.)
SEEDS = (0, 1, 2, 3)
MAX_ROT_DEG = 7.0  # any single registration
MAX_TRANS_M = 2.6
MEAN_ROT_DEG = 2.3  # over all 20
MEAN_TRANS_M = 1.45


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
    err = pair_errors(np.stack(est), np.stack(ref))
    assert len(err.mie_r_deg) == len(SEEDS) * 5
    assert err.mie_r_deg.max() < MAX_ROT_DEG, err.mie_r_deg
    assert err.mie_t_m.max() < MAX_TRANS_M, err.mie_t_m
    assert err.mie_r_deg.mean() < MEAN_ROT_DEG, err.mie_r_deg
    assert err.mie_t_m.mean() < MEAN_TRANS_M, err.mie_t_m


# The same weights from the odometry's situation: a constant-velocity guess (the previous pair's
# true motion, within 8 mm / 0.16 deg here) and guided matching among each point's 8 nearest target
# points. Measured 2026-12-14 over 4 seeds x 5 pairs: rotation mean 0.125 deg, max 0.229 deg;
# translation mean 6.7 cm, max 11.5 cm. Rotation improves on the guess; translation does not (the
# guess is better than 2048 sampled points resolve). Dense matching from the same guess: 1.23 deg / 0.78 m.
GUIDED_PAIRS = ((5, 6), (13, 14), (21, 22), (29, 30), (37, 38))


def test_shipped_fast_weights_guided_from_a_constant_velocity_guess(kitti_root: Path) -> None:
    seq = get_sequence("kitti/01", kitti_root)
    gt = seq.gt_poses
    est, ref = [], []
    for seed in SEEDS:
        cfg = load_rienet_config("fast").model_copy(update={"device": "cpu", "seed": seed})
        registrar = Registrar(cfg, weights="default")
        for i, j in GUIDED_PAIRS:
            guess = np.linalg.inv(gt[i - 1]) @ gt[i]
            est.append(registrar.register(seq[j].points, seq[i].points, init=guess, candidates=8).transform)
            ref.append(np.linalg.inv(gt[i]) @ gt[j])
    err = pair_errors(np.stack(est), np.stack(ref))
    assert err.mie_r_deg.max() < 0.35 and err.mie_r_deg.mean() < 0.17, err.mie_r_deg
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
    from odom.errors import ConfigError

    with pytest.raises(ConfigError):
        get_method("sift")


# consecutive scans (~1 m apart): ICP converges; the under-trained fast weights stay near their 5-pair limits above
LIMITS = {"icp": (0.5, 0.3), "rienet-fast": (MAX_ROT_DEG, MAX_TRANS_M)}


def test_bench_tool_writes_json_and_table(kitti_root: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench"
    argv = ["kitti/01", "--data-root", str(kitti_root), "--gap", "1", "--max-pairs", "2", "--methods", "rienet-fast,icp", "--json-dir", str(out)]
    assert _bench_tool().main(argv) == 0
    stdout = capsys.readouterr().out
    for method in ("rienet-fast", "icp"):
        data = json.loads((out / f"{method}.json").read_text())
        assert KEYS <= data.keys()
        assert data["pairs"] == 2 and data["gap"] == 1
        assert 0.0 <= data["mie_r_deg"] < LIMITS[method][0] and 0.0 <= data["mie_t_m"] < LIMITS[method][1], data
        assert data["mae_r_deg"] <= data["mie_r_deg"] + 1e-9  # |euler| mean <= the angle for small errors
    table = (out / "table.md").read_text()
    assert "| rienet-fast |" in table and "| icp |" in table and "MIE(t) m" in table
    assert "| icp |" in stdout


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
