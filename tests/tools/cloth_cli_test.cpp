// `loom cloth`: the per-step CSV, and an independent recomputation of the metric (seed equations 1
// and 2) from the dumped particle positions.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <iterator>

#include "envs/dataset/hdf5_dataset.h"
#include "tests/test_util.h"

namespace loom {
namespace {

std::vector<std::vector<double>> read_csv(const std::filesystem::path& p) {
  std::ifstream                    in(p);
  std::string                      line;
  std::vector<std::vector<double>> rows;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::vector<double> row;
    std::stringstream   ss(line);
    std::string         cell;
    while (std::getline(ss, cell, ',')) row.push_back(std::stod(cell));
    rows.push_back(row);
  }
  return rows;
}

TEST(ClothCli, MetricRecomputedFromDumpedPositions) {
  const auto dir = test::scratch_dir();
  const auto r   = test::run_loom({"cloth", "--seed", "4", "--steps", "2", "--policy", "random", "--out",
                                   (dir / "o.csv").string(), "--dump", (dir / "d.csv").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto out  = read_csv(dir / "o.csv");
  const auto dump = read_csv(dir / "d.csv");
  ASSERT_EQ(out.size(), 2u);
  // positions per step, keyed by (row, col)
  std::map<int, std::map<std::pair<int, int>, std::array<double, 3>>> pos;
  int dimx = 0, dimy = 0;
  for (const auto& d : dump) {
    pos[static_cast<int>(d[0])][{static_cast<int>(d[1]), static_cast<int>(d[2])}] = {d[3], d[4], d[5]};
    dimy = std::max(dimy, static_cast<int>(d[1]) + 1);
    dimx = std::max(dimx, static_cast<int>(d[2]) + 1);
  }
  auto dist = [](const std::array<double, 3>& a, const std::array<double, 3>& b) {
    return std::sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
  };
  auto perf = [&](int step) {  // equation 1, against the step-0 (reset) positions
    double pair = 0, fix = 0;
    int    m    = 0;
    for (int row = 0; row < dimy; ++row)
      for (int j = 0; j < dimx / 2; ++j, ++m) {
        pair += dist(pos[step][{row, j}], pos[step][{row, dimx - 1 - j}]);
        fix += dist(pos[step][{row, dimx - 1 - j}], pos[0][{row, dimx - 1 - j}]);
      }
    return -pair / m - 1.2 * fix / m;
  };
  const double p0 = perf(0);
  for (int t = 1; t <= 2; ++t) {
    const double p = perf(t);
    EXPECT_NEAR(out[static_cast<std::size_t>(t - 1)][2], p, 1e-6);
    EXPECT_NEAR(out[static_cast<std::size_t>(t - 1)][1], (p - p0) / -p0, 1e-5);  // equation 2
    EXPECT_EQ(out[static_cast<std::size_t>(t - 1)][4], 0.0);  // no failure
  }
}

// `loom env clothfold --dump x.h5`: the metric recomputed from the HDF5 positions (float32, so to
// 1e-5 relative) equals the CSV's performance and normalized performance columns.
TEST(ClothCli, EnvClothfoldMetricFromHdf5Dump) {
  const auto dir = test::scratch_dir();
  const auto r   = test::run_loom({"env", "clothfold", "--seed", "6", "--steps", "3", "--policy", "random", "--out",
                                   (dir / "o.csv").string(), "--dump", (dir / "d.h5").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto out = read_csv(dir / "o.csv");
  ASSERT_EQ(out.size(), 3u);
  const auto reader = envs::DatasetReader::open(dir / "d.h5");
  const auto ep     = reader.read_demo("demo_0");
  const auto& P     = ep.at("obs/particles");
  ASSERT_EQ(P.shape().size(), 3u);
  ASSERT_EQ(P.rows(), 4);
  const std::string& args = reader.info().env_args;
  auto field = [&](const std::string& key) {
    const auto at = args.find("\"" + key + "\":");
    EXPECT_NE(at, std::string::npos) << args;
    return std::stoi(args.substr(at + key.size() + 3));
  };
  const int dimx = field("dimx"), dimy = field("dimy");
  ASSERT_EQ(P.shape()[1], static_cast<std::int64_t>(dimx) * dimy);
  const auto x   = P.f32();
  auto       pos = [&](int step, int row, int col) {
    const std::size_t o = 3 * (static_cast<std::size_t>(step) * dimx * dimy + static_cast<std::size_t>(row) * dimx + col);
    return std::array<double, 3>{x[o], x[o + 1], x[o + 2]};
  };
  auto dist = [](const std::array<double, 3>& a, const std::array<double, 3>& b) {
    return std::sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
  };
  auto perf = [&](int step) {  // equation 1 against the step-0 (reset) positions
    double pair = 0, fix = 0;
    int    m    = 0;
    for (int row = 0; row < dimy; ++row)
      for (int j = 0; j < dimx / 2; ++j, ++m) {
        pair += dist(pos(step, row, j), pos(step, row, dimx - 1 - j));
        fix += dist(pos(step, row, dimx - 1 - j), pos(0, row, dimx - 1 - j));
      }
    return -pair / m - 1.2 * fix / m;
  };
  const double p0 = perf(0);
  for (int t = 1; t <= 3; ++t) {
    const double p = perf(t);
    EXPECT_NEAR(out[static_cast<std::size_t>(t - 1)][2], p, 1e-5 * std::abs(p0));
    EXPECT_NEAR(out[static_cast<std::size_t>(t - 1)][1], (p - p0) / -p0, 1e-4);  // equation 2
  }
}

// `loom demos`: a small run reread from the file; the same bytes at 1 and 2 threads and at 1 and
// 2 envs (action noise makes the 3 demos of variation 0 three episodes, so both envs step).
TEST(ClothCli, DemosSameBitsAtOneAndTwoThreads) {
  const auto dir = test::scratch_dir();
  for (const auto& [t, envs] : std::vector<std::pair<std::string, std::string>>{{"1", "2"}, {"2", "2"}, {"2", "1"}}) {
    const auto r = test::run_loom({"--threads", t, "demos", "--task", "clothfold", "--episodes", "3", "--variations", "2",
                                   "--seed", "5", "--images", "32", "--envs", envs, "--horizon", "3", "--action-noise", "0.1",
                                   "--out", (dir / ("d" + t + envs + ".h5")).string()});
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  const std::string sa = test::slurp(dir / "d12.h5"), sb = test::slurp(dir / "d22.h5"), sc = test::slurp(dir / "d21.h5");
  EXPECT_FALSE(sa.empty());
  EXPECT_TRUE(sa == sb) << "demo files differ between 1 and 2 threads";
  EXPECT_TRUE(sa == sc) << "demo files differ between 1 and 2 envs";
  const auto reader = envs::DatasetReader::open(dir / "d12.h5");
  ASSERT_EQ(reader.demos().size(), 3u);
  EXPECT_NE(reader.info().source.find(R"("expert":"gentle")"), std::string::npos) << reader.info().source;
  for (const auto& d : reader.demos()) {
    const auto ep = reader.read_demo(d);
    ep.at("actions").expect(envs::DType::f32, {8}, "actions");
    ep.at("obs/key_point").expect(envs::DType::f32, {18}, "obs/key_point");
    ep.at("obs/image").expect(envs::DType::u8, {32, 32, 3}, "obs/image");
    EXPECT_EQ(ep.num_samples(), 3);
    // only the training variation (id 0 of 2: 80% of 2 is 1) is used
    for (float v : ep.at("variation").f32()) EXPECT_EQ(v, 0.0f);
  }
}

TEST(ClothCli, BadPolicyIsAUsageError) {
  const auto r = test::run_loom({"cloth", "--policy", "telepathy", "--out", "x.csv"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--policy"), std::string::npos) << r.err;
  for (const char* cmd : {"cloth", "demos"}) {
    const auto e = test::run_loom({cmd, "--expert", "fast", "--out", "x.csv"});
    EXPECT_EQ(e.exit_code, 2) << cmd;
    EXPECT_NE(e.err.find("--expert"), std::string::npos) << cmd << ": " << e.err;
  }
}


// --- the CLI edges of issue 24 ---------------------------------------------------------------

std::string write_actions(const std::filesystem::path& dir, const std::string& name, const std::string& text) {
  const auto p = dir / name;
  std::ofstream(p) << text;
  return p.string();
}

int csv_rows(const std::filesystem::path& p) {  // data rows of a per-step CSV (the header left out)
  std::ifstream in(p);
  std::string   line;
  int           n = -1;
  while (std::getline(in, line)) n += !line.empty();
  return n;
}

TEST(ClothCli, ActionsCsvFirstRowIsDataUnlessItsFirstCellIsNotANumber) {
  const auto dir = test::scratch_dir();
  const std::string row = "0.1,0,0,0,0,0,0,0\n";
  // A first row with a leading space, a tiny value or a header: two, two and one action rows.
  for (const auto& [text, steps] : std::vector<std::pair<std::string, int>>{
           {" 0.1,0,0,0,0,0,0,0\n" + row, 2}, {"1e-50,0,0,0,0,0,0,0\n" + row, 2}, {"a0,a1,a2,a3,a4,a5,a6,a7\n" + row, 1}}) {
    const auto out = dir / "out.csv";
    const auto r   = test::run_loom({"env", "clothfold", "--seed", "1", "--actions", write_actions(dir, "a.csv", text),
                                     "--out", out.string()});
    ASSERT_EQ(r.exit_code, 0) << text << r.err;
    EXPECT_EQ(csv_rows(out), steps) << text;  // one row per action
  }
  // Non-finite or out-of-range values are errors naming the cell, never a header.
  for (const auto& [text, why] : std::vector<std::pair<std::string, std::string>>{
           {"nan,0,0,0,0,0,0,0\n" + row, "'nan' is not a finite number"},
           {"inf,0,0,0,0,0,0,0\n", "'inf' is not a finite number"},
           {row + "0,1e39,0,0,0,0,0,0\n", "column 2: '1e39' is outside the float range"}}) {
    const auto r = test::run_loom({"env", "clothfold", "--seed", "1", "--actions", write_actions(dir, "b.csv", text),
                                   "--out", (dir / "o.csv").string()});
    EXPECT_EQ(r.exit_code, 1) << text;
    EXPECT_NE(r.err.find(why), std::string::npos) << r.err;
  }
}

TEST(ClothCli, MoreActionRowsThanTheHorizonAreAnError) {
  const auto dir = test::scratch_dir();
  std::string text;
  for (int i = 0; i < 101; ++i) text += "0,0,0,0,0,0,0,0\n";
  const auto r = test::run_loom({"env", "clothfold", "--seed", "1", "--actions", write_actions(dir, "long.csv", text),
                                 "--out", (dir / "o.csv").string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("has 101 rows, but an episode has at most 100 steps"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir / "o.csv"));
}

TEST(ClothCli, SeedsOutsideUint64AreUsageErrors) {
  for (const char* cmd : {"cloth", "demos"})
    for (const char* seed : {"-1", "18446744073709551616", "1e23", "0x10"}) {
      const auto r = test::run_loom({cmd, "--seed", seed, "--out", "x.csv"});
      EXPECT_EQ(r.exit_code, 2) << cmd << " --seed " << seed;
      EXPECT_NE(r.err.find("--seed"), std::string::npos) << r.err;
    }
}

TEST(ClothCli, DumpToADirectoryFailsBeforeTheEpisodeRuns) {
  const auto dir = test::scratch_dir();
  const auto r   = test::run_loom({"env", "clothfold", "--seed", "1", "--steps", "100", "--policy", "random", "--dump",
                                   dir.string(), "--out", (dir / "o.csv").string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("is a directory"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir / "o.csv"));  // nothing ran
  const auto m = test::run_loom({"env", "clothfold", "--seed", "1", "--out", (dir / "no/such/dir/o.csv").string()});
  EXPECT_EQ(m.exit_code, 1);
  EXPECT_NE(m.err.find("does not exist"), std::string::npos) << m.err;
}

// `loom demos` defaults: SoftGym's 1000 variation ids (800 training, 200 evaluation), 32x32
// images and the privileged fields; D = 8 starts training variation 0 only.
TEST(ClothCli, DemosDefaultsAreTheStudysSet) {
  const auto dir = test::scratch_dir();
  const auto r   = test::run_loom({"demos", "--task", "clothfold", "--episodes", "8", "--horizon", "2", "--out", (dir / "d.h5").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto reader = envs::DatasetReader::open(dir / "d.h5");
  EXPECT_EQ(reader.demos().size(), 8u);
  const std::string& args = reader.info().env_args;
  for (const char* s : {R"("variations":1000)", R"("train_ids":[0,800])", R"("eval_ids":[800,1000])", R"("train_ids_used":[0,1])",
                        R"("image_size":32)", R"("demos_per_variation":8)"})
    EXPECT_NE(args.find(s), std::string::npos) << s << " in " << args;
  reader.read_demo("demo_7").at("obs/image").expect(envs::DType::u8, {32, 32, 3}, "obs/image");
}

// A forced runaway (any motion above 5 cm/s counts) ends the episode at its failed row: the CSV
// stops there, marks it failed with the runaway code, and no row belongs to another cloth.
TEST(ClothCli, ForcedRunawayEndsTheEpisodeAtItsFailedRow) {
  const auto dir = test::scratch_dir();
  const auto r   = test::run_loom({"env", "clothfold", "--seed", "8", "--steps", "30", "--policy", "random", "--set",
                                   "env.max_speed=0.05", "--out", (dir / "o.csv").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("runaway failure"), std::string::npos) << r.err;
  const auto rows = read_csv(dir / "o.csv");
  ASSERT_FALSE(rows.empty());
  ASSERT_LT(rows.size(), 30u);  // the episode ended early
  for (std::size_t k = 0; k + 1 < rows.size(); ++k) EXPECT_EQ(rows[k][4], 0.0) << "row " << k;
  EXPECT_EQ(rows.back()[4], 1.0);  // failed
  EXPECT_EQ(rows.back()[5], 3.0);  // Failure::runaway
  EXPECT_EQ(rows.back()[0], static_cast<double>(rows.size()));  // steps numbered from 1, none skipped
}

}  // namespace
}  // namespace loom
