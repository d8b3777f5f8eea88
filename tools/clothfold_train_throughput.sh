#!/usr/bin/env bash
# ClothFold training throughput per regime and backbone (issue 25, item 5): `loom train` on a
# ClothFold demonstration set for a few hundred optimizer steps of each `cpu` preset, no evaluation,
# and the run's mean steps/s (metrics.jsonl's last line). Run it on a quiet machine; it prints the
# CPU, the load average before and after, and one row per preset.
#
#   tools/clothfold_train_throughput.sh DATASET OUT_DIR [--threads T] [--steps N]
#   tools/clothfold_train_throughput.sh runs/d800_noise05.h5 runs/throughput --threads 2
#
# N (default 300) steps per transformer or image run, 3 N per state U-Net run (it is 2-4x faster,
# so its mean is over a similar wall time); batch 64 as the presets; lr 3e-4 as the study.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
[[ $# -ge 2 && "$1" != -* && "$2" != -* ]] || { sed -n '7,8p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
dataset=$1 out=$2; shift 2
threads=2 steps=300
while [[ $# -gt 0 ]]; do
  case $1 in
    --threads|--steps)
      [[ $# -ge 2 && "$2" =~ ^[0-9]+$ && "$2" -ge 1 ]] || { echo "clothfold_train_throughput.sh: $1 needs a positive integer (got '${2:-}')" >&2; exit 2; }
      declare "${1#--}=$2"; shift 2 ;;
    *) echo "clothfold_train_throughput.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
[[ -f "$dataset" ]] || { echo "clothfold_train_throughput.sh: no dataset file '$dataset'" >&2; exit 2; }
loom=${LOOM:-$root/build/release/tools/loom}
[[ -x "$loom" ]] || { echo "clothfold_train_throughput.sh: no $loom (build the release preset, or set LOOM)" >&2; exit 2; }
mkdir -p "$out"
cpuinfo() { grep -m1 -P "^$1\s*:" /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'; }
simd=AVX2; grep -qw avx512f /proc/cpuinfo && simd=AVX-512
echo "cpu: $(cpuinfo 'model name') (family $(cpuinfo 'cpu family'), model $(cpuinfo model)), $simd, $(nproc) cores; --threads $threads; load before: $(cut -d' ' -f1-3 /proc/loadavg)"
printf '%-11s %-12s %6s %9s\n' regime backbone steps steps/s
for regime in state image privileged; do
  for backbone in transformer unet; do
    n=$steps
    [[ $regime == state && $backbone == unet ]] && n=$((3 * steps))
    run="$out/${regime}_${backbone}"
    rm -rf "$run"
    "$loom" --threads "$threads" train --task clothfold --regime "$regime" --backbone "$backbone" --config cpu \
      --set train.lr=3e-4 --warmup-steps $((n / 4)) --dataset "$dataset" --steps "$n" --eval-every 0 \
      --checkpoint-every "$n" --out "$run" > "$run.log" 2>&1 \
      || { echo "clothfold_train_throughput.sh: $regime $backbone failed, see $run.log" >&2; exit 1; }
    rate=$(tail -1 "$run/metrics.jsonl" | sed -n 's/.*"steps_per_s":\([0-9.eE+-]*\).*/\1/p')
    printf '%-11s %-12s %6d %9.1f\n' "$regime" "$backbone" "$n" "$rate"
  done
done
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
