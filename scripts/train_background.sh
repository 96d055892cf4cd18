#!/usr/bin/env bash
# Start or resume a long RIENet training run in the background, for MINUTES of wall time.
#   scripts/train_background.sh MINUTES [THREADS] [NAME]
# NAME teacher (default): configs/train_teacher.json, the paper's losses + kiss-icp's trajectory as teacher.
# NAME paper: the same recipe with the paper's losses alone (teacher off, identity guesses), its ablation.
# NAME nocrop: the teacher recipe on all 2048 sampled points (no crop nearest the sensor), from the
# shipped fast_teacher_s16000.pt weights at lr 3e-4 with no curriculum: does the crop hold the global regime back?
# NAME paths: the teacher recipe from fast_teacher_s16000.pt at lr 3e-4 with no curriculum, on the real
# drives and a synthetic sensor along the KITTI 04 path (data_packs/syn_paths.npz: kiss-icp's trajectory
# as teacher, never its ground truth): do highway displacements in training move the highway validation?
# NAME wide: the teacher recipe on a fresh, wider fast preset (DGCNN channels 32-32-64-128, a 192-dim
# embedding; 65k parameters against 18.7k): does the fast preset's capacity hold the global regime back?
# Resumes from runs/NAME/last.pt, else from the committed state registration/weights/train_state/NAME_last.pt,
# else starts from the shipped fast weights. Log: runs/NAME/train.log. scripts/save_train_state.sh NAME
# copies the state for committing. NICE=19 runs it at the lowest priority. `touch runs/NAME/STOP` ends it
# cleanly at the next step (its state saved), as does Ctrl-C in the foreground. Every run validates its
# no-guess pairs with the consensus over the matches (val_global_estimator: ransac, as the front end
# registers from no guess with registration.global_estimator: ransac), so its best.pt is the best there.
set -euo pipefail
cd "$(dirname "$0")/.."
MINUTES=${1:?usage: scripts/train_background.sh MINUTES [THREADS] [NAME]}
THREADS=${2:-1}
NAME=${3:-teacher}
PY=${PY:-.venv/bin/python}
OUT=runs/$NAME
COMMITTED=registration/weights/train_state/${NAME}_last.pt
INIT=(--init-weights registration/weights/fast.pt --override huber_beta=0.0225)
case "$NAME" in
  teacher) RECIPE=() ;;
  paper) RECIPE=(--set teacher=null --set sampler.guess_from_teacher=false) ;;
  nocrop) RECIPE=(--set sampler.train_points=null --set lr=0.0003 --set 'lr_milestones=[10000]'
                  --set sampler.curriculum_steps=0)
          INIT=(--init-weights registration/weights/fast_teacher_s16000.pt) ;;
  paths) RECIPE=(--set 'train_packs=["data_packs/real.npz:raw0926,extra_a","data_packs/syn_paths.npz:syn04"]'
                 --set lr=0.0003 --set 'lr_milestones=[10000]' --set sampler.curriculum_steps=0)
         INIT=(--init-weights registration/weights/fast_teacher_s16000.pt) ;;
  wide) RECIPE=()
        INIT=(--model fast --override 'conv_channels=[32,32,64,128]' --override emb_dims=192 --override huber_beta=0.0225) ;;
  *) echo "error: unknown run name $NAME (teacher, paper, nocrop, paths or wide)" >&2; exit 2 ;;
esac
bash scripts/packs.sh >/dev/null
mkdir -p "$OUT"
if [ -f "$OUT/last.pt" ]; then START=(--resume "$OUT/last.pt")
elif [ -f "$COMMITTED" ]; then START=(--resume "$COMMITTED")
else START=("${INIT[@]}")
fi
nohup nice -n "${NICE:-0}" "$PY" tools/train_pack.py --settings configs/train_teacher.json "${RECIPE[@]}" \
  --set val_global_estimator=ransac "${START[@]}" \
  --out-dir "$OUT" --max-minutes "$MINUTES" --threads "$THREADS" --no-progress --log-every 100 >> "$OUT/train.log" 2>&1 &
echo "training $NAME in the background (pid $!), log $OUT/train.log, ${MINUTES} min"
