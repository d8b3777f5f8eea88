// `loom train --backbone transformer` through the CLI: the cpu preset resolves to the transformer
// with DP's optimizer and writes it into config.json, the run evaluates with `loom eval`, and a
// config file whose backbone disagrees with --backbone is refused with both named.
#include <gtest/gtest.h>

#include <fstream>

#include "tests/test_util.h"
#include "tests/tools/train_cli_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

TEST(TrainCli, BackboneTransformerPresetTrainsAndEvaluates) {
  const fs::path dir = test::scratch_dir();
  const auto     r   = run_loom({"train", "--regime", "state", "--backbone", "transformer", "--config", "cpu", "--dataset",
                                 test::pusht_dataset_h5().string(), "--demos", "2", "--steps", "2", "--batch", "8",
                                 "--out", (dir / "run").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::ifstream  in(dir / "run/config.json");
  nlohmann::json c = nlohmann::json::parse(in);
  EXPECT_EQ(c["policy"]["backbone"], "transformer");
  EXPECT_EQ(c["policy"]["transformer"]["n_layer"], 4);
  EXPECT_EQ(c["policy"]["transformer"]["n_emb"], 128);
  EXPECT_FALSE(c["policy"].contains("unet"));
  EXPECT_EQ(c["train"]["beta1"], 0.9);
  EXPECT_EQ(c["train"]["beta2"], 0.95);
  EXPECT_EQ(c["train"]["weight_decay"], 0.1);
  EXPECT_EQ(c["train"]["warmup_steps"], 1000);

  const auto e = run_loom({"eval", "--checkpoint", (dir / "run/checkpoint.safetensors").string(), "--test-episodes", "2",
                           "--train-episodes", "0", "--max-steps", "16", "--sampler", "ddim", "--inference-steps", "2",
                           "--out", (dir / "eval").string(), "--quiet"});
  ASSERT_EQ(e.exit_code, 0) << e.err;
  EXPECT_TRUE(fs::exists(dir / "eval/eval.json"));

  // A unet config file with --backbone transformer: refused, naming the flag, the file and its backbone.
  const fs::path tiny = test::write_tiny_config(dir, 2);
  const auto     bad  = run_loom({"train", "--backbone", "transformer", "--config", tiny.string(), "--dataset",
                                  test::pusht_dataset_h5().string(), "--demos", "2", "--out", (dir / "bad").string()});
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_NE(bad.err.find("--backbone transformer but the config " + tiny.string() + " has backbone \"unet\""),
            std::string::npos)
      << bad.err;
}

}  // namespace
}  // namespace loom
