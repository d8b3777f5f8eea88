// The state-regime pipeline on the real PushT data: training is deterministic and resumes
// bit-identically, the trained checkpoint loads into a PolicyRunner, and the batched evaluator
// scores scripted rollouts exactly as the recorded demonstrations say.
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "envs/pusht/pusht_reward.h"
#include "envs/pusht/pusht_geometry.h"
#include "graph/safetensors.h"
#include "runtime/eval/rollout.h"
#include "runtime/train/trainer.h"
#include "tests/runtime/two_demos.h"
#include "tests/test_util.h"

namespace loom::runtime {
namespace {

namespace fs = std::filesystem;

struct Demos {
  std::vector<float>        state, keypoint, action;
  std::vector<std::int64_t> ends;
};

const Demos& demos() {
  static const Demos d = [] {
    const fs::path z = shared_path("data/pusht/pusht_cchi_v7_replay.zarr");
    Demos          d;
    d.state    = envs::ZarrArray::open(z / "data/state").read_f32();
    d.keypoint = envs::ZarrArray::open(z / "data/keypoint").read_f32();
    d.action   = envs::ZarrArray::open(z / "data/action").read_f32();
    d.ends     = envs::ZarrArray::open(z / "meta/episode_ends").read_i64();
    return d;
  }();
  return d;
}

// The first n demos as training data (the PushT task's fields).
TrainingData first_demos(int n) {
  const Demos& d = demos();
  return pusht_data(d.state, d.keypoint, d.action, d.ends, n);
}

models::PolicyConfig tiny_policy() {
  models::PolicyConfig p;
  p.unet.down_dims      = {16, 32, 64};
  p.unet.step_embed_dim = 32;
  p.sampler             = "ddim";
  p.num_inference_steps = 4;
  return models::PolicyConfig::from_json(p.to_json(), "tiny");
}

TrainConfig tiny_train() {
  TrainConfig c;
  c.batch_size       = 8;
  c.steps            = 6;
  c.warmup_steps     = 2;
  c.checkpoint_every = 3;
  c.log_every        = 1;
  c.seed             = 5;
  c.threads          = 2;
  return c;
}

using test::slurp;

TEST(PolicyTraining, ResumeAfterAKillIsBitIdentical) {
  const auto dir  = test::scratch_dir();
  const auto data = first_demos(10);
  train_policy(pusht(), tiny_policy(), tiny_train(), data, dir / "straight", false);

  // Killed after the step-3 checkpoint, in the middle of step 5 (the callback throws).
  struct Killed {};
  EXPECT_THROW(train_policy(pusht(), tiny_policy(), tiny_train(), data, dir / "resumed", false,
                            progress_hooks([](const TrainProgress& p) {
                              if (p.step == 4) throw Killed{};
                            })),
               Killed);
  train_policy(pusht(), tiny_policy(), tiny_train(), data, dir / "resumed", true);
  EXPECT_EQ(slurp(dir / "straight/checkpoint.safetensors"), slurp(dir / "resumed/checkpoint.safetensors"));
  EXPECT_EQ(slurp(dir / "straight/metrics.jsonl").size() > 0, true);
  // Every step's loss is the same in both runs (the resumed run rewrote lines 4..6).
  std::vector<double> a, b;
  for (const auto& [file, out] : {std::pair{dir / "straight/metrics.jsonl", &a}, {dir / "resumed/metrics.jsonl", &b}}) {
    std::ifstream in(file);
    std::string   line;
    while (std::getline(in, line)) {
      const auto j = nlohmann::json::parse(line);
      if (j.contains("loss")) out->push_back(j["loss"].get<double>());
    }
  }
  EXPECT_EQ(a, b);
  EXPECT_EQ(a.size(), 6u);
}

TEST(PolicyTraining, SameCheckpointAt1And2Threads) {
  const auto dir  = test::scratch_dir();
  const auto data = first_demos(10);
  auto       one  = tiny_train();
  one.threads     = 1;
  train_policy(pusht(), tiny_policy(), one, data, dir / "t1", false);
  train_policy(pusht(), tiny_policy(), tiny_train(), data, dir / "t2", false);
  EXPECT_EQ(slurp(dir / "t1/checkpoint.safetensors"), slurp(dir / "t2/checkpoint.safetensors"));
}

TEST(PolicyTraining, ResumeWithADifferentConfigIsRefused) {
  const auto dir  = test::scratch_dir();
  const auto data = first_demos(10);
  train_policy(pusht(), tiny_policy(), tiny_train(), data, dir, false);
  auto other = tiny_train();
  other.lr   = 3e-4;
  EXPECT_THROW(train_policy(pusht(), tiny_policy(), other, data, dir, true), Error);
}

TEST(PolicyEval, TrainedCheckpointRunsDeterministically) {
  const auto dir = test::scratch_dir();
  train_policy(pusht(), tiny_policy(), tiny_train(), first_demos(10), dir, false);
  EvalProtocol cfg   = pusht().protocol;
  cfg.test_episodes  = 2;
  cfg.train_episodes = 1;
  cfg.max_steps      = 20;
  nlohmann::json first;
  for (int threads : {1, 2}) {
    PolicyRunner policy(dir / "checkpoint.safetensors", 3, threads);
    EXPECT_EQ(policy.train_step(), 6);
    const auto r = evaluate(pusht(), cfg, policy);
    ASSERT_EQ(r.episodes.size(), 3u);
    for (const auto& e : r.episodes) {
      EXPECT_EQ(e.steps, 20);  // an untrained policy does not finish early
      EXPECT_GE(e.score, 0.0);
      EXPECT_LE(e.score, 1.0);
    }
    auto j = r.to_json();
    j.erase("seconds");
    if (threads == 1) first = j;
    else EXPECT_EQ(j, first);
  }
}

// The U-Net's FiLM split (models/cond_unet1d.h) samples the actions of the whole denoiser, to
// rounding: DDPM and DDIM, the same observations and seeds, over several calls.
TEST(PolicyEval, FilmSplitSamplesTheWholeDenoisersActions) {
  const auto dir = test::scratch_dir();
  train_policy(pusht(), tiny_policy(), tiny_train(), first_demos(10), dir, false);
  PolicyRunner split(dir / "checkpoint.safetensors", 3, 2), whole(dir / "checkpoint.safetensors", 3, 2, true, false);
  const TrainingData demo = first_demos(1);  // observations of its first 6 steps, 2 per env
  const auto         state = demo.fields.f32("state");
  std::vector<float> obs(state.begin(), state.begin() + 3 * 2 * 20);
  for (const char* sampler : {"ddpm", "ddim"}) {
    split.set_sampler(sampler, sampler == std::string("ddpm") ? 100 : 10);
    whole.set_sampler(sampler, sampler == std::string("ddpm") ? 100 : 10);
    for (std::uint64_t call = 0; call < 3; ++call) {
      std::vector<float> a(3 * 8 * 2), b(a.size());
      split.act(obs, a, 7, call);
      whole.act(obs, b, 7, call);
      for (std::size_t i = 0; i < a.size(); ++i) EXPECT_NEAR(a[i], b[i], 1e-3) << sampler << " call " << call << " value " << i;
      EXPECT_NE(a, std::vector<float>(a.size(), 0.0f));
    }
  }
}

// Replaying the first demonstrations' actions through the evaluator: the observation history it
// hands the policy is the recorded one, and each episode's score is the max reward of the
// recorded states (computed here from the recorded block poses with the reward function).
TEST(PolicyEval, ScriptedRolloutsScoreAsTheRecordedDemos) {
  const Demos&    d = demos();
  EvalProtocol    cfg = pusht().protocol;
  cfg.test_episodes  = 0;
  cfg.train_episodes = 6;
  const std::int64_t shortest = [&] {
    std::int64_t m = d.ends[0];
    for (int e = 1; e < 6; ++e) m = std::min(m, d.ends[static_cast<std::size_t>(e)] - d.ends[static_cast<std::size_t>(e - 1)]);
    return m;
  }();
  cfg.max_steps = static_cast<int>(shortest) - 1;  // every executed step has a recorded next state
  auto start = [&](int e) { return e == 0 ? std::int64_t{0} : d.ends[static_cast<std::size_t>(e - 1)]; };
  double worst_agent = 0;
  const ActionSource replay{2, 8, {"state"}, [&](const FieldBatch& h, std::span<float> actions, std::uint64_t call) {
    const auto obs = h.f32("state");
    for (int e = 0; e < 6; ++e) {
      const auto s0 = static_cast<std::size_t>(start(e));
      for (int k = 0; k < 2; ++k) {  // history = recorded steps 8c - 1 and 8c (the first repeated)
        const auto t = static_cast<std::size_t>(std::max<std::int64_t>(static_cast<std::int64_t>(call) * 8 - 1 + k, 0));
        for (int a = 0; a < 2; ++a)
          worst_agent = std::max(worst_agent, std::abs(double(obs[static_cast<std::size_t>((e * 2 + k) * 20 + 18 + a)]) -
                                                       d.state[(s0 + t) * 5 + static_cast<std::size_t>(a)]));
      }
      for (int k = 0; k < 8; ++k)
        for (int a = 0; a < 2; ++a) {
          const auto t = std::min<std::size_t>(call * 8 + static_cast<std::size_t>(k), static_cast<std::size_t>(shortest - 1));
          actions[static_cast<std::size_t>((e * 8 + k) * 2 + a)] = d.action[(s0 + t) * 2 + static_cast<std::size_t>(a)];
        }
    }
  }, /*bind=*/{}};
  const auto r = evaluate(pusht(), cfg, replay);
  EXPECT_LT(worst_agent, 1e-3);
  for (int e = 0; e < 6; ++e) {
    double want = 0;
    for (int t = 1; t <= cfg.max_steps; ++t) {
      const auto   row = static_cast<std::size_t>(start(e) + t) * 5;
      const double cov = envs::pusht::coverage({d.state[row + 2], d.state[row + 3], d.state[row + 4]});
      want             = std::max(want, std::clamp(cov / envs::pusht::kSuccessCover, 0.0, 1.0));
    }
    const auto& ep = r.episodes[static_cast<std::size_t>(e)];
    EXPECT_FALSE(ep.test);
    EXPECT_NEAR(ep.score, want, 1e-4) << "episode " << e;
    ASSERT_EQ(ep.maxima.size(), 1u);
    EXPECT_EQ(ep.maxima[0].first, "max_coverage");
    EXPECT_EQ(ep.success, want >= 1.0 && ep.maxima[0].second > envs::pusht::kSuccessCover);
  }
  EXPECT_NEAR(r.train_mean_score,
              (r.episodes[0].score + r.episodes[1].score + r.episodes[2].score + r.episodes[3].score +
               r.episodes[4].score + r.episodes[5].score) / 6, 1e-12);
}


// --- periodic evaluation ---------------------------------------------------------------------

TrainConfig tiny_train_with_eval() {
  TrainConfig c             = tiny_train();
  c.checkpoint_every        = 2;
  c.eval.every              = 3;
  c.eval.test_episodes      = 2;
  c.eval.train_episodes     = 1;
  c.eval.max_steps          = 16;
  c.eval.sampler            = "ddim";
  c.eval.inference_steps    = 2;
  return c;
}

std::vector<nlohmann::json> eval_lines(const fs::path& run) {
  std::vector<nlohmann::json> out;
  std::ifstream               in(run / "metrics.jsonl");
  std::string                 line;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line);
    if (!j.contains("eval")) continue;
    j["eval"].erase("seconds");
    out.push_back(j);
  }
  return out;
}

