// Periodic evaluation during training, as DP's workspaces do (pusht.md 1.8: rollouts every 50
// epochs with the EMA model, top-k checkpoints kept by test_mean_score). At every eval point the
// trainer writes the checkpoint to checkpoints/step_<N>.safetensors (kept, so score-vs-steps can be
// re-evaluated later with other settings), evaluates its EMA weights with the task's protocol
// (runtime/eval/rollout.h), appends {"step": N, "eval": {...}} to metrics.jsonl, and keeps a copy of
// the best one so far as best.safetensors (+ best.json). DP keeps the top 5; loom keeps every eval
// point's checkpoint, so the top k is a sort of metrics.jsonl away.
//
// The evaluation draws its sampling noise from its own seed (sample_seed), and training draws
// every random number from stateless per-step streams, so evaluating never perturbs training: a
// run with evals has the same weights as one without, and a resumed run redoes the lost evals
// with the same results.
#pragma once

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "common/config.h"

namespace loom::runtime {

struct PeriodicEvalConfig {
  std::int64_t  every           = 0;    // optimizer steps between evaluations (and the last step); 0 = off
  int           test_episodes   = 50;   // test seeds 100000, 100001, ... (DP: 50)
  int           train_episodes  = 6;    // train seeds 0, 1, ... (DP: 6)
  int           max_steps       = 300;  // env steps per episode (DP: 300)
  // Sampler used for the evaluation: "" = the policy's own (DP's protocol: DDPM, 100 steps);
  // "ddim" with inference_steps (e.g. 10) is the cheap named option for frequent evals.
  std::string   sampler         = "";
  int           inference_steps = 0;    // 0 = the policy's own
  std::uint64_t sample_seed     = 0;    // the evaluation's sampling noise

  nlohmann::json            to_json() const;
  static PeriodicEvalConfig from_json(const nlohmann::json& j, const std::string& what);
};

const config::Table<PeriodicEvalConfig>& config_table(const PeriodicEvalConfig*);

// The --eval-* flags of `loom train` and `loom study`: each given one replaces the config's value.
struct PeriodicEvalOverrides {
  std::optional<std::int64_t> every;
  std::optional<int>          test_episodes, train_episodes, max_steps, inference_steps;
  std::optional<std::string>  sampler;
  // cfg with the given values, checked as a config (an error naming the --eval-* flags).
  PeriodicEvalConfig applied_to(PeriodicEvalConfig cfg) const;
};

struct EvalProtocol;
struct EvalResult;
struct Task;

// The task's protocol with cfg's episode counts and steps (seeds from the protocol).
EvalProtocol eval_protocol(const Task& task, const PeriodicEvalConfig& cfg);

// Evaluates a training checkpoint's EMA weights on the task's protocol with these settings (episode
// counts and steps from cfg, seeds from the protocol's first test and train seeds).
EvalResult evaluate_checkpoint_episodes(const Task& task, const std::filesystem::path& checkpoint,
                                        const PeriodicEvalConfig& cfg, int threads);
// The same, summarized: {"test_mean_score", "test_success", "train_mean_score", "train_success",
// "failed_episodes", "seconds"}.
nlohmann::json evaluate_checkpoint(const Task& task, const std::filesystem::path& checkpoint,
                                   const PeriodicEvalConfig& cfg, int threads);

// The best test_mean_score among the eval lines of a metrics.jsonl (-1 when there are none).
double best_eval_score(const std::filesystem::path& metrics);

// One eval point: evaluates run_dir/checkpoints/step_<step>.safetensors (already written), writes
// the per-episode results beside it (step_<step>.eval.json, with the settings) and, if
// its test_mean_score beats best_so_far, copies it to best.safetensors and writes best.json.
// Returns the metrics line {"step": step, "eval": {...}} and updates best_so_far.
nlohmann::json run_eval_point(const Task& task, const std::filesystem::path& run_dir, std::int64_t step,
                              const PeriodicEvalConfig& cfg, int threads, double& best_so_far);

// run_dir/checkpoints/step_<step>.safetensors
std::filesystem::path eval_checkpoint_path(const std::filesystem::path& run_dir, std::int64_t step);

}  // namespace loom::runtime
