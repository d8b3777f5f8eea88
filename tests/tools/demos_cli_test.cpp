// `loom demos --task clothfold` as the sample-efficiency study needs it (issue 25, item 1): nested
// sets at the fixed ratio of 8 demonstrations per training variation, training variations never
// evaluation ids, the privileged fields, the expert's mean per subset, one-line errors.
// Short episodes (--horizon 2) and small D keep every test to a few seconds.
#include <gtest/gtest.h>

#include <algorithm>
#include <nlohmann/json.hpp>
#include <set>

#include "envs/dataset/hdf5_dataset.h"
#include "tests/test_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;

// Runs `loom demos` with the test settings and `extra`, into dir/name; the exit code checked.
fs::path make_demos(const fs::path& dir, const std::string& name, std::vector<std::string> extra) {
  std::vector<std::string> args = {"demos", "--task", "clothfold", "--horizon", "2", "--envs", "2", "--seed", "3"};
  args.insert(args.end(), extra.begin(), extra.end());
  args.insert(args.end(), {"--out", (dir / name).string()});
  const auto r = test::run_loom(args);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return dir / name;
}

bool same_bytes(const envs::Array& a, const envs::Array& b) {
  return a.dtype() == b.dtype() && a.shape() == b.shape() && std::ranges::equal(a.bytes(), b.bytes());
}

// The first 8 demos of a D = 16 set are a D = 8 set's demos, array for array and byte for byte;
// demo i starts training variation i / 8 (its variation column and seed attribute); the subsets
// first_8 and first_16 are the nested prefixes; the expert's mean per subset is recorded. With
// action noise every demo is its own episode, so the comparison covers 16 distinct ones.
TEST(DemosCli, SetsAreNestedAtEightDemosPerVariation) {
  const auto dir   = test::scratch_dir();
  const auto small = envs::DatasetReader::open(make_demos(dir, "d8.h5", {"--episodes", "8", "--action-noise", "0.2"}));
  const auto large = envs::DatasetReader::open(make_demos(dir, "d16.h5", {"--episodes", "16", "--action-noise", "0.2"}));
  ASSERT_EQ(small.demos().size(), 8u);
  ASSERT_EQ(large.demos().size(), 16u);
  for (const auto& d : small.demos()) {
    const auto a = small.read_demo(d), b = large.read_demo(d);
    ASSERT_EQ(a.arrays.size(), b.arrays.size()) << d;
    for (const auto& [key, arr] : a.arrays) EXPECT_TRUE(same_bytes(arr, b.at(key))) << d << " " << key;
  }
  EXPECT_EQ(large.subset("first_8"), small.demos());
  EXPECT_EQ(large.subset("first_16"), large.demos());
  EXPECT_EQ(small.subset_names(), (std::vector<std::string>{"first_8", "train"}));

  // the ratio: demo i on training variation i / 8
  const auto src  = nlohmann::json::parse(large.info().source);
  double     sum8 = 0.0, sum16 = 0.0;
  for (std::size_t i = 0; i < large.demos().size(); ++i) {
    const auto& d  = large.demos()[i];
    const auto  ep = large.read_demo(d);
    EXPECT_EQ(large.demo_info(d).seed, static_cast<std::int64_t>(i / 8)) << d;
    for (float v : ep.at("variation").f32()) EXPECT_EQ(v, static_cast<float>(i / 8)) << d;
    const float final = ep.at("normalized_performance").f32().back();
    sum16 += final;
    if (i < 8) sum8 += final;
  }
  EXPECT_NEAR(src.at("expert_mean_by_subset").at("first_8").get<double>(), sum8 / 8, 1e-6) << src.dump();
  EXPECT_NEAR(src.at("expert_mean_by_subset").at("first_16").get<double>(), sum16 / 16, 1e-6) << src.dump();
  // noise makes the demos of one variation differ; other variations start from other cloths
  EXPECT_FALSE(same_bytes(large.read_demo("demo_0").at("actions"), large.read_demo("demo_1").at("actions")));
  EXPECT_FALSE(same_bytes(large.read_demo("demo_0").at("obs/key_point"), large.read_demo("demo_8").at("obs/key_point")));
}

