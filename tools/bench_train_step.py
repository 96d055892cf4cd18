#!/usr/bin/env python
"""Time one RIENet training step, the scan-folder recipe ("old") against the pack recipe ("new"), in one process.

    tools/bench_train_step.py [--threads 2] [--rounds 5] [--steps 8] [--pack data_packs/real.npz]

old: odom.rienet_train.Trainer on the 78 real scans (2048 points, dense matching, the paper's
losses) — the step the shipped weights were trained with. new: registration.trainer.PackTrainer
with configs/train_teacher.json (crops of 1024 of the 2048 points, half the steps guided, the
teacher's losses added). Rounds alternate old and new so that load drifts hit both alike. Each
round reports the old recipe's median step, the new one's median global and guided steps and
their mix at the recipe's guided share, and the ratio.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tools._common import REPO_ROOT, main_guard


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=8, help="timed steps per method and round")
    p.add_argument("--pack", default="data_packs/real.npz")
    p.add_argument("--scans", default="../shared/data/kitti-raw-2011_09_26/velodyne", help="the old recipe's scan folder")
    p.add_argument("--settings", default=str(REPO_ROOT / "configs/train_teacher.json"))
    p.add_argument("--json", default=None, help="write the figures here")
    return p.parse_args()


def summarise(args: argparse.Namespace, rows: list[tuple[float, float, float, float]]) -> None:
    """The medians over the rounds (old, new mix, new global, new guided seconds), printed and,
    with --json, written."""
    import numpy as np

    o, n, d, g = (float(np.median(c)) for c in zip(*rows))
    ratios = [row[0] / row[1] for row in rows]
    print(f"threads {args.threads}: old {o * 1e3:.0f} ms/step ({3600 / o:.0f} steps/h); new {n * 1e3:.0f} ms/step "
          f"({3600 / n:.0f} steps/h; global {d * 1e3:.0f}, guided {g * 1e3:.0f}); speed-up median "
          f"{np.median(ratios):.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"threads": args.threads, "old_s": o, "new_s": n, "new_global_s": d,
                                               "new_guided_s": g, "ratios": ratios}, indent=1) + "\n")


def main() -> int:
    args = parse_args()
    import numpy as np
    import torch

    from odom.rienet_data import SourceSpec
    from odom.rienet_train import TrainConfig, Trainer
    from registration.trainer import ModelSpec, PackTrainer, PackTrainSettings

    torch.set_num_threads(args.threads)
    old = Trainer(TrainConfig(model="fast", overrides={"huber_beta": 0.0225}, sources=[SourceSpec(spec=args.scans)],
                              out_dir="/tmp/bench_train_step_old"))
    data = json.loads(Path(args.settings).read_text())
    data.update(train_packs=[args.pack], val_packs=[], out_dir="/tmp/bench_train_step_new", num_threads=args.threads)
    data["sampler"]["curriculum_steps"] = 1  # the full displacement range from the start
    fields = torch.load(REPO_ROOT / "registration/weights/fast.pt", weights_only=True)["config"]
    new = PackTrainer(PackTrainSettings.from_dict({**data}), ModelSpec({**fields, "huber_beta": 0.0225}))

    def time_old() -> float:
        t0 = time.perf_counter()
        old.train_step(old.next_batch())
        return time.perf_counter() - t0

    def time_new(count: int) -> tuple[float, float, float]:
        """Median global and guided steps (count of each), and their mix at the recipe's guided share."""
        times: dict[bool, list[float]] = {False: [], True: []}
        while min(len(v) for v in times.values()) < count:
            batch = new.sampler.batch(new.step, new.settings.batch_size)
            t0 = time.perf_counter()
            new.train_step(batch)
            if len(times[batch.guided]) < count:
                times[batch.guided].append(time.perf_counter() - t0)
        g, d = float(np.median(times[True])), float(np.median(times[False]))
        f = new.sampler.settings.guided_fraction
        return d, g, f * g + (1 - f) * d

    for _ in range(3):  # warm-up: scan caches, allocator
        time_old()
    time_new(2)
    rows = []
    for r in range(args.rounds):
        o = float(np.median([time_old() for _ in range(args.steps)]))
        d, g, n = time_new(args.steps)
        rows.append((o, n, d, g))
        print(f"round {r + 1}: old {o * 1e3:.0f} ms/step; new {n * 1e3:.0f} ms/step (global {d * 1e3:.0f}, guided "
              f"{g * 1e3:.0f}); speed-up {o / n:.2f}x", flush=True)
    summarise(args, rows)
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
