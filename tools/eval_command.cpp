// `loom eval`: batched rollout evaluation of a trained policy with its task's protocol (PushT: 50
// test seeds 100000.., 6 train seeds 0..5, 300 steps, score = max reward, success = coverage > 0.95;
// ClothFold: DMfD's seeds 100, 201, 302, 403, 504 x 20 episodes on the dataset's evaluation
// variations, 100 steps, score = the final normalized performance, reported as mean, std, median and
// quartiles). The task and its record (a ClothFold dataset's env and split) come from the checkpoint;
// `--expert --task T --dataset D` runs the task's scripted expert on the same episodes instead.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "common/atomic_file.h"
#include "common/config.h"
#include "common/presets.h"
#include "common/error.h"
#include "runtime/dist/communicator.h"
#include "graph/safetensors.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/eval/rollout.h"
#include "runtime/task/task.h"
#include "runtime/threads.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

// The evaluation settings `--config FILE` holds (every key optional; defaults: the task's protocol,
// as protocol_defaults() sets them; the initializers here are PushT's, DP's protocol).
struct EvalSettings {
  int           test_episodes = 50, train_episodes = 6;
  std::uint64_t test_start = 100000, train_start = 0;
  std::vector<std::uint64_t> seeds;          // seed groups (ClothFold: DMfD's 5); then test_episodes = seeds x episodes_per_seed
  int                        episodes_per_seed = 1;
  int           max_steps = 300;
  std::string   sampler;              // "" = the policy's
  int           inference_steps = 0;  // 0 = the policy's
  std::uint64_t seed = 0;             // sampling noise
  int           videos = 0, video_size = 256;
};

const config::Table<EvalSettings>& config_table(const EvalSettings*) {
  using C = EvalSettings;
  return config::make_table<C>([](config::Table<C>& t) {
    auto non_negative = [](int v) { return v >= 0; };
    t.field("test_episodes", &C::test_episodes, "test episodes (seeds from test_start)").check(non_negative, ">= 0");
    t.field("test_start", &C::test_start, "first test seed");
    t.field("train_episodes", &C::train_episodes, "train-seed episodes (seeds from train_start)").check(non_negative, ">= 0");
    t.field("train_start", &C::train_start, "first train seed");
    t.field("seeds", &C::seeds, "seed groups: each runs episodes_per_seed test episodes ([]: test seeds from test_start)");
    t.field("episodes_per_seed", &C::episodes_per_seed, "test episodes per seed group").check([](int v) { return v >= 1; }, ">= 1");
    t.field("max_steps", &C::max_steps, "env steps per episode").check([](int v) { return v >= 1; }, ">= 1");
    t.field("sampler", &C::sampler, "\"\" (the policy's) | ddpm | ddim")
        .check([](const std::string& v) { return v.empty() || v == "ddpm" || v == "ddim"; }, "\"\", \"ddpm\" or \"ddim\"");
    t.field("inference_steps", &C::inference_steps, "denoising steps; 0 = the policy's").check(non_negative, ">= 0");
    t.field("seed", &C::seed, "seed of the sampling noise");
    t.field("videos", &C::videos, "videos of the first K test episodes").check(non_negative, ">= 0");
    t.field("video_size", &C::video_size, "video side (px)").check([](int v) { return v >= 16; }, ">= 16");
  });
}

struct EvalOptions {
  std::string              checkpoint;
  bool                     expert = false;  // the task's scripted expert instead of a checkpoint
  std::string              dataset;         // with --expert: the demos whose env, split and expert are used
  std::string              task;  // empty: the checkpoint's
  std::string              config;  // --config FILE: EvalSettings as JSON
  std::vector<std::string> sets;
  EvalSettings             flags;   // the flags' values, used when given (`given`)
  std::map<std::string, CLI::Option*> given;
  std::string              out;
  bool                     quiet = false;
  int                      shards = 0;  // episode batches (0: one per rank); the result depends on it, not on the ranks
};

