// Broadcasting arithmetic, expand/sum_to, mish, group_norm, matmul/linear, the time embedding and
// the MSE loss: fast == ref, finite-difference gradients, split invariance, PyTorch goldens.
#include <gtest/gtest.h>

#include <cmath>

#include "ops/ops.h"
#include "tests/ops/golden.h"
#include "tests/ops/op_harness.h"

namespace loom::test {
namespace {

using graph::Tensor;

TEST(Binary, BroadcastingAddSubMul) {
  const std::vector<std::pair<graph::Shape, graph::Shape>> shapes = {
      {{2, 3, 4}, {2, 3, 4}}, {{2, 3, 4}, {3, 1}}, {{2, 3, 1}, {1, 4}}, {{4}, {2, 3, 4}}, {{2, 3, 4}, {}}};
  for (const auto& [sa, sb] : shapes) {
    SCOPED_TRACE(sa.str() + " with " + sb.str());
    check_all({.inputs = {{sa}, {sb}}, .build = [](const std::vector<Tensor>& x) { return ops::add(x[0], x[1]); }});
    check_all({.inputs = {{sa}, {sb}}, .build = [](const std::vector<Tensor>& x) { return ops::sub(x[0], x[1]); }});
    check_all({.inputs = {{sa}, {sb}}, .build = [](const std::vector<Tensor>& x) { return ops::mul(x[0], x[1]); }});
  }
  check_all({.inputs = {{{3, 5}}}, .build = [](const std::vector<Tensor>& x) { return ops::scale(x[0], -2.5f); }});
}

TEST(Binary, MatchesTorchGolden) {
  check_golden("mul_broadcast", [](auto& x, const nlohmann::json&) { return x["a"] * x["b"]; });
  check_golden("add_broadcast", [](auto& x, const nlohmann::json&) { return x["a"] + x["b"]; });
}

TEST(Binary, IncompatibleShapesAreAGraphError) {
  graph::Graph g;
  EXPECT_THROW(ops::add(g.input("a", {2, 3}), g.input("b", {4})), Error);
}

TEST(Broadcast, ExpandAndSumTo) {
  check_all({.inputs = {{{3, 1}}}, .build = [](const std::vector<Tensor>& x) { return ops::expand(x[0], {2, 3, 4}); }});
  check_all({.inputs = {{{2, 3, 4}}}, .build = [](const std::vector<Tensor>& x) { return ops::sum_to(x[0], {3, 1}); }});
  check_all({.inputs = {{{2, 3, 4}}}, .build = [](const std::vector<Tensor>& x) { return ops::sum_to(x[0], {1, 3, 1}); }});
  check_all({.inputs = {{{2, 3, 4}}}, .build = [](const std::vector<Tensor>& x) { return ops::sum_to(x[0], {}); }});
  // the batch summed first, rows of 4,400 > one 4,096 block; and a kept batch (gather only)
  check_all({.inputs = {{{3, 40, 110}}}, .build = [](const std::vector<Tensor>& x) { return ops::sum_to(x[0], {1, 40, 1}); }});
  check_all({.inputs = {{{3, 40, 110}}}, .build = [](const std::vector<Tensor>& x) { return ops::sum_to(x[0], {40, 110}); }});
  check_all({.inputs = {{{5, 3, 4}}}, .build = [](const std::vector<Tensor>& x) { return ops::sum_to(x[0], {5, 3, 1}); }});
}

TEST(Mish, FastMatchesRefGradientsAndSplits) {
  check_all({.inputs = {{{4, 50}, -8.0f, 8.0f}}, .build = [](const std::vector<Tensor>& x) { return ops::mish(x[0]); },
             .fast_tol = 1e-5f});
  // the saturated ends (the fast kernels clamp exp's argument at 20; below about -87 it underflows)
  check_all({.inputs = {{{4, 50}, -120.0f, 60.0f}}, .build = [](const std::vector<Tensor>& x) { return ops::mish(x[0]); },
             .fast_tol = 1e-5f});
}

TEST(Mish, MatchesTorchGoldenIncludingLargeInputs) {
  check_golden("mish", [](auto& x, const nlohmann::json&) { return ops::mish(x["x"]); });
}

TEST(GroupNorm, FastMatchesRefGradientsAndSplits) {
  check_all({.inputs = {{{2, 8, 5}, -2.0f, 3.0f}},
             .build  = [](const std::vector<Tensor>& x) { return ops::group_norm(x[0], 4); },
             .fd_tol = 5e-3f});
}

TEST(GroupNorm, FusedAffineFastMatchesRefGradientsAndSplits) {
  for (const graph::Shape& xs : {graph::Shape{2, 8, 5}, graph::Shape{2, 8, 3, 4}}) {
    SCOPED_TRACE(xs.str());
    check_all({.inputs = {{xs, -2.0f, 3.0f}, {{8}, 0.5f, 1.5f}, {{8}}},
               .build  = [](const std::vector<Tensor>& x) { return ops::group_norm(x[0], 4, 1e-5f, x[1], x[2]); },
               .fd_tol = 5e-3f});
  }
}

TEST(GroupNorm, BackwardKernelsWithWeightAndParamGradsMatchRefAndSplit) {
  const ops::GroupNormAttrs a{4, 1e-5f};
  for (const graph::Shape& xs : {graph::Shape{2, 8, 5}, graph::Shape{3, 8, 3, 4}}) {
    SCOPED_TRACE(xs.str());
    // backward kernels have no backward rule of their own: no gradients through them
    for (const OpCase& c : {OpCase{.inputs = {{xs, -1.0f, 1.0f, false}, {xs, -2.0f, 3.0f, false}, {{8}, 0.5f, 1.5f, false}},
                                   .build  = [=](const std::vector<Tensor>& x) { return ops::group_norm_backward(x[0], x[1], a, x[2]); }},
                            OpCase{.inputs = {{xs, -1.0f, 1.0f, false}, {xs, -2.0f, 3.0f, false}},
                                   .build  = [=](const std::vector<Tensor>& x) { return ops::group_norm_param_grads(x[0], x[1], a); }}}) {
      check_fast_matches_ref(c);
      check_split_invariance(c);
    }
  }
}

TEST(GroupNorm, MatchesTorchGolden) {  // unfused (xhat * w + b by broadcasting ops) and fused
  check_golden("group_norm_g4", [](auto& x, const nlohmann::json& a) {
    const Tensor xhat = ops::group_norm(x["x"], a["groups"].get<int>());
    return xhat * ops::reshape(x["w"], {1, 8, 1}) + ops::reshape(x["b"], {1, 8, 1});
  });
  check_golden("group_norm_g4", [](auto& x, const nlohmann::json& a) {
    return ops::group_norm(x["x"], a["groups"].get<int>(), 1e-5f, x["w"], x["b"]);
  });
}

TEST(GroupNorm, ChannelsMustDivideIntoGroups) {
  graph::Graph g;
  EXPECT_THROW(ops::group_norm(g.input("x", {2, 6, 4}), 4), Error);
}

TEST(Matmul, AllTransposesFastMatchesRefGradientsAndSplits) {
  for (bool ta : {false, true})
    for (bool tb : {false, true}) {
      SCOPED_TRACE(testing::Message() << "ta " << ta << " tb " << tb);
      const graph::Shape sa = ta ? graph::Shape{4, 70} : graph::Shape{70, 4};  // 70 rows: two row blocks
      const graph::Shape sb = tb ? graph::Shape{3, 4} : graph::Shape{4, 3};
      check_all({.inputs = {{sa}, {sb}},
                 .build  = [=](const std::vector<Tensor>& x) { return ops::matmul(x[0], x[1], ta, tb); }});
    }
}

// A linear layer on a few rows (m <= 4, B transposed) runs as dot products (dots_nt) over blocks of
// 64 of W's rows: 150 rows leave a tail block, k = 37 a tail of lanes.
TEST(Matmul, FewRowsAsDotProductsFastMatchesRefGradientsAndSplits) {
  for (std::int64_t m : {1, 3})
    check_all({.inputs = {{graph::Shape{m, 37}}, {graph::Shape{150, 37}}},
               .build  = [](const std::vector<Tensor>& x) { return ops::matmul(x[0], x[1], false, true); }});
}

TEST(Linear, MatchesTorchGolden) {
  check_golden("linear", [](auto& x, const nlohmann::json&) { return ops::matmul(x["x"], x["w"], false, true) + x["b"]; });
}

TEST(SinusoidalEmbedding, MatchesTorchGolden) {
  check_golden("sinusoidal_embedding_16",
               [](auto& x, const nlohmann::json& a) { return ops::sinusoidal_embedding(x["t"], a["dim"].get<int>()); });
}

TEST(MseLoss, MatchesTorchGoldenAndGradients) {
  check_golden("mse_loss", [](auto& x, const nlohmann::json&) { return ops::mse_loss(x["a"], x["b"]); });
  check_all({.inputs = {{{2, 3, 4}}, {{2, 3, 4}}},
             .build  = [](const std::vector<Tensor>& x) { return ops::mse_loss(x[0], x[1]); }});
}

}  // namespace
}  // namespace loom::test

