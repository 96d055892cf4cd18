#!/usr/bin/env bash
# Build the training packs from ../shared/data (once; skipped when present). Never commit them.
#   data_packs/real.npz       the 254 real unlabelled KITTI raw scans of 3 drives + kiss-icp's trajectories
#   data_packs/val_synth.npz  the held-out synthetic town val-a (seed 101, 250 m) with its ground truth
#   data_packs/val_highway.npz a synthetic sensor along the KITTI 01 ground-truth path (240 frames,
#                             486 m, ~2 m per frame; seed 201), with its ground truth: highway
#                             displacements, which the slow real drives lack. Not KITTI 01's scans.
#   data_packs/syn_paths.npz  synthetic sensors along the KITTI 04 (271 frames, ~1.4 m per frame) and
#                             03 (400 frames) ground-truth paths, seeds 301 and 302, with kiss-icp's
#                             trajectories as teacher, for training at speed; paths no benchmark drives
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
SHARED=${SHARED:-../shared/data}
mkdir -p data_packs
if [ ! -f data_packs/real.npz ]; then
  "$PY" tools/build_train_pack.py data_packs/real.npz \
    raw0926="$SHARED/kitti-raw-2011_09_26/velodyne" \
    extra_a="$SHARED/kitti-raw-extra/a/velodyne" \
    extra_b="$SHARED/kitti-raw-extra/b/velodyne" --no-progress
fi
if [ ! -f data_packs/val_synth.npz ]; then
  "$PY" tools/build_train_pack.py data_packs/val_synth.npz val_a=synthetic/val-a@101:250 --no-progress
fi
if [ ! -f data_packs/val_highway.npz ]; then
  "$PY" tools/build_train_pack.py data_packs/val_highway.npz hw01=synthetic/01@201 \
    --path-from "$SHARED/kitti-gt-poses" --max-frames 240 --no-progress
fi
if [ ! -f data_packs/syn_paths.npz ]; then
  "$PY" tools/build_train_pack.py data_packs/syn_paths.npz syn04=synthetic/04@301 syn03=synthetic/03@302 \
    --path-from "$SHARED/kitti-gt-poses" --max-frames 400 --no-progress
fi
ls -la data_packs
