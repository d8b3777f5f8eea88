// conv1d, conv1d_dx (ConvTranspose1d) and conv1d_dw: fast == ref, gradients, splits, PyTorch.
#include <gtest/gtest.h>

#include "graph/program.h"
#include "ops/conv1d_winograd.h"
#include "ops/conv2d_winograd.h"
#include "ops/ops.h"
#include "tests/ops/golden.h"
#include "tests/ops/op_harness.h"

namespace loom::test {
namespace {

using graph::Tensor;

TEST(Conv1d, FastMatchesRefGradientsAndSplits) {
  for (auto [s, p] : {std::pair{1, 2}, std::pair{2, 1}, std::pair{1, 0}}) {
    SCOPED_TRACE(testing::Message() << "stride " << s << " pad " << p);
    const int k = s == 2 ? 3 : 5;
    check_all({.inputs = {{{3, 4, 9}}, {{5, 4, k}}},
               .build  = [=](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], s, p); }});
  }
}

// the fused bias: gradients through all three inputs, and bit for bit the separate broadcast add
TEST(Conv1d, FusedBiasMatchesRefGradientsAndTheSeparateAdd) {
  check_all({.inputs = {{{3, 4, 9}}, {{5, 4, 5}}, {{5}}},
             .build  = [](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 1, 2, x[2]); }});
  // forward and all gradients of sum(y * r), fused and unfused, on the same inputs
  auto run = [](bool fused) {
    graph::Graph      g;
    const Tensor      x = g.input("x", {20, 8, 6}), w = g.input("w", {24, 8, 5}), b = g.input("b", {24});
    const Tensor      r = g.input("r", {20, 24, 6});
    const Tensor      y = fused ? ops::conv1d(x, w, 1, 2, b) : ops::add(ops::conv1d(x, w, 1, 2), ops::reshape(b, {1, 24, 1}));
    const Tensor      l = ops::sum(ops::mul(y, r));
    auto              grads = ops::gradients(l, {x, w, b});
    std::vector<Tensor> outs{y};
    outs.insert(outs.end(), grads.begin(), grads.end());
    graph::ParamStore ps;
    graph::Program    p(g, outs, ps);
    std::uint64_t     i = 0;
    for (const Tensor& in : {x, w, b, r}) fill_uniform(p.input(in), 9, i++, -1, 1);
    p.run(graph::SerialParallel{});
    std::vector<std::vector<float>> vals;
    for (const Tensor& o : outs) vals.emplace_back(p.value(o).begin(), p.value(o).end());
    return vals;
  };
  EXPECT_EQ(run(true), run(false));
}

// issue 29: an empty batch divided by zero when the work was split over output channels
TEST(Conv1d, EmptyBatchRunsAndWritesNothing) {
  graph::Graph      g;
  const Tensor      x = g.input("x", {0, 4, 9}), w = g.input("w", {5, 4, 5});
  const Tensor      y = ops::conv1d(x, w, 1, 2);
  graph::ParamStore ps;
  graph::Program    p(g, {y}, ps);
  fill_uniform(p.input(w), 9, 0, -1, 1);
  p.run(graph::SerialParallel{});
  EXPECT_EQ(p.value(y).size(), 0u);
}

TEST(Conv1d, DxFastMatchesRefGradientsAndSplits) {  // the transposed convolution, k4 s2 p1
  check_all({.inputs = {{{2, 4, 4}}, {{4, 3, 4}}},
             .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dx(x[0], x[1], 8, 2, 1); }});
}