// The weights, AdamW moments and EMA of a checkpoint, without its metadata (the config differs
// when only the eval settings do).
std::map<std::string, std::vector<float>> tensors(const fs::path& p) {
  std::map<std::string, std::vector<float>> m;
  for (const auto& t : graph::read_safetensors(p).tensors) m[t.name].assign(t.data.begin(), t.data.end());
  return m;
}

TEST(PeriodicEval, KeepsEveryEvalCheckpointAndTheBestWithoutPerturbingTraining) {
  const auto dir  = test::scratch_dir();
  const auto data = first_demos(10);
  const auto tc   = tiny_train_with_eval();
  train_policy(pusht(), tiny_policy(), tc, data, dir / "with", false);
  auto plain             = tiny_train();
  plain.checkpoint_every = 2;
  train_policy(pusht(), tiny_policy(), plain, data, dir / "without", false);
  EXPECT_EQ(tensors(dir / "with/checkpoint.safetensors"), tensors(dir / "without/checkpoint.safetensors"));

  const auto evals = eval_lines(dir / "with");
  ASSERT_EQ(evals.size(), 2u);
  EXPECT_EQ(evals[0]["step"], 3);
  EXPECT_EQ(evals[1]["step"], 6);
  // Each line is the evaluation of the kept checkpoint, recomputed here on 1 thread (training used 2).
  std::int64_t best_step = -1;
  double       best      = -1;
  for (const auto& e : evals) {
    const auto step = e["step"].get<std::int64_t>();
    const auto ckpt = eval_checkpoint_path(dir / "with", step);
    ASSERT_TRUE(fs::exists(ckpt));
    auto again = evaluate_checkpoint(pusht(), ckpt, tc.eval, 1);
    again.erase("seconds");
    EXPECT_EQ(again, e["eval"]) << "step " << step;
    const double s = e["eval"]["test_mean_score"].get<double>();
    EXPECT_GE(s, 0.0);
    EXPECT_LE(s, 1.0);
    if (s > best) {
      best      = s;
      best_step = step;
    }
  }
  std::ifstream bj(dir / "with/best.json");
  EXPECT_EQ(nlohmann::json::parse(bj).at("step").get<std::int64_t>(), best_step);
  EXPECT_EQ(slurp(dir / "with/best.safetensors"), slurp(eval_checkpoint_path(dir / "with", best_step)));
  // The step-6 checkpoint is the final one.
  EXPECT_EQ(slurp(eval_checkpoint_path(dir / "with", 6)), slurp(dir / "with/checkpoint.safetensors"));
}