// Without noise the 8 demos of a variation are one episode (a deterministic expert and env),
// written 8 times; the copies equal what a noise-free D = 8 set holds for that variation.
TEST(DemosCli, WithoutNoiseTheDemosOfAVariationAreOneEpisode) {
  const auto dir = test::scratch_dir();
  const auto r   = envs::DatasetReader::open(make_demos(dir, "d.h5", {"--episodes", "10", "--images", "0"}));
  ASSERT_EQ(r.demos().size(), 10u);
  const auto first = r.read_demo("demo_0");
  for (const char* d : {"demo_1", "demo_7"}) {
    const auto ep = r.read_demo(d);
    for (const auto& [key, arr] : first.arrays) EXPECT_TRUE(same_bytes(arr, ep.at(key))) << d << " " << key;
  }
  EXPECT_EQ(r.read_demo("demo_9").at("variation").f32()[0], 1.0f);  // 10 demos: variation 1 holds demos 8 and 9
  EXPECT_EQ(r.subset("first_10"), r.demos());
}

// Training variations are never evaluation ids, for any D: the evaluation block [0.8 V, V) is
// recorded, the same for every D, and no demo's variation column falls in it, up to the largest
// D the set allows (8 per training id); one more demo is an error.
TEST(DemosCli, TrainingVariationsAreDisjointFromTheEvaluationBlock) {
  const auto dir = test::scratch_dir();
  std::set<nlohmann::json> eval_blocks;
  for (const char* D : {"8", "64"}) {
    const auto r    = envs::DatasetReader::open(make_demos(dir, std::string("d") + D + ".h5",
                                                           {"--episodes", D, "--variations", "10", "--images", "0", "--particles", "none"}));
    const auto args = nlohmann::json::parse(r.info().env_args);
    EXPECT_EQ(args.at("train_ids"), nlohmann::json::array({0, 8})) << args.dump();
    EXPECT_EQ(args.at("variations"), 10);
    EXPECT_EQ(args.at("variation_seed"), 3);
    eval_blocks.insert(args.at("eval_ids"));
    const int lo = args.at("eval_ids")[0], hi = args.at("eval_ids")[1];
    std::set<int> seen;
    for (const auto& d : r.demos()) {
      const auto ep = r.read_demo(d, {"variation"});
      for (float v : ep.at("variation").f32()) {
        EXPECT_FALSE(v >= static_cast<float>(lo) && v < static_cast<float>(hi)) << d << " on evaluation id " << v;
        seen.insert(static_cast<int>(v));
      }
    }
    EXPECT_EQ(static_cast<int>(seen.size()), std::stoi(D) / 8) << D;
  }
  EXPECT_EQ(eval_blocks, (std::set<nlohmann::json>{nlohmann::json::array({8, 10})}));
  const auto r = test::run_loom({"demos", "--episodes", "65", "--variations", "10", "--horizon", "2", "--out", (dir / "x.h5").string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("--episodes 65 needs 9 training variations"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("--variations 10 has 8"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(dir / "x.h5"));
}

// The privileged state: obs/particles [L, P, 3] (P = 961, the cpu resolution's largest cloth;
// the rows past dimx * dimy zero) and obs/cloth_dims [L, 2]; the key points' corners are those
// particles. --particles none keeps only the dims, --images 0 drops the image.
TEST(DemosCli, PrivilegedFieldsHaveTheirShapes) {
  const auto dir = test::scratch_dir();
  const auto r   = envs::DatasetReader::open(make_demos(dir, "d.h5", {"--episodes", "9"}));
  for (const char* d : {"demo_0", "demo_8"}) {
    const auto ep = r.read_demo(d);
    ep.at("obs/particles").expect(envs::DType::f32, {961, 3}, "obs/particles");
    ep.at("obs/cloth_dims").expect(envs::DType::f32, {2}, "obs/cloth_dims");
    ep.at("obs/image").expect(envs::DType::u8, {32, 32, 3}, "obs/image");
    ep.at("obs/key_point").expect(envs::DType::f32, {18}, "obs/key_point");
    ASSERT_EQ(ep.num_samples(), 2);
    const auto dims = ep.at("obs/cloth_dims").f32();
    const int  dx = static_cast<int>(dims[0]), dy = static_cast<int>(dims[1]);
    EXPECT_TRUE(dx >= 16 && dx <= 31 && dy >= 16 && dy <= 31) << dx << "x" << dy;
    const auto x  = ep.at("obs/particles").f32();
    const auto kp = ep.at("obs/key_point").f32();
    for (int t = 0; t < 2; ++t) {
      const std::size_t row = static_cast<std::size_t>(t) * 961 * 3;
      const std::array<int, 4> corners{0, dx * (dy - 1), dx - 1, dx * dy - 1};
      for (int c = 0; c < 4; ++c)
        for (int k = 0; k < 3; ++k)
          EXPECT_EQ(x[row + 3 * static_cast<std::size_t>(corners[static_cast<std::size_t>(c)]) + static_cast<std::size_t>(k)],
                    kp[static_cast<std::size_t>(18 * t + 3 * c + k)]) << d << " step " << t << " corner " << c;
      for (std::size_t i = 3 * static_cast<std::size_t>(dx * dy); i < 961 * 3; ++i) ASSERT_EQ(x[row + i], 0.0f) << d << " value " << i;
    }
  }
  const auto bare = envs::DatasetReader::open(make_demos(dir, "b.h5", {"--episodes", "8", "--particles", "none", "--images", "0"}));
  const auto keys = bare.keys("demo_0");
  EXPECT_EQ(std::count(keys.begin(), keys.end(), "obs/particles"), 0);
  EXPECT_EQ(std::count(keys.begin(), keys.end(), "obs/image"), 0);
  EXPECT_EQ(std::count(keys.begin(), keys.end(), "obs/cloth_dims"), 1);
}

// Bad flags are one-line errors naming the flag; nothing is written.
TEST(DemosCli, BadInputIsAOneLineErrorNamingTheFlag) {
  const auto dir = test::scratch_dir();
  const auto out = (dir / "x.h5").string();
  struct Case {
    std::vector<std::string> args;
    int                      code;
    std::string              names;
  };
  for (const Case& c : std::vector<Case>{
           {{"--episodes", "16", "--subsets", "8,32"}, 1, "--subsets: first_32 is larger than --episodes 16"},
           {{"--episodes", "6401"}, 1, "--episodes 6401 needs 801 training variations at --per-variation 8, but --variations 1000 has 800"},
           {{"--episodes", "17", "--per-variation", "1", "--variations", "20"}, 1, "--episodes 17 needs 17 training variations"},
           {{"--variations", "1"}, 2, "--variations"},
           {{"--per-variation", "0"}, 2, "--per-variation"},
           {{"--particles", "grid"}, 2, "--particles"},
           {{"--action-noise", "-1"}, 2, "--action-noise"},
           {{"--subsets", "8,x"}, 2, "--subsets"}}) {
    std::vector<std::string> args = {"demos", "--horizon", "2"};
    args.insert(args.end(), c.args.begin(), c.args.end());
    args.insert(args.end(), {"--out", out});
    const auto r = test::run_loom(args);
    EXPECT_EQ(r.exit_code, c.code) << c.names << ": " << r.err;
    EXPECT_NE(r.err.find(c.names), std::string::npos) << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
    EXPECT_FALSE(fs::exists(out)) << c.names;
  }
}

// Training on more demonstrations than a set holds names the flag and the file.
TEST(DemosCli, TrainingOnMoreDemosThanTheSetNamesTheFile) {
  const auto dir  = test::scratch_dir();
  const auto file = make_demos(dir, "d.h5", {"--episodes", "8", "--images", "0", "--particles", "none"});
  const auto r    = test::run_loom({"train", "--regime", "state", "--dataset", file.string(), "--demos", "16", "--out",
                                    (dir / "run").string()});
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("--demos 16: " + file.string() + " has 8 demonstrations"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
}

}  // namespace
}  // namespace loom
