#!/usr/bin/env python
"""Run every odometry method on the given sequences and tabulate the metrics side by side.

Each (method, sequence) runs as its own run_sequence process, so peak RSS is per run; the time
ratio is seconds per frame against kiss-icp on the same sequence in the same invocation.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO_ROOT, main_guard  # noqa: E402

VARIANTS: dict[str, list[str]] = {
    "kiss-icp": ["--method", "kiss-icp"],
    "rienet": ["--method", "rienet"],
    "rienet-only": ["--method", "rienet-only"],
    "rienet-no-loop-closure": ["--method", "rienet", "--no-loop-closure"],
    "rienet-no-keyframes": ["--method", "rienet", "--no-keyframes"],
}
KEYS = ["method", "frames", "path_m", "kitti_t_rel_pct", "kitti_r_rel_deg_per_100m", "ate_rmse_m", "end_error_m", "rpe_rot_deg",
        "rpe_trans_m", "seconds_per_frame", "peak_rss_mb", "keyframes", "loop_closures", "fallbacks",
        "mean_inlier_weight"]


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("specs", nargs="+", help="kitti/NN, synthetic/NAME or scan folders")
    p.add_argument("--methods", default="kiss-icp,rienet,rienet-only,rienet-no-loop-closure",
                   help=f"comma-separated, from {', '.join(VARIANTS)}")
    p.add_argument("--data-root", type=Path, default=None)
    p.add_argument("--frames", default=None)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--path-from", type=Path, default=None,
                   help="synthetic specs: drive the sensor along this KITTI poses file (e.g. kitti-gt-poses/08.txt)")
    p.add_argument("--output", type=Path, default=REPO_ROOT / "results" / "bench")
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


def main() -> int:
    from odom.errors import ConfigError

    args = parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in VARIANTS]
    if unknown:
        raise ConfigError(f"--methods: unknown {unknown}; known: {', '.join(VARIANTS)}")
    if "kiss-icp" in methods:  # the baseline first, for the time ratio
        methods = ["kiss-icp"] + [m for m in methods if m != "kiss-icp"]
    rows, failed = [], []
    for spec in args.specs:
        base_spf = None
        for name in methods:
            out = args.output / spec.replace("/", "_") / name
            cmd = [sys.executable, str(REPO_ROOT / "tools" / "run_sequence.py"), spec, *VARIANTS[name],
                   "--output", str(out), "--no-progress"]
            for flag, value in (("--data-root", args.data_root), ("--frames", args.frames), ("--config", args.config),
                                ("--path-from", args.path_from if spec.startswith("synthetic/") else None)):
                if value is not None:
                    cmd += [flag, str(value)]
            metrics_file = out / "metrics.json"
            if args.reuse and metrics_file.is_file():
                print(f"[bench] {spec} {name}: reusing {metrics_file}", flush=True)
            else:
                print(f"[bench] {spec} {name}", flush=True)
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    out.mkdir(parents=True, exist_ok=True)
                    (out / "stderr.txt").write_text(proc.stderr)
                    tail = "\n    ".join(proc.stderr.strip().splitlines()[-8:])
                    print(f"[bench] {spec} {name} failed (exit {proc.returncode}; {out / 'stderr.txt'}):\n    {tail}",
                          file=sys.stderr)
                    failed.append(f"{spec} {name}")
                    continue
            if not metrics_file.is_file():
                print(f"[bench] {spec} {name}: no ground truth, no metrics", file=sys.stderr)
                continue
            m = json.loads(metrics_file.read_text())
            m["method"] = name
            m["sequence"] = spec
            if name == "kiss-icp":
                base_spf = m["seconds_per_frame"]
            m["time_ratio_to_kiss_icp"] = m["seconds_per_frame"] / base_spf if base_spf else None
            rows.append(m)
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "odometry.json").write_text(json.dumps(rows, indent=2))
    cols = ["sequence"] + KEYS + ["time_ratio_to_kiss_icp"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    table = "\n".join(lines) + "\n"
    (args.output / "odometry.md").write_text(table)
    print(table)
    print(f"written: {args.output / 'odometry.md'}, {args.output / 'odometry.json'}")
    if failed:
        print(f"[bench] failed runs: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    main_guard(main)
