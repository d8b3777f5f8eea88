#!/usr/bin/env bash
# The README's main command: install what is needed, build the optimized preset, then run loom's
# main job on a small default: import the real PushT demonstrations, render one to video, train a
# small state-based diffusion policy briefly, evaluate it in batched rollouts on the reference
# seeds, and plot its training loss. Outputs go to ./out/demo (override with LOOM_DEMO_OUT);
# LOOM_DEMO_STEPS sets the training length (default 1500 optimizer steps, ~2 min on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${LOOM_DEMO_OUT:-out/demo}
steps=${LOOM_DEMO_STEPS:-1500}
shared=${LOOM_SHARED:-../shared}
zarr="$shared/data/pusht/pusht_cchi_v7_replay.zarr"

bash tools/setup.sh
cmake --preset release > /dev/null
cmake --build --preset release --target loom  # the CLI only; tests build in the debug preset
mkdir -p "$out"
loom=build/release/tools/loom

echo "== 1/5 import the real PushT demonstrations (206 episodes) into loom's HDF5 format"
"$loom" import "$zarr" --out "$out/pusht.h5"

echo "== 2/5 render demonstration 0 to an H.264 video"
"$loom" replay "$zarr" --episode 0 --video "$out/demo0.mp4"

echo "== 3/5 train a state-based diffusion policy (cpu config) on the reference 90-demo split, $steps steps"
rm -rf "$out/policy"
"$loom" train --task pusht --regime state --config cpu --dataset "$out/pusht.h5" --subset train \
  --steps "$steps" --batch 64 --seed 0 --out "$out/policy"

echo "== 4/5 evaluate: 50 test seeds (100000..) + 6 train seeds, 300 steps, DDIM 10 steps, all 56 envs batched"
"$loom" eval --checkpoint "$out/policy/checkpoint.safetensors" --task pusht --sampler ddim --inference-steps 10 \
  --videos 2 --quiet --out "$out/eval"

echo "== 5/5 plot the training loss"
grep '"loss"' "$out/policy/metrics.jsonl" | sed -E 's/.*"loss":([0-9.eE+-]+).*"step":([0-9]+).*/\2 \1/' > "$out/policy/loss.dat"
gnuplot -e "set terminal pngcairo size 800,500; set output '$out/loss.png'; set logscale y; \
  set xlabel 'optimizer step'; set ylabel 'noise-prediction MSE'; set title 'PushT state policy (cpu config)'; \
  plot '$out/policy/loss.dat' with lines title 'training loss'" 2>/dev/null \
  || gnuplot -e "set terminal png size 800,500; set output '$out/loss.png'; set logscale y; \
  plot '$out/policy/loss.dat' with lines title 'training loss'"

echo
echo "Done. In $out/:"
echo "  pusht.h5            the imported dataset (h5py-readable; docs/dataset_format.md)"
echo "  demo0.mp4           demonstration 0 rendered with its action marker"
echo "  policy/             config.json, metrics.jsonl, checkpoint.safetensors of the trained policy"
echo "  eval/eval.json      per-episode scores of the evaluation printed above"
echo "  eval/videos/        H.264 videos of the policy's first two test episodes (seeds 100000, 100001)"
echo "  loss.png            the training-loss curve"
echo "A short run like this one scores far below a full one; see docs/results.md for longer runs."