TEST(PeriodicEval, ResumeAcrossALostEvalIsBitIdentical) {
  const auto dir  = test::scratch_dir();
  const auto data = first_demos(10);
  const auto tc   = tiny_train_with_eval();
  train_policy(pusht(), tiny_policy(), tc, data, dir / "straight", false);
  // Killed during step 4 (checkpoint 2 on disk, eval 3 done): the resume restarts at 2 and redoes eval 3.
  struct Killed {};
  EXPECT_THROW(train_policy(pusht(), tiny_policy(), tc, data, dir / "resumed", false,
                            progress_hooks([](const TrainProgress& p) {
                              if (p.step == 4) throw Killed{};
                            })),
               Killed);
  ASSERT_EQ(eval_lines(dir / "resumed").size(), 1u);
  train_policy(pusht(), tiny_policy(), tc, data, dir / "resumed", true);
  EXPECT_EQ(slurp(dir / "straight/checkpoint.safetensors"), slurp(dir / "resumed/checkpoint.safetensors"));
  EXPECT_EQ(eval_lines(dir / "straight"), eval_lines(dir / "resumed"));
  EXPECT_EQ(slurp(dir / "straight/best.safetensors"), slurp(dir / "resumed/best.safetensors"));
  for (int step : {3, 6})
    EXPECT_EQ(slurp(eval_checkpoint_path(dir / "straight", step)), slurp(eval_checkpoint_path(dir / "resumed", step)));
}

}  // namespace
}  // namespace loom::runtime
