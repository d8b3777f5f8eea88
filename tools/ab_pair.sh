#!/usr/bin/env bash
# Paired A/B of two loom binaries on one model's training step, one thread each, run at the same
# time on different cores (A on cpu 0 and B on cpu 1, then swapped): on noisy hosts, where the
# same step drifts by 30-50 % between minutes, both sides of a pair see the same conditions.
# Prints each run's training step ms (median of the steps) from `loom profile model`.
#   usage: tools/ab_pair.sh LOOM_A LOOM_B [PAIRS=2] [MODEL=unet-small] [BATCH=64] [STEPS=10]
set -uo pipefail
a=$1; b=$2; pairs=${3:-2}; model=${4:-unet-small}; batch=${5:-64}; steps=${6:-10}
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
step_ms() {  # CPU BINARY OUT
  taskset -c "$1" "$2" --threads 1 profile model --model "$model" --batch "$batch" --steps "$steps" \
    --sample-batches 1 --ddpm-steps 1 --ddim-steps 1 2>&1 | awk -F'|' -v m=" $model " '$2 == m { gsub(/ /, "", $6); print $6 }' > "$3"
}
for i in $(seq "$pairs"); do
  for order in ab ba; do
    if [ "$order" = ab ]; then x=$a; y=$b; else x=$b; y=$a; fi
    step_ms 0 "$x" "$tmp/0" & step_ms 1 "$y" "$tmp/1"; wait
    printf 'pair %d  cpu0 %-40s %8s ms   cpu1 %-40s %8s ms\n' "$i" "$x" "$(cat "$tmp/0")" "$y" "$(cat "$tmp/1")"
  done
done
