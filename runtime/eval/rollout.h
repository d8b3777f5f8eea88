// Batched rollout evaluation of any policy on any task, as Diffusion Policy's env runners
// (pusht.md 1.8): every episode of the protocol runs at once as one batch of envs; the policy sees
// the last To observations of the inputs it reads (the first repeated after reset), its Ta
// executed actions are stepped one env step each, an episode ends when its env terminates or fails
// or after max_steps; score and success follow the task's protocol (runtime/task/task.h).
//
// Scheduling: one oneTBB flow graph per evaluation. A serial "rollout" node runs one replanning
// call (batched policy inference, then the Ta env steps, each parallel over the batch) and
// re-enqueues itself for the next call; each recorded episode has a serial "video" node that
// renders a copied state and encodes it, so rendering and H.264 encoding run on the other cores
// while the rollout continues. Frames reach each video node in order (a serial node's queue is
// FIFO) and every env draws only from its own seed, so results and videos do not depend on the
// thread count.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "runtime/data/field_batch.h"
#include "runtime/dist/communicator.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/task/task.h"

namespace loom::runtime {

struct EvalOptions {
  std::uint64_t sample_seed = 0;  // the policy's sampling noise
  // Videos (DP records 4 test + 2 train episodes): the first `videos` test episodes are written to
  // video_dir/test_<seed>.mp4, one frame after reset plus one per executed env step.
  int                   videos     = 0;
  std::filesystem::path video_dir;
  int                   video_size = 256;  // px, square
  // Only episodes [first_episode, first_episode + episode_count) of the protocol's list (test, then
  // train), as one batch: a process's share of an evaluation spread over ranks. Every episode's
  // result is the one the whole evaluation gives it (its env seed, the whole batch's sampling noise
  // for it: PolicyRunner::Part). episode_count < 0: to the end. Videos: those of the range.
  std::size_t first_episode = 0;
  int         episode_count = -1;
};

struct EpisodeResult {
  std::uint64_t seed    = 0;      // the env seed
  std::uint64_t group_seed = 0;   // with the protocol's seed groups: the group's seed and the
  int           group_episode = 0;  // episode's index in it (reported then)
  bool          test    = true;
  double        score   = 0.0;  // the protocol's score (max or final reward)
  bool          success = false;
  bool          failed  = false;  // the env failed numerically (the episode ended there)
  int           steps   = 0;      // env steps executed (until the end or max_steps)
  std::vector<std::pair<std::string, double>> maxima;  // the protocol's episode_max fields
};

// Summary of scores as DMfD reports them: mean, std (population, numpy's default), median and
// the 25th / 75th percentiles (numpy's linear interpolation).
struct ScoreStats {
  int    n = 0;
  double mean = 0, std = 0, median = 0, p25 = 0, p75 = 0;
  static ScoreStats of(std::vector<double> scores);
  nlohmann::json to_json() const;
};

struct EvalResult {
  std::vector<EpisodeResult> episodes;  // test seeds first, then train seeds
  double test_mean_score = 0, test_success_rate = 0, train_mean_score = 0, train_success_rate = 0;
  int    failed_episodes = 0;  // episodes whose env failed numerically (scored up to the failure)
  double seconds = 0;
  // Where the time went (wall, s; printed, not in to_json: results stay byte-identical across
  // runs): policy calls, batched env steps (with the observation render), and the rest (env
  // creation and reset, the videos' tail).
  double policy_seconds = 0, env_seconds = 0;
  bool   grouped = false;  // the protocol had seed groups: test_stats and the group columns are reported
  ScoreStats test_stats;        // every test episode (failed ones scored at their last good state)
  ScoreStats test_stats_ok;     // the test episodes that did not fail
  nlohmann::json to_json() const;
};

// What acts in an evaluation: given the observation history of the named policy inputs (fields
// with rows [N * To], sample-major, oldest first; raw env units) and the replanning call's index,
// writes [N, Ta, action_dim] actions.
struct ActionSource {
  int                      n_obs_steps    = 2;
  int                      n_action_steps = 8;
  std::vector<std::string> inputs;  // the policy inputs read (task input names)
  std::function<void(const FieldBatch& obs, std::span<float> actions, std::uint64_t call)> act;
  // Optional: called once with the batch after its reset, for sources that act on the envs' own
  // state (a scripted expert) rather than on observations.
  std::function<void(BatchedEnv& env)> bind;
};

EvalResult evaluate(const Task& task, const EvalProtocol& protocol, const ActionSource& source,
                    const EvalOptions& options = {});
// The means, rates, failure count and score statistics of r.episodes (test first, then train).
void summarize(EvalResult& r, const EvalProtocol& protocol);
// An evaluation spread over a job's ranks (each evaluated its dist::share_of the protocol's
// episodes with EvalOptions' range): every rank's episodes in rank order, so the protocol's order,
// summarized; the same on every rank. Timing: this rank's.
EvalResult gather_evaluation(const dist::Communicator& comm, const EvalResult& mine, const EvalProtocol& protocol);
// A trained policy; its batch must equal the number of episodes evaluated (options' range).
EvalResult evaluate(const Task& task, const EvalProtocol& protocol, PolicyRunner& policy, const EvalOptions& options = {});
// The task's scripted expert (Task::expert) on the protocol's episodes, one action per env step;
// an error naming the task when it has none.
EvalResult evaluate_expert(const Task& task, const EvalProtocol& protocol, const EvalOptions& options = {});

}  // namespace loom::runtime
