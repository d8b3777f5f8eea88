// A trained diffusion policy ready to act: the denoiser compiled once for a batch of envs, the
// (EMA) weights and normalizers from a checkpoint, and the sampling loop (DDPM or DDIM) around it.
// act() takes raw observations and returns the executed actions in env units.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <span>

#include "models/policy/diffusion_policy.h"
#include "runtime/train/trainer.h"

namespace loom::runtime {

// The raw observation history of a batch, oldest step first ([B, To, ...] per field). A policy
// reads what its regime needs: state policies the state; image and privileged policies the images
// and agent position (a privileged policy's state is absent at inference and may be left empty).
struct ObsHistory {
  std::span<const float>        state;      // [B, To, obs_dim] px
  std::span<const float>        agent_pos;  // [B, To, agent_dim] px
  std::span<const std::uint8_t> images;     // [B, To, S, S, 3]
  int                           image_size = 0;
};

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

  // obs history -> actions [B, Ta, action_dim] raw (px): the predicted steps To-1 .. To-1+Ta-1
  // of the horizon. The observation encoder runs once per call, the denoiser once per sampling
  // step. Sampling noise comes from Rng(seed).split(call).
  void act(const ObsHistory& obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call);
  // State policies: obs [B, To, obs_dim] raw (px).
  void act(std::span<const float> obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call) {
    ObsHistory h;
    h.state = obs;
    act(h, actions, seed, call);
  }
  // Whether act() reads images (image and privileged regimes).
  bool needs_images() const;

  // Overrides the sampler ("ddpm" | "ddim") and its step count (e.g. DDIM with 10 steps).
  void set_sampler(const std::string& sampler, int num_inference_steps);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace loom::runtime