TEST(Conv1d, DwFastMatchesRefGradientsAndSplits) {
  // 18 batch rows, 70 output channels; 300 rows x 4 steps: two batch steps summed (1,024 inner
  // columns per step), the second partial; then 30 x 5 = 150 (ci, kk) columns: five column blocks
  for (const OpCase& big : {OpCase{.inputs = {{{18, 70, 4}}, {{18, 2, 8}}},
                                   .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dw(x[0], x[1], 3, 2, 1); }},
                            OpCase{.inputs = {{{300, 3, 4}}, {{300, 2, 8}}},
                                   .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dw(x[0], x[1], 3, 2, 1); }},
                            OpCase{.inputs = {{{3, 4, 8}}, {{3, 30, 8}}},
                                   .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dw(x[0], x[1], 5, 1, 2); }}}) {
    check_fast_matches_ref(big);
    check_split_invariance(big);
  }
  check_gradients({.inputs = {{{3, 5, 4}}, {{3, 2, 8}}},
                   .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dw(x[0], x[1], 3, 2, 1); }});
}

TEST(Conv1d, LargeChannelCountsMatchRef) {  // GEMM blocking paths of Eigen
  check_fast_matches_ref({.inputs = {{{2, 96, 16}}, {{80, 96, 5}}},
                          .build  = [](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 1, 2); },
                          .fast_tol = 1e-5f});
}

TEST(Conv1d, BatchChunksMatchRefAndSplit) {  // 18 rows: two full chunks of 8 and a partial one
  for (const OpCase& c : {OpCase{.inputs = {{{18, 6, 8}}, {{5, 6, 3}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 2, 1); }},
                          OpCase{.inputs = {{{18, 5, 4}}, {{5, 6, 4}}},
                                 .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dx(x[0], x[1], 8, 2, 1); }}}) {
    check_fast_matches_ref(c);
    check_split_invariance(c);
  }
}

TEST(Conv1d, LongBatchesWithATailMatchRefAndSplit) {
  // 70 rows: eight full chunks of 8 and a partial one, with the fused bias, stride 2, the
  // transposed convolution (k4 s2 p1) and the weight gradient's batch steps
  for (const OpCase& c :
       {OpCase{.inputs   = {{{70, 20, 16}}, {{24, 20, 5}}, {{24}}},
               .build    = [](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 1, 2, x[2]); },
               .fast_tol = 1e-5f},
        OpCase{.inputs = {{{70, 6, 9}}, {{5, 6, 3}}}, .build = [](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 2, 1); }},
        OpCase{.inputs = {{{70, 5, 4}}, {{5, 6, 4}}},
               .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dx(x[0], x[1], 8, 2, 1); }},
        OpCase{.inputs = {{{70, 24, 16}}, {{70, 20, 16}}},
               .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dw(x[0], x[1], 5, 1, 2); },
               .fast_tol = 1e-5f}}) {  // 70 x 4 tiles: the Winograd kernels (as the first case)
    check_fast_matches_ref(c);
    check_split_invariance(c);
  }
}

// Sampling's convolutions (fewer than 64 output positions in the batch) run as dot products of the
// weight rows with the transposed input windows (ops::dots_nt): the U-Net's batch-1 widths, three
// batch rows, stride 2, (ci, kk) lengths off multiples of 8 and channel counts off the 24-row items;
// its transposed convolutions per block of input channels.
TEST(Conv1d, SamplingDotProductsMatchRefAndSplit) {
  struct Geo {
    std::int64_t b, ci, t, co;
    int          k, s, p;
    bool         bias;
  };
  for (const Geo& c : {Geo{1, 256, 4, 256, 5, 1, 2, true}, Geo{1, 512, 4, 128, 1, 1, 0, true}, Geo{3, 3, 16, 50, 5, 1, 2, true},
                       Geo{1, 64, 16, 64, 3, 2, 1, true}, Geo{2, 7, 9, 25, 5, 1, 0, false}, Geo{1, 2, 16, 64, 5, 1, 2, false}}) {
    SCOPED_TRACE(testing::Message() << "b " << c.b << " ci " << c.ci << " t " << c.t << " co " << c.co << " k " << c.k
                                    << " s " << c.s << " p " << c.p);
    std::vector<InputSpec> in{{{c.b, c.ci, c.t}}, {{c.co, c.ci, c.k}}};
    if (c.bias) in.push_back({{c.co}});
    const OpCase oc{.inputs   = in,
                    .build    = [=](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], c.s, c.p, c.bias ? x[2] : Tensor{}); },
                    .fast_tol = 1e-5f};
    check_fast_matches_ref(oc);
    check_split_invariance(oc);
  }
  // the transposed convolutions (k4 s2 p1) at the U-Net's batch-1 widths, and 37 input channels
  // over three batch rows (blocks of 16 channels with a partial last one)
  for (const OpCase& oc : {OpCase{.inputs   = {{{1, 128, 4}}, {{128, 128, 4}}},
                                  .build    = [](const std::vector<Tensor>& x) { return ops::conv1d_dx(x[0], x[1], 8, 2, 1); },
                                  .fast_tol = 1e-5f},
                           OpCase{.inputs = {{{3, 20, 8}}, {{20, 37, 4}}},
                                  .build  = [](const std::vector<Tensor>& x) { return ops::conv1d_dx(x[0], x[1], 16, 2, 1); }}}) {
    check_fast_matches_ref(oc);
    check_split_invariance(oc);
  }
}

