#!/usr/bin/env python
"""Odometry where the motion model breaks: every method at frame steps 1, 2, 4 and 8 and with 30 %
of the frames dropped, on each sequence, side by side.

Each (sequence, condition, method) is one run_sequence process (tools/bench_odometry.py's runner);
the time ratio is against kiss-icp on the same sequence and condition. Synthetic sequences are cut
to --max-frames scans before the condition applies. The table goes to OUTPUT/robustness.md (and
--table), the rows to OUTPUT/robustness.json.

    tools/bench_robustness.py kitti/01 synthetic/08 --data-root ../shared/data/kitti \\
        --path-from ../shared/data/kitti-gt-poses --frames 0:40 --max-frames 400
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

from tools._common import REPO_ROOT, main_guard

METHODS = ("kiss-icp", "kiss-icp+fpfh", "rienet")


@dataclass
class Condition:
    name: str  # "step 4", "drop 30 %"
    step: int = 1
    drop: float | None = None  # fraction of frames dropped (each but the first)


CONDITIONS = [Condition("step 1"), Condition("step 2", 2), Condition("step 4", 4), Condition("step 8", 8),
              Condition("drop 30 %", 1, 0.3)]


@dataclass
class Row:
    sequence: str
    condition: str
    method: str
    frames: int
    t_rel_pct: float | None
    rpe_rot_deg: float | None
    rpe_trans_m: float | None
    ate_m: float | None
    end_error_m: float | None
    ms_per_frame: float
    time_ratio: float | None  # to kiss-icp on the same sequence and condition
    reinit: str  # re-initialisations by trigger, or n/a
    ms_per_reinit: float | None  # mean wall time of one re-initialisation
    ms_per_global: float | None = None  # mean wall time of one global registration within them


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("specs", nargs="+", help="kitti/NN or synthetic/NAME")
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated, from {', '.join(METHODS)}")
    p.add_argument("--conditions", default=",".join(c.name for c in CONDITIONS),
                   help="comma-separated, from: " + ", ".join(c.name for c in CONDITIONS).replace("%", "%%"))
    p.add_argument("--data-root", type=Path, default=None)
    p.add_argument("--path-from", type=Path, default=None, help="synthetic specs: KITTI poses to drive along")
    p.add_argument("--frames", default=None, help="A:B of the real sequences before the step (e.g. 0:40)")
    p.add_argument("--max-frames", type=int, default=400, help="synthetic sequences: this many scans before the step")
    p.add_argument("--weights", default=None, help="RIENet weights for rienet (default: the shipped default)")
    p.add_argument("--config", type=Path, default=None,
                   help="pipeline YAML every run starts from (--weights and --max-frames set over it)")
    p.add_argument("--drop-seed", type=int, default=0)
    p.add_argument("--output", type=Path, default=REPO_ROOT / "results" / "robustness")
    p.add_argument("--table", type=Path, default=None, help="also write the markdown table here")
    p.add_argument("--reuse", action="store_true", help="keep runs whose metrics.json exists")
    return p.parse_args(argv)


def run_config(args: argparse.Namespace, spec: str) -> Path | None:
    """The pipeline YAML every run of `spec` gets: --config's, with the weights and the synthetic cut."""
    from odom.yamlio import read_yaml_mapping

    data: dict = {} if args.config is None else read_yaml_mapping(args.config)
    if args.weights is not None:
        data.setdefault("odometry", {})["rienet_weights"] = str(Path(args.weights).resolve())
    if spec.startswith("synthetic/"):
        data.setdefault("data", {}).setdefault("synthetic", {})["max_frames"] = args.max_frames
    if not data:
        return None
    path = args.output / spec.replace("/", "_") / "config.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


def run_args(args: argparse.Namespace, spec: str, condition: Condition) -> argparse.Namespace:
    """bench_odometry.run_method's options for one (sequence, condition)."""
    start_stop = args.frames if spec.startswith("kitti/") and args.frames else ":"
    return argparse.Namespace(
        data_root=args.data_root, frames=f"{start_stop}:{condition.step}", drop_frames=condition.drop,
        drop_seed=args.drop_seed if condition.drop is not None else None, config=run_config(args, spec),
        path_from=args.path_from, reuse=args.reuse)


