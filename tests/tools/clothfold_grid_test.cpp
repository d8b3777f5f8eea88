// ClothFold's richer privileged input (issue 25, item 2's option): `loom demos --particle-grid K`
// stores obs/particle_grid [L, 3 K K], a K x K subsample of the cloth whose corners are the cloth's
// corners, and a privileged policy fuses it as its state (policy.state_input = "particle_grid",
// the preset clothfold/train/privileged_grid_transformer_<size>). Checked: the grid in the
// dataset against the key points and the full particles for several cloth sizes; the grid policy
// trains a few steps and evaluates (without the env computing a grid), the same bytes at 1 and 2
// threads; a state policy on the grid evaluates with the env's own grid; one-line errors for a
// dataset without the grid, a grid of another K, an unknown state input and K out of range. Sets
// of 3-8 demos of 10 steps keep each test to seconds.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "envs/cloth/cloth_fold.h"
#include "envs/dataset/hdf5_dataset.h"
#include "tests/test_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

constexpr const char* kTinyGrid = "clothfold/train/privileged_grid_transformer_tiny";  // K = 8: obs_dim 192

// A tiny `loom demos` set (10 steps per demo, ids of a 20-id set) made once per process and
// argument list: `name` and the extra flags.
fs::path demos(const std::string& name, const std::vector<std::string>& more) {
  static std::map<std::string, fs::path> made;
  if (made.count(name)) return made[name];
  const fs::path dir = fs::path(LOOM_TEST_TMP) / ("clothfold_grid_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const fs::path out = dir / (name + ".h5");
  fs::remove(out);
  std::vector<std::string> a = {"demos", "--task", "clothfold", "--horizon", "10", "--variations", "20", "--seed", "3",
                                "--envs", "1", "--out", out.string()};
  a.insert(a.end(), more.begin(), more.end());
  const auto r = run_loom(a);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return made[name] = out;
}
// 8 demos of one variation with 32x32 images and an 8 x 8 grid (the tiny grid preset's K).
fs::path grid_demos() {
  return demos("grid8", {"--episodes", "8", "--images", "32", "--particles", "none", "--particle-grid", "8"});
}

nlohmann::json read_json(const fs::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

std::vector<std::string> train_args(const fs::path& data, const fs::path& out, int threads,
                                    const std::vector<std::string>& more = {}) {
  std::vector<std::string> a = {"train", "--task", "clothfold", "--regime", "privileged", "--config", kTinyGrid,
                                "--dataset", data.string(), "--threads", std::to_string(threads), "--out", out.string()};
  a.insert(a.end(), more.begin(), more.end());
  return a;
}

std::vector<std::string> eval_args(const fs::path& run, const fs::path& out, int threads) {
  return {"eval", "--task", "clothfold", "--checkpoint", (run / "checkpoint.safetensors").string(), "--seeds", "100,201",
          "--episodes-per-seed", "2", "--max-steps", "3", "--threads", std::to_string(threads), "--out", out.string()};
}

void expect_one_line_error(const test::CommandResult& r, const std::vector<std::string>& parts) {
  EXPECT_EQ(r.exit_code, 1) << r.err;
  for (const auto& p : parts) EXPECT_NE(r.err.find(p), std::string::npos) << "'" << p << "' not in: " << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
}

// 3 demos on 3 training variations (cloths of different sizes), with every particle and a 5 x 5
// grid: each row's grid is the particles at particle_grid_indices of that demo's cloth dims, and
// its 4 corners are the key points' 4 corners (key point order: 0, dimx (dimy - 1), dimx - 1, last).
TEST(ClothFoldGrid, DemosGridIsTheClothsSubsampleWithItsCornersForEachClothSize) {
  const fs::path file   = demos("grid5_all", {"--episodes", "3", "--per-variation", "1", "--images", "0", "--particles",
                                              "all", "--particle-grid", "5"});
  const auto     reader = envs::DatasetReader::open(file);
  ASSERT_EQ(reader.demos().size(), 3u);
  std::vector<std::pair<int, int>> sizes;
  for (const auto& name : reader.demos()) {
    const auto ep   = reader.read_demo(name);
    const auto grid = ep.at("obs/particle_grid");
    ASSERT_EQ(grid.shape(), (std::vector<std::int64_t>{10, 75})) << name;
    const auto g    = grid.f32();
    const auto kp   = ep.at("obs/key_point").f32();
    const auto part = ep.at("obs/particles").f32();
    const auto dims = ep.at("obs/cloth_dims").f32();
    const std::size_t pn = part.size() / 10;
    const int dx = static_cast<int>(dims[0]), dy = static_cast<int>(dims[1]);
    sizes.emplace_back(dx, dy);
    const auto idx = envs::cloth::particle_grid_indices(dx, dy, 5);
    for (std::size_t t = 0; t < 10; ++t) {
      for (std::size_t q = 0; q < 25; ++q)
        for (std::size_t d = 0; d < 3; ++d)
          ASSERT_EQ(g[t * 75 + 3 * q + d], part[t * pn + 3 * static_cast<std::size_t>(idx[q]) + d]) << name << " row " << t;
      const std::array<std::size_t, 4> corner = {0, 20, 4, 24};  // grid indices of key points 0..3
      for (std::size_t c = 0; c < 4; ++c)
        for (std::size_t d = 0; d < 3; ++d) ASSERT_EQ(g[t * 75 + 3 * corner[c] + d], kp[t * 18 + 3 * c + d]) << name;
    }
  }
  std::sort(sizes.begin(), sizes.end());
  EXPECT_GE(std::unique(sizes.begin(), sizes.end()) - sizes.begin(), 2) << "the test needs cloths of different sizes";
  const auto args = nlohmann::json::parse(reader.info().env_args);
  EXPECT_EQ(args["particle_grid"], 5);
  EXPECT_EQ(nlohmann::json::parse(reader.info().source)["config"]["env"]["particle_grid"], 5);
}

// The grid policy: the fused state is the 192-value grid (its own limits normalizer), the run
// records the demos' K; it evaluates on DMfD's protocol cut short with the state absent, so the
// env is never asked for a grid.
TEST(ClothFoldGrid, PrivilegedGridPolicyTrainsAndEvaluates) {
  const fs::path dir = test::scratch_dir();
  const auto     t   = run_loom(train_args(grid_demos(), dir / "run", 2));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto cfg = read_json(dir / "run/config.json");
  EXPECT_EQ(cfg["policy"]["regime"], "privileged");
  EXPECT_EQ(cfg["policy"]["state_input"], "particle_grid");
  EXPECT_EQ(cfg["policy"]["obs_dim"], 192);
  EXPECT_EQ(cfg["normalizer"]["state"]["scale"].size(), 192u);
  EXPECT_EQ(cfg["normalizer"]["agent_pos"]["scale"].size(), 6u);
  EXPECT_EQ(cfg["task_record"]["env"]["particle_grid"], 8);
  EXPECT_EQ(cfg["train"]["steps"], 4);

  const auto e = run_loom(eval_args(dir / "run", dir / "eval", 2));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  const auto r = read_json(dir / "eval/eval.json");
  ASSERT_EQ(r["episodes"].size(), 4u);
  for (const auto& ep : r["episodes"]) {
    EXPECT_EQ(ep["steps"], 3);
    EXPECT_GE(ep["variation"].get<double>(), 16.0);
    EXPECT_TRUE(std::isfinite(ep["score"].get<double>()));
  }
}

// The default presets are untouched by the option: their runs record no state_input and fuse
// the 18 key points (the byte-level check is common_config_test's golden presets); two --set
// assignments switch the same preset to the grid.
TEST(ClothFoldGrid, DefaultPresetFusesTheKeyPointsAndTwoSetsSwitchItToTheGrid) {
  const fs::path dir  = test::scratch_dir();
  auto           args = [&](const fs::path& out, const std::vector<std::string>& sets) {
    std::vector<std::string> a = {"train", "--task", "clothfold", "--regime", "privileged", "--config", "tiny",
                                  "--dataset", grid_demos().string(), "--steps", "1", "--out", out.string()};
    a.insert(a.end(), sets.begin(), sets.end());
    return a;
  };
  const auto t = run_loom(args(dir / "kp", {}));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto kp = read_json(dir / "kp/config.json");
  EXPECT_FALSE(kp["policy"].contains("state_input"));
  EXPECT_EQ(kp["normalizer"]["state"]["scale"].size(), 18u);

  const auto g = run_loom(args(dir / "grid", {"--set", "policy.state_input=particle_grid", "--set", "policy.obs_dim=192"}));
  ASSERT_EQ(g.exit_code, 0) << g.err;
  const auto grid = read_json(dir / "grid/config.json");
  EXPECT_EQ(grid["policy"]["state_input"], "particle_grid");
  EXPECT_EQ(grid["normalizer"]["state"]["scale"].size(), 192u);
}

// Demos with a grid (at 1 and 2 threads, 1 and 2 envs), training (checkpoint) and evaluation
// (eval.json) of the grid policy give the same bytes at 1 and 2 threads.
TEST(ClothFoldGrid, SameBitsAtOneAndTwoThreads) {
  const fs::path dir = test::scratch_dir();
  for (const auto& [t, envs] : std::vector<std::pair<std::string, std::string>>{{"1", "2"}, {"2", "2"}, {"2", "1"}}) {
    const auto r = run_loom({"--threads", t, "demos", "--task", "clothfold", "--episodes", "3", "--per-variation", "1",
                             "--variations", "5", "--seed", "5", "--images", "0", "--particles", "none", "--particle-grid",
                             "6", "--envs", envs, "--horizon", "3", "--action-noise", "0.1", "--out",
                             (dir / ("d" + t + envs + ".h5")).string()});
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  const std::string d12 = test::slurp(dir / "d12.h5");
  EXPECT_FALSE(d12.empty());
  EXPECT_TRUE(d12 == test::slurp(dir / "d22.h5")) << "demo files differ between 1 and 2 threads";
  EXPECT_TRUE(d12 == test::slurp(dir / "d21.h5")) << "demo files differ between 1 and 2 envs";
  EXPECT_EQ(envs::DatasetReader::open(dir / "d12.h5").read_demo("demo_0").at("obs/particle_grid").shape(),
            (std::vector<std::int64_t>{3, 108}));

  for (int threads : {1, 2}) {
    const auto out = dir / ("t" + std::to_string(threads));
    const auto t   = run_loom(train_args(grid_demos(), out / "run", threads));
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

// A state policy on the grid observes it at test time: the env computes it with the demos' K.
TEST(ClothFoldGrid, StatePolicyOnTheGridEvaluatesWithTheEnvsGrid) {
  const fs::path dir = test::scratch_dir();
  auto           a   = train_args(grid_demos(), dir / "run", 2, {"--set", "policy.regime=state"});
  a[4]               = "state";  // --regime
  const auto t       = run_loom(a);
  ASSERT_EQ(t.exit_code, 0) << t.err;
  EXPECT_EQ(read_json(dir / "run/config.json")["policy"]["regime"], "state");
  const auto e = run_loom(eval_args(dir / "run", dir / "eval", 2));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  EXPECT_EQ(read_json(dir / "eval/eval.json")["episodes"].size(), 4u);
}

// Demos without the grid, demos with another K, and a state input the task lacks: one line
// naming the file and the field, the file and the width, the config key.
TEST(ClothFoldGrid, MissingOrMismatchedGridIsAOneLineErrorNamingFileAndField) {
  const fs::path dir     = test::scratch_dir();
  const fs::path no_grid = demos("no_grid", {"--episodes", "8", "--images", "32", "--particles", "none"});
  expect_one_line_error(run_loom(train_args(no_grid, dir / "a", 2)), {no_grid.string(), "obs/particle_grid"});
  EXPECT_FALSE(fs::exists(dir / "a/checkpoint.safetensors"));

  const fs::path grid4 = demos("grid4", {"--episodes", "8", "--images", "32", "--particles", "none", "--particle-grid", "4"});
  expect_one_line_error(run_loom(train_args(grid4, dir / "b", 2)),
                        {grid4.string(), "obs/particle_grid", "48 values", "policy.obs_dim is 192"});
  // the same demos with the matching width train
  const auto ok = run_loom(train_args(grid4, dir / "c", 2, {"--set", "policy.obs_dim=48", "--steps", "1"}));
  EXPECT_EQ(ok.exit_code, 0) << ok.err;

  expect_one_line_error(run_loom(train_args(grid_demos(), dir / "d", 2, {"--set", "policy.state_input=particles"})),
                        {"policy.state_input", "'particles'", "particle_grid"});
}

// --particle-grid out of [2, the smallest cloth's side] (16 at cpu): one line naming the flag.
TEST(ClothFoldGrid, GridSideOutOfRangeIsAOneLineErrorNamingTheFlag) {
  const fs::path dir = test::scratch_dir();
  for (const char* k : {"1", "17"}) {
    const auto r = run_loom({"demos", "--task", "clothfold", "--episodes", "1", "--horizon", "2", "--variations", "20",
                             "--particle-grid", k, "--out", (dir / "d.h5").string()});
    expect_one_line_error(r, {"--particle-grid", "[2, 16]"});
    EXPECT_FALSE(fs::exists(dir / "d.h5"));
  }
}

}  // namespace
}  // namespace loom
