// `loom profile ...`: throughput benchmarks, printed as Markdown tables on stdout (logs on stderr).
// A command group: each subject is one subcommand added in add_profile_command() (`profile env`
// here; `profile model` in profile_model.cpp).
//
// `profile env --task pusht`: control steps per second of Batch<PushT> stepped by
// runtime::EnvPool for every (envs, threads) pair. Workload "demos" (default): env i replays
// demonstration i mod 206 from its seed with the recorded actions and is reset when they run out,
// so contacts are as frequent as in real pushing; "random": random-walk targets, resets every
// max_steps. Reset time is included. Observations: state by default; --obs images also renders
// the 96x96 observation image every step.
#include <spdlog/spdlog.h>

#include <time.h>

#include <chrono>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "envs/pusht/numpy_random.h"
#include "envs/pusht/pusht.h"
#include "runtime/env_pool.h"
#include "runtime/threads.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

using envs::pusht::PushT;

struct ProfileEnvOptions {
  std::string      task = "pusht";
  std::vector<int> envs{1, 16, 256};
  std::vector<int> threads{1, 2};
  int              steps    = 300;  // >= the longest demonstration (246), so every env resets
  int              repeats  = 5;    // identical runs; the best is reported
  std::string      workload = "demos";
  std::string      obs      = "state";
};

// Per-env action source for the benchmark.
class Workload {
 public:
  Workload(const std::string& kind, int n) : kind_(kind), n_(n), rs_(12345) {
    if (kind_ == "demos") {
      const auto zarr = shared_path("data/pusht/pusht_cchi_v7_replay.zarr");
      actions_        = envs::ZarrArray::open(zarr / "data/action").read_f32();
      ends_           = envs::ZarrArray::open(zarr / "meta/episode_ends").read_i64();
    }
    seeds_.resize(static_cast<std::size_t>(n));
    cursor_.assign(static_cast<std::size_t>(n), 0);
    for (int i = 0; i < n; ++i)
      seeds_[static_cast<std::size_t>(i)] =
          kind_ == "demos" ? static_cast<std::uint64_t>(i % static_cast<int>(ends_.size()))
                           : static_cast<std::uint64_t>(i);
  }
  const std::vector<std::uint64_t>& seeds() const { return seeds_; }
  void restart() { cursor_.assign(cursor_.size(), 0); }  // after a reset_all

  // Targets for the next step of every env into act [N, 2]; `state` is the batch's state field.
  void next(std::span<const float> state, std::vector<float>& act) {
    for (int i = 0; i < n_; ++i) {
      const auto u = static_cast<std::size_t>(i);
      if (kind_ == "demos") {
        const std::size_t row = static_cast<std::size_t>(begin(seeds_[u]) + cursor_[u]);
        act[2 * u] = actions_[2 * row], act[2 * u + 1] = actions_[2 * row + 1];
      } else {  // random walk around the agent, 15 px per axis per step
        for (std::size_t k = 0; k < 2; ++k)
          act[2 * u + k] = static_cast<float>(
              std::clamp(double{state[5 * u + k]} + 15.0 * rs_.randn(), 0.0, 512.0));
      }
    }
  }
  // After a step: envs whose episode is over are reset (serially; it is rare).
  void advance(envs::Batch<PushT>& batch) {
    for (int i = 0; i < n_; ++i) {
      const auto u = static_cast<std::size_t>(i);
      const long len = kind_ == "demos" ? static_cast<long>(end(seeds_[u]) - begin(seeds_[u]))
                                        : static_cast<long>(batch.spec().max_steps);
      if (++cursor_[u] >= len) {
        batch.reset_range(i, i + 1, seeds_);
        cursor_[u] = 0;
      }
    }
  }

 private:
  std::int64_t begin(std::uint64_t e) const { return e == 0 ? 0 : ends_[e - 1]; }
  std::int64_t end(std::uint64_t e) const { return ends_[e]; }

  std::string                    kind_;
  int                            n_;
  envs::pusht::NumpyRandomState  rs_;
  std::vector<float>             actions_;
  std::vector<std::int64_t>      ends_;
  std::vector<std::uint64_t>     seeds_;
  std::vector<long>              cursor_;
};

struct Row {
  int    envs, threads;
  double steps_per_s;      // wall clock, best run
  double steps_per_cpu_s;  // per second of process CPU time (both threads), same run
  double reset_us;         // wall time of reset_all per env, best run
};

double process_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