// The task's protocol as settings.
EvalSettings protocol_defaults(const runtime::EvalProtocol& p) {
  EvalSettings s;
  s.test_episodes     = p.test_episodes;
  s.train_episodes    = p.train_episodes;
  s.test_start        = p.test_seed0;
  s.train_start       = p.train_seed0;
  s.seeds             = p.seed_groups;
  s.episodes_per_seed = p.episodes_per_group;
  s.max_steps         = p.max_steps;
  return s;
}

// The inverse: the protocol with the settings' episodes, seeds and horizon.
runtime::EvalProtocol with_settings(runtime::EvalProtocol p, const EvalSettings& s) {
  p.test_episodes      = s.test_episodes;
  p.train_episodes     = s.train_episodes;
  p.test_seed0         = s.test_start;
  p.train_seed0        = s.train_start;
  p.seed_groups        = s.seeds;
  p.episodes_per_group = s.episodes_per_seed;
  p.max_steps          = s.max_steps;
  return p;
}

// The task's protocol, then --config, then --set, then the flags given. With seed groups the test
// episodes are seeds x episodes_per_seed (a --test-episodes that disagrees is an error).
EvalSettings resolve_settings(const EvalOptions& o, const runtime::EvalProtocol& protocol) {
  const EvalSettings d = protocol_defaults(protocol);
  EvalSettings s = d;
  if (!o.config.empty()) {  // the file's keys over the task's defaults (the settings are flat)
    config::Json j    = config::to_json(d);
    const auto   file = config::load_json(o.config);
    if (!file.is_object()) fail("{}: expected a JSON object of evaluation settings", config::source_name(o.config));
    for (const auto& [k, v] : file.items()) j[k] = v;
    s = config::from_json<EvalSettings>(j, config::source_name(o.config) + ":");
  }
  s              = config::with_sets(s, o.sets);
  auto flag      = [&](const char* name, auto& field, const auto& value) {
    if (o.given.at(name)->count() > 0) field = value;
  };
  const auto& f = o.flags;
  flag("--test-episodes", s.test_episodes, f.test_episodes);
  flag("--test-start", s.test_start, f.test_start);
  flag("--train-episodes", s.train_episodes, f.train_episodes);
  flag("--train-start", s.train_start, f.train_start);
  flag("--max-steps", s.max_steps, f.max_steps);
  flag("--sampler", s.sampler, f.sampler);
  flag("--inference-steps", s.inference_steps, f.inference_steps);
  flag("--seed", s.seed, f.seed);
  flag("--videos", s.videos, f.videos);
  flag("--video-size", s.video_size, f.video_size);
  flag("--seeds", s.seeds, f.seeds);
  flag("--episodes-per-seed", s.episodes_per_seed, f.episodes_per_seed);
  if (!s.seeds.empty()) {
    const int n = static_cast<int>(s.seeds.size()) * s.episodes_per_seed;
    if (o.given.at("--test-episodes")->count() > 0 && s.test_episodes != n)
      fail("--test-episodes {}: with seed groups the test episodes are --seeds ({}) x --episodes-per-seed ({}) = {}",
           s.test_episodes, s.seeds.size(), s.episodes_per_seed, n);
    s.test_episodes = n;
  }
  return s;
}

// The task the checkpoint was trained on, configured as it was (ClothFold: the demos' env and
// split); with --expert, the task configured by --dataset.
runtime::Task task_to_evaluate(const EvalOptions& opts) {
  if (opts.expert) {
    if (opts.task.empty()) fail("--expert needs --task (the task whose scripted expert runs)");
    if (opts.dataset.empty()) fail("--expert needs --dataset (the demonstrations whose env, split and expert settings it uses)");
    for (const char* flag : {"--sampler", "--inference-steps"})
      if (opts.given.at(flag)->count() > 0) fail("{}: the scripted expert does not sample", flag);
    runtime::Task t = runtime::task_for_dataset(opts.task, opts.dataset);
    if (!t.expert) fail("--expert: task {} has no scripted expert", opts.task);
    return t;
  }
  if (opts.checkpoint.empty()) fail("--checkpoint is required (or --expert with --task and --dataset)");
  const auto meta = runtime::read_checkpoint_policy(opts.checkpoint, graph::read_safetensors(opts.checkpoint));
  if (!opts.task.empty() && opts.task != meta.task)
    fail("--task {} but {} was trained on task {}", opts.task, opts.checkpoint, meta.task);
  return runtime::task(meta.task, meta.task_record);
}

