// layer_norm, softmax, the fused multi-head attention (with causal, memory and padding masks and
// weight dropout) and dropout: fast == ref, finite differences, split invariance, PyTorch goldens;
// dropout semantics (rates within binomial bounds, seeds, steps, whole-sample blocks).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "graph/program.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "tests/ops/golden.h"
#include "tests/ops/op_harness.h"

namespace loom::test {
namespace {

using graph::Tensor;
constexpr float kInf = std::numeric_limits<float>::infinity();

TEST(LayerNorm, FastMatchesRefGradientsAndSplits) {
  check_all({.inputs = {{{3, 5, 16}, -2.0f, 3.0f}}, .build = [](const std::vector<Tensor>& x) { return ops::layer_norm(x[0]); },
             .fd_tol = 5e-3f});
  // the affine module: weight and bias gradients through the broadcasting rules
  check_all({.inputs = {{{4, 6}, -2.0f, 3.0f}, {{6}}, {{6}}},
             .build  = [](const std::vector<Tensor>& x) { return ops::layer_norm(x[0]) * x[1] + x[2]; },
             .fd_tol = 5e-3f});
}

TEST(LayerNorm, MatchesTorchGolden) {
  check_golden("layer_norm", [](auto& x, const nlohmann::json&) { return ops::layer_norm(x["x"]) * x["w"] + x["b"]; },
               1e-5f, "transformer_ops.json");
}

TEST(LayerNorm, ModuleNamesItsParameters) {
  graph::Graph g;
  ops::layer_norm(graph::Scope(g) / "norm1", g.input("x", {2, 3, 8}));
  ASSERT_EQ(g.params().size(), 2u);
  EXPECT_EQ(g.params()[0].node().name, "norm1.weight");
  EXPECT_EQ(g.params()[1].node().name, "norm1.bias");
}

TEST(Softmax, FastMatchesRefGradientsAndSplits) {
  check_all({.inputs = {{{6, 13}, -5.0f, 5.0f}}, .build = [](const std::vector<Tensor>& x) { return ops::softmax(x[0]); },
             .fd_eps = 1e-3f, .fd_tol = 5e-3f});
}

TEST(Softmax, MatchesTorchGoldenAndIsStableForLargeInputs) {
  check_golden("softmax", [](auto& x, const nlohmann::json&) { return ops::softmax(x["x"]); }, 1e-5f, "transformer_ops.json");
  graph::Graph      g;
  const Tensor      x = g.input("x", {1, 3}), y = ops::softmax(x);
  graph::ParamStore ps;
  graph::Program    p(g, {y}, ps);
  const float       big[] = {1000.0f, 1000.0f, -1000.0f};
  std::copy(std::begin(big), std::end(big), p.input(x).begin());
  p.run(graph::SerialParallel{});
  EXPECT_FLOAT_EQ(p.value(y)[0], 0.5f);
  EXPECT_FLOAT_EQ(p.value(y)[1], 0.5f);
  EXPECT_EQ(p.value(y)[2], 0.0f);
}

TEST(Attention, CrossAttentionWithAnInputMaskFastRefGradientsSplits) {
  // q [2, 5, 8], k/v [2, 7, 8], 2 heads, an additive mask fed as an input (finite values)
  check_all({.inputs = {{{2, 5, 8}}, {{2, 7, 8}}, {{2, 7, 8}}, {{5, 7}, -2.0f, 0.0f, false}},
             .build  = [](const std::vector<Tensor>& x) { return ops::attention(x[0], x[1], x[2], 2, x[3]); },
             .fd_tol = 5e-3f, .fast_tol = 1e-5f});
}

TEST(Attention, CausalAndMemoryMasksFastRefGradientsSplits) {
  check_all({.inputs = {{{3, 6, 8}}, {{3, 6, 8}}, {{3, 6, 8}}},
             .build  = [](const std::vector<Tensor>& x) {
               return ops::attention(x[0], x[1], x[2], 4, ops::causal_mask(x[0].graph(), 6));
             },
             .fd_tol = 5e-3f, .fast_tol = 1e-5f});
  check_all({.inputs = {{{2, 6, 8}}, {{2, 3, 8}}, {{2, 3, 8}}},
             .build  = [](const std::vector<Tensor>& x) {
               return ops::attention(x[0], x[1], x[2], 2, ops::memory_mask(x[0].graph(), 6, 3));
             },
             .fd_tol = 5e-3f, .fast_tol = 1e-5f});
}

TEST(Attention, PaddingMaskBroadcastsAndFullyMaskedRowsAreZero) {
  // [B, 1, Lk] padding mask; sample 1 has every key masked -> its output is exactly zero
  auto build = [](const std::vector<Tensor>& x) {
    std::vector<float> m = {0, -kInf, 0, 0, -kInf, -kInf, -kInf, -kInf};
    return ops::attention(x[0], x[1], x[2], 2, ops::mask_constant(x[0].graph(), {2, 1, 4}, m));
  };
  check_all({.inputs = {{{2, 3, 4}}, {{2, 4, 4}}, {{2, 4, 4}}}, .build = build, .fd_tol = 5e-3f, .fast_tol = 1e-5f});
  graph::Graph g;
  const Tensor q = g.input("q", {2, 3, 4}), k = g.input("k", {2, 4, 4}), v = g.input("v", {2, 4, 4});
  const Tensor y = build({q, k, v});
  graph::ParamStore ps;
  graph::Program    p(g, {y}, ps);
  for (Tensor t : {q, k, v}) fill_uniform(p.input(t), 3, static_cast<std::uint64_t>(t.id()), -1, 1);
  p.run(graph::SerialParallel{});
  for (int i = 12; i < 24; ++i) EXPECT_EQ(p.value(y)[static_cast<std::size_t>(i)], 0.0f) << i;
}

TEST(Attention, WeightDropoutFastRefGradientsSplits) {
  check_all({.inputs = {{{2, 5, 8}}, {{2, 5, 8}}, {{2, 5, 8}}, {{4}, 0.0f, 65535.0f, false}},
             .build  = [](const std::vector<Tensor>& x) {
               return ops::attention(x[0], x[1], x[2], 2, ops::causal_mask(x[0].graph(), 5), {x[3], 0.3f, 11});
             },
             .fd_tol = 5e-3f, .fast_tol = 1e-5f});
}

TEST(Attention, ShapeErrorsNameTheOpAndScope) {
  graph::Graph g;
  auto         guard = (graph::Scope(g) / "decoder" / "layers" / 0).enter();
  try {
    ops::attention(g.input("q", {2, 5, 8}), g.input("k", {2, 7, 8}), g.input("v", {2, 7, 8}), 3);
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("attention at decoder.layers.0"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("does not split into 3 heads"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ops::attention(g.input("q2", {2, 5, 8}), g.input("k2", {2, 7, 8}), g.input("v2", {2, 7, 8}), 2,
                              g.input("m", {5, 6})),
               Error);
}

TEST(Attention, MasksAreDps) {
  // DP: mask[i][j] = 0 iff j <= i; memory_mask[t][s] = 0 iff t >= s - 1
  const auto c = ops::causal_mask_values(4);
  const auto m = ops::memory_mask_values(4, 3);
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) EXPECT_EQ(c[static_cast<std::size_t>(i * 4 + j)], j <= i ? 0.0f : -kInf);
  EXPECT_EQ(m[0 * 3 + 2], -kInf);  // action token 0 sees time and obs 0, not obs 1
  EXPECT_EQ(m[0 * 3 + 1], 0.0f);
  EXPECT_EQ(m[1 * 3 + 2], 0.0f);
}

TEST(MultiheadAttention, MatchesTorchGoldenWithMemoryMask) {
  check_golden("mha_memory_mask", [](auto& x, const nlohmann::json& a) {
    graph::Graph& g = x["q"].graph();
    return ops::multihead_attention(x["q"], x["kv"], x["kv"], a["heads"].get<int>(), x["w_in"], x["b_in"], x["w_out"],
                                    x["b_out"], ops::memory_mask(g, a["t"].get<int>(), a["s"].get<int>()));
  }, 1e-5f, "transformer_ops.json");
}

TEST(MultiheadAttention, MatchesTorchGoldenCausalSelfAttention) {
  check_golden("mha_causal_self", [](auto& x, const nlohmann::json& a) {
    graph::Graph& g = x["x"].graph();
    return ops::multihead_attention(x["x"], x["x"], x["x"], a["heads"].get<int>(), x["w_in"], x["b_in"], x["w_out"],
                                    x["b_out"], ops::causal_mask(g, a["t"].get<int>()));
  }, 1e-5f, "transformer_ops.json");
}

TEST(MultiheadAttention, ParameterNamesAreTorchs) {
  graph::Graph g;
  const Tensor x = g.input("x", {2, 4, 16});
  ops::multihead_attention(graph::Scope(g) / "self_attn", x, x, x, 4);
  std::vector<std::string> names;
  for (const Tensor& p : g.params()) names.push_back(p.node().name + " " + p.shape().str());
  EXPECT_EQ(names, (std::vector<std::string>{"self_attn.in_proj_weight [48, 16]", "self_attn.in_proj_bias [48]",
                                             "self_attn.out_proj.weight [16, 16]", "self_attn.out_proj.bias [16]"}));
}

// ---- dropout ---------------------------------------------------------------------------------

TEST(Dropout, FastMatchesRefGradientsAndSplits) {
  const OpCase big{.inputs = {{{3, 12000}}, {{4}, 0.0f, 65535.0f, false}},  // > 2 blocks of 16384
                   .build  = [](const std::vector<Tensor>& x) { return ops::dropout(x[0], x[1], 0.25f, 5); }};
  check_fast_matches_ref(big);
  check_split_invariance(big);
  check_all({.inputs = {{{4, 9}}, {{4}, 0.0f, 65535.0f, false}},
             .build  = [](const std::vector<Tensor>& x) { return ops::dropout(x[0], x[1], 0.25f, 5); }});
  check_all({.inputs = {{{6, 3, 5}}, {{4}, 0.0f, 65535.0f, false}},
             .build  = [](const std::vector<Tensor>& x) { return ops::modality_dropout(x[0], x[1], 0.4f, 9); }});
}

// Runs y = op(x = 1, seed) and returns y.
std::vector<float> run_dropout(const graph::Shape& shape, std::uint64_t seed, bool modality, float p, std::uint64_t salt,
                               bool rescale = false, std::uint32_t part_first = 0, std::uint32_t part_batch = 1) {
  graph::Graph g;
  const Tensor x = g.input("x", shape), s = ops::dropout_seed(g);
  const Tensor y = modality ? ops::modality_dropout(x, s, p, salt, rescale) : ops::dropout(x, s, p, salt);
  graph::ParamStore ps;
  graph::Program    prog(g, {y}, ps, {.workers = 2});
  std::fill(prog.input(x).begin(), prog.input(x).end(), 1.0f);
  ops::set_dropout_seed(prog.input(s), seed, part_first, part_batch);
  prog.run(runtime::TbbParallel(2));
  auto v = prog.value(y);
  return {v.begin(), v.end()};
}

// |dropped - n p| within 5 standard deviations of Binomial(n, p): fails by chance with p < 1e-6
void expect_binomial(std::int64_t dropped, std::int64_t n, double p) {
  const double sd = std::sqrt(static_cast<double>(n) * p * (1 - p));
  EXPECT_LE(std::fabs(static_cast<double>(dropped) - static_cast<double>(n) * p), 5 * sd) << dropped << " of " << n;
}

TEST(Dropout, ElementRateScalingSeedsAndSteps) {
  const float p = 0.1f;
  const auto  a = run_dropout({200, 500}, 42, false, p, 1);
  std::int64_t zeros = 0;
  for (float v : a) {
    if (v == 0.0f) ++zeros;
    else EXPECT_FLOAT_EQ(v, 1.0f / (1.0f - p));  // inverted scaling
  }
  expect_binomial(zeros, static_cast<std::int64_t>(a.size()), p);
  EXPECT_EQ(a, run_dropout({200, 500}, 42, false, p, 1)) << "same seed, same mask";
  EXPECT_NE(a, run_dropout({200, 500}, 43, false, p, 1)) << "next step's seed, new mask";
  EXPECT_NE(a, run_dropout({200, 500}, 42, false, p, 2)) << "another layer, new mask";
}

TEST(Dropout, ModalityDropsWholeSamplesWithoutRescale) {
  const float  p = 0.37f;  // issue 5's state-feature rate
  std::int64_t dropped = 0, samples = 0;
  for (std::uint64_t step = 0; step < 20; ++step) {
    const auto y = run_dropout({256, 2, 8}, 1000 + step, true, p, 3);
    for (int b = 0; b < 256; ++b, ++samples) {
      const float first = y[static_cast<std::size_t>(b * 16)];
      for (int i = 0; i < 16; ++i) ASSERT_EQ(y[static_cast<std::size_t>(b * 16 + i)], first) << "one decision per sample";
      ASSERT_TRUE(first == 0.0f || first == 1.0f) << "no rescale by default";
      if (first == 0.0f) ++dropped;
    }
  }
  expect_binomial(dropped, samples, p);
  const auto r = run_dropout({64, 4}, 5, true, 0.5f, 3, true);
  for (float v : r) EXPECT_TRUE(v == 0.0f || v == 2.0f) << "rescale on request";
}

// A graph of 3 samples computing samples 4..6 of a batch of 8 (a data-parallel shard) draws the
// masks the whole batch's graph draws there, element-wise and per sample.
TEST(Dropout, APartOfABatchDrawsTheWholeBatchsMasksForItsSamples) {
  for (const bool modality : {false, true}) {
    const auto whole = run_dropout({8, 5, 7}, 9, modality, 0.4f, 4);
    const auto part  = run_dropout({3, 5, 7}, 9, modality, 0.4f, 4, false, 4, 3);
    EXPECT_EQ(part, std::vector<float>(whole.begin() + 4 * 35, whole.begin() + 7 * 35)) << "modality " << modality;
    EXPECT_NE(part, std::vector<float>(whole.begin(), whole.begin() + 3 * 35)) << "not the first samples' masks";
  }
}

TEST(Dropout, SeedRoundTripsAndBadArgumentsAreErrors) {
  std::vector<float> s(4);
  for (std::uint64_t seed : {0ull, 1ull, 0xdeadbeefcafef00dull, ~0ull}) {
    ops::set_dropout_seed(s, seed);
    EXPECT_EQ(ops::read_dropout_seed(s.data()), seed);
  }
  graph::Graph g;
  EXPECT_THROW(ops::dropout(g.input("x", {3}), ops::dropout_seed(g), 1.0f, 0), Error);
  EXPECT_THROW(ops::dropout(g.input("y", {3}), g.input("s", {3}), 0.1f, 0), Error);
}

}  // namespace
}  // namespace loom::test
