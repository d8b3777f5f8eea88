// max_pool2d (+ backward, PyTorch's tie rule), spatial_softmax (robomimic's SpatialSoftmax),
// global_avg_pool2d and group_norm on NCHW input: fast == ref, gradients, splits, PyTorch goldens.
#include <gtest/gtest.h>

#include "ops/ops.h"
#include "tests/ops/golden.h"
#include "tests/ops/op_harness.h"

namespace loom::test {
namespace {

using graph::Tensor;

TEST(MaxPool2d, FastMatchesRefGradientsAndSplits) {
  // values spread over [-100, 100): no two taps of a window within the finite-difference step
  for (auto [k, s, p] : {std::array{3, 2, 1}, std::array{2, 2, 0}, std::array{3, 1, 1}}) {
    SCOPED_TRACE(testing::Message() << "k " << k << " stride " << s << " pad " << p);
    check_all({.inputs = {{{2, 3, 7, 6}, -100.0f, 100.0f}},
               .build  = [=](const std::vector<Tensor>& x) { return ops::max_pool2d(x[0], k, s, p); },
               .fd_eps = 1e-2f});
  }
}

TEST(MaxPool2d, LargePlanesWithTiesMatchRefAndSplit) {
  // the ResNet stem's 42x42 -> 21x21 (k3 s2 p1) and odd sizes, stride 1 and 2, so inner rows
  // longer and shorter than a vector; relu makes every window with negatives tie at 0 (first
  // maximum wins: forward and backward)
  for (auto [h, w, s] : {std::array{42, 42, 2}, std::array{45, 83, 2}, std::array{9, 70, 1}, std::array{23, 150, 2}}) {
    SCOPED_TRACE(testing::Message() << h << "x" << w << " stride " << s);
    const OpCase fwd{.inputs = {{{2, 3, h, w}}},
                     .build  = [s = s](const std::vector<Tensor>& x) { return ops::max_pool2d(ops::relu(x[0]), 3, s, 1); }};
    check_fast_matches_ref(fwd);
    check_split_invariance(fwd);
    // the backward op on its own: dx shows where each tie's gradient went
    const std::int64_t ho = (h + 2 - 3) / s + 1, wo = (w + 2 - 3) / s + 1;
    const OpCase bwd{.inputs = {{{2, 3, h, w}, -1.0f, 1.0f, false}, {{2, 3, ho, wo}, -1.0f, 1.0f, false}},
                     .build  = [s = s](const std::vector<Tensor>& x) {
                       return ops::max_pool2d_backward(x[1], ops::relu(x[0]), {.k = 3, .stride = s, .pad = 1});
                     }};
    check_fast_matches_ref(bwd);
    check_split_invariance(bwd);
  }
}

TEST(MaxPool2d, TiesAndGradientsMatchTorchGolden) {
  check_golden("max_pool2d_k3_s2_p1_ties", [](auto& x, const nlohmann::json& a) {
    return ops::max_pool2d(x["x"], a["k"].get<int>(), a["stride"].get<int>(), a["pad"].get<int>());
  }, 1e-6f, "vision_ops.json");
  check_golden("max_pool2d_k2_s2_p0", [](auto& x, const nlohmann::json& a) {
    return ops::max_pool2d(x["x"], a["k"].get<int>(), a["stride"].get<int>(), a["pad"].get<int>());
  }, 1e-6f, "vision_ops.json");
}

TEST(MaxPool2d, ShapeErrorsNameTheOp) {
  graph::Graph g;
  try {
    ops::max_pool2d(g.input("x", {2, 3, 8, 8}), 3, 2, 2);
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("max_pool2d"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("padding 2 in [0, kernel/2]"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ops::max_pool2d(g.input("y", {2, 3, 8})), Error);
}

TEST(SpatialSoftmax, FastMatchesRefGradientsAndSplits) {
  for (graph::Shape s : {graph::Shape{2, 5, 3, 3}, graph::Shape{3, 4, 4, 7}, graph::Shape{1, 2, 1, 5}}) {
    SCOPED_TRACE(s.str());
    check_all({.inputs = {{s, -3.0f, 3.0f}},
               .build  = [](const std::vector<Tensor>& x) { return ops::spatial_softmax(x[0]); }, .fd_eps = 1e-3f});
  }
  check_all({.inputs = {{{2, 3, 3, 4}, -3.0f, 3.0f}},
             .build  = [](const std::vector<Tensor>& x) { return ops::spatial_softmax(x[0], 0.5f); }, .fd_eps = 1e-3f});
}

TEST(SpatialSoftmax, KeypointConvAndSoftmaxMatchRobomimicGolden) {
  for (const char* name : {"spatial_softmax_kp3", "spatial_softmax_kp4_3x3"})
    check_golden(name, [](auto& x, const nlohmann::json&) {
      const Tensor maps = ops::add(ops::conv2d(x["x"], x["w"]), ops::reshape(x["b"], {1, x["b"].dim(0), 1, 1}));
      return ops::spatial_softmax(maps);
    }, 1e-5f, "vision_ops.json");
}

TEST(SpatialSoftmax, BuffersAreNumpyMeshgridOfLinspace) {
  // np.meshgrid(np.linspace(-1, 1, W), np.linspace(-1, 1, H)) flattened row-major, H = 3, W = 4
  const std::vector<float> px = ops::spatial_softmax_pos_x(3, 4), py = ops::spatial_softmax_pos_y(3, 4);
  ASSERT_EQ(px.size(), 12u);
  for (int h = 0; h < 3; ++h)
    for (int w = 0; w < 4; ++w) {
      EXPECT_EQ(px[static_cast<std::size_t>(h * 4 + w)], static_cast<float>(-1.0 + w * (2.0 / 3.0))) << h << "," << w;
      EXPECT_EQ(py[static_cast<std::size_t>(h * 4 + w)], static_cast<float>(-1.0 + h * 1.0)) << h << "," << w;
    }
  EXPECT_EQ(px[3], 1.0f);  // numpy sets the end point exactly
}

TEST(SpatialSoftmax, PoolLayerNamesAndErrors) {
  graph::Graph g;
  const Tensor y = ops::spatial_softmax_pool(graph::Scope(g) / "pool", g.input("f", {2, 16, 3, 3}), 8);
  EXPECT_EQ(y.shape(), (graph::Shape{2, 16}));
  EXPECT_EQ(g.find("pool.nets.weight").shape(), (graph::Shape{8, 16, 1, 1}));
  EXPECT_EQ(g.find("pool.nets.bias").shape(), (graph::Shape{8}));
  EXPECT_THROW(ops::spatial_softmax(g.input("flat", {2, 16})), Error);
  EXPECT_THROW(ops::spatial_softmax(g.input("m", {2, 4, 3, 3}), 0.0f), Error);
}

TEST(GlobalAvgPool2d, MatchesTorchGoldenAndGradients) {
  check_golden("global_avg_pool2d", [](auto& x, const nlohmann::json&) { return ops::global_avg_pool2d(x["x"]); }, 1e-6f,
               "vision_ops.json");
  check_all({.inputs = {{{2, 3, 4, 5}}}, .build = [](const std::vector<Tensor>& x) { return ops::global_avg_pool2d(x[0]); }});
}

TEST(GroupNorm, NchwMatchesTorchGoldenAndGradients) {
  check_golden("group_norm_4d_g2", [](auto& x, const nlohmann::json& a) {
    const std::int64_t c = x["x"].dim(1);
    const Tensor       h = ops::group_norm(x["x"], a["groups"].get<int>());
    return ops::add(ops::mul(h, ops::reshape(x["w"], {1, c, 1, 1})), ops::reshape(x["b"], {1, c, 1, 1}));
  }, 1e-5f, "vision_ops.json");
  check_all({.inputs = {{{2, 8, 3, 5}, -2.0f, 3.0f}},
             .build  = [](const std::vector<Tensor>& x) { return ops::group_norm(x[0], 4); }, .fd_eps = 1e-3f});
  graph::Graph g;  // the layer: weight/bias [C] broadcast as [1, C, 1, 1]
  const Tensor y = ops::group_norm(graph::Scope(g) / "bn1", g.input("x", {2, 32, 5, 5}), 2);
  EXPECT_EQ(y.shape(), (graph::Shape{2, 32, 5, 5}));
  EXPECT_EQ(g.find("bn1.weight").shape(), (graph::Shape{32}));
}

}  // namespace
}  // namespace loom::test