void run_eval(const EvalOptions& opts) {
  // Under mpirun -np N each rank evaluates its share of the episodes; rank 0 reports them all.
  const auto& comm = runtime::dist::Communicator::world();
  if (comm.rank() > 0 && spdlog::get_level() < spdlog::level::warn) spdlog::set_level(spdlog::level::warn);
  const runtime::Task   task     = task_to_evaluate(opts);
  const EvalSettings    o        = resolve_settings(opts, task.protocol);
  const runtime::EvalProtocol protocol = with_settings(task.protocol, o);
  if (!opts.out.empty() && comm.rank() == 0) {  // checked before the evaluation runs, not after
    ensure_output_dir(opts.out, "--out");
    remove_stale_temps_in(opts.out);  // eval.json's and the videos' of a killed evaluation
    remove_stale_temps_in(std::filesystem::path(opts.out) / "videos");
  }
  runtime::EvalOptions cfg;
  cfg.sample_seed = o.seed;
  if (o.videos > 0) {
    if (opts.out.empty()) fail("--videos needs --out (videos go to <out>/videos/)");
    if (o.videos > o.test_episodes) fail("--videos {} but only {} test episodes (--test-episodes)", o.videos, o.test_episodes);
    cfg.videos     = o.videos;
    cfg.video_dir  = std::filesystem::path(opts.out) / "videos";
    cfg.video_size = o.video_size;
  }
  const int n     = o.test_episodes + o.train_episodes;
  if (n < 1) fail("--test-episodes plus --train-episodes must be at least 1");
  // Shards: the episodes as S contiguous batches (dist::share_of), each rank running S / N of them
  // one after another. Each episode's result depends on its batch's size (kernel rounding), so S
  // fixes the result: N ranks give the bits of one process with --shards S.
  const int shards = opts.shards > 0 ? opts.shards : comm.size();
  if (shards > n) fail("--shards {} (or ranks) for {} episodes: at most one shard per episode", shards, n);
  if (shards % comm.size() != 0) fail("--shards {} does not split over the job's {} ranks: use a multiple", shards, comm.size());
  comm.barrier();  // rank 0 has prepared --out
  std::optional<runtime::PolicyRunner> policy;
  runtime::EvalResult                  r;
  const int                            here = shards / comm.size();
  for (int j = 0; j < here; ++j) {
    const auto part   = runtime::dist::share_of(static_cast<std::size_t>(n), comm.rank() * here + j, shards);
    cfg.first_episode = part.first;
    cfg.episode_count = static_cast<int>(part.count);
    runtime::EvalResult done;
    if (opts.expert) {
      if (j == 0)
        spdlog::info("evaluating task {}'s scripted expert ({}) on {} episodes of {}", task.name, task.expert_name, n,
                     opts.dataset);
      done = runtime::evaluate_expert(task, protocol, cfg);
    } else {
      if (!policy || policy->batch() != static_cast<int>(part.count)) {  // shards of one size share one runner
        policy.emplace(opts.checkpoint, static_cast<int>(part.count), runtime::max_threads());
        if (!o.sampler.empty() || o.inference_steps > 0)
          policy->set_sampler(o.sampler.empty() ? policy->config().sampler : o.sampler,
                              o.inference_steps > 0 ? o.inference_steps : policy->config().num_inference_steps);
      }
      if (j == 0)
        spdlog::info("evaluating {} (step {}) on {} episodes{}, {} {} steps", opts.checkpoint, policy->train_step(), n,
                     shards > 1 ? fmt::format(" in {} shards", shards) : "", policy->config().sampler,
                     policy->config().num_inference_steps);
      done = runtime::evaluate(task, protocol, *policy, cfg);
    }
    r.episodes.insert(r.episodes.end(), done.episodes.begin(), done.episodes.end());
    r.seconds += done.seconds;
    r.policy_seconds += done.policy_seconds;
    r.env_seconds += done.env_seconds;
  }
  runtime::summarize(r, protocol);
  r = runtime::gather_evaluation(comm, r, protocol);
  if (comm.rank() > 0) return;
  if (!opts.quiet) {  // per episode: seed (group seed and episode), split, score, the tracked maxima, success, steps
    std::printf("%-8s %-6s %7s", r.grouped ? "seed/ep" : "seed", "split", "score");
    std::vector<int> width;  // each tracked field's column: its name's width, at least 9
    for (const auto& [field, name] : protocol.episode_max) {
      width.push_back(std::max(9, static_cast<int>(field.size())));
      std::printf(" %*s", width.back(), field.c_str());
    }
    std::printf(" %8s %6s\n", "success", "steps");
    for (const auto& e : r.episodes) {
      const std::string seed = r.grouped && e.test ? fmt::format("{}/{}", e.group_seed, e.group_episode) : std::to_string(e.seed);
      std::printf("%-8s %-6s %7.3f", seed.c_str(), e.test ? "test" : "train", e.score);
      for (std::size_t m = 0; m < e.maxima.size(); ++m) std::printf(" %*.3f", width[m], e.maxima[m].second);
      std::printf(" %8s %6d\n", e.failed ? "failed" : e.success ? "yes" : "no", e.steps);
    }
  }
  std::printf("test  mean score %.3f  success %.1f%% (%d episodes)\n", r.test_mean_score, 100 * r.test_success_rate, o.test_episodes);
  if (r.grouped) {
    const auto& st = r.test_stats;
    std::printf("test  score mean %.4f  std %.4f  median %.4f  p25 %.4f  p75 %.4f (%d episodes, %zu seeds x %d)\n", st.mean,
                st.std, st.median, st.p25, st.p75, st.n, o.seeds.size(), o.episodes_per_seed);
    const auto& ok = r.test_stats_ok;
    std::printf("test  without failed episodes: mean %.4f  std %.4f  median %.4f (%d episodes)\n", ok.mean, ok.std, ok.median, ok.n);
  }
  if (protocol.train_seeds)
    std::printf("train mean score %.3f  success %.1f%% (%d episodes)\n", r.train_mean_score, 100 * r.train_success_rate, o.train_episodes);
  std::printf("failed episodes %d (the env failed numerically; scored at their last good state, flagged per episode)\n",
              r.failed_episodes);
  std::printf("evaluation took %.1f s (policy %.1f s, env steps %.1f s)\n", r.seconds, r.policy_seconds, r.env_seconds);
  if (!opts.out.empty()) {
    std::filesystem::create_directories(opts.out);
    auto j          = r.to_json();
    j["settings"]   = config::to_json(o);  // the resolved evaluation config
    if (policy) {
      j["checkpoint"]      = opts.checkpoint;
      j["train_step"]      = policy->train_step();
      j["sampler"]         = policy->config().sampler;
      j["inference_steps"] = policy->config().num_inference_steps;
    } else {
      j["expert"]  = task.expert_name;
      j["dataset"] = opts.dataset;
    }
    if (o.videos > 0) {
      j["videos"] = nlohmann::json::array();
      for (const auto& e : r.episodes)
        if (static_cast<int>(j["videos"].size()) < o.videos) j["videos"].push_back(fmt::format("videos/test_{}.mp4", e.seed));
    }
    write_file_atomically(std::filesystem::path(opts.out) / "eval.json", j.dump(2) + "\n");
  }
}

}  // namespace

