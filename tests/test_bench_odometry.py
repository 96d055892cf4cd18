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
