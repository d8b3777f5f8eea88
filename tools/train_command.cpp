// `loom train`: train a diffusion policy on demonstrations from a loom HDF5 dataset. Every run is a
// directory: config.json (the full resolved config), metrics.jsonl, checkpoint.safetensors
// (written atomically); --resume continues a killed run bit-identically.
#include <spdlog/spdlog.h>

#include <cstdio>
#include <fstream>

#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/dataset/subsets.h"
#include "runtime/train/trainer.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct TrainOptions {
  std::string   task   = "pusht";
  std::string   regime = "state";
  std::string   config = "cpu";
  std::string   dataset;
  std::string   subset;
  std::int64_t  demos = 0;
  std::uint64_t seed  = 42;
  std::int64_t  steps = 0;
  int           batch = 0;
  std::int64_t  checkpoint_every = 0;
  std::string   out;
  bool          resume = false;
  std::string   normalize_on = "all";
};

// A preset name, or a JSON file {"policy": {...}, "train": {...}} (e.g. a run's config.json).
std::pair<models::PolicyConfig, runtime::TrainConfig> resolve_config(const TrainOptions& o) {
  if (o.config == "paper" || o.config == "cpu") {
    auto policy = models::policy_preset(o.config, o.regime);
    runtime::TrainConfig train;
    if (o.config == "paper") {
      train.batch_size = 256;  // DP low-dim: batch 256, 5000 epochs of the 90-demo split (~210k steps)
      train.steps      = 210000;
    } else {
      train.batch_size = 64;   // cpu: fits a 2-core machine (see docs/results.md)
      train.steps      = 20000;
    }
    return {policy, train};
  }
  std::ifstream in(o.config);
  if (!in) fail("--config: '{}' is neither a preset (cpu, paper) nor a readable JSON file", o.config);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    fail("--config {}: not valid JSON ({})", o.config, e.what());
  }
  if (!j.contains("policy")) fail("--config {}: missing field 'policy'", o.config);
  return {models::PolicyConfig::from_json(j["policy"], o.config + ": policy"),
          runtime::TrainConfig::from_json(j.value("train", nlohmann::json::object()), o.config + ": train")};
}

void run_train(const TrainOptions& o) {
  if (o.task != "pusht") fail("--task: only \"pusht\" can be trained so far, got \"{}\"", o.task);
  auto [policy, train] = resolve_config(o);
  if (policy.regime != o.regime) fail("--regime {} but the config's policy regime is {}", o.regime, policy.regime);
  train.seed = o.seed;
  if (o.steps > 0) train.steps = o.steps;
  if (o.batch > 0) train.batch_size = o.batch;
  if (o.checkpoint_every > 0) train.checkpoint_every = o.checkpoint_every;

  const auto reader = envs::DatasetReader::open(o.dataset);
  std::vector<std::string> demos;
  if (!o.subset.empty()) {
    demos = reader.subset(o.subset);
  } else if (o.demos > 0) {
    demos = envs::first_n_demos(reader.demos(), o.demos);
  } else {
    demos = reader.demos();
  }
  std::vector<std::string> keys = {"actions", "obs/keypoint", "obs/state"};
  if (policy.uses_images()) keys.push_back("obs/img");
  const auto ds   = reader.read(demos, keys);
  auto       data = runtime::pusht_training_data(ds, policy.uses_images());
  if (o.normalize_on == "all") {
    // DP fits its normalizers on the whole replay buffer, training episodes or not (pusht.md 2.4).
    const auto all   = reader.read(reader.demos(), {"actions", "obs/keypoint", "obs/state"});
    data.normalizers = runtime::fit_normalizers(runtime::pusht_training_data(all, false));
  }
  spdlog::info("training {} policy on {} demos ({} steps of data) from {}", policy.regime, demos.size(), data.rows(),
               o.dataset);

  const auto result = runtime::train_policy(policy, train, data, o.out, o.resume, [](const runtime::TrainProgress& p) {
    const double eta = p.steps_per_s > 0 ? static_cast<double>(p.total - p.step) / p.steps_per_s : 0.0;
    std::fprintf(stderr, "\rstep %lld/%lld  loss %.4f  lr %.2e  %.1f steps/s  ETA %02d:%02d   ",
                 static_cast<long long>(p.step), static_cast<long long>(p.total), p.loss, p.lr, p.steps_per_s,
                 static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
    if (p.step == p.total) std::fprintf(stderr, "\n");
  });
  spdlog::info("done: {} steps, last loss {:.4f}, checkpoint {}", result.steps, result.last_loss,
               result.checkpoint.string());
}

}  // namespace

RunFn add_train_command(CLI::App& root) {
  auto  opt = std::make_shared<TrainOptions>();
  auto* cmd = root.add_subcommand("train", "Train a diffusion policy on a loom HDF5 dataset");
  cmd->add_option("--task", opt->task, "Task")->check(CLI::IsMember({"pusht"}))->capture_default_str();
  cmd->add_option("--regime", opt->regime, "Observation regime")->check(CLI::IsMember({"state", "image", "privileged"}))->capture_default_str();
  cmd->add_option("--config", opt->config, "Preset (cpu, paper) or a JSON file with 'policy' and 'train'")->capture_default_str();
  cmd->add_option("--dataset", opt->dataset, "loom HDF5 dataset (from `loom import`)")->required()->check(CLI::ExistingFile);
  auto* demos = cmd->add_option("--demos", opt->demos, "Train on the first N demonstrations")->check(CLI::Range(1, 1000000));
  cmd->add_option("--subset", opt->subset, "Train on a named subset (/mask/<name>, e.g. train)")->excludes(demos);
  cmd->add_option("--seed", opt->seed, "Seed of initialization, shuffling and noise")->capture_default_str();
  cmd->add_option("--steps", opt->steps, "Optimizer steps (overrides the config)")->check(CLI::Range(int64_t{1}, int64_t{100000000}));
  cmd->add_option("--batch", opt->batch, "Batch size (overrides the config)")->check(CLI::Range(1, 65536));
  cmd->add_option("--checkpoint-every", opt->checkpoint_every, "Steps between checkpoints")->check(CLI::Range(int64_t{1}, int64_t{100000000}));
  cmd->add_option("--out", opt->out, "Run directory")->required();
  cmd->add_flag("--resume", opt->resume, "Continue the run in --out from its checkpoint");
  cmd->add_option("--normalize-on", opt->normalize_on,
                  "Fit the min-max normalizers on all demonstrations of the dataset (DP) or only the training ones")
      ->check(CLI::IsMember({"all", "train"}))->capture_default_str();
  return [opt] { run_train(*opt); };
}

}  // namespace loom::tools
