#!/usr/bin/env python
"""Registration benchmarks: accuracy (the RIENet paper's KITTI protocol) and --speed.

    tools/bench_registration.py SPEC [--data-root DIR] [--gap 10] [--methods a,b] [--max-pairs N] [--json-dir OUT]
    tools/bench_registration.py --speed [--preset fast|paper] [--json FILE] [--repeats N]

Accuracy: pairs (i, i + gap) of a sequence with ground truth (e.g. kitti/01), voxel 0.3 m,
2048 points, no initial guess (or --init constant-velocity); MAE(R) deg, MAE(t) m, MIE(R) deg, MIE(t) m and median ms per
pair for each method on the same pairs. RIENet methods (not +icp) add, over all their correspondences, the
inlier weights' ROC AUC for right vs wrong ones (the pseudo target within 0.6 m of where the ground truth
puts the source point) and the share that is right. Methods: rienet-fast, rienet-paper, rienet-fast+icp,
fpfh-ransac, icp, init (the guess itself), and [LABEL=]rienet@CHECKPOINT[+icp] for any trained checkpoint.
--json-dir writes OUT/<method>.json and OUT/table.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

from odom.errors import LIBRARY_ERRORS


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", nargs="?", default=None, help="sequence with ground truth for the accuracy benchmark (kitti/NN, synthetic/NAME)")
    p.add_argument("--gap", type=int, default=10, help="pairs (i, i + gap) (default 10, as in the paper)")
    p.add_argument("--methods", default=None, help="comma-separated subset (default: rienet-fast,rienet-paper,rienet-fast+icp,fpfh-ransac,icp)")
    p.add_argument("--max-pairs", type=int, default=None, help="at most this many pairs, spread evenly")
    p.add_argument("--init", default="none",
                   help="initial guess: none (the paper's protocol), or constant-velocity: the previous pair's true motion, "
                        "as odometry's motion model predicts it; add the method 'init' to score the guess itself")
    p.add_argument("--json-dir", type=Path, default=None, help="write OUT/<method>.json and OUT/table.md")
    p.add_argument("--speed", action="store_true", help="time register() with cached target features")
    p.add_argument("--preset", default="fast", help="RIENet preset name or YAML path (default: fast)")
    p.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per pair")
    p.add_argument("--weights", default=None, help="checkpoint (default: random init; speed does not depend on it)")
    p.add_argument("--json", type=Path, default=None, help="write the results to this JSON file")
    return p.parse_args(argv)


def run_speed(args: argparse.Namespace) -> None:
    from odom.registration_bench import run_speed as bench_speed

    r = bench_speed(args.preset, args.data_root, args.repeats, args.weights)
    print(
        f"{r.preset}: {r.points} points, register {r.ms_median:.1f} ms median "
        f"(prepared source {r.prepared_source_ms_median:.1f} ms: network {r.network_ms_median:.1f} ms, "
        f"source preprocessing {r.preprocess_ms_median:.1f} ms; without a guess {r.no_init_ms_median:.1f} ms), peak RSS {r.peak_rss_mb:.0f} MB | "
        f"kiss-icp {r.kiss_icp_ms_median:.1f} ms | ratio {r.ratio_to_kiss_icp:.2f} | {r.data}, n={r.n_timings}"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r.as_dict(), indent=2) + "\n")


def run_accuracy(args: argparse.Namespace) -> None:
    from odom.registration_bench import DEFAULT_METHODS, markdown_table
    from odom.registration_bench import run_accuracy as bench_accuracy

    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else list(DEFAULT_METHODS)
    results = bench_accuracy(args.spec, args.data_root, methods, gap=args.gap, max_pairs=args.max_pairs, init=args.init)
    table = markdown_table(results)
    guess = "no initial guess" if args.init == "none" else "initial guess: the previous pair's true motion (constant velocity)"
    print(f"{results[0].data}, {guess}\n{table}", end="")
    if args.json_dir is not None:
        args.json_dir.mkdir(parents=True, exist_ok=True)
        for r in results:
            (args.json_dir / f"{r.method}.json").write_text(json.dumps(r.as_dict(), indent=2) + "\n")
        (args.json_dir / "table.md").write_text(f"{results[0].data}, {guess}\n\n{table}")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.speed:
            run_speed(args)
        elif args.spec:
            run_accuracy(args)
        else:
            print("nothing to do: pass a sequence SPEC (accuracy) or --speed")
            return 1
    except LIBRARY_ERRORS as exc:
        print(f"error: {exc}")
        return 1
    return 0


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
