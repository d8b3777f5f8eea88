#!/usr/bin/env bash
# The README's main command: install what is needed, build the optimized preset, then run loom's
# main job: import the real PushT demonstrations, render one to video, train a state-based
# diffusion policy (the cpu preset's U-Net with --set train.lr=3e-4: 4,000 steps at batch 64, AdamW
# lr 3e-4, 500 warm-up steps, cosine, EMA; about 4 min on 2 cores), evaluate it in batched rollouts
# on the reference seeds (test mean score 0.803 with DDIM 10; docs/journal/demo_config.md), and plot
# its training loss. Outputs go to ./out/demo (override with LOOM_DEMO_OUT); LOOM_DEMO_STEPS sets
# the training length (the cosine schedule follows it; fewer steps score lower).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${LOOM_DEMO_OUT:-out/demo}
steps=${LOOM_DEMO_STEPS:-4000}
shared=${LOOM_SHARED:-../shared}
zarr="$shared/data/pusht/pusht_cchi_v7_replay.zarr"

bash tools/setup.sh
cmake --preset release > /dev/null
cmake --build --preset release --target loom  # the CLI only; tests build in the debug preset
mkdir -p "$out"
loom=build/release/tools/loom
job_start=$SECONDS stage_start=$SECONDS
stage_done() { echo "   ($((SECONDS - stage_start)) s)"; stage_start=$SECONDS; }

echo "== 1/5 import the real PushT demonstrations (206 episodes) into loom's HDF5 format"
"$loom" import "$zarr" --out "$out/pusht.h5"
stage_done

echo "== 2/5 render demonstration 0 to an H.264 video"
"$loom" replay "$zarr" --episode 0 --video "$out/demo0.mp4"
stage_done

echo "== 3/5 train a state-based diffusion policy (the cpu preset at lr 3e-4) on the reference 90-demo split, $steps steps"
rm -rf "$out/policy"
"$loom" train --task pusht --regime state --config cpu --set train.lr=3e-4 --dataset "$out/pusht.h5" --subset train \
  --steps "$steps" --batch 64 --seed 0 --out "$out/policy"
stage_done

echo "== 4/5 evaluate: 50 test seeds (100000..) + 6 train seeds, 300 steps, DDIM 10 steps, all 56 envs batched"
"$loom" eval --checkpoint "$out/policy/checkpoint.safetensors" --task pusht --sampler ddim --inference-steps 10 \
  --videos 2 --quiet --out "$out/eval"
stage_done

echo "== 5/5 plot the training loss"
grep '"loss"' "$out/policy/metrics.jsonl" | sed -E 's/.*"loss":([0-9.eE+-]+).*"step":([0-9]+).*/\2 \1/' > "$out/policy/loss.dat"
gnuplot -e "set terminal pngcairo size 800,500; set output '$out/loss.png'; set logscale y; \
  set xlabel 'optimizer step'; set ylabel 'noise-prediction MSE'; set title 'PushT state policy (cpu preset, lr 3e-4)' noenhanced; \
  plot '$out/policy/loss.dat' with lines title 'training loss'" 2>/dev/null \
  || gnuplot -e "set terminal png size 800,500; set output '$out/loss.png'; set logscale y; \
  plot '$out/policy/loss.dat' with lines title 'training loss'"
stage_done

echo
echo "Done in $((SECONDS - job_start)) s after the build. In $out/:"
echo "  pusht.h5            the imported dataset (h5py-readable; docs/dataset_format.md)"
echo "  demo0.mp4           demonstration 0 rendered with its action marker"
echo "  policy/             config.json, metrics.jsonl, checkpoint.safetensors of the trained policy"
echo "  eval/eval.json      per-episode scores of the evaluation printed above"
echo "  eval/videos/        H.264 videos of the policy's first two test episodes (seeds 100000, 100001)"
echo "  loss.png            the training-loss curve"
echo "With the default 4,000 steps the test mean score is about 0.80 (docs/journal/demo_config.md); longer runs: docs/results.md."
