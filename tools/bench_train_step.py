#!/usr/bin/env python
"""Time one RIENet training step, the earlier recipe against the pack recipe, in one process.

    tools/bench_train_step.py [--threads 2] [--rounds 5] [--steps 8] [--pack data_packs/real.npz]

old: odom.rienet_train.Trainer on the 78 real scans (2048 points, dense matching, the paper's
losses) — the step the shipped weights were trained with. new: registration.trainer.PackTrainer
with configs/train_teacher.json (crops of 1024 of the 2048 points, half the steps guided, the
teacher's losses added). Rounds alternate old and new so that load drifts hit both alike; the
median step of each round is reported, with their ratio per round.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tools._common import REPO_ROOT, main_guard


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=8, help="timed steps per method and round")
    p.add_argument("--pack", default="data_packs/real.npz")
    p.add_argument("--scans", default="../shared/data/kitti-raw-2011_09_26/velodyne", help="the old recipe's scan folder")
    p.add_argument("--settings", default=str(REPO_ROOT / "configs/train_teacher.json"))
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args()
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

    def time_new() -> float:
        t0 = time.perf_counter()
        new.train_step(new.sampler.batch(new.step, new.settings.batch_size))
        return time.perf_counter() - t0

    for _ in range(3):  # warm-up: scan caches, allocator
        time_old(), time_new()
    rows = []
    for r in range(args.rounds):
        o = float(np.median([time_old() for _ in range(args.steps)]))
        n = float(np.mean([time_new() for _ in range(2 * args.steps)]))  # mean: the regimes alternate at random
        rows.append((o, n))
        print(f"round {r + 1}: old {o * 1e3:.0f} ms/step, new {n * 1e3:.0f} ms/step, speed-up {o / n:.2f}x", flush=True)
    o, n = (float(np.median(c)) for c in zip(*rows))
    ratios = [a / b for a, b in rows]
    print(f"threads {args.threads}: old {o * 1e3:.0f} ms/step ({3600 / o:.0f} steps/h), new {n * 1e3:.0f} ms/step "
          f"({3600 / n:.0f} steps/h); speed-up median {np.median(ratios):.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"threads": args.threads, "old_s": o, "new_s": n, "ratios": ratios}, indent=1) + "\n")
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
