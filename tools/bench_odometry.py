#!/usr/bin/env python
"""Run every odometry method on the given sequences and tabulate the metrics side by side.

Each (method, sequence) runs as its own run_sequence process, so peak RSS is per run; the time
ratio is seconds per frame against kiss-icp on the same sequence in the same invocation. With
--repeat N the methods run in N alternating rounds (kiss-icp first in each), and the times and
ratios are the medians over the rounds: on a shared machine a single pair of runs can differ by
20 % from load alone. Each learned method's per-frame RPE is also paired with kiss-icp's, frame by
frame, as a mean difference and its standard error.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from tools._common import REPO_ROOT, main_guard

VARIANTS: dict[str, list[str]] = {
    "kiss-icp": ["--method", "kiss-icp"],
    "kiss-icp+fpfh": ["--method", "kiss-icp+fpfh"],
    "rienet": ["--method", "rienet"],
    "rienet-only": ["--method", "rienet-only"],
    "rienet-no-loop-closure": ["--method", "rienet", "--no-loop-closure"],
    "rienet-no-keyframes": ["--method", "rienet", "--no-keyframes"],
}
KEYS = ["method", "frames", "path_m", "kitti_t_rel_pct", "kitti_r_rel_deg_per_100m", "ate_rmse_m", "end_error_m", "rpe_rot_deg",
        "rpe_trans_m", "seconds_per_frame", "peak_rss_mb", "keyframes", "keyframe_factors", "loop_closures",
        "loop_closures_withdrawn", "fallbacks", "icp_seeded_by_rienet", "icp_beyond_motion_model", "mean_inlier_weight"]


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("specs", nargs="+", help="kitti/NN, synthetic/NAME or scan folders")
    p.add_argument("--methods", default="kiss-icp,rienet,rienet-only,rienet-no-loop-closure",
                   help=f"comma-separated, from {', '.join(VARIANTS)}")
    p.add_argument("--data-root", type=Path, default=None)
    p.add_argument("--frames", default=None, help="A:B or A:B:STEP, passed to every run")
    p.add_argument("--drop-frames", type=float, default=None, metavar="FRACTION",
                   help="every run drops the same frames (each but the first with this probability)")
    p.add_argument("--drop-seed", type=int, default=None)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--path-from", type=Path, default=None,
                   help="synthetic specs: drive the sensor along this KITTI poses file (e.g. kitti-gt-poses/08.txt), or along NAME.txt of a folder of them (synthetic/00 ... synthetic/10 with kitti-gt-poses/)")
    p.add_argument("--output", type=Path, default=REPO_ROOT / "results" / "bench")
    p.add_argument("--repeat", type=int, default=1,
                   help="rounds of every method; times and the ratio to kiss-icp are medians over rounds "
                        "(accuracy is that of round 1; the runs are deterministic)")
    p.add_argument("--reuse", action="store_true",
                   help="keep (method, sequence) runs that already finished under --output (their metrics.json "
                        "exists) instead of running them again, e.g. to finish an interrupted benchmark")
    return p.parse_args()


def fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def run_method(spec: str, name: str, label: str, out: Path, args: argparse.Namespace) -> dict | None:
    """metrics.json of one run_sequence run ({} without ground truth), or None when it failed."""
    cmd = [sys.executable, str(REPO_ROOT / "tools" / "run_sequence.py"), spec, *VARIANTS[name],
           "--output", str(out), "--no-progress"]
    for flag, value in (("--data-root", args.data_root), ("--frames", args.frames), ("--drop-frames", args.drop_frames),
                        ("--drop-seed", args.drop_seed), ("--config", args.config),
                        ("--path-from", args.path_from if spec.startswith("synthetic/") else None)):
        if value is not None:
            cmd += [flag, str(value)]
    metrics_file = out / "metrics.json"
    if args.reuse and metrics_file.is_file():
        print(f"[bench] {spec} {label}: reusing {metrics_file}", flush=True)
    else:
        print(f"[bench] {spec} {label}", flush=True)
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            out.mkdir(parents=True, exist_ok=True)
            (out / "stderr.txt").write_text(proc.stderr)
            tail = "\n    ".join(proc.stderr.strip().splitlines()[-8:])
            print(f"[bench] {spec} {label} failed (exit {proc.returncode}; {out / 'stderr.txt'}):\n    {tail}",
                  file=sys.stderr)
            return None
    if not metrics_file.is_file():
        print(f"[bench] {spec} {label}: no ground truth, no metrics", file=sys.stderr)
        return {}
    return json.loads(metrics_file.read_text())


def summarise(spec: str, methods: list[str], runs: dict[str, list[dict]]) -> list[dict]:
    """One row per method: round 1's metrics, median seconds per frame, and the median over rounds
    of the ratio to kiss-icp's time in the same round."""
    base = {m["bench_round"]: m["seconds_per_frame"] for m in runs.get("kiss-icp", [])}
    rows = []
    for name in methods:
        if not runs[name]:
            continue
        spf = [m["seconds_per_frame"] for m in runs[name]]
        row = dict(runs[name][0], method=name, sequence=spec, seconds_per_frame=float(np.median(spf)))
        row.pop("bench_round")
        paired = [m["seconds_per_frame"] / base[m["bench_round"]] for m in runs[name] if m["bench_round"] in base]
        row["time_ratio_to_kiss_icp"] = float(np.median(paired)) if paired else None
        if len(spf) > 1:
            row["seconds_per_frame_rounds"] = spf
            row["time_ratio_rounds"] = paired
        rows.append(row)
    return rows


