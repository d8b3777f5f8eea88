#include "runtime/train/periodic_eval.h"

#include <spdlog/spdlog.h>

#include <fstream>

#include "common/atomic_file.h"
#include "common/error.h"
#include "runtime/eval/rollout.h"
#include "runtime/eval/policy_runner.h"

namespace loom::runtime {

namespace fs = std::filesystem;

const config::Table<PeriodicEvalConfig>& config_table(const PeriodicEvalConfig*) {
  using C = PeriodicEvalConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("every", &C::every, "optimizer steps between evaluations; 0 = off")
        .check([](std::int64_t v) { return v >= 0; }, ">= 0 (0 = off)");
    t.field("test_episodes", &C::test_episodes, "test seeds 100000, 100001, ...")
        .check([](int v) { return v >= 0 && v <= 100000; }, "in [0, 100000]");
    t.field("train_episodes", &C::train_episodes, "train seeds 0, 1, ...")
        .check([](int v) { return v >= 0 && v <= 100000; }, "in [0, 100000]");
    t.field("max_steps", &C::max_steps, "env steps per episode")
        .check([](int v) { return v >= 1 && v <= 1000000; }, "in [1, 1000000]");
    t.field("sampler", &C::sampler, "\"\" (the policy's) | ddpm | ddim")
        .check([](const std::string& s) { return s.empty() || s == "ddpm" || s == "ddim"; },
               "\"\" (the policy's), \"ddpm\" or \"ddim\"");
    t.field("inference_steps", &C::inference_steps, "denoising steps; 0 = the policy's")
        .check([](int v) { return v >= 0 && v <= 1000; }, "in [0, 1000] (0 = the policy's)");
    t.field("sample_seed", &C::sample_seed, "seed of the evaluation's sampling noise");
    t.check([](const C& c, const std::string& sec) {
      if (c.test_episodes < 0 || c.train_episodes < 0 || c.test_episodes + c.train_episodes < 1)
        fail("{}: 'test_episodes' and 'train_episodes' must be >= 0 with at least one episode", sec);
    });
  });
}

nlohmann::json PeriodicEvalConfig::to_json() const { return config::to_json(*this); }

PeriodicEvalConfig PeriodicEvalOverrides::applied_to(PeriodicEvalConfig cfg) const {
  if (every) cfg.every = *every;
  if (test_episodes) cfg.test_episodes = *test_episodes;
  if (train_episodes) cfg.train_episodes = *train_episodes;
  if (max_steps) cfg.max_steps = *max_steps;
  if (sampler) cfg.sampler = *sampler;
  if (inference_steps) cfg.inference_steps = *inference_steps;
  return PeriodicEvalConfig::from_json(cfg.to_json(), "--eval-* flags");
}

PeriodicEvalConfig PeriodicEvalConfig::from_json(const nlohmann::json& j, const std::string& what) {
  return config::from_json<PeriodicEvalConfig>(j, what);
}

EvalProtocol eval_protocol(const Task& task, const PeriodicEvalConfig& cfg) {
  EvalProtocol protocol   = task.protocol;
  protocol.test_episodes  = cfg.test_episodes;
  protocol.train_episodes = cfg.train_episodes;
  protocol.max_steps      = cfg.max_steps;
  return protocol;
}

EvalResult evaluate_checkpoint_episodes(const Task& task, const fs::path& checkpoint, const PeriodicEvalConfig& cfg,
                                        int threads) {
  const EvalProtocol protocol = eval_protocol(task, cfg);
  PolicyRunner policy(checkpoint, protocol.episodes(), threads);
  if (!cfg.sampler.empty() || cfg.inference_steps > 0)
    policy.set_sampler(cfg.sampler.empty() ? policy.config().sampler : cfg.sampler,
                       cfg.inference_steps > 0 ? cfg.inference_steps : policy.config().num_inference_steps);
  EvalOptions options;
  options.sample_seed = cfg.sample_seed;
  return evaluate(task, protocol, policy, options);
}

namespace {

// The metrics line's summary of an evaluation.
nlohmann::json summary(const EvalResult& r) {
  return {{"test_mean_score", r.test_mean_score},   {"test_success", r.test_success_rate},
          {"train_mean_score", r.train_mean_score}, {"train_success", r.train_success_rate},
          {"failed_episodes", r.failed_episodes},   {"seconds", r.seconds}};
}

}  // namespace

nlohmann::json evaluate_checkpoint(const Task& task, const fs::path& checkpoint, const PeriodicEvalConfig& cfg,
                                   int threads) {
  return summary(evaluate_checkpoint_episodes(task, checkpoint, cfg, threads));
}

double best_eval_score(const fs::path& metrics) {
  double        best = -1.0;
  std::ifstream in(metrics);
  std::string   line;
  while (std::getline(in, line)) {
    try {
      const auto j = nlohmann::json::parse(line);
      if (j.contains("eval")) best = std::max(best, j["eval"].at("test_mean_score").get<double>());
    } catch (const std::exception&) {
      // a line cut by a kill carries no result
    }
  }
  return best;
}

fs::path eval_checkpoint_path(const fs::path& run_dir, std::int64_t step) {
  return run_dir / "checkpoints" / ("step_" + std::to_string(step) + ".safetensors");
}

nlohmann::json run_eval_point(const Task& task, const fs::path& run_dir, std::int64_t step, const PeriodicEvalConfig& cfg,
                              int threads, double& best_so_far) {
  const fs::path ckpt = eval_checkpoint_path(run_dir, step);
  const auto     full = evaluate_checkpoint_episodes(task, ckpt, cfg, threads);
  const nlohmann::json e    = summary(full);
  auto per_episode        = full.to_json();
  per_episode["settings"] = cfg.to_json();
  write_file_atomically(fs::path(ckpt).replace_extension(".eval.json"), per_episode.dump(2) + "\n");
  const double   s    = e.at("test_mean_score").get<double>();
  spdlog::info("eval at step {}: test mean score {:.3f}, success {:.1f}%, train mean score {:.3f} ({:.1f} s)", step, s,
               100 * e.at("test_success").get<double>(), e.at("train_mean_score").get<double>(),
               e.at("seconds").get<double>());
  if (s > best_so_far) {  // strictly better: ties keep the earlier checkpoint
    best_so_far = s;
    write_atomically(run_dir / "best.safetensors", [&](const fs::path& tmp) { fs::copy_file(ckpt, tmp); });
    write_file_atomically(run_dir / "best.json",
                          nlohmann::json{{"step", step}, {"eval", e}, {"checkpoint", ckpt.filename().string()}}.dump(2) + "\n");
  }
  return {{"step", step}, {"eval", e}};
}

}  // namespace loom::runtime
