#include "tests/tools/train_cli_util.h"

#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "common/error.h"
#include "common/shared_data.h"
#include "tests/test_util.h"

namespace loom::test {

std::filesystem::path pusht_dataset_h5() {
  const auto dir = std::filesystem::path(LOOM_TEST_TMP) / "pusht_dataset";
  const auto h5  = dir / "pusht.h5";
  if (std::filesystem::exists(h5)) return h5;
  std::filesystem::create_directories(dir);
  const auto zarr = shared_path("data/pusht/pusht_cchi_v7_replay.zarr");
  const auto r    = run_loom({"import", zarr.string(), "--out", h5.string()});
  if (r.exit_code != 0) fail("loom import for the tests failed: {}", r.err);
  return h5;
}

std::filesystem::path write_tiny_config(const std::filesystem::path& dir, int steps) {
  const nlohmann::json cfg = {
      {"policy", {{"unet", {{"down_dims", {16, 32, 64}}, {"step_embed_dim", 32}}}, {"sampler", "ddim"},
                  {"num_inference_steps", 4}}},
      {"train", {{"batch_size", 8}, {"steps", steps}, {"warmup_steps", 10}, {"checkpoint_every", 5},
                 {"log_every", 5}}}};
  const auto p = dir / "tiny.json";
  std::ofstream(p) << cfg.dump(2);
  return p;
}

std::vector<nlohmann::json> read_metrics(const std::filesystem::path& run) {
  std::vector<nlohmann::json> lines;
  std::ifstream               in(run / "metrics.jsonl");
  std::string                 line;
  while (std::getline(in, line)) lines.push_back(nlohmann::json::parse(line));
  return lines;
}

}  // namespace loom::test
