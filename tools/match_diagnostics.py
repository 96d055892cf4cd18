#!/usr/bin/env python
"""How the dense matching map's mass relates to the true matches, on the no-guess validation pairs.

    tools/match_diagnostics.py WEIGHTS [--settings configs/train_teacher.json]

For each no-guess validation set of the settings (pairs i, i + val_global_gap, errors against the
set's reference: ground truth, else the teacher), the share of source points for which, at the
first iteration: some sampled target point lies within 0.6 m of the true position (the
sampling's ceiling), the map's argmax does, one of its 8 largest entries does, the pseudo target
does; and the mean largest entry of a row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tools._common import main_guard

RIGHT_M = 0.6


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("weights")
    p.add_argument("--settings", type=Path, default=Path("configs/train_teacher.json"))
    return p.parse_args()


def pair_shares(source: np.ndarray, target: np.ndarray, T: np.ndarray, M: np.ndarray,
                pseudo: np.ndarray) -> dict[str, float]:
    """source (N, 3), target (Mq, 3), T (4, 4) the true motion, M (N, Mq) the map, pseudo (N, 3)."""
    true = source @ T[:3, :3].T + T[:3, 3]  # (N, 3) where each source point belongs in the target
    d = np.linalg.norm(true[:, None, :] - target[None], axis=-1)  # (N, Mq)
    top = np.argsort(-M, axis=1)[:, :8]  # (N, 8)
    rows = np.arange(len(d))
    return {
        "sampling": float((d.min(1) < RIGHT_M).mean()),
        "argmax": float((d[rows, top[:, 0]] < RIGHT_M).mean()),
        "top8": float((np.take_along_axis(d, top, 1).min(1) < RIGHT_M).mean()),
        "pseudo target": float((np.linalg.norm(pseudo - true, axis=1) < RIGHT_M).mean()),
        "row max": float(M.max(1).mean()),
    }


def main() -> int:
    from registration.checkpoint import stored_config
    from registration.trainer import ModelSpec, PackTrainer, PackTrainSettings

    args = parse_args()
    settings = PackTrainSettings.from_dict(json.loads(args.settings.read_text()))
    trainer = PackTrainer(settings, ModelSpec(stored_config(args.weights)))
    trainer.init_weights(args.weights)
    trainer.model.eval()
    for name, batches in trainer.val_sets():
        if "global" not in name:
            continue
        shares = []
        for batch in batches:
            with torch.no_grad():
                first = trainer.forward(batch).iterations[0]
            c = batch.centers[:, None, :]
            src, tgt = batch.source.double().numpy() + c, batch.target.double().numpy() + c
            pseudo = first.pseudo_target.double().numpy() + c
            for b in range(len(src)):
                shares.append(pair_shares(src[b], tgt[b], batch.reference[b], first.matching[b].double().numpy(), pseudo[b]))
        print(f"{name} ({len(shares)} pairs): " + ", ".join(f"{k} {np.mean([s[k] for s in shares]):.3f}" for k in shares[0]))
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
