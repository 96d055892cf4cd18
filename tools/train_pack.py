#!/usr/bin/env python
"""RIENet training on packs (tools/build_train_pack.py): the paper's unsupervised losses, plus
the teacher's (kiss-icp's trajectory over the scans, no ground truth) unless the settings say
"teacher": null. Needs only torch and numpy, so the same command runs on a bare GPU machine.

    tools/train_pack.py --settings configs/train_teacher.json [--init-weights registration/weights/fast.pt]
                        [--resume OUT/last.pt] [--max-minutes M] [--out-dir DIR] [--device cuda]
    tools/train_pack.py --settings configs/train_teacher.json --validate W.pt [W2.pt ...]

The model comes from --resume's or --init-weights' checkpoint (its stored config), or from
--model PRESET (needs the full install). OUT/best.pt holds the best-on-validation weights,
OUT/last.pt the resumable state (written every few minutes and at the end), OUT/history.json the curve.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from tools._common import main_guard


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--settings", required=True, help="JSON training settings (configs/train_teacher.json)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="override a setting (dotted keys reach sampler./teacher.)")
    p.add_argument("--model", default=None, help="RIENet preset for a fresh model (needs pydantic)")
    p.add_argument("--override", action="append", default=[], metavar="KEY=JSON", help="RIENet config field override")
    p.add_argument("--init-weights", default=None, help="start from this checkpoint's weights and config")
    p.add_argument("--resume", default=None, help="continue from a last.pt training state")
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--out-dir", default=None)
    p.add_argument("--device", default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--log-every", type=int, default=50, help="a log line every N steps (with --no-progress)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--validate", nargs="+", default=None, metavar="WEIGHTS",
                   help="no training: score each weights file on the settings' validation packs and print the sets")
    return p.parse_args(argv)


def _apply(data: dict, items: list[str]) -> None:
    from registration.errors import ConfigError

    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"{item!r}: expected KEY=JSON")
        node, *path = data, *key.split(".")
        for part in path[:-1]:
            node = node.setdefault(part, {})
        try:
            node[path[-1]] = json.loads(value)
        except json.JSONDecodeError:
            node[path[-1]] = value  # a bare string


def model_fields(args) -> dict:
    from registration.checkpoint import stored_config
    from registration.errors import ConfigError

    source = args.resume or args.init_weights
    if source:
        fields = stored_config(source)
    elif args.model:
        from registration.config import load_rienet_config

        fields = load_rienet_config(args.model).model_dump()
    else:
        raise ConfigError("give --init-weights, --resume or --model")
    overrides: dict = {}
    _apply(overrides, args.override)
    return {**fields, **overrides}


def print_validation(val, out=print) -> None:
    out(f"step {val.step} val score {val.score:.3f}: " + "; ".join(
        f"{s.name} MIE {s.mie_r_deg:.3f} deg / {s.mie_t_m:.3f} m, AUC {s.inlier_auc:.3f}, right {s.right_fraction:.2f}"
        for s in val.sets))
    sys.stdout.flush()


def validate_weights(settings, args) -> int:
    from registration.trainer import ModelSpec, PackTrainer

    for path in args.validate:
        args.init_weights = path
        trainer = PackTrainer(settings, ModelSpec(model_fields(args)))
        trainer.init_weights(path)
        print(f"{path}:", end=" ")
        print_validation(trainer.validate())
    return 0


def main() -> int:
    args = parse_args()
    from pathlib import Path

    from registration.errors import ConfigError
    from registration.trainer import ModelSpec, PackTrainer, PackTrainSettings, fit

    path = Path(args.settings)
    if not path.is_file():
        raise ConfigError(f"{path}: settings file not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: invalid JSON ({exc})") from exc
    _apply(data, args.set)
    for key, value in (("max_minutes", args.max_minutes), ("max_steps", args.steps), ("out_dir", args.out_dir),
                       ("device", args.device), ("num_threads", args.threads)):
        if value is not None:
            data[key] = value
    settings = PackTrainSettings.from_dict(data)
    if args.validate:
        return validate_weights(settings, args)
    trainer = PackTrainer(settings, ModelSpec(model_fields(args)))
    if args.resume:
        trainer.resume(args.resume)
    elif args.init_weights:
        trainer.init_weights(args.init_weights)
    t0, s0 = time.perf_counter(), trainer.step
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=settings.max_steps, initial=trainer.step, dynamic_ncols=True, mininterval=2.0)

    def rate() -> float:
        return (trainer.step - s0) / max(time.perf_counter() - t0, 1e-9) * 3600.0

    def on_step(step: int, f: dict) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{f['loss']:.3f}", steps_per_h=f"{rate():.0f}", refresh=False)
        elif step % args.log_every == 0:
            print(f"step {step}: loss {f['loss']:.4f} ({', '.join(f'{k} {v:.3f}' for k, v in f.items() if k != 'loss')}); "
                  f"{rate():.0f} steps/h", flush=True)

    def on_validation(val) -> None:
        print_validation(val, bar.write if bar is not None else print)

    summary = fit(trainer, on_step, on_validation)
    if bar is not None:
        bar.close()
    print(f"{summary.steps} steps, {summary.wall_s / 60:.1f} min of training in all; this run {rate():.0f} steps/h; "
          f"stopped by {summary.stopped_by}; best {summary.best}; weights {settings.out_dir}/best.pt")
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
