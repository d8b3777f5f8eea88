// Training a diffusion policy on demonstrations: DP's training loop (train_diffusion_unet_*
// workspaces) on loom's engine. Per step: a batch of windows (runtime/windows.h) drawn from a
// seeded shuffle, observations and actions normalized with limits fitted on the training data,
// timesteps and noise from seeded streams, forward + MSE + backward, AdamW with cosine LR and
// warm-up, then the EMA update. Everything random is drawn from Rng(seed) streams named by purpose
// and step, so a run is bit-identical at any thread count and after a resume.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "envs/dataset/episode.h"
#include "graph/optim.h"
#include "models/normalizer.h"
#include "models/policy/diffusion_policy.h"
#include "runtime/obs_feed.h"
#include "runtime/train/periodic_eval.h"
#include "runtime/train/train_config.h"

namespace loom::runtime {

// Normalizers of the policy's vector fields (limits, DP's default), saved in the checkpoint
// config: "obs" is the low-dim state (keypoints + agent), "agent_pos" the image policies' agent
// position (absent for state policies). Images use DP's fixed range map (runtime/obs_feed.h).
struct PolicyNormalizers {
  models::FieldNormalizer obs, action;
  std::optional<models::FieldNormalizer> agent_pos;
  nlohmann::json          to_json() const;
  static PolicyNormalizers from_json(const nlohmann::json& j, const std::string& what);
  FieldNormalizers        fields() const;  // by observation field name: "state", "agent_pos"
};

// The arrays training reads, flattened across episodes (DP's replay buffer).
struct TrainingData {
  std::vector<float>        obs;        // [rows, obs_dim] low-dim observation (px)
  std::vector<float>        agent_pos;  // [rows, 2] agent position (px)
  std::vector<std::uint8_t> images;     // [rows, S, S, 3] RGB, when loaded
  int                       image_size = 0;
  std::vector<float>        actions;    // [rows, action_dim] (px)
  std::vector<std::int64_t> episode_ends;
  int                       obs_dim = 0, action_dim = 0;
  // Normalizers fitted elsewhere (DP fits them on the whole replay buffer, not only the training
  // episodes); when unset, training fits them on this data.
  std::optional<PolicyNormalizers> normalizers;
  std::int64_t              rows() const { return static_cast<std::int64_t>(episode_ends.empty() ? 0 : episode_ends.back()); }
  ObsRows                   obs_rows() const { return {obs, agent_pos, images, image_size}; }
};

// PushT observations as DP's datasets: the low-dim state (keypoints 9 x 2 then agent x, y from
// obs/state), the agent position, and with `images` the 96x96 RGB frames (obs/img). Errors name
// the missing key.
TrainingData pusht_training_data(const envs::Dataset& ds, bool images);
inline TrainingData pusht_state_training_data(const envs::Dataset& ds) { return pusht_training_data(ds, false); }

// Limits normalizers fitted on `data` (the fields every regime may read).
PolicyNormalizers fit_normalizers(const TrainingData& data);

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

// Trains into run_dir (checkpoint.safetensors, metrics.jsonl, config.json; with eval.every > 0
// also checkpoints/step_<N>.safetensors, best.safetensors, best.json: runtime/train/periodic_eval.h).
// When resume is set and run_dir holds a checkpoint, training continues from it (same config
// required) and metrics.jsonl gets a {"step": N, "resumed_from": N} line.
TrainResult train_policy(const models::PolicyConfig& policy, const TrainConfig& train, const TrainingData& data,
                         const std::filesystem::path& run_dir, bool resume,
                         const std::function<void(const TrainProgress&)>& on_progress = {});

}  // namespace loom::runtime
