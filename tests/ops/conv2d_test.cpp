// conv2d, conv2d_dx and conv2d_dw: fast == ref, finite-difference gradients, split invariance,
// PyTorch goldens (tests/golden/vision_ops.json), shape errors.
#include <gtest/gtest.h>

#include "ops/conv2d_winograd.h"
#include "ops/ops.h"
#include "tests/ops/golden.h"
#include "tests/ops/op_harness.h"

namespace loom::test {
namespace {

using graph::Tensor;

struct Geometry {
  int k, s, p;
};

TEST(Conv2d, FastMatchesRefGradientsAndSplits) {
  // the ResNet kernels: stem 7x7/s2/p3, 3x3/s1/p1, 3x3/s2/p1, 1x1/s2 downsample, 1x1/s1 keypoints
  for (auto [k, s, p] : {Geometry{7, 2, 3}, Geometry{3, 1, 1}, Geometry{3, 2, 1}, Geometry{1, 2, 0}, Geometry{1, 1, 0}}) {
    SCOPED_TRACE(testing::Message() << "k " << k << " stride " << s << " pad " << p);
    check_all({.inputs = {{{2, 3, 9, 8}}, {{4, 3, k, k}}},
               .build  = [=](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], s, p); }});
  }
}

// Stride-1 3x3 convolutions over at least winograd2d::kMinCols tiles of 2x2 outputs take the
// Winograd F(2x2, 3x3) kernels (ops/conv2d_winograd.h) in all three passes: every padding 0..2,
// odd output sizes (partial tiles in both directions), channel counts off multiples of 8 (the
// transforms' vector tails), the ResNet's 3x3 layer at 3x3 outputs.
TEST(Conv2d, WinogradMatchesRefAndSplits) {
  struct Geo {
    std::int64_t b, ci, h, w, co;
    int          p;
  };
  for (const Geo& c : {Geo{2, 3, 9, 8, 4, 1}, Geo{3, 10, 7, 9, 12, 0}, Geo{2, 9, 6, 5, 17, 2}, Geo{16, 20, 3, 3, 9, 1},
                       Geo{4, 16, 11, 11, 8, 1}}) {
    SCOPED_TRACE(testing::Message() << "b " << c.b << " ci " << c.ci << " " << c.h << "x" << c.w << " co " << c.co << " p " << c.p);
    const std::int64_t ho = c.h + 2 * c.p - 2, wo = c.w + 2 * c.p - 2;
    ASSERT_TRUE(ops::winograd2d::applies(c.b, ho, wo, 3, 3, 1, c.p));          // forward and weight gradient
    ASSERT_TRUE(ops::winograd2d::applies(c.b, c.h, c.w, 3, 3, 1, 2 - c.p));    // conv2d_dx
    const OpCase oc{.inputs   = {{{c.b, c.ci, c.h, c.w}}, {{c.co, c.ci, 3, 3}}},
                    .build    = [=](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], 1, c.p); },
                    .fast_tol = 1e-5f};
    check_fast_matches_ref(oc);
    check_split_invariance(oc);
  }
}

// at the ResNet's widths (layer3: 256 channels, 6x6)
TEST(Conv2d, WinogradAtResnetWidthsMatchesRef) {
  check_fast_matches_ref({.inputs   = {{{2, 256, 6, 6}}, {{256, 256, 3, 3}}},
                          .build    = [](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], 1, 1); },
                          .fast_tol = 1e-5f});
}

TEST(Conv2d, NonSquareKernelAndUnpaddedEdges) {  // KH != KW, and windows that skip the last columns
  check_all({.inputs = {{{2, 2, 7, 9}}, {{3, 2, 3, 2}}},
             .build  = [](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], 2, 0); }});
}

TEST(Conv2d, DxFastMatchesRefGradientsAndSplits) {
  for (auto [k, s, p] : {Geometry{3, 2, 1}, Geometry{1, 1, 0}, Geometry{7, 2, 3}}) {
    SCOPED_TRACE(testing::Message() << "k " << k << " stride " << s << " pad " << p);
    const std::int64_t ho = (9 + 2 * p - k) / s + 1, wo = (8 + 2 * p - k) / s + 1;
    check_all({.inputs = {{{2, 4, ho, wo}}, {{4, 3, k, k}}},
               .build  = [=](const std::vector<Tensor>& x) { return ops::conv2d_dx(x[0], x[1], 9, 8, s, p); }});
  }
}

TEST(Conv2d, DwFastMatchesRefGradientsAndSplits) {
  for (auto [k, s, p] : {Geometry{3, 2, 1}, Geometry{1, 2, 0}, Geometry{5, 1, 2}}) {
    SCOPED_TRACE(testing::Message() << "k " << k << " stride " << s << " pad " << p);
    const std::int64_t ho = (7 + 2 * p - k) / s + 1, wo = (6 + 2 * p - k) / s + 1;
    check_all({.inputs = {{{2, 3, ho, wo}}, {{2, 2, 7, 6}}},
               .build  = [=](const std::vector<Tensor>& x) { return ops::conv2d_dw(x[0], x[1], k, k, s, p); }});
  }
}

