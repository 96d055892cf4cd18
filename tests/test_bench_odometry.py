"""tools/bench_odometry.py: the table and JSON, --reuse of finished runs, and failed runs' stderr."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "bench_odometry.py"


def bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=900, cwd=REPO)


def test_bench_table_reuse_and_failure(kitti_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    common = ["kitti/01", "--data-root", str(kitti_root), "--frames", "0:6", "--output", str(out)]
    proc = bench(*common, "--methods", "kiss-icp")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads((out / "odometry.json").read_text())
    assert [(r["sequence"], r["method"], r["frames"]) for r in rows] == [("kitti/01", "kiss-icp", 6)]
    assert rows[0]["time_ratio_to_kiss_icp"] == 1.0 and rows[0]["rpe_trans_m"] < 0.1
    table = (out / "odometry.md").read_text().splitlines()
    assert len(table) == 3 and table[2].startswith("| kitti/01 | kiss-icp | 6 |")

    metrics = out / "kitti_01" / "kiss-icp" / "metrics.json"
    stamp = metrics.stat().st_mtime_ns
    proc = bench(*common, "--methods", "kiss-icp", "--reuse")
    assert proc.returncode == 0 and "reusing" in proc.stdout
    assert metrics.stat().st_mtime_ns == stamp
    assert json.loads((out / "odometry.json").read_text())[0]["rpe_trans_m"] == rows[0]["rpe_trans_m"]

    bad = tmp_path / "bad.yaml"
    bad.write_text("odometry: {no_such_key: 1}\n")
    proc = bench(*common, "--methods", "kiss-icp", "--config", str(bad), "--output", str(tmp_path / "failed"))
    assert proc.returncode == 1 and "failed (exit" in proc.stderr and "no_such_key" in proc.stderr
    assert "no_such_key" in (tmp_path / "failed" / "kitti_01" / "kiss-icp" / "stderr.txt").read_text()
    assert json.loads((tmp_path / "failed" / "odometry.json").read_text()) == []


def _load_tool():
    import importlib.util

    sys.path.insert(0, str(TOOL.parent))
    spec = importlib.util.spec_from_file_location("bench_odometry_tool", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_repeated_rounds_report_median_times_and_paired_ratios() -> None:
    tool = _load_tool()
    runs = {
        "kiss-icp": [{"bench_round": 1, "seconds_per_frame": 0.10, "ate_rmse_m": 1.0},
                     {"bench_round": 2, "seconds_per_frame": 0.20, "ate_rmse_m": 1.0},
                     {"bench_round": 3, "seconds_per_frame": 0.12, "ate_rmse_m": 1.0}],
        # round 2 failed for rienet: its ratios pair rounds 1 and 3 only
        "rienet": [{"bench_round": 1, "seconds_per_frame": 0.14, "ate_rmse_m": 0.5},
                   {"bench_round": 3, "seconds_per_frame": 0.30, "ate_rmse_m": 0.5}],
    }
    kiss, rienet = tool.summarise("kitti/01", ["kiss-icp", "rienet"], runs)
    assert kiss["seconds_per_frame"] == 0.12 and kiss["time_ratio_to_kiss_icp"] == 1.0
    assert kiss["seconds_per_frame_rounds"] == [0.10, 0.20, 0.12] and "bench_round" not in kiss
    assert rienet["seconds_per_frame"] == 0.22  # median of 0.14 and 0.30
    assert rienet["time_ratio_rounds"] == [0.14 / 0.10, 0.30 / 0.12]
    assert abs(rienet["time_ratio_to_kiss_icp"] - (1.4 + 2.5) / 2) < 1e-12
    assert rienet["ate_rmse_m"] == 0.5 and rienet["sequence"] == "kitti/01"


def test_bench_repeat_runs_every_round(kitti_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    proc = bench("kitti/01", "--data-root", str(kitti_root), "--frames", "0:4", "--output", str(out),
                 "--methods", "kiss-icp", "--repeat", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = json.loads((out / "odometry.json").read_text())
    assert len(row["seconds_per_frame_rounds"]) == 2 and row["time_ratio_to_kiss_icp"] == 1.0
    assert (out / "kitti_01" / "kiss-icp.round2" / "metrics.json").is_file()
    assert bench("kitti/01", "--repeat", "0", "--output", str(out)).returncode != 0


def test_interleaved_speed_rounds_and_ratio(kitti_root: Path) -> None:
    from dataclasses import asdict

    import numpy as np
    import pytest

    from odom.config import load_config
    from odom.datasets import get_sequence
    from odom.errors import ConfigError
    from odom.speed import interleaved_speed

    seq = get_sequence("kitti/01", kitti_root)
    frames = [seq[i] for i in range(3)]
    kiss = load_config(None)
    kiss.odometry.method = "kiss-icp"
    learned = load_config(None)
    learned.odometry.rienet_schedule = "every_frame"  # every stage runs on every frame
    done = []
    result = interleaved_speed(frames, kiss, learned, rounds=2, progress=lambda d, t: done.append((d, t)))
    assert done == [(1, 6), (2, 6), (3, 6), (4, 6), (5, 6), (6, 6)]
    assert (result.baseline, result.candidate, result.frames, len(result.rounds)) == ("kiss-icp", "rienet", 3, 2)
    assert all(r.baseline_ms > 0 and r.candidate_ms > 0 for r in result.rounds)
    assert result.ratio == float(np.median([r.candidate_ms / r.baseline_ms for r in result.rounds]))
    # the learned front end's stages split its own time, which the interleaved timer encloses
    for r in result.rounds:
        split = sum(asdict(r.candidate_stages).values())
        assert 0.98 * r.candidate_ms <= split <= r.candidate_ms, (split, r.candidate_ms)
        assert r.candidate_stages.prepare_ms > 0 and r.candidate_stages.rienet_ms > 0
    medians = result.candidate_stages
    assert medians.refine_ms == float(np.median([r.candidate_stages.refine_ms for r in result.rounds]))
    # frame 1 is re-initialised (the start); the ratio without it takes exactly that stage out
    assert all(r.candidate_stages.reinit_ms > 0 for r in result.rounds)
    assert result.ratio_without_reinit == pytest.approx(float(np.median(
        [(r.candidate_ms - r.candidate_stages.reinit_ms) / r.baseline_ms for r in result.rounds])), rel=1e-12)
    assert result.ratio_without_reinit < result.ratio
    assert interleaved_speed(frames, kiss, kiss, rounds=1).candidate_stages is None  # kiss-icp reports no stages
    with pytest.raises(ConfigError, match="rounds"):
        interleaved_speed(frames, kiss, learned, rounds=0)
    with pytest.raises(ConfigError, match="at least 2 frames"):
        interleaved_speed(frames[:1], kiss, learned)


def test_bench_speed_tool_writes_json(kitti_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "speed.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "bench_speed.py"), "kitti/01", "--data-root", str(kitti_root),
                           "--frames", "0:3", "--rounds", "1", "--method", "rienet-only", "--json", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["frames"] == 3 and data["candidate"] == "rienet-only" and len(data["rounds"]) == 1
    assert data["ratio"] == data["rounds"][0]["candidate_ms"] / data["rounds"][0]["baseline_ms"]
    assert "rienet-only / kiss-icp on kitti/01 (3 frames)" in proc.stdout
    stages = data["candidate_stages"]  # rienet-only never refines: no time in that stage
    assert stages["refine_ms"] == 0.0 and stages["prepare_ms"] > 0 and stages == data["rounds"][0]["candidate_stages"]
    assert "rienet-only by stage, ms/frame (median of rounds): prepare " in proc.stdout


def test_bench_pairs_each_method_rpe_with_kiss_icp(kitti_root: Path, tmp_path: Path) -> None:
    """The table's paired columns: rienet-only's per-frame RPE minus kiss-icp's over the same frames."""
    from odom.metrics import FallbackCounts, paired_difference, read_rpe_per_frame

    out = tmp_path / "bench"
    proc = bench("kitti/01", "--data-root", str(kitti_root), "--frames", "0:5", "--output", str(out),
                 "--methods", "kiss-icp,rienet-only")
    assert proc.returncode == 0, proc.stderr[-2000:]
    kiss, learned = json.loads((out / "odometry.json").read_text())
    assert "rpe_rot_diff_vs_kiss_icp_deg" not in kiss
    folder = out / "kitti_01"
    rot_k, trans_k = read_rpe_per_frame(folder / "kiss-icp" / "rpe_per_frame.csv")
    rot_l, trans_l = read_rpe_per_frame(folder / "rienet-only" / "rpe_per_frame.csv")
    assert rot_k.shape == trans_l.shape == (4,)
    assert abs(trans_k.mean() - kiss["rpe_trans_m"]) < 1e-8 and abs(rot_l.mean() - learned["rpe_rot_deg"]) < 1e-8
    d = paired_difference(rot_k, trans_k, rot_l, trans_l)
    assert learned["rpe_trans_diff_vs_kiss_icp_m"] == d.trans_m and learned["rpe_rot_diff_se_deg"] == d.rot_se_deg
    # the paired mean is the difference of the two RPE means
    assert abs(d.trans_m - (learned["rpe_trans_m"] - kiss["rpe_trans_m"])) < 1e-8
    table = (out / "odometry.md").read_text().splitlines()
    assert table[2].endswith("| none | n/a | n/a |")  # kiss-icp: no fallback reasons, no pairing
    reasons = FallbackCounts(**learned["fallback_reasons"])
    assert reasons.total == learned["fallbacks"] >= 1
    assert f"| {reasons.summary()} | {d.rot_deg:+.5f}" in table[3]
    assert table[3].endswith(f"| {d.rot_deg:+.5f} ± {d.rot_se_deg:.5f} | {d.trans_m:+.5f} ± {d.trans_se_m:.5f} |")


