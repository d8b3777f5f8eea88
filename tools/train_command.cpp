// `loom train`: train a diffusion policy on demonstrations from a loom HDF5 dataset. Every run is a
// directory: config.json (the full resolved config), metrics.jsonl, checkpoint.safetensors
// (written atomically); --resume continues a killed run bit-identically.
#include <spdlog/spdlog.h>

#include <cstdio>
#include <optional>
#include <vector>

#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/dataset/subsets.h"
#include "runtime/dist/communicator.h"
#include "runtime/task/task.h"
#include "runtime/train/run_config.h"
#include "runtime/train/trainer.h"
#include "tools/command.h"
#include "tools/eval_flags.h"

namespace loom::tools {

namespace {

struct TrainOptions {
  std::string   task   = "pusht";
  std::string   regime = "state";
  std::string   config = "cpu";
  std::vector<std::string> sets;  // --set key.path=value, applied to the resolved config
  std::string   backbone;  // empty: the config's (presets: unet)
  std::string   dataset;
  std::string   subset;
  std::int64_t  demos = 0;
  std::string   out;
  bool          resume = false;
  std::string   normalize_on = "all";
  // Overrides of the config's train section, applied when the flag is given (after --set).
  std::optional<std::uint64_t> seed;
  std::optional<std::int64_t>  steps, warmup_steps, checkpoint_every;
  std::optional<int>           batch;
  runtime::PeriodicEvalOverrides eval;
};

void run_train(const TrainOptions& o) {
  const runtime::Task task = runtime::task_for_dataset(o.task, o.dataset);  // ClothFold: the demos' env and split
  auto [policy, train] = runtime::resolve_train_config(o.config, o.regime, o.backbone, o.sets, task.presets);
  if (policy.regime != o.regime) fail("--regime {} but the config's policy regime is {}", o.regime, policy.regime);
  if (o.seed) train.seed = *o.seed;
  if (o.steps) train.steps = *o.steps;
  if (o.batch) train.batch_size = *o.batch;
  if (o.warmup_steps) train.warmup_steps = *o.warmup_steps;
  if (o.checkpoint_every) train.checkpoint_every = *o.checkpoint_every;
  train.eval = o.eval.applied_to(train.eval);
  // Launched as N ranks (mpirun -np N): unless the config says otherwise, one shard of the batch per rank.
  const auto& comm = runtime::dist::Communicator::world();
  // Every rank trains the same run: rank 0 reports it, the others only warn and fail.
  if (comm.rank() > 0 && spdlog::get_level() < spdlog::level::warn) spdlog::set_level(spdlog::level::warn);
  if (comm.distributed() && train.batch_shards == 1) {
    train.batch_shards = comm.size();
    spdlog::info("{} ranks: train.batch_shards = {} (the run equals `loom train --set train.batch_shards={}` in one "
                 "process, bit for bit)", comm.size(), comm.size(), comm.size());
  }

  const auto reader = envs::DatasetReader::open(o.dataset);
  std::vector<std::string> demos;
  if (!o.subset.empty()) {
    demos = reader.subset(o.subset);
  } else if (o.demos > 0) {
    if (o.demos > static_cast<std::int64_t>(reader.demos().size()))
      fail("--demos {}: {} has {} demonstrations", o.demos, o.dataset, reader.demos().size());
    demos = envs::first_n_demos(reader.demos(), o.demos);
  } else {
    demos = reader.demos();
  }
  const auto data = runtime::load_training_data(task, o.dataset, demos, policy, o.normalize_on == "all");
  spdlog::info("training {} policy ({} backbone) on {} demos ({} steps of data) from {}", policy.regime, policy.backbone, demos.size(), data.rows(),
               o.dataset);

  runtime::TrainHooks hooks;
  hooks.on_progress = [](const runtime::TrainProgress& p) {
    const double eta = p.steps_per_s > 0 ? static_cast<double>(p.total - p.step) / p.steps_per_s : 0.0;
    std::fprintf(stderr, "\rstep %lld/%lld  loss %.4f  lr %.2e  %.1f steps/s  ETA %02d:%02d   ",
                 static_cast<long long>(p.step), static_cast<long long>(p.total), p.loss, p.lr, p.steps_per_s,
                 static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
    if (p.step == p.total) std::fprintf(stderr, "\n");
  };
  const auto result = runtime::train_policy(task, policy, train, data, o.out, o.resume, hooks, comm);
  spdlog::info("done: {} steps, last loss {:.4f}, checkpoint {}", result.steps, result.last_loss,
               result.checkpoint.string());
}

}  // namespace

RunFn add_train_command(CLI::App& root) {
  auto  opt = std::make_shared<TrainOptions>();
  auto* cmd = root.add_subcommand("train", "Train a diffusion policy on a loom HDF5 dataset");
  cmd->add_option("--task", opt->task, "Task (pusht, clothfold); the presets are the task's")
      ->check(CLI::IsMember(runtime::task_names()))->capture_default_str();
  cmd->add_option("--regime", opt->regime, "Observation regime")->check(CLI::IsMember({"state", "image", "privileged"}))->capture_default_str();
  cmd->add_option("--backbone", opt->backbone,
                  "Denoiser: unet or transformer (default: the config's; presets: pusht unet, clothfold transformer)")
      ->check(CLI::IsMember({"unet", "transformer"}));
  cmd->add_option("--config", opt->config,
                  "Preset (pusht: cpu, paper: configs/pusht/<regime>_<backbone>_<name>.json; clothfold: cpu, tiny: "
                  "configs/clothfold/train/...; or a full preset name) or a JSON "
                  "file with 'policy' and 'train'")->capture_default_str();
  cmd->add_option("--set", opt->sets, "Override one config value, KEY.PATH=VALUE (JSON, else a string), e.g. train.steps=3; repeatable")
      ->allow_extra_args(false);
  cmd->add_option("--dataset", opt->dataset, "loom HDF5 dataset (from `loom import`)")->required()->check(CLI::ExistingFile);
  auto* demos = cmd->add_option("--demos", opt->demos, "Train on the first N demonstrations")->check(CLI::Range(1, 1000000));
  cmd->add_option("--subset", opt->subset, "Train on a named subset (/mask/<name>, e.g. train)")->excludes(demos);
  cmd->add_option("--seed", opt->seed, "Seed of initialization, shuffling and noise (default: the config's; presets: 42)");
  cmd->add_option("--steps", opt->steps, "Optimizer steps (overrides the config)")->check(CLI::Range(int64_t{1}, int64_t{100000000}));
  cmd->add_option("--batch", opt->batch, "Batch size (overrides the config)")->check(CLI::Range(1, 65536));
  cmd->add_option("--warmup-steps", opt->warmup_steps, "LR warm-up steps (overrides the config; scale it with --steps)")
      ->check(CLI::Range(int64_t{0}, int64_t{100000000}));
  cmd->add_option("--checkpoint-every", opt->checkpoint_every, "Steps between checkpoints")->check(CLI::Range(int64_t{1}, int64_t{100000000}));
  cmd->add_option("--out", opt->out, "Run directory")->required();
  cmd->add_flag("--resume", opt->resume, "Continue the run in --out from its checkpoint");
  cmd->add_option("--normalize-on", opt->normalize_on,
                  "Fit the min-max normalizers on all demonstrations of the dataset (DP) or only the training ones")
      ->check(CLI::IsMember({"all", "train"}))->capture_default_str();
  add_eval_override_flags(*cmd, opt->eval);
  return [opt] { run_train(*opt); };
}

}  // namespace loom::tools
