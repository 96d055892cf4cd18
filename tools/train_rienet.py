#!/usr/bin/env python
"""Unsupervised RIENet training (no ground truth in the loss).

    tools/train_rienet.py [--config fast|paper|FILE.yaml] [--source [NAME=]SPEC ...]
                          [--val-source SPEC ...] [--steps N] [--max-minutes M] [--out-dir DIR]
                          [--resume DIR/last.pt] [--device cpu|cuda] [--export registration/weights/fast.pt]

SPEC is kitti/NN (with --data-root), synthetic/NAME[@SEED[:LENGTH_M]] or a folder of scans.
--source replaces the config's training sources. The best-on-validation weights are written to
OUT/best.pt (and copied to --export); OUT/last.pt is the resumable state.
Never train or validate on the evaluation sequence (the shared KITTI 01 sample).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import yaml

from tools._common import main_guard


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="fast", help="training preset (configs/train_<name>.yaml) or YAML file")
    p.add_argument("--source", action="append", default=None, help="training source [NAME=]SPEC (repeatable)")
    p.add_argument("--val-source", action="append", default=None, help="validation source SPEC (repeatable)")
    p.add_argument("--data-root", default=None, help="KITTI root for kitti/NN sources")
    p.add_argument("--steps", type=int, default=None, help="max training steps")
    p.add_argument("--max-minutes", type=float, default=None, help="wall-clock budget; stops cleanly and saves")
    p.add_argument("--out-dir", default=None)
    p.add_argument("--resume", default=None, help="a last.pt training state to continue from")
    p.add_argument("--init-weights", default=None, help="fine-tune: start from this checkpoint's weights (fresh optimiser, step 0)")
    p.add_argument("--reset-best", action="store_true", help="with --resume: forget the stored best (the validation data changed)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None)
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE", help="RIENet config override (YAML value)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="training config override (YAML value, top level)")
    p.add_argument("--export", default=None, help="copy the best weights here (e.g. registration/weights/fast.pt)")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def source_spec(text: str, data_root: str | None):
    """[NAME=]SPEC, SPEC = synthetic/NAME[@SEED[:LENGTH]] | kitti/NN | folder."""
    from odom.rienet_data import SourceSpec
    from odom.trainpack import split_synthetic_options

    spec, kw = split_synthetic_options(text.split("=", 1)[1] if "=" in text.split("/", 1)[0] else text)
    return SourceSpec(spec=spec, data_root=data_root if spec.startswith("kitti/") else None, **kw)


def _kv(items: list[str]) -> dict:
    from odom.errors import ConfigError

    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"{item!r}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        out[key] = yaml.safe_load(value)
    return out


def main() -> int:
    args = parse_args()
    from pydantic import ValidationError

    from odom.errors import ConfigError
    from odom.rienet_train import TrainConfig, Trainer, load_train_config

    cfg = load_train_config(args.config)
    data = cfg.model_dump()
    for key, value in _kv(args.set).items():  # dotted keys reach nested sections
        node = data
        *parents, leaf = key.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = value
    if args.source:
        data["sources"] = [source_spec(s, args.data_root).model_dump() for s in args.source]
    if args.val_source:
        data["validation"]["sources"] = [source_spec(s, args.data_root).model_dump() for s in args.val_source]
    for key, value in (("max_steps", args.steps), ("max_minutes", args.max_minutes), ("out_dir", args.out_dir),
                       ("device", args.device), ("num_threads", args.threads), ("batch_size", args.batch_size), ("lr", args.lr)):
        if value is not None:
            data[key] = value
    data["overrides"] = {**data["overrides"], **_kv(args.override)}
    try:
        train_config = TrainConfig(**data)
    except (ValidationError, KeyError, TypeError) as exc:
        raise ConfigError(f"invalid training options: {exc}") from exc
    trainer = Trainer(train_config)
    if args.init_weights and args.resume:
        raise ConfigError("give --init-weights or --resume, not both")
    if args.init_weights:
        trainer.init_weights(args.init_weights)
    if args.resume:
        trainer.resume(args.resume)
        if args.reset_best:
            trainer.best = None
    summary = trainer.fit(progress=not args.no_progress)
    out = Path(trainer.config.out_dir)
    (out / "history.json").write_text(json.dumps(summary.history, indent=1) + "\n")
    if args.export:
        Path(args.export).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "best.pt", args.export)
    best = summary.best
    print(f"{summary.steps} steps in {summary.wall_s / 60:.1f} min, {summary.steps_per_hour:.0f} steps/h (stopped by {summary.stopped_by}); "
          f"best val at step {best.step if best else '-'}: {best.as_dict() if best else 'no validation data'}; weights {out / 'best.pt'}")
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