def test_bench_adds_the_set_of_sequences(kitti_root: Path, tmp_path: Path) -> None:
    """Several sequences: an 'all (N)' row per method, combined exactly from the sequences' rows."""
    root = tmp_path / "kitti"
    (root / "sequences").mkdir(parents=True)
    (root / "poses").mkdir()
    for name in ("01", "02"):  # 02: the same 40 real frames under another name
        (root / "sequences" / name).symlink_to((kitti_root / "sequences" / "01").resolve())
        (root / "poses" / f"{name}.txt").write_text((kitti_root / "poses" / "01.txt").read_text())
    out = tmp_path / "bench"
    proc = bench("kitti/01", "kitti/02", "--data-root", str(root), "--frames", "0:5", "--output", str(out),
                 "--methods", "kiss-icp")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads((out / "odometry.json").read_text())
    assert [r["sequence"] for r in rows] == ["kitti/01", "kitti/02", "all (2)"]
    one, two, both = rows
    assert both["frames"] == 10 and both["path_m"] == one["path_m"] + two["path_m"]
    assert abs(both["rpe_trans_m"] - (4 * one["rpe_trans_m"] + 4 * two["rpe_trans_m"]) / 8) < 1e-12
    assert abs(both["ate_rmse_m"] - ((5 * one["ate_rmse_m"] ** 2 + 5 * two["ate_rmse_m"] ** 2) / 10) ** 0.5) < 1e-12
    assert both["kitti_t_rel_pct"] is None and both["segments"] == 0  # 5 frames: no 100 m segment
    assert both["fallbacks"] == 0 and both["time_ratio_to_kiss_icp"] == 1.0
    table = (out / "odometry.md").read_text().splitlines()
    assert table[4].startswith("| all (2) | kiss-icp | 10 |")