// Batches of at least winograd::kMinCols tiles of 4 outputs take the Winograd F(4, k) kernels
// (ops/conv1d_winograd.h) in all three passes: forward, conv1d_dx (its adjoint) and conv1d_dw.
// Channel counts off multiples of 8 (the transforms' vector tails), a partial last tile, both
// kernel sizes and every padding from 0 to k - 1.
TEST(Conv1d, WinogradMatchesRefAndSplits) {
  struct Geo {
    std::int64_t b, ci, t, co;
    int          k, p;
    bool         bias;
  };
  for (const Geo& c : {Geo{20, 12, 14, 20, 5, 2, true}, Geo{16, 9, 16, 11, 3, 1, false}, Geo{24, 10, 13, 7, 5, 0, false},
                       Geo{16, 8, 16, 8, 5, 4, true}, Geo{16, 20, 16, 36, 3, 2, false}, Geo{64, 3, 4, 17, 5, 2, true}}) {
    SCOPED_TRACE(testing::Message() << "b " << c.b << " ci " << c.ci << " t " << c.t << " co " << c.co << " k " << c.k
                                    << " p " << c.p);
    const std::int64_t to = c.t + 2 * c.p - c.k + 1;
    ASSERT_TRUE(ops::winograd::applies(c.b, to, c.k, 1, c.p));                // forward and weight gradient
    ASSERT_TRUE(ops::winograd::applies(c.b, c.t, c.k, 1, c.k - 1 - c.p));     // conv1d_dx
    std::vector<InputSpec> in{{{c.b, c.ci, c.t}}, {{c.co, c.ci, c.k}}};
    if (c.bias) in.push_back({{c.co}});
    const OpCase oc{.inputs   = in,
                    .build    = [=](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 1, c.p, c.bias ? x[2] : Tensor{}); },
                    .fast_tol = 1e-5f};
    check_fast_matches_ref(oc);
    check_split_invariance(oc);
  }
}

// At the small U-Net's widths the transformed sums stay within 1e-5 of the double reference.
TEST(Conv1d, WinogradAtUnetWidthsMatchesRef) {
  check_fast_matches_ref({.inputs   = {{{16, 128, 16}}, {{128, 128, 5}}},
                          .build    = [](const std::vector<Tensor>& x) { return ops::conv1d(x[0], x[1], 1, 2); },
                          .fast_tol = 1e-5f});
}

TEST(Conv1d, ForwardMatchesTorchGolden) {
  for (const char* name : {"conv1d_k5_s1_p2", "conv1d_k3_s2_p1"})
    check_golden(name, [](auto& x, const nlohmann::json& a) {
      Tensor y = ops::conv1d(x["x"], x["w"], a["stride"].get<int>(), a["pad"].get<int>());
      return ops::add(y, ops::reshape(x["b"], {1, x["b"].dim(0), 1}));
    });
}

