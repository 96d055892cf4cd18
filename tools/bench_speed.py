#!/usr/bin/env python
"""Per-frame interleaved speed of a learned method against kiss-icp on one sequence.

Both front ends run in one process and process each frame in turn, so machine-load drifts hit both
alike (odom/speed.py). Prints the median ratio over rounds and each round's times; --json writes them.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from tools._common import main_guard

DEFAULT_FRAMES = 200


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("spec", help="kitti/NN, synthetic/NAME or a folder of scans")
    p.add_argument("--method", choices=["rienet", "rienet-only"], default="rienet", help="the method timed against kiss-icp")
    p.add_argument("--data-root", type=Path, default=None)
    p.add_argument("--frames", default=None, help=f"A:B or A:B:STEP, the frames (default the first {DEFAULT_FRAMES}; every scan is held in memory)")
    p.add_argument("--config", type=Path, default=None, help="pipeline YAML for the learned method (default: the defaults in odom/config.py)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--no-keyframes", action="store_true")
    p.add_argument("--json", type=Path, default=None)
    return p.parse_args()


def main() -> int:
    from odom.config import apply_run_options, load_config
    from odom.datasets import get_sequence, parse_frames
    from odom.speed import interleaved_speed

    args = parse_args()
    # the pipeline run_sequence runs with the same switches
    candidate = apply_run_options(load_config(args.config), args.method, keyframes=not args.no_keyframes)
    baseline = candidate.model_copy(deep=True)
    baseline.odometry.method = "kiss-icp"
    seq = get_sequence(args.spec, args.data_root, synthetic_config=candidate.data.synthetic,
                       cache_dir=candidate.data.cache_dir, correct_kitti_scan=candidate.data.correct_kitti_scan)
    selected = parse_frames(args.frames or f"0:{min(len(seq), DEFAULT_FRAMES)}", len(seq))
    if args.frames is None and len(seq) > DEFAULT_FRAMES:
        print(f"timing frames 0:{selected.stop} of {len(seq)} (every scan is held in memory); pass --frames for others")
    frames = [seq[i] for i in selected]
    from tqdm import tqdm

    with tqdm(total=args.rounds * len(frames), desc=f"{args.method} vs kiss-icp", unit="frame") as bar:
        result = interleaved_speed(frames, baseline, candidate, args.rounds, progress=lambda done, _: bar.update(done - bar.n))
    for i, r in enumerate(result.rounds, 1):
        print(f"round {i}: kiss-icp {r.baseline_ms:.1f} ms/frame, {args.method} {r.candidate_ms:.1f} ms/frame, ratio {r.ratio:.3f}")
    stages = result.candidate_stages
    if stages is not None:
        split = ", ".join(f"{name.removesuffix('_ms')} {ms:.1f}" for name, ms in asdict(stages).items())
        print(f"{args.method} by stage, ms/frame (median of rounds): {split}")
    print(f"{args.method} / kiss-icp on {args.spec} ({result.frames} frames): {result.ratio:.3f} (median of {len(result.rounds)} rounds)")
    steady = result.ratio_without_reinit
    if steady is not None and stages.reinit_ms > 0:
        print(f"  without its re-initialisations ({stages.reinit_ms:.1f} ms/frame over these frames): {steady:.3f}")
    if args.json is not None:
        data = asdict(result) | {"ratio": result.ratio, "baseline_ms": result.baseline_ms, "candidate_ms": result.candidate_ms,
                                 "candidate_stages": None if stages is None else asdict(stages),
                                 "ratio_without_reinit": steady}
        args.json.write_text(json.dumps(data, indent=2) + "\n")
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
