#include "runtime/study/study.h"

#include <spdlog/spdlog.h>

#include <fstream>

#include "common/atomic_file.h"
#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/dataset/subsets.h"
#include "runtime/eval/rollout.h"
#include "runtime/task/task.h"
#include "runtime/threads.h"
#include "runtime/train/run_config.h"

namespace loom::runtime {

namespace fs = std::filesystem;

namespace {

template <typename T>
nlohmann::json or_null(const std::optional<T>& v) {
  return v ? nlohmann::json(*v) : nlohmann::json(nullptr);
}

}  // namespace

fs::path study_run_dir(const fs::path& out, const std::string& regime, std::int64_t demos, std::uint64_t seed) {
  return out / regime / ("demos" + std::to_string(demos)) / ("seed" + std::to_string(seed));
}

std::vector<StudyRunStatus> run_study(const StudyConfig& cfg, const dist::Communicator& comm) {
  const bool lead = comm.rank() == 0;
  const Task task = task_for_dataset(cfg.task, cfg.dataset);
  if (cfg.regimes.empty() || cfg.demos.empty() || cfg.seeds.empty())
    fail("a study needs at least one regime, one demonstration count and one seed");
  const int  threads = cfg.threads > 0 ? cfg.threads : max_threads();
  const auto reader  = envs::DatasetReader::open(cfg.dataset);
  if (lead) ensure_output_dir(cfg.out, "--out");
  comm.barrier();
  // Every regime's resolved config first, so a bad one fails before any run starts.
  std::vector<std::pair<models::PolicyConfig, TrainConfig>> configs;
  nlohmann::json                                            evals = nlohmann::json::object();
  for (const auto& regime : cfg.regimes) {
    auto [policy, train] = resolve_train_config(cfg.config, regime, cfg.backbone, cfg.sets, task.presets);
    if (policy.regime != regime) fail("--regimes {}: the config's policy regime is {}", regime, policy.regime);
    if (cfg.steps) train.steps = *cfg.steps;
    if (cfg.batch) train.batch_size = *cfg.batch;
    if (cfg.warmup_steps) train.warmup_steps = *cfg.warmup_steps;
    train.eval    = cfg.eval.applied_to(train.eval);
    train.threads = threads;
    evals[regime] = train.eval.to_json();
    configs.emplace_back(policy, train);
  }
  nlohmann::json study = {{"task", cfg.task},   {"regimes", cfg.regimes}, {"demos", cfg.demos},
                          {"seeds", cfg.seeds}, {"config", cfg.config},   {"backbone", cfg.backbone}, {"set", cfg.sets},   {"steps", or_null(cfg.steps)},
                          {"batch", or_null(cfg.batch)}, {"warmup_steps", or_null(cfg.warmup_steps)}, {"eval", evals}, {"dataset", cfg.dataset.string()}};
  if (lead) write_file_atomically(cfg.out / "study.json", study.dump(2) + "\n");

  // The scripted expert on the evaluation episodes (the first regime's settings; the sampler does not apply).
  if (lead && task.expert && !fs::exists(cfg.out / "expert" / "eval.json")) {
    const PeriodicEvalConfig& e = configs.front().second.eval;
    spdlog::info("the scripted expert on the {} evaluation episodes", e.test_episodes + e.train_episodes);
    auto j = evaluate_expert(task, eval_protocol(task, e)).to_json();
    j["expert"]   = task.expert_name;
    j["settings"] = e.to_json();
    fs::create_directories(cfg.out / "expert");
    write_file_atomically(cfg.out / "expert" / "eval.json", j.dump(2) + "\n");
    spdlog::info("  expert: test mean score {:.4f}", j.at("test_mean_score").get<double>());
  }

  std::vector<StudyRunStatus> status;
  const std::size_t           total = cfg.regimes.size() * cfg.demos.size() * cfg.seeds.size();
  std::size_t                 run_index = 0;  // 1-based position of the run in the study's order
  for (std::size_t ri = 0; ri < cfg.regimes.size(); ++ri) {
    const auto& regime = cfg.regimes[ri];
    auto& [policy, train] = configs[ri];
    for (const std::int64_t n : cfg.demos) {
      const auto   names = envs::first_n_demos(reader.demos(), n);
      TrainingData data;  // read once per demo count, only if a run needs it
      for (const std::uint64_t seed : cfg.seeds) {
        const fs::path dir = study_run_dir(cfg.out, regime, n, seed);
        const auto     idx = ++run_index;
        if ((idx - 1) % static_cast<std::size_t>(comm.size()) != static_cast<std::size_t>(comm.rank())) continue;
        if (fs::exists(dir / "eval.json")) {
          spdlog::info("[{}/{}] {}: finished, skipped", idx, total, dir.string());
          status.push_back({dir, true});
          continue;
        }
        if (data.episode_ends.empty()) data = load_training_data(task, cfg.dataset, names, policy);
        spdlog::info("[{}/{}] {}: {} demos ({} steps of data), seed {}, {} optimizer steps", idx, total, dir.string(),
                     n, data.rows(), seed, train.steps);
        train.seed = seed;
        const std::int64_t every = std::max<std::int64_t>(1, train.steps / 10);
        TrainHooks hooks;
        hooks.on_progress = [&](const TrainProgress& p) {
          if (p.step % every == 0 || p.step == p.total)
            spdlog::info("  step {}/{}  loss {:.4f}  {:.1f} steps/s", p.step, p.total, p.loss, p.steps_per_s);
        };
        train_policy(task, policy, train, data, dir, /*resume=*/true, hooks, dist::Communicator::single());
        // The final evaluation of the EMA weights, with the study's evaluation settings.
        // The last periodic eval already evaluated this checkpoint with these settings: reuse it.
        const fs::path last = fs::path(eval_checkpoint_path(dir, train.steps)).replace_extension(".eval.json");
        nlohmann::json j;
        if (train.eval.every > 0 && fs::exists(last)) {
          std::ifstream in(last);
          j = nlohmann::json::parse(in);
          j.erase("settings");
        } else {
          j = evaluate_checkpoint_episodes(task, dir / "checkpoint.safetensors", train.eval, threads).to_json();
        }
        j["regime"]     = regime;
        j["demos"]      = n;
        j["seed"]       = seed;
        j["train_step"] = train.steps;
        j["checkpoint"] = "checkpoint.safetensors";
        j["settings"]   = train.eval.to_json();
        write_file_atomically(dir / "eval.json", j.dump(2) + "\n");
        spdlog::info("  final eval: test mean score {:.3f}, success {:.1f}%, train mean score {:.3f}, {} failed episodes",
                     j.at("test_mean_score").get<double>(), 100 * j.at("test_success_rate").get<double>(),
                     j.at("train_mean_score").get<double>(), j.at("failed_episodes").get<int>());
        status.push_back({dir, false});
      }
    }
  }
  comm.barrier();  // every rank's runs are finished
  if (lead) write_study_report(cfg.out);
  return status;
}

}  // namespace loom::runtime
