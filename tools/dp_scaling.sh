#!/usr/bin/env bash
# Data-parallel training throughput (issue 27, item 7): global-batch optimizer steps/s of `loom
# train` at 1 rank x 1 thread against `mpirun -np 2` x 1 thread (two shards of the batch), for
# PushT's small state U-Net (`cpu`), its paper U-Net and its image U-Net (`cpu`), batch 64. Each
# figure is the trainer's own steps/s (training only) over the run's last metrics line; the two
# runs of a model alternate, R rounds. A benchmark, not a test: run it on a quiet machine.
#   tools/dp_scaling.sh [LOOM] [OUT] [ROUNDS]
set -euo pipefail
loom=${1:-build/release/tools/loom}
out=${2:-/tmp/loom_dp_scaling}
rounds=${3:-2}
shared=${LOOM_SHARED:-$(cd "$(dirname "$0")/../.." && pwd)/shared}
mpi=(mpirun --allow-run-as-root --oversubscribe -np 2)
mkdir -p "$out"
data="$out/pusht.h5"
[ -f "$data" ] || "$loom" --log-level warn import "$shared/data/pusht/pusht_cchi_v7_replay.zarr" --out "$data"

# name regime config steps
models=("unet-small state cpu 300" "unet-paper state paper 40" "image-unet image cpu 40")
rate() { python3 -c "import json,sys; print(json.loads(open(sys.argv[1]).read().splitlines()[-1])['steps_per_s'])" "$1/metrics.jsonl"; }
printf "%-11s %5s %12s %12s %7s\n" model round "1x1 steps/s" "2x1 steps/s" speedup
for m in "${models[@]}"; do
  read -r name regime config steps <<<"$m"
  for r in $(seq 1 "$rounds"); do
    args=(train --task pusht --regime "$regime" --config "$config" --dataset "$data" --batch 64 --steps "$steps"
          --set train.log_every="$steps" --set train.checkpoint_every=1000000 --eval-every 0)
    rm -rf "$out/$name.1" "$out/$name.2"
    "$loom" --threads 1 --log-level warn "${args[@]}" --out "$out/$name.1" 2>/dev/null
    "${mpi[@]}" "$loom" --threads 1 --log-level warn "${args[@]}" --out "$out/$name.2" 2>/dev/null
    one=$(rate "$out/$name.1"); two=$(rate "$out/$name.2")
    printf "%-11s %5d %12.2f %12.2f %7.2f\n" "$name" "$r" "$one" "$two" "$(python3 -c "print($two / $one)")"
  done
done
