#!/usr/bin/env bash
# loom against the PyTorch peer (../shared/peers/torch), in alternating rounds on one machine
# (these hosts drift by 10-30 % between minutes, so each round runs both sides back to back).
# Per round: the peer's training steps at 2 threads (its best) and its batch-1 DDPM-100 sampling
# at 1 thread (its best), then loom's training at 2 threads and sampling at 1 and 2 threads.
# Run it with nothing else on the machine; summarize with tools/peer_table.py OUT.
#   usage: tools/peer_compare.sh [ROUNDS=3] [OUT=out/peer]   (LOOM=, PEER= override the binaries)
set -uo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}; out=${2:-out/peer}
loom=${LOOM:-build/release/tools/loom}; peer_py=${PEER:-../shared/peers/torch/dp_bench.py}
mkdir -p "$out"
# The peer's configuration (its README): OpenBLAS-openmp, the heap kept mapped, and OpenBLAS's AVX-512
# kernels where the CPU has AVX-512 (OpenBLAS 0.3.21 does not recognise Zen 5); elsewhere OpenBLAS
# picks its kernels itself (SkylakeX kernels would die of an illegal instruction).
OB=/usr/lib/x86_64-linux-gnu/openblas-openmp
coretype=()
grep -qw avx512f /proc/cpuinfo && coretype=(OPENBLAS_CORETYPE=SkylakeX)
peer() {
  env GLIBC_TUNABLES=glibc.malloc.hugetlb=1:glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=68719476736 \
    LD_LIBRARY_PATH=$OB "${coretype[@]}" /usr/bin/python3 "$peer_py" "$@" > /dev/null 2>> "$out/peer_stderr.log" ||
    echo "peer failed: $* (see $out/peer_stderr.log)" >&2
}
# which machine: the targets and ratios depend on it (AVX-512 or not, memory bandwidth)
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-), family $(grep -m1 'cpu family' /proc/cpuinfo | cut -d: -f2 | tr -d ' ')" \
  "model $(grep -m1 '^model[[:space:]]' /proc/cpuinfo | cut -d: -f2 | tr -d ' '), $(grep -qw avx512f /proc/cpuinfo && echo AVX-512 || echo 'AVX2, no AVX-512')," \
  "$(nproc) cpus; OpenBLAS: ${coretype[*]:-its own choice}" | tee "$out/machine.txt"
for i in $(seq "$rounds"); do
  date -u +"round $i %H:%M:%S UTC, load $(cut -d' ' -f1-3 /proc/loadavg)"
  peer --threads 2 --configs state-small --train-batches 64,256 --skip-infer --warmup 1 --reps 3 --train-budget-s 10 --out "$out/peer_r${i}_train_small.json"
  peer --threads 2 --configs state-paper --train-batches 256 --skip-infer --warmup 1 --reps 3 --train-budget-s 15 --out "$out/peer_r${i}_train_paper.json"
  peer --threads 2 --configs image-small --train-batches 64 --skip-infer --warmup 1 --reps 3 --train-budget-s 10 --out "$out/peer_r${i}_train_image.json"
  peer --threads 1 --configs state-small,state-paper,image-small --infer-batches 1 --infer-steps 100 --skip-train \
    --warmup 1 --reps 3 --infer-budget-s 10 --out "$out/peer_r${i}_sample.json"
  for mb in "unet-small 64" "unet-small 256" "unet-paper 256" "image-small 64"; do
    set -- $mb
    "$loom" --threads 2 profile model --model "$1" --batch "$2" --steps 3 --sample-batches 1 --ddpm-steps 100 \
      --ddim-steps 10 > "$out/loom_r${i}_$1_b$2_t2.md" 2>&1
  done
  for m in unet-small unet-paper image-small; do
    "$loom" --threads 1 profile model --model "$m" --batch 2 --steps 1 --sample-batches 1 --ddpm-steps 100 \
      --ddim-steps 10 > "$out/loom_r${i}_${m}_sample_t1.md" 2>&1
  done
done
date -u +"done %H:%M:%S UTC"