def row_of(spec: str, condition: Condition, method: str, m: dict, base_s: float | None) -> Row:
    from odom.metrics import ReinitCounts

    reinit = None if m.get("reinitialisations") is None else ReinitCounts(**m["reinitialisations"])
    ratio = m["seconds_per_frame"] / base_s if base_s else None
    per_reinit = None
    if reinit is not None and reinit.total and m.get("stage_ms"):
        per_reinit = m["stage_ms"]["reinit_ms"] * m["frames"] / reinit.total
    return Row(spec, condition.name, method, m["frames"], m.get("kitti_t_rel_pct"), m.get("rpe_rot_deg"),
               m.get("rpe_trans_m"), m.get("ate_rmse_m"), m.get("end_error_m"), m["seconds_per_frame"] * 1e3, ratio,
               "n/a" if reinit is None else reinit.summary(), per_reinit,
               None if reinit is None else reinit.ms_per_global_run)


def markdown(rows: list[Row]) -> str:
    def cell(v, digits: str) -> str:
        return "n/a" if v is None else format(v, digits)

    head = ("| sequence | condition | method | frames | t_rel [%] | RPE [deg / cm] | ATE [m] | end error [m] "
            "| ms/frame | × kiss-icp | re-initialisations | ms per re-init | ms per global estimate |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        rpe = "n/a" if r.rpe_rot_deg is None else f"{r.rpe_rot_deg:.4f} / {r.rpe_trans_m * 100:.2f}"
        lines.append(f"| {r.sequence} | {r.condition} | {r.method} | {r.frames} | {cell(r.t_rel_pct, '.2f')} | {rpe} "
                     f"| {cell(r.ate_m, '.3f')} | {cell(r.end_error_m, '.2f')} | {r.ms_per_frame:.0f} "
                     f"| {cell(r.time_ratio, '.2f')} | {r.reinit} | {cell(r.ms_per_reinit, '.0f')} "
                     f"| {cell(r.ms_per_global, '.0f')} |")
    return "\n".join(lines) + "\n"


def selected(names: str, known: list[str], what: str) -> list[str]:
    from odom.errors import ConfigError

    chosen = [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in known]
    if unknown:
        raise ConfigError(f"--{what}: unknown {unknown}; known: {', '.join(known)}")
    return chosen


def main() -> int:
    from tqdm import tqdm

    from tools.bench_odometry import run_method

    args = parse_args()
    methods = selected(args.methods, list(METHODS), "methods")
    methods = sorted(methods, key=lambda m: m != "kiss-icp")  # the baseline first, for the ratio
    conditions = [c for c in CONDITIONS if c.name in selected(args.conditions, [c.name for c in CONDITIONS], "conditions")]
    rows, failed = [], []
    bar = tqdm(total=len(args.specs) * len(conditions) * len(methods), unit="run", desc="robustness")
    for spec in args.specs:
        for condition in conditions:
            base_s = None
            for method in methods:
                out = args.output / spec.replace("/", "_") / condition.name.replace(" ", "").replace("%", "pct") / method
                m = run_method(spec, method, f"{condition.name} {method}", out, run_args(args, spec, condition))
                bar.update(1)
                if not m:
                    failed.append(f"{spec} {condition.name} {method}")
                    continue
                base_s = m["seconds_per_frame"] if method == "kiss-icp" else base_s
                rows.append(row_of(spec, condition, method, m, base_s))
    bar.close()
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "robustness.json").write_text(json.dumps([asdict(r) for r in rows], indent=2))
    table = markdown(rows)
    for path in [args.output / "robustness.md"] + ([args.table] if args.table else []):
        path.write_text(table)
    print(table)
    if failed:
        print(f"[robustness] failed or without ground truth: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