TEST(Conv2d, ChunkedBatchesAndBlocksMatchRefAndSplit) {
  // 3x3 outputs: chunks of 16 images (ceil(144 / 9)), 18 images = a full chunk and a partial one;
  // 20 channels x 9 taps = 180 dw columns: two full 64-column blocks and a partial one
  for (const OpCase& c : {OpCase{.inputs = {{{18, 5, 6, 6}}, {{7, 5, 3, 3}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], 2, 1); }},
                          OpCase{.inputs = {{{18, 7, 3, 3}}, {{7, 5, 3, 3}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv2d_dx(x[0], x[1], 6, 6, 2, 1); }},
                          OpCase{.inputs = {{{18, 4, 3, 3}}, {{18, 20, 6, 6}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv2d_dw(x[0], x[1], 3, 3, 2, 1); }}}) {
    check_fast_matches_ref(c);
    check_split_invariance(c);
  }
}

TEST(Conv2d, DwBatchStepsMatchRefAndSplit) {  // 130x64 outputs: > 4096 inner columns per image, 3 steps
  // each dw element sums 25k products: oneDNN's single-accumulator float sum drifts ~5e-6 (relative)
  // from the double-accumulated reference
  const OpCase c{.inputs   = {{{3, 2, 130, 64}}, {{3, 3, 130, 64}}},
                 .build    = [](const std::vector<Tensor>& x) { return ops::conv2d_dw(x[0], x[1], 3, 3, 1, 1); },
                 .fast_tol = 1e-5f};
  check_fast_matches_ref(c);
  check_split_invariance(c);
}

TEST(Conv2d, BatchChunksWithATailMatchRefAndSplit) {
  // 70 images: oneDNN's path runs chunks of 32, 32 and 6 (two primitives, three partial weight
  // gradients summed in order); 20 input channels are not a multiple of the 16-lane blocks
  for (const OpCase& c : {OpCase{.inputs = {{{70, 20, 5, 5}}, {{6, 20, 3, 3}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], 1, 1); }},
                          OpCase{.inputs = {{{70, 6, 3, 3}}, {{6, 20, 3, 3}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv2d_dx(x[0], x[1], 5, 5, 2, 1); }},
                          OpCase{.inputs = {{{70, 6, 5, 5}}, {{70, 20, 5, 5}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv2d_dw(x[0], x[1], 3, 3, 1, 1); }}}) {
    check_fast_matches_ref(c);
    check_split_invariance(c);
  }
}

TEST(Conv2d, LargeChannelCountsMatchRef) {  // Eigen's GEMM blocking paths
  check_fast_matches_ref({.inputs = {{{2, 96, 5, 5}}, {{80, 96, 3, 3}}},
                          .build  = [](const std::vector<Tensor>& x) { return ops::conv2d(x[0], x[1], 1, 1); },
                          .fast_tol = 1e-5f});
}

TEST(Conv2d, ForwardAndGradientsMatchTorchGolden) {
  for (const char* name : {"conv2d_k7_s2_p3", "conv2d_k3_s2_p1", "conv2d_k1_s2_p0"})
    check_golden(name, [](auto& x, const nlohmann::json& a) { return ops::conv2d(x["x"], x["w"], a["stride"].get<int>(), a["pad"].get<int>()); },
                 1e-5f, "vision_ops.json");
  check_golden("conv2d_k3_s1_p1_bias", [](auto& x, const nlohmann::json& a) {
    const Tensor y = ops::conv2d(x["x"], x["w"], a["stride"].get<int>(), a["pad"].get<int>());
    return ops::add(y, ops::reshape(x["b"], {1, x["b"].dim(0), 1, 1}));
  }, 1e-5f, "vision_ops.json");
}

TEST(Conv2d, LayerNamesParametersAndInits) {
  graph::Graph g;
  const Tensor x = g.input("x", {2, 3, 8, 8});
  const Tensor y = ops::conv2d(graph::Scope(g) / "stem", x, 16, 7, {.stride = 2, .pad = 3, .bias = false, .kaiming_fan_out = true});
  EXPECT_EQ(y.shape(), (graph::Shape{2, 16, 4, 4}));
  const Tensor w = g.find("stem.weight");
  ASSERT_TRUE(w.valid());
  EXPECT_EQ(w.shape(), (graph::Shape{16, 3, 7, 7}));
  EXPECT_EQ(w.node().init.kind, graph::ParamInit::Kind::normal);
  EXPECT_FLOAT_EQ(w.node().init.a, std::sqrt(2.0f / (16 * 49)));  // kaiming_normal_, fan_out, relu
  EXPECT_FALSE(g.find("stem.bias").valid());
  ops::conv2d(graph::Scope(g) / "kp", y, 4, 1, {.pad = 0});
  EXPECT_EQ(g.find("kp.bias").shape(), (graph::Shape{4}));
  EXPECT_FLOAT_EQ(g.find("kp.weight").node().init.a, 1.0f / std::sqrt(16.0f));  // nn.Conv2d default
}

TEST(Conv2d, ShapeErrorsNameOpAndScope) {
  graph::Graph g;
  const Tensor x = g.input("x", {2, 3, 16, 16});
  try {
    auto guard = (graph::Scope(g) / "backbone" / "nets" / 4).enter();
    ops::conv2d(x, g.input("w", {8, 4, 3, 3}));
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("conv2d at backbone.nets.4"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("3 channels, w expects 4"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ops::conv2d(x, g.input("w7", {8, 3, 7, 7}), 1, -1), Error);
  EXPECT_THROW(ops::conv2d(g.input("tiny", {1, 3, 2, 2}), g.input("w5", {8, 3, 5, 5})), Error);
  EXPECT_THROW(ops::conv2d(g.input("x3", {2, 3, 16}), g.input("w1", {8, 3, 1, 1})), Error);
  EXPECT_THROW(ops::conv2d_dx(g.input("dy", {2, 8, 8, 8}), g.input("w3", {8, 3, 3, 3}), 16, 16, 1, 1), Error);
}

}  // namespace
}  // namespace loom::test
