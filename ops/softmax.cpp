#include "ops/softmax.h"

#include <algorithm>
#include <cmath>

#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

void softmax_row(float* y, const float* x, std::int64_t n) {
  float m = x[0];
  for (std::int64_t i = 1; i < n; ++i) m = std::max(m, x[i]);
  double s = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    y[i] = std::exp(x[i] - m);
    s += y[i];
  }
  const float inv = static_cast<float>(1.0 / s);
  for (std::int64_t i = 0; i < n; ++i) y[i] *= inv;
}

void softmax_backward_row(float* dx, const float* dy, const float* y, std::int64_t n) {
  double s = 0.0;
  for (std::int64_t i = 0; i < n; ++i) s += static_cast<double>(dy[i]) * y[i];
  const float sf = static_cast<float>(s);
  for (std::int64_t i = 0; i < n; ++i) dx[i] = y[i] * (dy[i] - sf);
}

namespace {

// reference: the textbook formula in double (exp of the shifted values, then normalise)
void softmax_ref(const KernelCtx& c) {
  const std::int64_t n = out_shape(c).dim(-1), rows = out_shape(c).numel() / std::max<std::int64_t>(n, 1);
  for (std::int64_t r = 0; r < rows; ++r) {
    const float* x = in(c, 0) + r * n;
    double       m = x[0], s = 0.0;
    for (std::int64_t i = 1; i < n; ++i) m = std::max(m, static_cast<double>(x[i]));
    for (std::int64_t i = 0; i < n; ++i) s += std::exp(x[i] - m);
    for (std::int64_t i = 0; i < n; ++i) c.out[r * n + i] = static_cast<float>(std::exp(x[i] - m) / s);
  }
}

void softmax_fast(const KernelCtx& c) {
  const std::int64_t n = out_shape(c).dim(-1), rows = out_shape(c).numel() / std::max<std::int64_t>(n, 1);
  c.par.for_range(rows, grain_for(n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t r = lo; r < hi; ++r) softmax_row(c.out + r * n, in(c, 0) + r * n, n);
  });
}

void softmax_rule(graph::BackwardCtx& c) { c.set(0, softmax_backward(c.dy, c.y)); }

void softmax_backward_ref(const KernelCtx& c) {  // inputs: dy, y
  const std::int64_t n = out_shape(c).dim(-1), rows = out_shape(c).numel() / std::max<std::int64_t>(n, 1);
  for (std::int64_t r = 0; r < rows; ++r) {
    const float *dy = in(c, 0) + r * n, *y = in(c, 1) + r * n;
    double       s  = 0.0;
    for (std::int64_t i = 0; i < n; ++i) s += static_cast<double>(dy[i]) * y[i];
    for (std::int64_t i = 0; i < n; ++i) c.out[r * n + i] = static_cast<float>(y[i] * (dy[i] - s));
  }
}

void softmax_backward_fast(const KernelCtx& c) {
  const std::int64_t n = out_shape(c).dim(-1), rows = out_shape(c).numel() / std::max<std::int64_t>(n, 1);
  c.par.for_range(rows, grain_for(n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t r = lo; r < hi; ++r) softmax_backward_row(c.out + r * n, in(c, 0) + r * n, in(c, 1) + r * n, n);
  });
}

}  // namespace

Tensor softmax(Tensor x) {
  graph::Graph& g = x.graph();
  if (x.rank() < 1 || x.dim(-1) < 1) g.fail("softmax", "input must be [..., N] with N >= 1, got {}", x.shape().str());
  return g.add_node(&softmax_op, {x}, x.shape());
}

Tensor softmax_backward(Tensor dy, Tensor y) {
  if (!(dy.shape() == y.shape()))
    dy.graph().fail("softmax_backward", "dy {} and y {} differ", dy.shape().str(), y.shape().str());
  return dy.graph().add_node(&softmax_backward_op, {dy, y}, y.shape());
}

const graph::OpDef softmax_op          = {"softmax", softmax_ref, softmax_fast, softmax_rule};
const graph::OpDef softmax_backward_op = {"softmax_backward", softmax_backward_ref, softmax_backward_fast};

}  // namespace loom::ops