RunFn add_eval_command(CLI::App& root) {
  auto  opt = std::make_shared<EvalOptions>();
  auto* cmd = root.add_subcommand("eval", "Evaluate a policy checkpoint in batched rollouts (its task's protocol)");
  auto* ckpt = cmd->add_option("--checkpoint", opt->checkpoint, "Training checkpoint (checkpoint.safetensors)")->check(CLI::ExistingFile);
  auto* expert = cmd->add_flag("--expert", opt->expert, "Evaluate the task's scripted expert instead (needs --task and --dataset; clothfold: "
                "DMfD's expert with the demos' settings), the ceiling of the task's policies on the same episodes")
      ->excludes(ckpt);
  cmd->add_option("--dataset", opt->dataset, "With --expert: the demonstrations (loom HDF5) whose env, split and expert are used")
      ->check(CLI::ExistingFile)
      ->needs(expert);
  cmd->add_option("--shards", opt->shards,
                  "Evaluate the episodes as this many batches, one after another (default: one per MPI rank, so 1 "
                  "alone); under mpirun each rank takes shards / ranks of them, and the result equals one process with "
                  "the same --shards")
      ->check(CLI::Range(1, 100000));
  auto& f   = opt->flags;
  auto  add = [&](const char* name, auto& field, const char* help) {
    auto* o = cmd->add_option(name, field, help);
    opt->given[name] = o;
    return o;
  };
  cmd->add_option("--task", opt->task, "Task (default: the checkpoint's; another one is an error)")
      ->check(CLI::IsMember(runtime::task_names()));
  cmd->add_option("--config", opt->config, "Evaluation settings: a JSON file with any of the keys the flags below set "
                  "(test_episodes, test_start, seeds, episodes_per_seed, train_episodes, train_start, max_steps, sampler, inference_steps, seed, videos, "
                  "video_size); flags given override it");
  cmd->add_option("--set", opt->sets, "Override one setting, KEY=VALUE (e.g. max_steps=100); repeatable")->allow_extra_args(false);
  add("--test-episodes", f.test_episodes, "Test episodes (seeds from --test-start; default: the task's, pusht 50)")
      ->check(CLI::Range(0, 100000));
  add("--test-start", f.test_start, "First test seed (default: the task's, pusht 100000)");
  add("--seeds", f.seeds, "Seed groups, each --episodes-per-seed test episodes (comma list; default: the task's, "
      "clothfold 100,201,302,403,504 as DMfD)")->delimiter(',');
  add("--episodes-per-seed", f.episodes_per_seed, "Test episodes per seed group (default: the task's, clothfold 20)")
      ->check(CLI::Range(1, 100000));
  add("--train-episodes", f.train_episodes, "Train-seed episodes (seeds from --train-start; default: the task's, pusht 6, clothfold 0)")
      ->check(CLI::Range(0, 100000));
  add("--train-start", f.train_start, "First train seed (default: the task's, pusht 0)");
  add("--max-steps", f.max_steps, "Env steps per episode (default: the task's, pusht 300, clothfold 100)")->check(CLI::Range(1, 100000));
  add("--sampler", f.sampler, "Override the sampler")->check(CLI::IsMember({"ddpm", "ddim"}));
  add("--inference-steps", f.inference_steps, "Override the denoising steps")->check(CLI::Range(1, 1000));
  add("--seed", f.seed, "Seed of the sampling noise")->capture_default_str();
  cmd->add_option("--out", opt->out, "Directory for eval.json (and videos/)");
  add("--videos", f.videos, "Write H.264 videos of the first K test episodes to <out>/videos/test_<seed>.mp4")->check(CLI::Range(0, 100000));
  add("--video-size", f.video_size, "Video width and height (px; the 512 px human view resized)")->check(CLI::Range(16, 4096))->capture_default_str();
  cmd->add_flag("--quiet", opt->quiet, "Print only the summary");
  return [opt] { run_eval(*opt); };
}

}  // namespace loom::tools
