// `loom eval`: batched rollout evaluation of a trained policy with its task's protocol (PushT: 50
// test seeds 100000.., 6 train seeds 0..5, 300 steps, score = max reward, success = coverage > 0.95).
#include <spdlog/spdlog.h>

#include <cstdio>
#include <filesystem>

#include "common/atomic_file.h"
#include "common/error.h"
#include "runtime/eval/rollout.h"
#include "runtime/task/task.h"
#include "runtime/threads.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct EvalOptions {
  std::string   checkpoint;
  std::string   task = "pusht";
  int           n_test = 50, n_train = 6;
  std::uint64_t test_start = 100000, train_start = 0;
  int           max_steps = 300;
  std::string   sampler;
  int           inference_steps = 0;
  std::uint64_t seed = 0;
  std::string   out;
  int           videos = 0, video_size = 256;
  bool          quiet = false;
};

void run_eval(const EvalOptions& o) {
  const runtime::Task&  task     = runtime::task(o.task);
  runtime::EvalProtocol protocol = task.protocol;
  protocol.test_seed0     = o.test_start;
  protocol.test_episodes  = o.n_test;
  protocol.train_seed0    = o.train_start;
  protocol.train_episodes = o.n_train;
  protocol.max_steps      = o.max_steps;
  runtime::EvalOptions cfg;
  cfg.sample_seed = o.seed;
  if (o.videos > 0) {
    if (o.out.empty()) fail("--videos needs --out (videos go to <out>/videos/)");
    if (o.videos > o.n_test) fail("--videos {} but only {} test episodes (--test-episodes)", o.videos, o.n_test);
    cfg.videos     = o.videos;
    cfg.video_dir  = std::filesystem::path(o.out) / "videos";
    cfg.video_size = o.video_size;
  }
  const int n     = o.n_test + o.n_train;
  if (n < 1) fail("--test-episodes plus --train-episodes must be at least 1");
  runtime::PolicyRunner policy(o.checkpoint, n, runtime::max_threads());
  if (!o.sampler.empty() || o.inference_steps > 0)
    policy.set_sampler(o.sampler.empty() ? policy.config().sampler : o.sampler,
                       o.inference_steps > 0 ? o.inference_steps : policy.config().num_inference_steps);
  spdlog::info("evaluating {} (step {}) on {} episodes, {} {} steps", o.checkpoint, policy.train_step(), n,
               policy.config().sampler, policy.config().num_inference_steps);
  const auto r = runtime::evaluate(task, protocol, policy, cfg);
  if (!o.quiet) {  // per episode: seed, split, score, the protocol's tracked maxima, success, steps
    std::printf("%-8s %-6s %7s", "seed", "split", "score");
    for (const auto& [field, name] : protocol.episode_max) std::printf(" %9s", field.c_str());
    std::printf(" %8s %6s\n", "success", "steps");
    for (const auto& e : r.episodes) {
      std::printf("%-8llu %-6s %7.3f", static_cast<unsigned long long>(e.seed), e.test ? "test" : "train", e.score);
      for (const auto& [name, v] : e.maxima) std::printf(" %9.3f", v);
      std::printf(" %8s %6d\n", e.failed ? "failed" : e.success ? "yes" : "no", e.steps);
    }
  }
  std::printf("test  mean score %.3f  success %.1f%% (%d episodes)\n", r.test_mean_score, 100 * r.test_success_rate, o.n_test);
  std::printf("train mean score %.3f  success %.1f%% (%d episodes)\n", r.train_mean_score, 100 * r.train_success_rate, o.n_train);
  std::printf("evaluation took %.1f s\n", r.seconds);
  if (!o.out.empty()) {
    std::filesystem::create_directories(o.out);
    auto j          = r.to_json();
    j["checkpoint"] = o.checkpoint;
    j["train_step"] = policy.train_step();
    j["sampler"]    = policy.config().sampler;
    j["inference_steps"] = policy.config().num_inference_steps;
    if (o.videos > 0) {
      j["videos"] = nlohmann::json::array();
      for (int v = 0; v < o.videos; ++v) j["videos"].push_back(fmt::format("videos/test_{}.mp4", protocol.test_seed0 + static_cast<std::uint64_t>(v)));
    }
    write_file_atomically(std::filesystem::path(o.out) / "eval.json", j.dump(2) + "\n");
  }
}

}  // namespace

RunFn add_eval_command(CLI::App& root) {
  auto  opt = std::make_shared<EvalOptions>();
  auto* cmd = root.add_subcommand("eval", "Evaluate a policy checkpoint in batched rollouts (DP's PushT protocol)");
  cmd->add_option("--checkpoint", opt->checkpoint, "Training checkpoint (checkpoint.safetensors)")->required()->check(CLI::ExistingFile);
  cmd->add_option("--task", opt->task, "Task")->check(CLI::IsMember({"pusht"}))->capture_default_str();
  cmd->add_option("--test-episodes", opt->n_test, "Test episodes (seeds from --test-start)")->check(CLI::Range(0, 100000))->capture_default_str();
  cmd->add_option("--test-start", opt->test_start, "First test seed")->capture_default_str();
  cmd->add_option("--train-episodes", opt->n_train, "Train-seed episodes (seeds from --train-start)")->check(CLI::Range(0, 100000))->capture_default_str();
  cmd->add_option("--train-start", opt->train_start, "First train seed")->capture_default_str();
  cmd->add_option("--max-steps", opt->max_steps, "Env steps per episode")->check(CLI::Range(1, 100000))->capture_default_str();
  cmd->add_option("--sampler", opt->sampler, "Override the sampler")->check(CLI::IsMember({"ddpm", "ddim"}));
  cmd->add_option("--inference-steps", opt->inference_steps, "Override the denoising steps")->check(CLI::Range(1, 1000));
  cmd->add_option("--seed", opt->seed, "Seed of the sampling noise")->capture_default_str();
  cmd->add_option("--out", opt->out, "Directory for eval.json (and videos/)");
  cmd->add_option("--videos", opt->videos, "Write H.264 videos of the first K test episodes to <out>/videos/test_<seed>.mp4")->check(CLI::Range(0, 100000));
  cmd->add_option("--video-size", opt->video_size, "Video width and height (px; the 512 px human view resized)")->check(CLI::Range(16, 4096))->capture_default_str();
  cmd->add_flag("--quiet", opt->quiet, "Print only the summary");
  return [opt] { run_eval(*opt); };
}

}  // namespace loom::tools