def add_paired_rpe(rows: list[dict], folders: dict[str, Path]) -> None:
    """Each non-baseline row gains its per-frame RPE minus kiss-icp's, paired frame by frame over
    their round-1 runs' rpe_per_frame.csv (mean and standard error; odom.metrics.paired_difference)."""
    from odom.metrics import paired_difference, read_rpe_per_frame

    base_file = folders["kiss-icp"] / "rpe_per_frame.csv" if "kiss-icp" in folders else None
    if base_file is None or not base_file.is_file():
        return
    base = read_rpe_per_frame(base_file)
    for row in rows:
        name = row["method"]
        run_file = folders[name] / "rpe_per_frame.csv" if name in folders else None
        if name == "kiss-icp" or run_file is None or not run_file.is_file():
            continue
        run = read_rpe_per_frame(run_file)
        if len(run[0]) != len(base[0]) or len(run[0]) < 2:
            continue
        d = paired_difference(*base, *run)
        row.update(rpe_rot_diff_vs_kiss_icp_deg=d.rot_deg, rpe_rot_diff_se_deg=d.rot_se_deg,
                   rpe_trans_diff_vs_kiss_icp_m=d.trans_m, rpe_trans_diff_se_m=d.trans_se_m)


COUNTS = ("keyframes", "keyframe_factors", "loop_closures", "loop_closures_withdrawn", "fallbacks", "icp_seeded_by_rienet", "icp_beyond_motion_model")


def set_rows(rows: list[dict], metrics_files: dict[tuple[str, str], Path]) -> list[dict]:
    """With several sequences, one 'all (N)' row per method: the devkit's overall errors over every
    segment of its sequences (odom.metrics.combine_sequences), frame-weighted time, summed counts."""
    from odom.metrics import RunMetrics, combine_sequences

    out = []
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for name in methods:
        mine = [r for r in rows if r["method"] == name and r.get("path_m") is not None]
        if len(mine) < 2:
            continue
        runs = [RunMetrics.from_json(metrics_files[(r["sequence"], name)]) for r in mine]
        o = combine_sequences([r["sequence"] for r in mine], runs)
        frames = sum(r["frames"] for r in mine)
        spf = sum(r["frames"] * r["seconds_per_frame"] for r in mine) / frames
        row = dict(sequence=f"all ({len(mine)})", method=name, frames=frames, path_m=o.path_m,
                   kitti_t_rel_pct=o.t_rel_pct, kitti_r_rel_deg_per_100m=o.r_rel_deg_per_100m,
                   mean_t_rel_pct=o.mean_t_rel_pct, mean_r_rel_deg_per_100m=o.mean_r_rel_deg_per_100m,
                   segments=o.segments, ate_rmse_m=o.ate_rmse_m, rpe_rot_deg=o.rpe_rot_deg, rpe_trans_m=o.rpe_trans_m,
                   seconds_per_frame=spf, peak_rss_mb=max(r["peak_rss_mb"] for r in mine))
        for key in COUNTS:
            values = [r.get(key) for r in mine]
            row[key] = None if any(v is None for v in values) else sum(values)
        reasons = [r.get("fallback_reasons") for r in mine]
        if all(x is not None for x in reasons):
            row["fallback_reasons"] = {k: sum(x[k] for x in reasons) for k in reasons[0]}
        out.append(row)
    base = next((r for r in out if r["method"] == "kiss-icp"), None)
    for row in out:
        row["time_ratio_to_kiss_icp"] = row["seconds_per_frame"] / base["seconds_per_frame"] if base else None
    return out


