// A trained diffusion policy ready to act: the denoiser compiled once for a batch of envs, the
// (EMA) weights and normalizers from a checkpoint, and the sampling loop (DDPM or DDIM) around it.
// act() takes raw observations and returns the executed actions in env units.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <span>

#include <string>
#include <vector>

#include "graph/safetensors.h"
#include "models/policy/diffusion_policy.h"
#include "runtime/data/field_batch.h"
#include "runtime/data/normalizers.h"

namespace loom::runtime {

// What a training checkpoint's metadata says about its policy, checked before any model is built:
// the policy config, the normalizers (one action entry per action dimension), the training step,
// and whether it holds EMA weights. PolicyRunner's first step (and the checkpoint fuzz target's).
struct CheckpointPolicy {
  models::PolicyConfig cfg;
  PolicyNormalizers    norm;
  std::int64_t         step    = 0;
  bool                 has_ema = false;
  std::string          task    = "pusht";  // the task it was trained on, and its record (Task::record)
  nlohmann::json       task_record;
};
CheckpointPolicy read_checkpoint_policy(const std::filesystem::path& path, const graph::SafetensorsFile& file);

class PolicyRunner {
 public:
  // Loads `checkpoint` (a loom training checkpoint) for `batch` envs; use_ema picks the EMA
  // weights when the checkpoint has them (evaluation default, as DP). split_film: U-Net policies
  // sample with the FiLM terms split off the trunk (models/cond_unet1d.h; the same actions to
  // rounding, without the FiLM weights streamed at every step); false runs the whole denoiser
  // per step, as training records it (for checking the split).
  PolicyRunner(const std::filesystem::path& checkpoint, int batch, int threads, bool use_ema = true,
               bool split_film = true);
  ~PolicyRunner();

  const models::PolicyConfig& config() const;
  int                         batch() const;
  std::int64_t                train_step() const;  // optimizer steps of the checkpoint
  const std::string&          task_name() const;    // the task it was trained on ("pusht" before tasks were recorded)
  const nlohmann::json&       task_record() const;  // that task's record (null: its defaults)

  // The observation history of the inputs() -> actions [B, Ta, action_dim] in raw units: the
  // predicted steps To-1 .. To-1+Ta-1 of the horizon. `obs` holds each input with B * To rows
  // (sample-major, oldest step first) in raw units (images u8 [S, S, 3]); a privileged policy's
  // state, absent at inference, is not read. The observation encoder runs once per call, the
  // denoiser once per sampling step. Sampling noise comes from Rng(seed).split(call).
  // part: this batch is samples [first, first + B) of a batch of `of` samples (an evaluation's
  // episodes spread over processes): the noise is that batch's, drawn in full, for these samples.
  struct Part {
    std::size_t first = 0;
    std::size_t of    = 0;  // 0: the batch is the whole batch
  };
  void act(const FieldBatch& obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call, Part part);
  void act(const FieldBatch& obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call) {
    act(obs, actions, seed, call, Part{});
  }
  // State policies: obs [B, To, obs_dim] raw.
  void act(std::span<const float> obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call);
  // The policy inputs act() reads ("state"; "image" and "agent_pos" for image and privileged policies).
  const std::vector<std::string>& inputs() const;

  // Overrides the sampler ("ddpm" | "ddim") and its step count (e.g. DDIM with 10 steps).
  void set_sampler(const std::string& sampler, int num_inference_steps);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace loom::runtime
