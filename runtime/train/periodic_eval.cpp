#include "runtime/train/periodic_eval.h"

#include <spdlog/spdlog.h>

#include <fstream>

#include "common/atomic_file.h"
#include "common/error.h"
#include "runtime/eval/rollout.h"
#include "runtime/eval/policy_runner.h"

namespace loom::runtime {

namespace fs = std::filesystem;

nlohmann::json PeriodicEvalConfig::to_json() const {
  return {{"every", every},         {"test_episodes", test_episodes}, {"train_episodes", train_episodes},
          {"max_steps", max_steps}, {"sampler", sampler},             {"inference_steps", inference_steps},
          {"sample_seed", sample_seed}};
}

PeriodicEvalConfig PeriodicEvalConfig::from_json(const nlohmann::json& j, const std::string& what) {
  PeriodicEvalConfig c;
  if (!j.is_object()) fail("{}: eval config must be a JSON object", what);
  for (const auto& [k, v] : j.items()) {
    try {
      if (k == "every") c.every = v.get<std::int64_t>();
      else if (k == "test_episodes") c.test_episodes = v.get<int>();
      else if (k == "train_episodes") c.train_episodes = v.get<int>();
      else if (k == "max_steps") c.max_steps = v.get<int>();
      else if (k == "sampler") c.sampler = v.get<std::string>();
      else if (k == "inference_steps") c.inference_steps = v.get<int>();
      else if (k == "sample_seed") c.sample_seed = v.get<std::uint64_t>();
      else fail("{}: unknown field '{}'", what, k);
    } catch (const nlohmann::json::exception&) {
      fail("{}: field '{}' has the wrong type ({})", what, k, v.dump());
    }
  }
  if (c.every < 0) fail("{}: field 'every' must be >= 0 (0 = off)", what);
  if (c.test_episodes < 0 || c.train_episodes < 0 || c.test_episodes + c.train_episodes < 1)
    fail("{}: 'test_episodes' and 'train_episodes' must be >= 0 with at least one episode", what);
  if (c.max_steps < 1) fail("{}: field 'max_steps' must be >= 1", what);
  if (!c.sampler.empty() && c.sampler != "ddpm" && c.sampler != "ddim")
    fail("{}: field 'sampler' must be \"\" (the policy's), \"ddpm\" or \"ddim\", got \"{}\"", what, c.sampler);
  if (c.inference_steps < 0) fail("{}: field 'inference_steps' must be >= 0 (0 = the policy's)", what);
  return c;
}

EvalResult evaluate_checkpoint_episodes(const Task& task, const fs::path& checkpoint, const PeriodicEvalConfig& cfg,
                                        int threads) {
  EvalProtocol protocol   = task.protocol;
  protocol.test_episodes  = cfg.test_episodes;
  protocol.train_episodes = cfg.train_episodes;
  protocol.max_steps      = cfg.max_steps;
  PolicyRunner policy(checkpoint, protocol.episodes(), threads);
  if (!cfg.sampler.empty() || cfg.inference_steps > 0)
    policy.set_sampler(cfg.sampler.empty() ? policy.config().sampler : cfg.sampler,
                       cfg.inference_steps > 0 ? cfg.inference_steps : policy.config().num_inference_steps);
  EvalOptions options;
  options.sample_seed = cfg.sample_seed;
  return evaluate(task, protocol, policy, options);
}

nlohmann::json evaluate_checkpoint(const Task& task, const fs::path& checkpoint, const PeriodicEvalConfig& cfg,
                                   int threads) {
  const auto r = evaluate_checkpoint_episodes(task, checkpoint, cfg, threads);
  return {{"test_mean_score", r.test_mean_score},   {"test_success", r.test_success_rate},
          {"train_mean_score", r.train_mean_score}, {"train_success", r.train_success_rate},
          {"seconds", r.seconds}};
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
  const nlohmann::json e = {{"test_mean_score", full.test_mean_score}, {"test_success", full.test_success_rate},
                            {"train_mean_score", full.train_mean_score}, {"train_success", full.train_success_rate},
                            {"seconds", full.seconds}};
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
