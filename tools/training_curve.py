#!/usr/bin/env python
"""Print a pack-training run's validation curve (OUT/history.json) as a markdown table.

    tools/training_curve.py runs/teacher/history.json [--every N] [--sets extra_b/guided1,...]

One row per validation: step, wall time, the selection score, and for each validation set
MIE(R) deg / MIE(t) m against its reference and the inlier AUC.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tools._common import main_guard


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("history", type=Path)
    p.add_argument("--every", type=int, default=1, help="every N-th validation (the last one always)")
    p.add_argument("--sets", default=None, help="comma-separated set names (default: all)")
    args = p.parse_args()
    from odom.errors import DatasetError

    if not args.history.is_file():
        raise DatasetError(f"{args.history}: history file not found")
    try:
        hist = json.loads(args.history.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{args.history}: not JSON ({exc})") from exc
    if not hist:
        raise DatasetError(f"{args.history}: no validation yet")
    names = args.sets.split(",") if args.sets else [s["name"] for s in hist[0]["sets"]]
    head = "| step | wall min | score | " + " | ".join(f"{n} MIE | {n} AUC" for n in names) + " |"
    print(head)
    print("|" + "---|" * (3 + 2 * len(names)))
    rows = [h for k, h in enumerate(hist) if k % args.every == 0 or k == len(hist) - 1]
    for h in rows:
        sets = {s["name"]: s for s in h["sets"]}
        cells = []
        for n in names:
            s = sets.get(n)
            cells += ["–", "–"] if s is None else [f"{s['mie_r_deg']:.2f}° / {s['mie_t_m']:.2f} m", f"{s['inlier_auc']:.3f}"]
        print(f"| {h['step']} | {h['wall_s'] / 60:.1f} | {h['score']:.2f} | " + " | ".join(cells) + " |")
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
