// Training a diffusion policy on demonstrations of any task: DP's training loop
// (train_diffusion_unet_* workspaces) on loom's engine. Per step: a batch of windows
// (runtime/data/windows.h) drawn by the batch sampler, observations and actions normalized with limits
// fitted on the training data,
// timesteps and noise from seeded streams, forward + MSE + backward, AdamW with cosine LR and
// warm-up, then the EMA update. Everything random is drawn from Rng(seed) streams named by purpose
// and step, so a run is bit-identical at any thread count and after a resume.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <span>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "graph/optim.h"
#include "models/policy/diffusion_policy.h"
#include "runtime/dist/communicator.h"
#include "runtime/train/periodic_eval.h"
#include "runtime/train/train_config.h"
#include "runtime/train/training_data.h"

namespace loom::runtime {

struct TrainProgress {
  std::int64_t step;          // optimizer steps done
  std::int64_t total;
  double       loss;          // mean loss over the last log interval
  double       lr;
  double       steps_per_s;
};

struct TrainResult {
  std::int64_t steps    = 0;
  double       last_loss = 0.0;
  std::filesystem::path checkpoint;
};

// DP's AdamW parameter groups: the weight decay of every parameter of the training graph, by name.
// unet: weight_decay on all of them (DP's U-Net policies decay every parameter, encoder included);
// transformer: weight_decay on the denoiser's Linear and attention weights (its rank-2 parameters
// under "model."), 0 on its biases, LayerNorms and position embeddings (TransformerForDiffusion.
// get_optim_groups), obs_encoder_weight_decay on the observation encoder (DP's hybrid policy).
std::vector<std::pair<std::string, double>> weight_decay_groups(graph::Graph& g, const models::PolicyConfig& policy,
                                                                const TrainConfig& train);

// Trains into run_dir (checkpoint.safetensors, metrics.jsonl, config.json: runtime/train/run_dir.h;
// with eval.every > 0 also checkpoints/step_<N>.safetensors, best.safetensors, best.json, evaluated
// on `task`'s protocol: runtime/train/periodic_eval.h).
// When resume is set and run_dir holds a checkpoint, training continues from it (same config
// required) and metrics.jsonl gets a {"step": N, "resumed_from": N} line.
// on_gradients, when set, runs between the backward pass (and, for a sharded batch, the ordered sum
// of the shards' gradients) and the optimizer step of every step, on the gradients in place.
// comm: the job's processes. With N ranks, each computes train.batch_shards / N of the batch's
// shards and the gradients are summed over ranks in shard order (runtime/dist/communicator.h), so
// every rank steps the same optimizer to the same parameters and the run equals the one-process
// run with the same batch_shards bit for bit; rank 0 alone writes the run directory (which every
// rank must see: a shared file system) and runs the periodic evaluation.
struct TrainHooks {
  std::function<void(const TrainProgress&)>                 on_progress;
  std::function<void(std::span<const std::span<float>>)>    on_gradients;
};
inline TrainHooks progress_hooks(std::function<void(const TrainProgress&)> f) {
  TrainHooks h;
  h.on_progress = std::move(f);
  return h;
}
TrainResult train_policy(const Task& task, const models::PolicyConfig& policy, const TrainConfig& train,
                         const TrainingData& data, const std::filesystem::path& run_dir, bool resume,
                         const TrainHooks& hooks = {}, const dist::Communicator& comm = dist::Communicator::single());

}  // namespace loom::runtime