namespace loom::test {
namespace {

TEST(Activation, ReluLeakyReluGeluTanh) {
  using graph::Tensor;
  const OpCase base{.inputs = {{{4, 30}, -3.0f, 3.0f}}, .build = {}, .fd_eps = 1e-3f, .fd_tol = 5e-3f};
  for (int k = 0; k < 4; ++k) {
    SCOPED_TRACE(k);
    OpCase c = base;
    c.build  = [k](const std::vector<Tensor>& x) {
      switch (k) {
        case 0: return ops::relu(x[0]);
        case 1: return ops::leaky_relu(x[0], 0.2f);
        case 2: return ops::gelu(x[0]);
        default: return ops::tanh(x[0]);
      }
    };
    check_all(c);
  }
}

}  // namespace
}  // namespace loom::test

namespace loom::test {
namespace {

TEST(Activation, MatchesTorchGolden) {
  check_golden("gelu", [](auto& x, const nlohmann::json&) { return ops::gelu(x["x"]); });
  check_golden("tanh", [](auto& x, const nlohmann::json&) { return ops::tanh(x["x"]); });
  check_golden("leaky_relu", [](auto& x, const nlohmann::json&) { return ops::leaky_relu(x["x"], 0.01f); });
}

}  // namespace
}  // namespace loom::test
