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

// `loom demos`: a small run reread from the file; the same bytes at 1 and 2 threads.
TEST(ClothCli, DemosSameBitsAtOneAndTwoThreads) {
  const auto dir = test::scratch_dir();
  for (const char* t : {"1", "2"}) {
    const auto r = test::run_loom({"--threads", t, "demos", "--task", "clothfold", "--episodes", "3", "--variations", "2",
                                   "--seed", "5", "--images", "32", "--envs", "2", "--horizon", "3", "--out",
                                   (dir / (std::string("d") + t + ".h5")).string()});
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  std::ifstream a(dir / "d1.h5", std::ios::binary), b(dir / "d2.h5", std::ios::binary);
  const std::string sa((std::istreambuf_iterator<char>(a)), {}), sb((std::istreambuf_iterator<char>(b)), {});
  EXPECT_FALSE(sa.empty());
  EXPECT_TRUE(sa == sb) << "demo files differ between 1 and 2 threads";
  const auto reader = envs::DatasetReader::open(dir / "d1.h5");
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

}  // namespace
}  // namespace loom
