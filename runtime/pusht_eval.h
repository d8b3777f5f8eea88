// Batched rollout evaluation on PushT, as Diffusion Policy's env runner (pusht.md 1.8): every
// episode of the protocol runs at once as one batch of envs; the policy sees the last 2
// observations (the first repeated after reset), its 8 executed actions are stepped one env step
// each, an episode stops at done or after max_steps; score = the max reward over the episode,
// success = coverage above 0.95 at some step. Default seeds: 50 test (100000..100049) and 6 train
// (0..5).
//
// Scheduling: one oneTBB flow graph per evaluation. A serial "rollout" node runs one replanning
// call (batched policy inference, then the Ta env steps, each a parallel_for over the batch) and
// re-enqueues itself for the next call; each recorded episode has a serial "video" node that
// renders the human view of a copied state and encodes it, so rendering and H.264 encoding run on
// the other cores while the rollout continues. Frames reach each video node in order (a serial
// node's queue is FIFO) and every env draws only from its own seed, so results and videos do not
// depend on the thread count.
#pragma once

#include <cstdint>
#include <filesystem>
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
  // Videos (DP records 4 test + 2 train episodes): the first `videos` test episodes are written to
  // video_dir/test_<seed>.mp4, one frame after reset plus one per executed env step (DP's
  // VideoRecordingWrapper), the human view with the red target marker of the last action.
  int                        videos      = 0;
  std::filesystem::path      video_dir;
  int                        video_size  = 256;  // px, square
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

// Called after reset (step 0, actions empty) and after every env step with the batch's "state"
// field ([N, 5]) and the actions just applied ([N, 2]); runs inside the rollout node.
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
