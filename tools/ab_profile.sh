#!/usr/bin/env bash
# A/B of two loom binaries on one model's training step, in alternating runs (these hosts drift by
# 10-30 % between minutes, so each pair runs back to back): per run the step's ms (median of 5) and
# the ms per step of the ops matching a regex, from `loom profile model`'s per-op table.
#   usage: tools/ab_profile.sh LOOM_A LOOM_B [RUNS=3] [MODEL=unet-small] [BATCH=64] [OPS='conv1d|mish|group_norm']
set -uo pipefail
a=$1; b=$2; runs=${3:-3}; model=${4:-unet-small}; batch=${5:-64}; ops=${6:-'conv1d|mish|group_norm'}
for _ in $(seq "$runs"); do
  for bin in "$a" "$b"; do
    printf '%-32s ' "$bin"
    "$bin" --threads 2 profile model --model "$model" --batch "$batch" --steps 5 --sample-batches 1 --ddpm-steps 1 \
      --ddim-steps 1 2>&1 | awk -F'|' -v m="$model" -v re="^ ($ops) $" '
        $2 == " " m " " { printf "step %s ", $6 }
        $2 ~ re { gsub(/ /, "", $2); printf "%s %s ", $2, $3 }
        /^## Sampling/ { exit }'
    echo
  done
done
