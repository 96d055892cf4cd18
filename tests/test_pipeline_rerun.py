"""A short synthetic run recorded with --rerun-save: every entity path is in the .rrd."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ISSUE_ENTITY_PATHS as EXPECTED

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("rerun")
    cfg = tmp / "cfg.yaml"
    cfg.write_text(f"data:\n  cache_dir: {tmp / 'cache'}\n  synthetic:\n    length_m: 40\n")
    rrd = tmp / "run.rrd"
    out = tmp / "out"
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "run_sequence.py"), "synthetic/rr10", "--frames", "0:10",
         "--config", str(cfg), "--rerun-save", str(rrd), "--output", str(out), "--no-progress"],
        capture_output=True, text=True, timeout=600, cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    return rrd, out


def test_rrd_has_every_entity(recorded) -> None:
    from rerun.chunk import RrdReader

    rrd, _ = recorded
    schema = RrdReader(str(rrd)).store().schema()
    paths = {str(c.entity_path).lstrip("/") for c in schema.component_columns()}
    missing = [p for p in EXPECTED if p not in paths]
    assert not missing, f"missing entities: {missing}; have {sorted(paths)}"


def test_one_ego_sample_per_frame(recorded) -> None:
    from rerun.chunk import RrdReader

    rrd, _ = recorded
    chunks = RrdReader(str(rrd)).store().stream().to_chunks()
    ego_rows = sum(c.num_rows for c in chunks if c.entity_path == "/world/ego")
    assert ego_rows == 10


def test_report_written_beside_recording(recorded) -> None:
    _, out = recorded
    for name in ("report.md", "trajectory.png", "errors.png", "inliers.png", "metrics.json"):
        assert (out / name).is_file(), name
