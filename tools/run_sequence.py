#!/usr/bin/env python
"""Run the odometry pipeline on one sequence: kitti/NN, synthetic/NAME or a folder of scans."""

from __future__ import annotations

import argparse
import os
import re
import time
from pathlib import Path

from tools._common import REPO_ROOT, main_guard


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("spec", help="kitti/NN, synthetic/NAME or a folder of .bin/.pcd/.ply scans")
    p.add_argument("--method", choices=["rienet", "rienet-only", "kiss-icp", "kiss-icp+fpfh"], default=None,
                   help="default: rienet (from the config)")
    p.add_argument("--data-root", type=Path, default=None, help="KITTI root (default $KITTI_ROOT)")
    p.add_argument("--frames", default=None, help="A:B or A:B:STEP, the frames to run (a step above 1 drops frames)")
    p.add_argument("--drop-frames", type=float, default=0.0, metavar="FRACTION",
                   help="drop each frame but the first with this probability, as a lossy sensor link would")
    p.add_argument("--drop-seed", type=int, default=0, help="seed of --drop-frames")
    p.add_argument("--config", type=Path, default=None, help="pipeline YAML (default: the defaults in odom/config.py)")
    p.add_argument("--output", type=Path, default=None,
                   help="results folder (default results/<spec>/<timestamp>/ plus a 'latest' link)")
    p.add_argument("--path-from", type=Path, default=None,
                   help="synthetic only: drive the sensor along this KITTI poses file, or, given a folder of them, along its NAME.txt")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-keyframes", action="store_true")
    p.add_argument("--no-loop-closure", action="store_true")
    p.add_argument("--no-refine", action="store_true")
    g = p.add_argument_group("rerun viewer")
    g.add_argument("--rerun", action="store_true", help="spawn the viewer live")
    g.add_argument("--rerun-save", type=Path, default=None, metavar="FILE.rrd")
    g.add_argument("--rerun-connect", default=None, metavar="URL")
    g.add_argument("--rerun-web", action="store_true", help="serve the web viewer")
    return p.parse_args(argv)


def resolve_config(args: argparse.Namespace):
    from odom.config import apply_run_options, load_config

    config = load_config(args.config)
    apply_run_options(config, args.method, refine=not args.no_refine, keyframes=not args.no_keyframes,
                      loop_closure=not args.no_loop_closure)
    vis = config.visualization
    if args.rerun_save:
        vis.mode, vis.save_path = "save", args.rerun_save
    elif args.rerun_connect:
        vis.mode, vis.connect_url = "connect", args.rerun_connect
    elif args.rerun_web:
        vis.mode = "web"
    elif args.rerun:
        vis.mode = "spawn"
    return config


def default_output(spec: str) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", spec.strip("/"))
    base = REPO_ROOT / "results" / safe
    out = base / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    latest = base / "latest"
    if latest.is_symlink() or latest.exists():
        latest.unlink()
    os.symlink(out.name, latest)
    return out


def open_sequence(args: argparse.Namespace, config):
    """The sequence of args.spec (a synthetic one generated with a progress bar), narrowed to
    --frames and --drop-frames."""
    from odom.datasets import FrameSelection, drop_frames, get_sequence, parse_frames

    bar = None

    def generation_progress(done: int, total: int) -> None:
        nonlocal bar
        if args.no_progress:
            return
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, desc=f"generating {args.spec}", unit="scan")
        bar.update(done - bar.n)

    seq = get_sequence(
        args.spec,
        args.data_root,
        synthetic_config=config.data.synthetic,
        cache_dir=config.data.cache_dir,
        path_from=args.path_from,
        correct_kitti_scan=config.data.correct_kitti_scan,
        progress=generation_progress,
    )
    if bar is not None:
        bar.close()
    frames = parse_frames(args.frames, len(seq))
    if args.drop_frames:
        frames = drop_frames(frames, args.drop_frames, args.drop_seed)
    if list(frames) != list(range(len(seq))):
        seq = FrameSelection(seq, frames)
    return seq


def print_summary(args: argparse.Namespace, config, result, out: Path) -> None:
    m = result.metrics
    if result.interrupted:
        print(f"stopped by Ctrl-C after {m.frames} of {result.frames_requested} frames: the run was finished on those "
              f"(frames.txt lists them)")
    print(f"{config.odometry.method} on {args.spec}: {m.frames} frames, {m.seconds_per_frame * 1e3:.0f} ms/frame")
    if result.trajectory_metrics is not None:
        t = result.trajectory_metrics
        kitti = (f"t_rel {t.kitti_t_rel_pct:.3f} %, r_rel {t.kitti_r_rel_deg_per_100m:.4f} deg/100m"
                 if t.kitti_t_rel_pct is not None else f"KITTI devkit: n/a ({t.kitti_reason})")
        print(f"  RPE {t.rpe_rot_deg:.4f} deg / {t.rpe_trans_m * 100:.2f} cm, ATE {t.ate_rmse_m:.3f} m, {kitti}")
    print(f"  results: {out}")


def serve_web_viewer(port: int) -> None:
    """The web viewer lives in this process: keep serving until the user is done."""
    print(f"  web viewer on http://localhost:{port} - Ctrl-C to stop")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def main() -> int:
    args = parse_args()
    from odom.datasets import FrameSelection
    from odom.pipeline import OdometryPipeline
    from odom.trajectory import write_frame_indices

    config = resolve_config(args)
    seq = open_sequence(args, config)
    out = args.output or default_output(args.spec)
    if isinstance(seq, FrameSelection):  # which scans of the sequence the poses are of, one per line
        out.mkdir(parents=True, exist_ok=True)
        write_frame_indices(out / "frames.txt", seq.source_indices)
    result = OdometryPipeline(seq, config, out, progress=not args.no_progress, stop_on_interrupt=True).run()
    print_summary(args, config, result, out)
    if config.visualization.mode == "web":
        serve_web_viewer(config.visualization.web_port or 9090)
    return 130 if result.interrupted else 0  # a shell's code for SIGINT: scripts chaining runs can tell


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