def paired_cell(row: dict, key: str, se_key: str) -> str:
    if row.get(key) is None:
        return "n/a"
    return f"{row[key]:+.5f} ± {row[se_key]:.5f}"


def reasons_cell(row: dict) -> str:
    """metrics.json's fallback_reasons, largest first (odom.metrics.FallbackCounts.summary)."""
    from odom.metrics import FallbackCounts

    reasons = row.get("fallback_reasons")
    return "n/a" if reasons is None else FallbackCounts(**reasons).summary()


def main() -> int:
    from odom.errors import ConfigError

    args = parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in VARIANTS]
    if unknown:
        raise ConfigError(f"--methods: unknown {unknown}; known: {', '.join(VARIANTS)}")
    if "kiss-icp" in methods:  # the baseline first, for the time ratio
        methods = ["kiss-icp"] + [m for m in methods if m != "kiss-icp"]
    if args.repeat < 1:
        raise ConfigError(f"--repeat must be at least 1, got {args.repeat}")
    rows, failed = [], []
    metrics_files: dict[tuple[str, str], Path] = {}
    for spec in args.specs:
        runs: dict[str, list[dict]] = {name: [] for name in methods}
        for r in range(1, args.repeat + 1):
            for name in methods:
                out = args.output / spec.replace("/", "_") / (name if r == 1 else f"{name}.round{r}")
                label = name if args.repeat == 1 else f"{name} (round {r}/{args.repeat})"
                m = run_method(spec, name, label, out, args)
                if m is None:
                    failed.append(f"{spec} {label}")
                elif m:
                    runs[name].append(dict(m, bench_round=r))
        spec_rows = summarise(spec, methods, runs)
        add_paired_rpe(spec_rows, {name: args.output / spec.replace("/", "_") / name for name in methods if runs[name]})
        rows += spec_rows
        metrics_files.update({(spec, name): args.output / spec.replace("/", "_") / name / "metrics.json"
                              for name in methods if runs[name]})
    rows += set_rows(rows, metrics_files)
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "odometry.json").write_text(json.dumps(rows, indent=2))
    cols = ["sequence"] + KEYS + ["time_ratio_to_kiss_icp"]
    paired = ["fallback reasons", "rpe_rot_deg - kiss-icp (paired, ± SE)", "rpe_trans_m - kiss-icp (paired, ± SE)"]
    lines = ["| " + " | ".join(cols + paired) + " |", "|" + "---|" * (len(cols) + len(paired))]
    lines += ["| " + " | ".join([fmt(r.get(c)) for c in cols]
                                + [reasons_cell(r),
                                   paired_cell(r, "rpe_rot_diff_vs_kiss_icp_deg", "rpe_rot_diff_se_deg"),
                                   paired_cell(r, "rpe_trans_diff_vs_kiss_icp_m", "rpe_trans_diff_se_m")]) + " |"
              for r in rows]
    table = "\n".join(lines) + "\n"
    (args.output / "odometry.md").write_text(table)
    print(table)
    print(f"written: {args.output / 'odometry.md'}, {args.output / 'odometry.json'}")
    if failed:
        print(f"[bench] failed runs: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
