"""Compare results folders: one markdown table (comparison.md) and one trajectory overlay (comparison.png).

    .venv/bin/python tools/compare.py results/rienet_01 results/kiss_01 --output results/compare_01
"""

from __future__ import annotations

import sys
from pathlib import Path


import argparse

from odom.errors import LIBRARY_ERRORS
from odom.report import write_comparison


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", type=Path, help="results folders (metrics.json, poses_kitti.txt)")
    parser.add_argument("--output", type=Path, default=Path("comparison"), help="output folder (default: ./comparison)")
    args = parser.parse_args(argv)
    try:
        md, png = write_comparison(args.output, args.results)
    except LIBRARY_ERRORS as exc:
        print(f"compare: {exc}")
        return 1
    print(f"wrote {md} and {png}")
    return 0


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
