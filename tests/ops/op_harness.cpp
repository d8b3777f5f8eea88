#include "tests/ops/op_harness.h"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>

#include "common/hash.h"
#include "graph/program.h"
#include "common/rng.h"
#include "ops/ops.h"

namespace loom::test {

using graph::Tensor;

void fill_uniform(std::span<float> v, std::uint64_t seed, std::uint64_t index, float lo, float hi) {
  Rng rng = Rng(seed).split(index);
  for (float& x : v) x = rng.uniform(lo, hi);
}

namespace {

// Splits every loop into single items, last first, on rotating workers: the worst a scheduler
// could do, reproducibly.
class SplitParallel final : public graph::Parallel {
 public:
  int  workers() const override { return 3; }
  void for_range(std::int64_t n, std::int64_t, graph::RangeFn fn) const override {
    for (std::int64_t i = n - 1; i >= 0; --i) fn(i, i + 1, static_cast<int>(i % 3));
  }
};

struct Built {
  graph::Graph                    g;
  graph::ParamStore               params;
  std::vector<Tensor>             xs, grads;
  Tensor                          r, out, loss;
  std::unique_ptr<graph::Program> prog;
};

std::unique_ptr<Built> build(const OpCase& c) {
  auto b = std::make_unique<Built>();
  for (std::size_t i = 0; i < c.inputs.size(); ++i) {
    // fmt rather than "x" + std::to_string(i): GCC 12 -O3 warns falsely (-Wrestrict) on the latter.
    b->xs.push_back(b->g.input(fmt::format("x{}", i), c.inputs[i].shape));
  }
  b->out = c.build(b->xs);
  b->r   = b->g.input("r", b->out.shape());
  b->loss = ops::sum(ops::mul(b->out, b->r));
  std::vector<Tensor> wrt;
  for (std::size_t i = 0; i < c.inputs.size(); ++i)
    if (c.inputs[i].grad) wrt.push_back(b->xs[i]);
  if (!wrt.empty()) b->grads = ops::gradients(b->loss, wrt);
  std::vector<Tensor> outs{b->out, b->loss};  // the loss keeps r in the program when no gradient is checked
  outs.insert(outs.end(), b->grads.begin(), b->grads.end());
  b->prog = std::make_unique<graph::Program>(b->g, outs, b->params, graph::CompileOptions{.workers = 3});
  for (std::size_t i = 0; i < c.inputs.size(); ++i)
    fill_uniform(b->prog->input(b->xs[i]), 7, i, c.inputs[i].lo, c.inputs[i].hi);
  fill_uniform(b->prog->input(b->r), 7, 1000, -1.0f, 1.0f);
  return b;
}

std::vector<std::vector<float>> results(const Built& b) {
  std::vector<std::vector<float>> res;
  auto v = b.prog->value(b.out);
  res.emplace_back(v.begin(), v.end());
  for (const Tensor& gt : b.grads) {
    auto gv = b.prog->value(gt);
    res.emplace_back(gv.begin(), gv.end());
  }
  return res;
}

double loss_on_host(const Built& b) {
  auto   o = b.prog->value(b.out);
  auto   r = b.prog->value(b.r);
  double l = 0.0;
  for (std::size_t i = 0; i < o.size(); ++i) l += static_cast<double>(o[i]) * r[i];
  return l;
}

float max_abs(std::span<const float> v) {
  float m = 0.0f;
  for (float x : v) m = std::max(m, std::fabs(x));
  return m;
}

}  // namespace

void check_fast_matches_ref(const OpCase& c) {
  auto b = build(c);
  b->prog->run(graph::SerialParallel{}, /*reference=*/true);
  const auto ref = results(*b);
  b->prog->run(graph::SerialParallel{}, /*reference=*/false);
  const auto fast = results(*b);
  for (std::size_t k = 0; k < ref.size(); ++k) {
    const float scale = std::max(1.0f, max_abs(ref[k]));
    for (std::size_t i = 0; i < ref[k].size(); ++i)
      ASSERT_LE(std::fabs(fast[k][i] - ref[k][i]), c.fast_tol * scale)
          << (k == 0 ? "output" : "gradient " + std::to_string(k - 1)) << " element " << i << ": fast " << fast[k][i]
          << " ref " << ref[k][i];
  }
}

void check_gradients(const OpCase& c) {
  auto b = build(c);
  b->prog->run(graph::SerialParallel{}, true);
  const auto analytic = results(*b);
  std::size_t gi      = 0;
  for (std::size_t i = 0; i < c.inputs.size(); ++i) {
    if (!c.inputs[i].grad) continue;
    const std::vector<float>& ad    = analytic[1 + gi++];
    const float               scale = std::max(1.0f, max_abs(ad));
    std::span<float>          x     = b->prog->input(b->xs[i]);
    for (std::size_t j = 0; j < x.size(); ++j) {
      const float saved = x[j];
      x[j]              = saved + c.fd_eps;
      b->prog->run(graph::SerialParallel{}, true);
      const double lp = loss_on_host(*b);
      x[j]            = saved - c.fd_eps;
      b->prog->run(graph::SerialParallel{}, true);
      const double lm = loss_on_host(*b);
      x[j]            = saved;
      const double fd = (lp - lm) / (2.0 * c.fd_eps);
      ASSERT_LE(std::fabs(fd - ad[j]), c.fd_tol * scale)
          << "d loss / d input " << i << " element " << j << ": finite difference " << fd << ", autodiff " << ad[j];
    }
  }
}

void check_split_invariance(const OpCase& c) {
  auto b = build(c);
  b->prog->run(graph::SerialParallel{});
  Hasher h1;
  for (const auto& v : results(*b)) h1.add(std::span<const float>(v));
  b->prog->run(SplitParallel{});
  Hasher h2;
  for (const auto& v : results(*b)) h2.add(std::span<const float>(v));
  EXPECT_EQ(h1.digest(), h2.digest()) << "results depend on how the work was split";
}

}  // namespace loom::test
