// A task adapter: everything loom needs to know about a task to train and evaluate policies on it,
// as data. Adding a task adds one adapter (a Task value in a task_*.cpp file and a line in the
// registry), never a copy of the training, observation or rollout code.
//
// - Inputs: which dataset arrays and which env fields feed each policy input ("state",
//   "agent_pos", "image", and the "action" target), as per-row slices concatenated in order. PushT's
//   "state" is obs/keypoint (18 values) then obs/state[0:2] from a dataset, the env's "keypoints"
//   field (20 values) in a rollout.
// - Env: a factory for a batch of the task's env, enabling the fields the policy reads.
// - Protocol: the evaluation's seeds, horizon, score and success rule (rollout.h runs it).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "envs/dataset/episode.h"
#include "runtime/data/field_batch.h"
#include "runtime/env_pool.h"

namespace loom::runtime {

// Values [begin, begin + count) of each row of the array or field `key` (count -1: to the row's end).
struct FieldSlice {
  std::string  key;
  std::int64_t begin = 0;
  std::int64_t count = -1;
};

struct PolicyInput {
  std::string             name;     // the policy's field: "state", "agent_pos", "image", "action"
  std::vector<FieldSlice> dataset;  // dataset arrays, e.g. {"obs/keypoint"}, {"obs/state", 0, 2}
  std::vector<FieldSlice> env;      // env fields; empty for inputs an env does not observe ("action")
};

// How an evaluation runs and scores episodes (DP's env runners): the test and train seeds, the
// step limit, score = the max (or final) reward of an episode, success = the env terminated (task
// solved) at some step, plus env fields reported per episode (max over the episode).
struct EvalProtocol {
  std::uint64_t test_seed0     = 100000;
  int           test_episodes  = 50;
  std::uint64_t train_seed0    = 0;
  int           train_episodes = 6;
  int           max_steps      = 300;  // env steps per episode
  enum class Score { max_reward, final_reward } score = Score::max_reward;
  // Per-episode maxima of scalar env fields, reported under a name: {"coverage", "max_coverage"}.
  std::vector<std::pair<std::string, std::string>> episode_max;

  std::vector<std::uint64_t> seeds() const;  // test seeds, then train seeds
  int                        episodes() const { return test_episodes + train_episodes; }
};

struct Task {
  std::string              name;
  std::vector<PolicyInput> inputs;
  EvalProtocol             protocol;
  // A batch of `num_envs` envs with `fields` enabled (env field names; rendering is costly, so
  // images only when read), episodes of at most max_steps env steps.
  std::function<std::unique_ptr<BatchedEnv>(int num_envs, const std::vector<std::string>& fields, int max_steps)> make_env;
  // The action an env whose episode has ended is stepped with until the batch finishes (its score
  // is final; stepping keeps the batch whole). Writes env i's action_dim values.
  std::function<void(BatchedEnv& env, int i, std::span<float> action)> idle_action;
  // Optional video frames: renders env i's current state (with the marker of the last action, when
  // given) into an RGB [size, size, 3] frame; `snapshot` copies what render needs from the batch,
  // so rendering can run on another thread while the rollout goes on.
  std::function<std::vector<float>(BatchedEnv& env, int i)>                                   snapshot;
  std::function<void(std::span<const float> snapshot, const float* action, int size, std::span<std::uint8_t> rgb)> render;

  const PolicyInput& input(const std::string& name) const;  // an error naming the task otherwise
  bool               has_input(const std::string& name) const;
};

// The registered tasks ("pusht"); an error listing them for another name.
const Task& task(const std::string& name);
std::vector<std::string> task_names();

// The dataset arrays the named inputs read.
std::vector<std::string> dataset_keys(const Task& task, const std::vector<std::string>& inputs);
// The named inputs of every row of `ds` (episodes concatenated), each a field of the batch.
FieldBatch dataset_fields(const Task& task, const envs::Dataset& ds, const std::vector<std::string>& inputs);
// The env fields the named inputs read.
std::vector<std::string> env_fields(const Task& task, const std::vector<std::string>& inputs);

}  // namespace loom::runtime
