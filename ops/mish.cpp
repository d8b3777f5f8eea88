#include "ops/mish.h"

#include <cmath>

#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

void mish_ref(const KernelCtx& c) {
  for (std::int64_t i = 0; i < out_shape(c).numel(); ++i) {
    const float x = in(c, 0)[i];
    c.out[i]      = x * std::tanh(std::log1p(std::exp(x)));
  }
}

// fast: one exp instead of exp, log1p and tanh. With e = exp(x) and n = e (e + 2),
// tanh(softplus(x)) = ((1 + e)^2 - 1) / ((1 + e)^2 + 1) = n / (n + 2). exp is taken of min(x, 20):
// above 20, n / (n + 2) is 1.0f anyway, and n stays finite.
void mish_fast(const KernelCtx& c) {
  for_blocks(c.par, out_shape(c).numel(), 8192, [&](std::int64_t lo, std::int64_t hi) {
    const auto x = CMapA(in(c, 0) + lo, hi - lo);
    const auto e = x.min(20.0f).exp();
    const auto n = e * (e + 2.0f);
    MapA(c.out + lo, hi - lo) = x * n / (n + 2.0f);
  });
}

void mish_rule(graph::BackwardCtx& c) { c.set(0, mish_backward(c.dy, c.input(0))); }

void mish_backward_ref(const KernelCtx& c) {
  for (std::int64_t i = 0; i < out_shape(c).numel(); ++i) {
    const float x = in(c, 1)[i];
    const float t = std::tanh(std::log1p(std::exp(x)));
    const float s = 1.0f / (1.0f + std::exp(-x));
    c.out[i]      = in(c, 0)[i] * (t + x * s * (1.0f - t * t));
  }
}

// d mish / dx = t + x sigmoid(x) (1 - t^2) with t = n / (n + 2) as in mish_fast, sigmoid(x) =
// e / (1 + e) and 1 - t^2 = 4 (n + 1) / (n + 2)^2: one exp. Chunks of kChunk on the stack.
void mish_backward_fast(const KernelCtx& c) {
  constexpr std::int64_t kChunk = 256;
  for_blocks(c.par, out_shape(c).numel(), 8192, [&](std::int64_t lo, std::int64_t hi) {
    Eigen::Array<float, kChunk, 1> e, n;
    for (std::int64_t i = lo; i < hi; i += kChunk) {
      const std::int64_t len = std::min(kChunk, hi - i);
      const auto         dy  = CMapA(in(c, 0) + i, len);
      const auto         x   = CMapA(in(c, 1) + i, len);
      e.head(len)            = x.min(20.0f).exp();
      n.head(len)            = e.head(len) * (e.head(len) + 2.0f);
      const auto d           = n.head(len) + 2.0f;
      MapA(c.out + i, len)   = dy * (n.head(len) / d + x * (e.head(len) / (1.0f + e.head(len))) * (4.0f * (n.head(len) + 1.0f)) / (d * d));
    }
  });
}

}  // namespace

Tensor mish(Tensor x) { return x.graph().add_node(&mish_op, {x}, x.shape()); }

Tensor mish_backward(Tensor dy, Tensor x) {
  if (!(dy.shape() == x.shape())) dy.graph().fail("mish_backward", "dy {} and x {} differ", dy.shape().str(), x.shape().str());
  return dy.graph().add_node(&mish_backward_op, {dy, x}, x.shape());
}

const graph::OpDef mish_op          = {"mish", mish_ref, mish_fast, mish_rule};
const graph::OpDef mish_backward_op = {"mish_backward", mish_backward_ref, mish_backward_fast};

}  // namespace loom::ops
