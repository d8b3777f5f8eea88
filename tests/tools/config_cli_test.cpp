// --config PRESET plus --set on the CLI: the override reaches training and the run's config.json,
// and a bad key fails with a one-line error naming it.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <fstream>
#include <sstream>

#include "envs/dataset/hdf5_dataset.h"
#include "tests/test_util.h"
#include "tests/tools/train_cli_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

TEST(ConfigCli, PresetPlusSetTrainsThatManySteps) {
  const fs::path dir = test::scratch_dir() / "run";
  const auto     r   = run_loom({"train", "--config", "pusht/state_unet_cpu", "--set", "train.steps=3", "--set",
                                 "train.batch_size=8", "--set", "policy.unet.down_dims=[16,32,64]", "--set",
                                 "policy.unet.step_embed_dim=32", "--dataset", test::pusht_dataset_h5().string(),
                                 "--demos", "10", "--out", dir.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto cfg = nlohmann::json::parse(test::slurp(dir / "config.json"));
  EXPECT_EQ(cfg["train"]["steps"], 3);
  EXPECT_EQ(cfg["train"]["batch_size"], 8);
  EXPECT_EQ(cfg["policy"]["unet"]["down_dims"], nlohmann::json({16, 32, 64}));
  EXPECT_EQ(cfg["train"]["lr"], 1e-4);  // the rest is the preset's
  int last = 0;
  std::istringstream metrics(test::slurp(dir / "metrics.jsonl"));
  for (std::string line; std::getline(metrics, line);) {
    const auto m = nlohmann::json::parse(line);
    if (m.contains("step")) last = m["step"].get<int>();
  }
  EXPECT_EQ(last, 3);

  // loom eval: settings from a file, then --set, then the flags given; eval.json records them
  const fs::path ecfg = dir / "eval_settings.json";
  {
    std::ofstream f(ecfg);
    f << R"({"sampler": "ddim", "inference_steps": 2, "max_steps": 50, "train_episodes": 0})";
  }
  const fs::path eout = dir / "eval";
  const auto     e    = run_loom({"eval", "--checkpoint", (dir / "checkpoint.safetensors").string(), "--config", ecfg.string(),
                                  "--set", "max_steps=4", "--test-episodes", "1", "--out", eout.string(), "--quiet"});
  ASSERT_EQ(e.exit_code, 0) << e.err;
  const auto ej = nlohmann::json::parse(test::slurp(eout / "eval.json"));
  EXPECT_EQ(ej["settings"]["max_steps"], 4);
  EXPECT_EQ(ej["settings"]["test_episodes"], 1);
  EXPECT_EQ(ej["settings"]["train_episodes"], 0);
  EXPECT_EQ(ej["sampler"], "ddim");
  EXPECT_EQ(ej["inference_steps"], 2);
  const auto bad = run_loom({"eval", "--checkpoint", (dir / "checkpoint.safetensors").string(), "--set", "max_step=4"});
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_NE(bad.err.find("--set max_step=4: unknown key 'max_step'"), std::string::npos) << bad.err;
}

TEST(ConfigCli, UnknownSetKeyIsAOneLineError) {
  const auto r = run_loom({"train", "--config", "cpu", "--set", "train.stepz=3", "--dataset",
                           test::pusht_dataset_h5().string(), "--out", (test::scratch_dir() / "bad").string()});
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.err.find("--set train.stepz=3: unknown key 'train.stepz'"), std::string::npos) << r.err;
  const auto e = run_loom({"env", "clothfold", "--config", "softgym", "--set", "env.physics.bend=1", "--out",
                           (test::scratch_dir() / "c.csv").string()});
  EXPECT_NE(e.exit_code, 0);
  EXPECT_NE(e.err.find("unknown key 'env.physics.bend'"), std::string::npos) << e.err;
}

TEST(ConfigCli, DemosRecordTheResolvedClothConfig) {
  const fs::path out = test::scratch_dir() / "demos.h5";
  const auto     r   = run_loom({"demos", "--task", "clothfold", "--config", "cpu", "--set", "env.physics.bend_k=0.2", "--set",
                                 "expert.lift_speed=1", "--episodes", "1", "--variations", "2", "--horizon", "2", "--out",
                                 out.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto src = nlohmann::json::parse(envs::DatasetReader::open(out).info().source);
  EXPECT_EQ(src["config"]["env"]["physics"]["bend_k"], 0.2);
  EXPECT_EQ(src["config"]["env"]["horizon"], 2);  // as used (--horizon)
  EXPECT_EQ(src["config"]["expert"]["lift_speed"], 1.0);
  EXPECT_EQ(src["lift_speed"], 1.0);
}

}  // namespace
}  // namespace loom
