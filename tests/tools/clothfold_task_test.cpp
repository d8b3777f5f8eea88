// ClothFold through the generic learning runtime (issue 25, items 2 and 3, state regime): a tiny
// `loom demos` set trains with `loom train --task clothfold --regime state` (the tiny preset) and
// evaluates with `loom eval` on DMfD's protocol cut short, every episode on an evaluation variation
// of the dataset's set; the same bits at 1 and 2 threads; a run killed after a checkpoint and
// resumed equals the uninterrupted run; a dataset without the regime's field is a one-line error.
// Datasets of 8 demos of 10 steps without images or particles keep each test to seconds.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>

#include "envs/batch_env.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_variations.h"
#include "envs/dataset/hdf5_dataset.h"
#include "runtime/task/task.h"
#include "runtime/train/run_config.h"
#include "runtime/train/trainer.h"
#include "tests/test_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

// 8 demos (one training variation) of 10 steps (a 16-step window needs 8 steps and its padding)
// from a set of 20 ids: training ids [0, 16), evaluation ids [16, 20). Made once per test (each
// test is a process of its own), in a directory of its process.
fs::path tiny_demos() {
  static const fs::path file = [] {
    const fs::path dir = fs::path(LOOM_TEST_TMP) / ("clothfold_demos_" + std::to_string(::getpid()));
    fs::remove_all(dir);
    fs::create_directories(dir);
    const fs::path out = dir / "d8.h5";
    const auto r = run_loom({"demos", "--task", "clothfold", "--episodes", "8", "--horizon", "10", "--images", "0",
                             "--particles", "none", "--variations", "20", "--seed", "3", "--envs", "1", "--out",
                             out.string()});
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return out;
  }();
  return file;
}

