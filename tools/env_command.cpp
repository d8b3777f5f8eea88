// `loom env pusht`: run one PushT episode and write its trajectory as CSV, one row per control step
// (step 0 is the state after the reset). Actions come from a CSV file (one target x,y per row) or
// from a seeded random policy. Output is written atomically; bad input is a one-line error naming
// the file, line and field, and leaves no output file.
#include <spdlog/spdlog.h>

#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "common/atomic_file.h"
#include "common/error.h"
#include "envs/pusht/numpy_random.h"
#include "envs/pusht/pusht.h"
#include "envs/pusht/pusht_reward.h"
#include "tools/actions_csv.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

using envs::pusht::PushT;
using envs::pusht::PushTState;

struct EnvPushTOptions {
  std::uint64_t seed = 0;
  std::string   actions_path;
  std::string   policy;
  std::uint64_t policy_seed = 0;
  bool          policy_seed_given = false;
  int           steps = -1;  // -1: all rows of --actions, or 300 for --policy random
  std::string   state;
  bool          exact_set_state = false;
  std::string   out;
};

// Actions CSV: rows "x,y" (target px); an optional header line "x,y" or "action_x,action_y".
std::vector<std::array<double, 2>> read_actions(const std::string& path) {
  std::ifstream in(path);
  if (!in) fail("cannot open actions file {}", path);
  return read_pusht_actions(in, path, PushT::kMaxAbsAction);
}

PushTState parse_state(const std::string& text) {
  static constexpr const char* kNames[5] = {"agent_x", "agent_y", "block_x", "block_y", "block_angle"};
  const auto                   fields    = split_commas(text);
  if (fields.size() != 5)
    fail("--state: expected 5 comma-separated numbers x,y,bx,by,angle, got {} field(s) in '{}'",
         fields.size(), text);
  double v[5];
  for (std::size_t k = 0; k < 5; ++k) {
    std::string why;
    const auto  x = parse_finite(fields[k], why);
    if (!x) fail("--state: field {}: {} (expected x,y,bx,by,angle)", kNames[k], why);
    if (std::abs(*x) > PushT::kMaxAbsAction)
      fail("--state: field {}: {} is out of range (|value| <= {})", kNames[k], *x, PushT::kMaxAbsAction);
    v[k] = *x;
  }
  return {v[0], v[1], v[2], v[3], v[4]};
}

void append_row(std::string& csv, int step, const PushT& env) {
  const PushTState s   = env.state();
  const double     cov = env.coverage();
  fmt::format_to(std::back_inserter(csv), "{},{},{},{},{},{},{},{},{}\n", step, s.agent_x, s.agent_y,
                 s.block_x, s.block_y, envs::pusht::python_fmod(s.block_angle, 2 * M_PI),
                 envs::pusht::reward_from_coverage(cov), cov,
                 envs::pusht::success_from_coverage(cov) ? 1 : 0);
}

void run_env_pusht(const EnvPushTOptions& o) {
  if (o.actions_path.empty() == o.policy.empty()) fail("give exactly one of --actions FILE.csv or --policy random");
  // Validate every input before simulating, so a bad row never leaves a partial result.
  std::vector<std::array<double, 2>> actions;
  if (!o.actions_path.empty()) {
    actions = read_actions(o.actions_path);
    if (o.steps > static_cast<int>(actions.size()))
      fail("--steps {}: {} holds only {} action rows", o.steps, o.actions_path, actions.size());
    if (o.steps >= 0) actions.resize(static_cast<std::size_t>(o.steps));
  } else {
    // numpy: RandomState(P).uniform(0, 512, size=(K, 2)), row-major (x then y per step).
    envs::pusht::NumpyRandomState rs(o.policy_seed_given ? o.policy_seed : o.seed);
    actions.resize(static_cast<std::size_t>(o.steps >= 0 ? o.steps : 300));
    for (auto& a : actions) a = {rs.uniform(0.0, 512.0), rs.uniform(0.0, 512.0)};
  }
  const std::optional<PushTState> start =
      o.state.empty() ? std::nullopt : std::optional<PushTState>(parse_state(o.state));

  PushT env({.legacy_set_state = !o.exact_set_state});
  if (start) env.reset_to_state(*start, envs::Slot{});
  else env.reset(o.seed, envs::Slot{});

  std::string csv = "step,agent_x,agent_y,block_x,block_y,block_angle,reward,coverage,done\n";
  append_row(csv, 0, env);
  double max_reward = envs::pusht::reward_from_coverage(env.coverage());
  for (std::size_t t = 0; t < actions.size(); ++t) {
    const envs::StepOutcome r = env.step(actions[t][0], actions[t][1], envs::Slot{});
    LOOM_CHECK(!r.failed, "step {} failed on a validated action", t + 1);
    append_row(csv, static_cast<int>(t + 1), env);
    max_reward = std::max(max_reward, static_cast<double>(r.reward));
  }
  write_file_atomically(o.out, csv);
  spdlog::info("pusht: {} steps, final coverage {:.4f}, max reward {:.4f} -> {}", actions.size(),
               env.coverage(), max_reward, o.out);
}

}  // namespace

RunFn add_env_command(CLI::App& root) {
  CLI::App* env = root.add_subcommand("env", "Simulate an env and write its trajectory (CSV)");
  env->require_subcommand(1);
  auto      o     = std::make_shared<EnvPushTOptions>();
  CLI::App* pusht = env->add_subcommand(
      "pusht",
      "One PushT episode; CSV columns step,agent_x,agent_y,block_x,block_y,block_angle (rad, mod "
      "2 pi),reward,coverage,done with step 0 the state after the reset");
  pusht->add_option("--seed", o->seed, "Reset seed (numpy RandomState, as the reference env)")
      ->check(CLI::Range(std::uint64_t{0}, std::uint64_t{0xffffffff}))
      ->capture_default_str();
  auto* actions = pusht->add_option("--actions", o->actions_path,
                                    "CSV of targets, one 'x,y' row (px) per step; optional header x,y");
  auto* policy  = pusht->add_option("--policy", o->policy,
                                    "'random': targets uniform in [0, 512)^2 from numpy "
                                    "RandomState(--policy-seed).uniform(0, 512, (K, 2))")
                     ->check(CLI::IsMember({"random"}));
  actions->excludes(policy);
  pusht->add_option_function<std::uint64_t>(
           "--policy-seed", [o](std::uint64_t s) { o->policy_seed = s, o->policy_seed_given = true; },
           "Seed of the random policy (default: --seed)")
      ->check(CLI::Range(std::uint64_t{0}, std::uint64_t{0xffffffff}));
  pusht->add_option("--steps", o->steps, "Control steps (default: every --actions row, or 300)")
      ->check(CLI::Range(0, 1000000));
  pusht->add_option("--state", o->state, "Start from x,y,bx,by,angle instead of the seeded reset");
  pusht->add_flag("--exact-set-state", o->exact_set_state,
                  "Set the block angle before its position (origin lands exactly at bx,by); default is "
                  "the reference's legacy order");
  pusht->add_option("--out", o->out, "Output CSV (written atomically)")->required();
  RunFn clothfold = add_env_clothfold_command(*env);  // tools/cloth_env_command.cpp
  return [o, pusht, clothfold] {
    if (pusht->parsed()) run_env_pusht(*o);
    clothfold();
  };
}

}  // namespace loom::tools
