"""tools/bench_robustness.py: the conditions it passes to each run and the table it writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools import bench_robustness as rb


def _args(tmp_path: Path, *extra: str):
    return rb.parse_args(["kitti/01", "synthetic/08", "--frames", "0:40", "--max-frames", "120",
                          "--output", str(tmp_path), *extra])


def test_each_condition_becomes_run_sequence_options(tmp_path: Path) -> None:
    args = _args(tmp_path, "--weights", "w.pt")
    step8, drop = rb.CONDITIONS[3], rb.CONDITIONS[4]
    kitti = rb.run_args(args, "kitti/01", step8)
    assert kitti.frames == "0:40:8" and kitti.drop_frames is None and kitti.drop_seed is None
    synthetic = rb.run_args(args, "synthetic/08", drop)
    assert synthetic.frames == "::1" and synthetic.drop_frames == 0.3 and synthetic.drop_seed == 0
    import yaml

    assert yaml.safe_load(synthetic.config.read_text()) == {
        "odometry": {"rienet_weights": str(Path("w.pt").resolve())}, "data": {"synthetic": {"max_frames": 120}}}
    assert yaml.safe_load(kitti.config.read_text()) == {"odometry": {"rienet_weights": str(Path("w.pt").resolve())}}
    assert rb.run_args(_args(tmp_path), "kitti/01", step8).config is None  # nothing to set


def test_a_config_is_the_base_of_every_runs_config(tmp_path: Path) -> None:
    import yaml

    base = tmp_path / "triggers.yaml"
    base.write_text("odometry: {rienet_schedule: triggers}\ndata: {synthetic: {beams: 16}}\n")
    args = _args(tmp_path, "--weights", "w.pt", "--config", str(base))
    assert yaml.safe_load(rb.run_args(args, "synthetic/08", rb.CONDITIONS[0]).config.read_text()) == {
        "odometry": {"rienet_schedule": "triggers", "rienet_weights": str(Path("w.pt").resolve())},
        "data": {"synthetic": {"beams": 16, "max_frames": 120}}}
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n")
    from odom.errors import ConfigError

    with pytest.raises(ConfigError, match="bad.yaml"):
        rb.run_args(_args(tmp_path, "--config", str(bad)), "kitti/01", rb.CONDITIONS[0])


def test_a_row_and_its_table_line(tmp_path: Path) -> None:
    metrics = {"frames": 10, "kitti_t_rel_pct": None, "rpe_rot_deg": 0.08, "rpe_trans_m": 0.046, "ate_rmse_m": 0.035,
               "end_error_m": 0.19, "seconds_per_frame": 0.5,
               "reinitialisations": {"start": 1, "low_rate": 2, "gap": 0, "icp_health": 1, "kept_global": 2,
                                     "global_runs": 3, "global_ms": 450.0},
               "stage_ms": {"reinit_ms": 120.0}}
    row = rb.row_of("kitti/01", rb.CONDITIONS[2], "kiss-icp+fpfh", metrics, base_s=0.25)
    assert row.time_ratio == 2.0 and row.ms_per_reinit == pytest.approx(300.0)  # 120 ms x 10 frames / 4
    assert row.ms_per_global == pytest.approx(150.0)  # 450 ms over 3 global runs
    lines = rb.markdown([row]).splitlines()
    assert lines[2] == ("| kitti/01 | step 4 | kiss-icp+fpfh | 10 | n/a | 0.0800 / 4.60 | 0.035 | 0.19 | 500 | 2.00 "
                        "| start 1, low_rate 2, icp_health 1 (global kept 2) | 300 | 150 |")
    kiss = rb.row_of("kitti/01", rb.CONDITIONS[2], "kiss-icp", dict(metrics, reinitialisations=None), base_s=0.5)
    assert kiss.reinit == "n/a" and kiss.ms_per_reinit is None and kiss.ms_per_global is None and kiss.time_ratio == 1.0
    no_global = dict(metrics, reinitialisations=dict(metrics["reinitialisations"], global_runs=0, global_ms=0.0))
    assert rb.row_of("kitti/01", rb.CONDITIONS[2], "rienet", no_global, base_s=0.5).ms_per_global is None


def test_unknown_methods_and_conditions_are_named() -> None:
    from odom.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown \\['icp'\\]"):
        rb.selected("kiss-icp,icp", list(rb.METHODS), "methods")
    assert rb.selected("step 2, drop 30 %", [c.name for c in rb.CONDITIONS], "conditions") == ["step 2", "drop 30 %"]


def test_the_help_prints(capsys) -> None:
    """The conditions' names carry '%', which argparse would read as a format in the help text."""
    with pytest.raises(SystemExit) as exit_:
        rb.parse_args(["--help"])
    assert exit_.value.code == 0
    assert "drop 30 %" in capsys.readouterr().out
