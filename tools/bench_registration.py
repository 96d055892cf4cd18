#!/usr/bin/env python
"""Registration benchmarks. Now: --speed (RIENet vs kiss-icp on the same pairs).

    tools/bench_registration.py --speed [--preset fast|paper] [--json FILE] [--repeats N]

The accuracy benchmark (a SPEC positional argument, --gap, --methods, --json-dir) plugs in as
another mode in main(); its library code belongs in registration/bench.py.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from odom.errors import OdomError  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed", action="store_true", help="time register() with cached target features")
    p.add_argument("--preset", default="fast", help="RIENet preset name or YAML path (default: fast)")
    p.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per pair")
    p.add_argument("--weights", default=None, help="checkpoint (default: random init; speed does not depend on it)")
    p.add_argument("--json", type=Path, default=None, help="write the results to this JSON file")
    return p.parse_args(argv)


def run_speed(args: argparse.Namespace) -> None:
    from registration.bench import run_speed as bench_speed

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


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.speed:
            run_speed(args)
        else:
            print("nothing to do: pass --speed (the accuracy benchmark is not implemented yet)")
            return 1
    except OdomError as exc:
        print(f"error: {exc}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