nlohmann::json read_json(const fs::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

std::vector<std::string> train_args(const fs::path& out, int threads) {
  return {"train", "--task", "clothfold", "--regime", "state", "--config", "tiny", "--dataset", tiny_demos().string(),
          "--demos", "8", "--threads", std::to_string(threads), "--out", out.string()};
}

std::vector<std::string> eval_args(const fs::path& run, const fs::path& out, int threads) {
  return {"eval", "--task", "clothfold", "--checkpoint", (run / "checkpoint.safetensors").string(), "--seeds", "100,201",
          "--episodes-per-seed", "2", "--max-steps", "3", "--threads", std::to_string(threads), "--out", out.string()};
}

// The state regime trains on obs/key_point (18) and 8-D actions with DP's timing and the
// transformer by default; the run records the dataset's split; the evaluation runs 2 seeds x 2
// episodes, each on an evaluation id (never a training id), scored by its final normalized
// performance, with DMfD's summary.
TEST(ClothFoldTask, StateRegimeTrainsAndEvaluatesOnEvaluationVariations) {
  const fs::path dir = test::scratch_dir();
  const auto     t   = run_loom(train_args(dir / "run", 2));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto cfg = read_json(dir / "run/config.json");
  EXPECT_EQ(cfg["task"], "clothfold");
  EXPECT_EQ(cfg["policy"]["backbone"], "transformer");
  EXPECT_EQ(cfg["policy"]["obs_dim"], 18);
  EXPECT_EQ(cfg["policy"]["action_dim"], 8);
  EXPECT_EQ(cfg["policy"]["n_obs_steps"], 2);
  EXPECT_EQ(cfg["policy"]["horizon"], 16);
  EXPECT_EQ(cfg["policy"]["n_action_steps"], 8);
  EXPECT_EQ(cfg["normalizer"]["state"]["scale"].size(), 18u);
  EXPECT_EQ(cfg["normalizer"]["action"]["scale"].size(), 8u);
  EXPECT_EQ(cfg["task_record"]["eval_ids"], nlohmann::json::array({16, 20}));
  EXPECT_EQ(cfg["task_record"]["train_ids_used"], nlohmann::json::array({0, 1}));
  EXPECT_EQ(cfg["task_record"]["variation_seed"], 3);

  const auto e = run_loom(eval_args(dir / "run", dir / "eval", 2));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  EXPECT_NE(e.out.find("test  score mean"), std::string::npos) << e.out;
  const auto r = read_json(dir / "eval/eval.json");
  ASSERT_EQ(r["episodes"].size(), 4u);
  const std::vector<std::uint64_t> groups = {100, 100, 201, 201};
  for (std::size_t i = 0; i < 4; ++i) {
    const auto& ep = r["episodes"][i];
    EXPECT_EQ(ep["split"], "test");
    EXPECT_EQ(ep["group_seed"], groups[i]);
    EXPECT_EQ(ep["group_episode"], static_cast<int>(i % 2));
    EXPECT_EQ(ep["seed"], envs::episode_seed(groups[i], i % 2));
    const double v = ep["variation"].get<double>();
    EXPECT_GE(v, 16.0) << "episode " << i << " starts training id " << v;
    EXPECT_LT(v, 20.0);
    EXPECT_EQ(ep["steps"], 3);
    EXPECT_GE(ep["max_normalized_performance"].get<double>(), ep["score"].get<double>() - 1e-9);
  }
  EXPECT_EQ(r["test_score"]["episodes"], 4);
  EXPECT_EQ(r["settings"]["seeds"], nlohmann::json::array({100, 201}));
  EXPECT_EQ(r["settings"]["test_episodes"], 4);
  EXPECT_EQ(r["settings"]["train_episodes"], 0);
}

// Training and evaluation give the same bits at 1 and 2 threads.
TEST(ClothFoldTask, SameBitsAtOneAndTwoThreads) {
  const fs::path dir = test::scratch_dir();
  for (int threads : {1, 2}) {
    const auto out = dir / ("t" + std::to_string(threads));
    const auto t   = run_loom(train_args(out / "run", threads));
    ASSERT_EQ(t.exit_code, 0) << t.err;
    const auto e = run_loom(eval_args(out / "run", out / "eval", threads));
    ASSERT_EQ(e.exit_code, 0) << e.err;
  }
  EXPECT_EQ(test::slurp(dir / "t1/run/checkpoint.safetensors"), test::slurp(dir / "t2/run/checkpoint.safetensors"));
  auto a = read_json(dir / "t1/eval/eval.json"), b = read_json(dir / "t2/eval/eval.json");
  for (const char* k : {"seconds", "checkpoint"}) {  // the run directories differ, nothing else
    a.erase(k);
    b.erase(k);
  }
  EXPECT_EQ(a, b);
}

// A run killed after its first checkpoint (step 2 of 4) and resumed ends with the uninterrupted
// run's checkpoint, byte for byte.
TEST(ClothFoldTask, ResumeAfterAPartialRunEqualsTheUninterruptedRun) {
  const fs::path      dir  = test::scratch_dir();
  const runtime::Task task = runtime::task_for_dataset("clothfold", tiny_demos());
  auto [policy, train]     = runtime::resolve_train_config("tiny", "state", "", {}, task.presets);
  train.threads            = 2;
  const auto reader        = envs::DatasetReader::open(tiny_demos());
  const auto data          = runtime::load_training_data(task, tiny_demos(), reader.demos(), policy);
  runtime::train_policy(task, policy, train, data, dir / "straight", false);
  struct Killed {};
  EXPECT_THROW(runtime::train_policy(task, policy, train, data, dir / "cut", false,
                                     runtime::progress_hooks([](const runtime::TrainProgress& p) {
                                       if (p.step == 3) throw Killed{};
                                     })),
               Killed);
  ASSERT_TRUE(fs::exists(dir / "cut/checkpoint.safetensors"));
  EXPECT_NE(test::slurp(dir / "cut/checkpoint.safetensors"), test::slurp(dir / "straight/checkpoint.safetensors"));
  runtime::train_policy(task, policy, train, data, dir / "cut", true);
  EXPECT_EQ(test::slurp(dir / "cut/checkpoint.safetensors"), test::slurp(dir / "straight/checkpoint.safetensors"));
}

// The evaluation's env rebuilds the dataset's own cloth for an id (variation_ids with the
// dataset's variation seed): training id 0 reset that way starts where demo 0 starts.
TEST(ClothFoldTask, VariationIdsRebuildTheDatasetsCloth) {
  const auto reader = envs::DatasetReader::open(tiny_demos());
  const auto demo   = reader.read_demo(reader.demos()[0]);
  const auto kp     = demo.at("obs/key_point").f32();  // row 0: the state after the demo's reset
  const auto rec    = runtime::task("clothfold").record_of(reader.info(), tiny_demos().string());
  auto       cfg    = config::from_json<envs::cloth::ClothFoldConfig>(rec["env"], "env");
  cfg.variation_seed     = rec["variation_seed"].get<std::uint64_t>();
  cfg.variation_ids      = {0, 16};
  cfg.variation_by_index = true;
  envs::Batch<envs::cloth::ClothFold> batch(cfg, 1);
  const std::uint64_t                 seed = 0;
  batch.reset_range(0, 1, std::span(&seed, 1));
  const auto env_kp = batch.buffers().field<float>("key_point");
  ASSERT_EQ(env_kp.size(), 18u);
  for (std::size_t k = 0; k < 18; ++k) EXPECT_EQ(env_kp[k], kp[k]) << "key-point value " << k;
  EXPECT_EQ(batch.buffers().field<float>("variation")[0], 0.0f);
}

// `loom eval --expert`: the scripted expert of the dataset on the protocol's episodes. Each
// episode's score is what the expert reaches when driven by hand on an env built from the record
// (the evaluation ids, the episode's env seed); every episode starts an evaluation variation.
TEST(ClothFoldTask, ExpertEvaluationIsTheExpertDrivenByHandOnTheSameEpisodes) {
  const fs::path dir = test::scratch_dir();
  const auto     r   = run_loom({"eval", "--task", "clothfold", "--expert", "--dataset", tiny_demos().string(), "--seeds",
                                 "100,201", "--episodes-per-seed", "2", "--max-steps", "10", "--quiet", "--out", dir.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(test::slurp(dir / "eval.json"));
  EXPECT_EQ(j.at("expert"), "gentle");
  ASSERT_EQ(j.at("episodes").size(), 4u);

  const auto reader = envs::DatasetReader::open(tiny_demos());
  const auto rec    = runtime::task("clothfold").record_of(reader.info(), tiny_demos().string());
  auto       cfg    = config::from_json<envs::cloth::ClothFoldConfig>(rec["env"], "env");
  cfg.horizon        = 10;
  cfg.variation_seed = rec["variation_seed"].get<std::uint64_t>();
  cfg.variation_ids  = {16, 20};
  cfg.variation_by_index = false;  // the id drawn from the env seed, as evaluation resets do
  for (const auto& e : j.at("episodes")) {
    envs::Batch<envs::cloth::ClothFold> batch(cfg, 1);
    const std::uint64_t                 seed = e.at("seed").get<std::uint64_t>();
    batch.reset_range(0, 1, std::span(&seed, 1));
    envs::cloth::ClothFoldExpert expert(config::from_json<envs::cloth::ClothExpertConfig>(rec.at("expert"), "expert"));
    expert.reset(batch.env(0));
    std::vector<float> a(8);
    for (int t = 0; t < 10; ++t) {
      expert.act(batch.env(0), a);
      batch.step_range(0, 1, a);
    }
    EXPECT_EQ(e.at("score").get<double>(), static_cast<double>(batch.buffers().field<float>("normalized_performance")[0]))
        << "seed " << seed;
    const double v = e.at("variation").get<double>();
    EXPECT_TRUE(v >= 16 && v < 20) << v;
  }

  // Without a dataset, or with a sampler: one-line errors naming the flag.
  const auto no_data = run_loom({"eval", "--task", "clothfold", "--expert"});
  EXPECT_EQ(no_data.exit_code, 1);
  EXPECT_NE(no_data.err.find("--expert needs --dataset"), std::string::npos) << no_data.err;
  const auto sampler = run_loom({"eval", "--task", "clothfold", "--expert", "--dataset", tiny_demos().string(), "--sampler", "ddim"});
  EXPECT_EQ(sampler.exit_code, 1);
  EXPECT_NE(sampler.err.find("--sampler"), std::string::npos) << sampler.err;
}

// A dataset without the field the state regime reads: one line naming the file and the field.
TEST(ClothFoldTask, DatasetWithoutKeyPointsIsAOneLineErrorNamingFileAndField) {
  const fs::path dir    = test::scratch_dir();
  const auto     reader = envs::DatasetReader::open(tiny_demos());
  const fs::path file   = dir / "no_key_point.h5";
  envs::write_dataset(file, reader.info(), {}, [&](envs::DatasetWriter& w) {
    for (const auto& d : reader.demos()) {
      auto ep = reader.read_demo(d);
      ep.arrays.erase("obs/key_point");
      w.add_demo(ep);
    }
  });
  const auto r = run_loom({"train", "--task", "clothfold", "--regime", "state", "--config", "tiny", "--dataset",
                           file.string(), "--out", (dir / "run").string()});
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find(file.string()), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("obs/key_point"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
}

}  // namespace
}  // namespace loom
