// A new task through the generic runtime: a tiny synthetic env ("reach": a 3-D point moved toward
// the action as a target, rewarded for closing in on a goal) with its own field names and widths,
// a dataset of scripted demonstrations in memory, and a Task adapter written here. It trains,
// resumes and evaluates through train_policy, the policy runner and the rollout without any of
// them knowing the task.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>

#include "envs/batch_env.h"
#include "graph/rng.h"
#include "runtime/eval/rollout.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/task/task.h"
#include "runtime/train/trainer.h"
#include "tests/test_util.h"

namespace loom::runtime {
namespace {

namespace fs = std::filesystem;

// The point moves half way to the commanded target each step; reward = 1 - distance to the goal
// (clamped at 0); the episode terminates within 0.05 of the goal.
class Reach {
 public:
  struct Config {
    int max_steps = 40;
  };
  struct State {
    float pos[3], goal[3];
    int   steps;
  };
  static envs::EnvSpec spec(const Config& c) {
    return {.task = "reach", .action_dim = 3, .max_steps = c.max_steps,
            .fields = {{.name = "pos", .shape = {3}}, {.name = "goal", .shape = {3}}, {.name = "closeness", .shape = {1}}}};
  }
  explicit Reach(const Config& c) : max_steps_(c.max_steps) {}
  void reset(std::uint64_t seed, const envs::Slot& out) {
    graph::Rng rng(seed);
    steps_ = 0;
    for (int k = 0; k < 3; ++k) pos_[k] = rng.uniform(-1, 1);
    for (int k = 0; k < 3; ++k) goal_[k] = rng.uniform(-1, 1);
    write(out);
  }
  envs::StepOutcome step(std::span<const float> a, const envs::Slot& out) {
    if (!std::isfinite(a[0] + a[1] + a[2])) {  // a numerical failure: the state stays the last good one
      envs::StepOutcome f;
      f.failed = true;
      return f;
    }
    for (int k = 0; k < 3; ++k) pos_[k] += 0.5f * (a[static_cast<std::size_t>(k)] - pos_[k]);
    const float d = write(out);
    ++steps_;
    envs::StepOutcome o;
    o.reward     = std::max(0.0f, 1.0f - d);
    o.terminated = d < 0.05f;
    o.truncated  = !o.terminated && steps_ >= max_steps_;
    return o;
  }
  State save() const {
    State s{};
    std::copy_n(pos_, 3, s.pos);
    std::copy_n(goal_, 3, s.goal);
    s.steps = steps_;
    return s;
  }
  void restore(const State& s, const envs::Slot& out) {
    std::copy_n(s.pos, 3, pos_);
    std::copy_n(s.goal, 3, goal_);
    steps_ = s.steps;
    write(out);
  }

