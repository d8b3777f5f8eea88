#!/usr/bin/env bash
# A/B of two loom binaries on batch-1 DDPM sampling, in alternating runs (these hosts drift by
# 10-50 % between minutes, so each pair runs back to back): per run the ms of one DDPM call from
# `loom profile model`'s sampling table.
#   usage: tools/ab_sample.sh LOOM_A LOOM_B [RUNS=3] [MODEL=unet-small] [THREADS=2] [DDPM_STEPS=100] [BATCH=1]
set -uo pipefail
a=$1; b=$2; runs=${3:-3}; model=${4:-unet-small}; threads=${5:-2}; steps=${6:-100}; batch=${7:-1}
for _ in $(seq "$runs"); do
  for bin in "$a" "$b"; do
    printf '%-40s ' "$bin"
    "$bin" --threads "$threads" profile model --model "$model" --batch 2 --steps 1 --sample-batches "$batch" \
      --ddpm-steps "$steps" --ddim-steps 1 2>&1 | awk -F'|' '$2 == " DDPM " { printf "DDPM-%s ms %s", $3 + 0, $5 }'
  done
  echo
done
