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
// - Record: what configures the task's env beyond its defaults, read from the demonstrations
//   (ClothFold: the env config and variation set the demos were made with), recorded in every
//   run's config ("task_record") so an evaluation of its checkpoint rebuilds the same task.
// - Presets: where its training presets live and its default backbone.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <span>
#include <string>
#include <vector>

#include "envs/dataset/episode.h"
#include "models/policy/diffusion_policy.h"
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
//
// Test seeds: test_seed0, test_seed0 + 1, ... (DP), or with seed_groups (DMfD's five seeds x 20
// episodes) episode k runs group g = k / episodes_per_group's episode j = k % episodes_per_group on
// env seed episode_seed(seed_groups[g], j) (envs/batch_env.h: j = 0 is the group seed itself);
// test_episodes may stop short of the groups' whole (tiny evaluations).
struct EvalProtocol {
  std::uint64_t test_seed0     = 100000;
  int           test_episodes  = 50;
  std::uint64_t train_seed0    = 0;
  int           train_episodes = 6;
  int           max_steps      = 300;  // env steps per episode
  std::vector<std::uint64_t> seed_groups;  // empty: test seeds from test_seed0
  int                        episodes_per_group = 1;
  bool                       train_seeds = true;  // false: no train-seed episodes (ClothFold: evaluation ids only)
  enum class Score { max_reward, final_reward } score = Score::max_reward;
  std::string score_field;  // a scalar float env field scored instead of the reward ("": the reward)
  // Per-episode maxima of scalar env fields, reported under a name: {"coverage", "max_coverage"}.
  std::vector<std::pair<std::string, std::string>> episode_max;
  // What the score and success are, for reports and plots ("": the task has no success criterion).
  std::string score_label   = "max coverage reward";
  std::string success_label = "coverage > 0.95";

  std::vector<std::uint64_t> seeds() const;  // env seeds: test, then train; an error past the groups
  int                        episodes() const { return test_episodes + train_episodes; }
  // Test episode k's group seed and index in it (k itself without groups: seed test_seed0 + k, 0).
  std::pair<std::uint64_t, int> test_group(int k) const;
};

// Where a task's training presets live: "<group>/<regime>_<backbone>_<size>" under configs/.
struct TrainPresets {
  std::string group    = "pusht";
  std::string backbone = "unet";  // the default when neither --backbone nor a file names one
};

struct Task {
  std::string              name;
  std::vector<PolicyInput> inputs;
  EvalProtocol             protocol;
  TrainPresets             presets;
  nlohmann::json           record;  // what this task was configured with (null: the defaults)
  // The record a dataset's demonstrations configure (null when the task needs none); an error
  // naming `file` and the missing entry.
  std::function<nlohmann::json(const envs::DatasetInfo& info, const std::string& file)> record_of;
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

  // Optional scripted expert (ClothFold: DMfD's five-phase folder with the settings the demos were
  // made with), the ceiling every policy of the task is compared with on the same episodes:
  // `begin` after the batch's reset, then `act` writes [N, action_dim] from the envs' own state.
  struct Expert {
    std::function<void(BatchedEnv& env)>                            begin;
    std::function<void(BatchedEnv& env, std::span<float> actions)> act;
  };
  std::function<Expert()> expert;       // null: the task has no scripted expert
  std::string             expert_name;  // the expert's config name (reports and records)

  const PolicyInput& input(const std::string& name) const;  // an error naming the task otherwise
  bool               has_input(const std::string& name) const;
};

// The registered tasks ("pusht", "clothfold") with their defaults; an error listing them for
// another name.
const Task& task(const std::string& name);
// The task configured by a record (Task::record, a run config's "task_record"); null: the defaults.
Task task(const std::string& name, const nlohmann::json& record);
// The task configured by a dataset's demonstrations (Task::record_of).
Task task_for_dataset(const std::string& name, const std::filesystem::path& dataset);
std::vector<std::string> task_names();

// The task as `policy` reads it: its "state" input takes the sources of the input the policy
// config's state_input names (ClothFold's "particle_grid" instead of the key points), so the
// dataset loader, normalizers ("state", limits) and rollouts need no other change; the task
// itself for the default "state". An error naming policy.state_input for an input the task lacks.
Task policy_task(const Task& task, const models::PolicyConfig& policy);

// The dataset arrays the named inputs read.
std::vector<std::string> dataset_keys(const Task& task, const std::vector<std::string>& inputs);
// The named inputs of every row of `ds` (episodes concatenated), each a field of the batch.
FieldBatch dataset_fields(const Task& task, const envs::Dataset& ds, const std::vector<std::string>& inputs);
// The env fields the named inputs read.
std::vector<std::string> env_fields(const Task& task, const std::vector<std::string>& inputs);

}  // namespace loom::runtime