 private:
  float write(const envs::Slot& out) {
    float d2 = 0;
    for (int k = 0; k < 3; ++k) {
      out.f32(0)[k] = pos_[k];
      out.f32(1)[k] = goal_[k];
      d2 += (pos_[k] - goal_[k]) * (pos_[k] - goal_[k]);
    }
    out.f32(2)[0] = std::max(0.0f, 1.0f - std::sqrt(d2));
    return std::sqrt(d2);
  }
  int   max_steps_;
  int   steps_    = 0;
  float pos_[3] = {}, goal_[3] = {};
};
static_assert(envs::BatchEnv<Reach>);

// The adapter: the policy's "state" is the dataset's obs/position then obs/target (6 values), the
// env's pos then goal; the action is the dataset's "actions" (the one key every loom dataset has).
Task reach_task() {
  Task t;
  t.name   = "reach";
  t.inputs = {{.name = "state", .dataset = {{"obs/position"}, {"obs/target"}}, .env = {{"pos"}, {"goal"}}},
              {.name = "action", .dataset = {{"actions"}}, .env = {}}};
  t.protocol.test_seed0     = 1000;
  t.protocol.test_episodes  = 4;
  t.protocol.train_seed0    = 0;
  t.protocol.train_episodes = 2;
  t.protocol.max_steps      = 24;
  t.protocol.episode_max    = {{"closeness", "max_closeness"}};
  t.make_env = [](int n, const std::vector<std::string>&, int max_steps) -> std::unique_ptr<BatchedEnv> {
    return std::make_unique<BatchOf<Reach>>(Reach::Config{max_steps}, n);
  };
  t.idle_action = [](BatchedEnv& env, int i, std::span<float> a) {  // hold the point where it is
    const auto pos = env.buffers().field<float>("pos");
    std::copy_n(pos.begin() + i * 3, 3, a.begin());
  };
  return t;
}

// Scripted demonstrations: command a point 60 % of the way to the goal plus a seeded wobble.
envs::Dataset reach_demos(int episodes, int steps) {
  envs::Dataset ds;
  ds.info.task = "reach";
  envs::BatchBuffers buf(Reach::spec({}), 1);
  for (int e = 0; e < episodes; ++e) {
    Reach              env({});
    graph::Rng         wobble = graph::Rng(77).split(static_cast<std::uint64_t>(e));
    std::vector<float> pos, goal, cmd;
    env.reset(static_cast<std::uint64_t>(5000 + e), buf.slot(0));
    for (int s = 0; s < steps; ++s) {
      const auto p = buf.field<float>("pos"), g = buf.field<float>("goal");
      pos.insert(pos.end(), p.begin(), p.end());
      goal.insert(goal.end(), g.begin(), g.end());
      float a[3];
      for (int k = 0; k < 3; ++k) a[k] = p[k] + 1.6f * (g[k] - p[k]) + 0.02f * wobble.normal();
      cmd.insert(cmd.end(), a, a + 3);
      env.step(a, buf.slot(0));
    }
    envs::Episode ep;
    ep.arrays["obs/position"] = envs::Array::f32({steps, 3}, pos);
    ep.arrays["obs/target"]   = envs::Array::f32({steps, 3}, goal);
    ep.arrays["actions"]      = envs::Array::f32({steps, 3}, cmd);
    ds.names.push_back("demo_" + std::to_string(e));
    ds.episodes.push_back(std::move(ep));
  }
  return ds;
}

models::PolicyConfig reach_policy() {
  models::PolicyConfig p;
  p.obs_dim             = 6;
  p.action_dim          = 3;
  p.unet.down_dims      = {16, 32, 64};
  p.unet.step_embed_dim = 32;
  p.sampler             = "ddim";
  p.num_inference_steps = 4;
  return models::PolicyConfig::from_json(p.to_json(), "reach");
}

TrainConfig reach_train(std::int64_t steps) {
  TrainConfig c;
  c.batch_size       = 16;
  c.steps            = steps;
  c.lr               = 1e-3;
  c.warmup_steps     = 10;
  c.checkpoint_every = 20;
  c.log_every        = 10;
  c.seed             = 3;
  c.threads          = 2;
  return c;
}

std::vector<double> losses(const fs::path& run) {
  std::vector<double> out;
  std::ifstream       in(run / "metrics.jsonl");
  std::string         line;
  while (std::getline(in, line)) {
    const auto j = nlohmann::json::parse(line);
    if (j.contains("loss")) out.push_back(j["loss"].get<double>());
  }
  return out;
}

TEST(TaskAdapter, SyntheticTaskTrainsResumesAndEvaluates) {
  const Task  task = reach_task();
  const auto  ds   = reach_demos(12, 20);
  const auto  data = training_data(task, ds, reach_policy());
  EXPECT_EQ(data.fields.at("state").row_elements(), 6u);  // position (3) then target (3)
  EXPECT_EQ(data.fields.f32("state")[3], ds.episodes[0].at("obs/target").f32()[0]);
  const auto dir = test::scratch_dir();

  // Trains through the generic loop and learns (the noise-prediction loss falls).
  const auto result = train_policy(task, reach_policy(), reach_train(200), data, dir / "run", false);
  EXPECT_EQ(result.steps, 200);
  const auto l = losses(dir / "run");
  ASSERT_EQ(l.size(), 20u);
  EXPECT_LT(l.back(), 0.5 * l.front());
  std::ifstream cfg_in(dir / "run/config.json");
  const auto    cfg = nlohmann::json::parse(cfg_in);
  EXPECT_EQ(cfg.at("task"), "reach");
  EXPECT_TRUE(cfg.at("normalizer").contains("state"));

  // Killed at step 30 and resumed: the same checkpoint, bit for bit.
  struct Killed {};
  EXPECT_THROW(train_policy(task, reach_policy(), reach_train(200), data, dir / "cut", false,
                            progress_hooks([](const TrainProgress& p) {
                              if (p.step == 30) throw Killed{};
                            })),
               Killed);
  train_policy(task, reach_policy(), reach_train(200), data, dir / "cut", true);
  EXPECT_EQ(test::slurp(dir / "cut/checkpoint.safetensors"), test::slurp(dir / "run/checkpoint.safetensors"));

  // Evaluates through the generic rollout: the same results at 1 and 2 threads, and the trained
  // policy closes in on the goal better than holding still.
  nlohmann::json first;
  double         trained_score = 0;
  for (int threads : {1, 2}) {
    PolicyRunner policy(dir / "run/checkpoint.safetensors", task.protocol.episodes(), threads);
    EXPECT_EQ(policy.inputs(), std::vector<std::string>{"state"});
    const auto r = evaluate(task, task.protocol, policy);
    ASSERT_EQ(r.episodes.size(), 6u);
    EXPECT_EQ(r.episodes[0].seed, 1000u);
    EXPECT_EQ(r.episodes[4].seed, 0u);
    for (const auto& e : r.episodes) {
      ASSERT_EQ(e.maxima.size(), 1u);
      EXPECT_GE(e.maxima[0].second, e.score - 1e-6);  // closeness >= the reward it gave
    }
    auto j = r.to_json();
    j.erase("seconds");
    if (threads == 1) first = j;
    else EXPECT_EQ(j, first);
    trained_score = r.test_mean_score;
  }
  const ActionSource hold{2, 8, {"state"}, [](const FieldBatch& obs, std::span<float> actions, std::uint64_t) {
    const auto s = obs.f32("state");  // [N, 2, 6]: hold the newest position
    for (std::size_t i = 0; i < actions.size() / 24; ++i)
      for (int k = 0; k < 8; ++k) std::copy_n(s.begin() + static_cast<std::ptrdiff_t>((i * 2 + 1) * 6), 3,
                                              actions.begin() + static_cast<std::ptrdiff_t>((i * 8 + k) * 3));
  }, /*bind=*/{}};
  const auto still = evaluate(task, task.protocol, hold);
  EXPECT_GT(trained_score, still.test_mean_score + 0.1);
}

// An env that fails ends its episode there: flagged, counted, scored up to the failure; the others
// go on.
TEST(TaskAdapter, FailedEpisodesEndAndAreCounted) {
  const Task         task = reach_task();
  const ActionSource nan_for_env0{2, 8, {"state"}, [](const FieldBatch& obs, std::span<float> actions, std::uint64_t call) {
    const auto s = obs.f32("state");
    for (std::size_t i = 0; i < actions.size() / 24; ++i)
      for (int k = 0; k < 8; ++k)
        for (int d = 0; d < 3; ++d)  // command the goal: every episode but env 0 (NaN from the start) reaches it
          actions[(i * 8 + static_cast<std::size_t>(k)) * 3 + static_cast<std::size_t>(d)] =
              i == 0 && call == 0 ? std::nanf("") : s[(i * 2 + 1) * 6 + 3 + static_cast<std::size_t>(d)];
  }, /*bind=*/{}};
  const auto r = evaluate(task, task.protocol, nan_for_env0);
  EXPECT_EQ(r.failed_episodes, 1);
  EXPECT_TRUE(r.episodes[0].failed);
  EXPECT_FALSE(r.episodes[0].success);
  EXPECT_EQ(r.episodes[0].steps, 1);  // the failed step ended it
  for (std::size_t i = 1; i < r.episodes.size(); ++i) EXPECT_FALSE(r.episodes[i].failed) << i;
  EXPECT_EQ(r.to_json().at("failed_episodes"), 1);
}

TEST(TaskAdapter, MismatchedFieldsAreClearErrors) {
  const Task task = reach_task();
  auto       ds   = reach_demos(2, 20);
  // A dataset without the adapter's array names the key.
  ds.episodes[1].arrays.erase("obs/target");
  EXPECT_THROW(training_data(task, ds, reach_policy()), Error);
  // A policy whose widths do not match the task's fields.
  auto wrong    = reach_policy();
  wrong.obs_dim = 5;
  const auto data = training_data(task, reach_demos(4, 20), reach_policy());
  EXPECT_THROW(train_policy(task, models::PolicyConfig::from_json(wrong.to_json(), "w"), reach_train(2), data,
                            test::scratch_dir(), false),
               Error);
  try {
    (void)task.input("image");
    FAIL() << "no error for a missing input";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("reach has no policy input 'image'"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace loom::runtime