TEST(ConvTranspose1d, MatchesTorchGolden) {
  check_golden("conv_transpose1d_k4_s2_p1", [](auto& x, const nlohmann::json& a) {
    const int    s = a["stride"].get<int>(), p = a["pad"].get<int>();
    const Tensor in = x["x"], w = x["w"];
    Tensor       y  = ops::conv1d_dx(in, w, (in.dim(2) - 1) * s - 2 * p + w.dim(2), s, p);
    return ops::add(y, ops::reshape(x["b"], {1, w.dim(1), 1}));
  });
}

TEST(Conv1d, ShapeErrorNamesOpAndScope) {
  graph::Graph g;
  Tensor       x = g.input("x", {2, 3, 16});
  try {
    ops::conv1d(graph::Scope(g) / "down_modules" / 1 / "blocks" / 0, ops::reshape(x, {2, 6, 8}), 8, 5);
    Tensor w = g.input("w", {8, 4, 5});
    ops::conv1d(x, w);
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("conv1d"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("3 channels, w expects 4"), std::string::npos) << e.what();
  }
  try {
    auto guard = (graph::Scope(g) / "down_modules" / 1).enter();
    ops::conv1d(x, g.input("w2", {8, 4, 5}));
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("at down_modules.1"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace loom::test

namespace loom::test {
namespace {

// Programs compiled with frozen parameters keep the Winograd passes' transformed weights across
// runs (graph::CompileOptions::frozen_params): the same bits as an ordinary program on new inputs;
// stale once the weights change, until invalidate_caches().
TEST(Conv1d, FrozenProgramsKeepTheTransformedWeights) {
  graph::Graph g;
  const Tensor x = g.input("x", {16, 8, 16}), dy = g.input("dy", {16, 12, 16}), x2 = g.input("x2", {2, 4, 8, 8});
  const Tensor w  = g.param("w", {12, 8, 5}, graph::ParamInit::uniform(0.3f));
  const Tensor wt = g.param("wt", {12, 8, 5}, graph::ParamInit::uniform(0.3f));
  const Tensor w2 = g.param("w2", {6, 4, 3, 3}, graph::ParamInit::uniform(0.3f));
  ASSERT_TRUE(ops::winograd::applies(16, 16, 5, 1, 2));         // conv1d and conv1d_dx (pad 4 - 2)
  ASSERT_TRUE(ops::winograd2d::applies(2, 8, 8, 3, 3, 1, 1));   // conv2d
  const std::vector<Tensor> outs{ops::conv1d(x, w, 1, 2), ops::conv1d_dx(dy, wt, 16, 1, 2), ops::conv2d(x2, w2, 1, 1)};
  graph::ParamStore ps;
  ps.init_from(g, 3);
  graph::Program plain(g, outs, ps), frozen(g, outs, ps, {.frozen_params = true});
  auto run = [&](graph::Program& p, std::uint64_t seed) {
    std::uint64_t i = 0;
    for (const Tensor& in : {x, dy, x2}) fill_uniform(p.input(in), seed, i++, -1, 1);
    p.run(graph::SerialParallel{});
    std::vector<std::vector<float>> vals;
    for (const Tensor& o : outs) vals.emplace_back(p.value(o).begin(), p.value(o).end());
    return vals;
  };
  for (std::uint64_t seed = 1; seed <= 3; ++seed) EXPECT_EQ(run(frozen, seed), run(plain, seed)) << "run " << seed;
  for (const char* name : {"w", "wt", "w2"})
    for (float& v : ps.at(name).value.span()) v *= 2.0f;
  const auto stale = run(frozen, 4), fresh = run(plain, 4);
  for (std::size_t k = 0; k < outs.size(); ++k) EXPECT_NE(stale[k], fresh[k]) << "output " << k << " kept its transformed weights";
  frozen.invalidate_caches();
  EXPECT_EQ(run(frozen, 5), run(plain, 5));
}

}  // namespace
}  // namespace loom::test