Row time_pusht(const ProfileEnvOptions& o, int n, int threads) {
  const runtime::ThreadLimit limit(threads);
  envs::Batch<PushT>         batch({.render_image = o.obs == "images"}, n);
  Workload                   work(o.workload, n);
  runtime::reset_all(batch, work.seeds());
  std::vector<float> act(2 * static_cast<std::size_t>(n));
  const auto         state = batch.buffers().field<float>("state");
  auto               run   = [&](int steps) {
    for (int t = 0; t < steps; ++t) {
      work.next(state, act);
      runtime::step_all(batch, act);
      work.advance(batch);
    }
  };
  run(std::max(1, o.steps / 20));  // warm-up: threads started, caches filled
  // Every repeat does identical work (reset, then the same steps), so the best one is the run the
  // other jobs on the machine disturbed least.
  Row best{n, runtime::max_threads(), 0.0, 0.0, 1e300};
  for (int r = 0; r < o.repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    runtime::reset_all(batch, work.seeds());
    const double reset_sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    best.reset_us          = std::min(best.reset_us, 1e6 * reset_sec / n);
    work.restart();
    const double c0 = process_cpu_seconds();
    const auto   t1 = std::chrono::steady_clock::now();
    run(o.steps);
    const double sec   = std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
    const double cpu   = process_cpu_seconds() - c0;
    const double steps = static_cast<double>(n) * o.steps;
    if (steps / sec > best.steps_per_s) best.steps_per_s = steps / sec, best.steps_per_cpu_s = steps / cpu;
  }
  return best;
}

void run_profile_env(const ProfileEnvOptions& o) {
  std::vector<Row> rows;
  for (int t : o.threads)
    for (int n : o.envs) {
      rows.push_back(time_pusht(o, n, t));
      spdlog::info("pusht envs {} threads {}: {:.0f} control steps/s", n, rows.back().threads,
                   rows.back().steps_per_s);
    }
  std::printf("| envs | threads | observations | control steps/s | physics substeps/s | steps per CPU-s | "
              "reset us/env |\n");
  std::printf("|---:|---:|---|---:|---:|---:|---:|\n");
  for (const Row& r : rows)
    std::printf("| %d | %d | %s | %.0f | %.0f | %.0f | %.1f |\n", r.envs, r.threads,
                o.obs == "images" ? "state + 96x96 image" : "state", r.steps_per_s,
                r.steps_per_s * PushT::kSubsteps, r.steps_per_cpu_s, r.reset_us);
}

std::pair<CLI::App*, RunFn> add_profile_env(CLI::App& profile) {
  CLI::App* sub = profile.add_subcommand("env", "Env throughput: control steps/s per (envs, threads)");
  auto      o   = std::make_shared<ProfileEnvOptions>();
  sub->add_option("--task", o->task, "Env to profile")->check(CLI::IsMember({"pusht"}))->capture_default_str();
  sub->add_option("--envs", o->envs, "Batch sizes N, comma-separated")
      ->delimiter(',')
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  sub->add_option("--threads-list", o->threads, "Thread counts, comma-separated")
      ->delimiter(',')
      ->check(CLI::Range(1, 1024))
      ->capture_default_str();
  sub->add_option("--steps", o->steps, "Timed control steps per configuration")
      ->check(CLI::Range(1, 10000000))
      ->capture_default_str();
  sub->add_option("--repeats", o->repeats, "Timed runs per configuration; the best is reported")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  sub->add_option("--workload", o->workload, "demos: replay the demonstrations' actions; random: random walk")
      ->check(CLI::IsMember({"demos", "random"}))
      ->capture_default_str();
  sub->add_option("--obs", o->obs, "Observations to produce")
      ->check(CLI::IsMember({"state", "images"}))
      ->capture_default_str();
  return {sub, [o] { run_profile_env(*o); }};
}

}  // namespace

std::pair<CLI::App*, RunFn> add_profile_model(CLI::App& profile);  // tools/profile_model.cpp

RunFn add_profile_command(CLI::App& root) {
  CLI::App* profile = root.add_subcommand("profile", "Throughput benchmarks (Markdown tables on stdout)");
  profile->require_subcommand(1);
  // One line per profiled subject.
  std::vector<std::pair<CLI::App*, RunFn>> subjects{add_profile_env(*profile), add_profile_model(*profile)};
  return [subjects] {
    for (const auto& [app, run] : subjects)
      if (app->parsed()) run();
  };
}

}  // namespace loom::tools
