// Batched rollout evaluation on PushT, as Diffusion Policy's env runner (pusht.md 1.8): every
// episode of the protocol runs at once as one batch of envs; the policy sees the last 2
// observations (the first repeated after reset), its 8 executed actions are stepped one env step
// each, an episode stops at done or after max_steps; score = the max reward over the episode,
// success = coverage above 0.95 at some step. Default seeds: 50 test (100000..100049) and 6 train
// (0..5). Env steps run in parallel over the batch (runtime/env_pool.h).
#pragma once

#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <vector>

#include "runtime/policy_runner.h"

namespace loom::runtime {

struct PushTEvalConfig {
  std::vector<std::uint64_t> test_seeds;   // default 100000..100049
  std::vector<std::uint64_t> train_seeds;  // default 0..5
  int                        max_steps   = 300;  // env steps per episode
  std::uint64_t              sample_seed = 0;    // the policy's sampling noise
  static PushTEvalConfig reference();
};

struct EpisodeResult {
  std::uint64_t seed      = 0;
  bool          test      = true;
  double        score     = 0.0;  // max reward
  double        coverage  = 0.0;  // max coverage
  bool          success   = false;
  int           steps     = 0;    // env steps executed (until done or max_steps)
};

struct PushTEvalResult {
  std::vector<EpisodeResult> episodes;  // test seeds first, then train seeds
  double test_mean_score = 0, test_success_rate = 0, train_mean_score = 0, train_success_rate = 0;
  double seconds = 0;
  nlohmann::json to_json() const;
};

// Called after every env step with the batch's "state" field ([N, 5]) and the actions just
// applied ([N, 2]), e.g. to render videos.
using StepObserver = std::function<void(int step, std::span<const float> states, std::span<const float> actions)>;

// What acts in an evaluation: given the observation history (oldest first; raw px; state
// [N, To, 20] keypoints + agent, agent_pos [N, To, 2] and, with needs_images, the rendered
// observation images [N, To, 96, 96, 3]) and the replanning call's index, writes [N, Ta, 2]
// target actions (px).
struct ActionSource {
  int  n_obs_steps    = 2;
  int  n_action_steps = 8;
  std::function<void(const ObsHistory& obs, std::span<float> actions, std::uint64_t call)> act;
  bool needs_images   = false;
};

PushTEvalResult evaluate_pusht(const ActionSource& source, const PushTEvalConfig& cfg,
                               const StepObserver& observer = {});
// A trained policy; its batch must equal the number of episodes.
PushTEvalResult evaluate_pusht(PolicyRunner& policy, const PushTEvalConfig& cfg, const StepObserver& observer = {});

}  // namespace loom::runtime
