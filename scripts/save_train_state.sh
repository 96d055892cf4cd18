#!/usr/bin/env bash
# Copy a long run's small resumable state (weights + Adam moments + curve, ~0.3 MB) and its curve
# next to the shipped weights, for committing: the next working stretch may be on another machine.
# Run it after the background run has stopped (its last.pt is then final).
#   scripts/save_train_state.sh [NAME]      (teacher by default)
set -euo pipefail
cd "$(dirname "$0")/.."
NAME=${1:-teacher}
DEST=registration/weights/train_state
mkdir -p "$DEST"
cp "runs/$NAME/last.pt" "$DEST/${NAME}_last.pt"
cp "runs/$NAME/history.json" "$DEST/${NAME}_history.json"
ls -la "$DEST"
