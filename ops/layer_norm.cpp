#include "ops/layer_norm.h"

#include <cmath>

#include "ops/binary.h"
#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

struct Stats {
  double mean, rstd;
};
Stats row_stats(const float* x, std::int64_t n, float eps) {
  double s = 0.0;
  for (std::int64_t i = 0; i < n; ++i) s += x[i];
  const double mean = s / static_cast<double>(n);
  double       v    = 0.0;
  for (std::int64_t i = 0; i < n; ++i) v += (x[i] - mean) * (x[i] - mean);
  return {mean, 1.0 / std::sqrt(v / static_cast<double>(n) + eps)};
}

void forward_row(float* y, const float* x, std::int64_t n, float eps) {
  const Stats st = row_stats(x, n, eps);
  for (std::int64_t i = 0; i < n; ++i) y[i] = static_cast<float>((x[i] - st.mean) * st.rstd);
}

void backward_row(float* dx, const float* dy, const float* x, std::int64_t n, float eps) {
  const Stats st  = row_stats(x, n, eps);
  double      sdy = 0.0, sdyx = 0.0;  // sum(dy), sum(dy * xhat)
  for (std::int64_t i = 0; i < n; ++i) {
    sdy += dy[i];
    sdyx += dy[i] * ((x[i] - st.mean) * st.rstd);
  }
  const double mdy = sdy / static_cast<double>(n), mdyx = sdyx / static_cast<double>(n);
  for (std::int64_t i = 0; i < n; ++i)
    dx[i] = static_cast<float>(st.rstd * (dy[i] - mdy - (x[i] - st.mean) * st.rstd * mdyx));
}

struct Rows {
  std::int64_t count, n;
};
Rows rows_of(const Shape& s) { return {s.numel() / s.dim(-1), s.dim(-1)}; }

void layer_norm_ref(const KernelCtx& c) {
  const float eps = c.node.attr<LayerNormAttrs>().eps;
  const Rows  r   = rows_of(out_shape(c));
  for (std::int64_t i = 0; i < r.count; ++i) forward_row(c.out + i * r.n, in(c, 0) + i * r.n, r.n, eps);
}

// fast: the same per-row arithmetic in parallel; the double statistics are what keep the error at
// 1e-7, and the op is memory-bound at D = 256, so vector tricks would buy little
void layer_norm_fast(const KernelCtx& c) {
  const float eps = c.node.attr<LayerNormAttrs>().eps;
  const Rows  r   = rows_of(out_shape(c));
  c.par.for_range(r.count, grain_for(r.n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t i = lo; i < hi; ++i) forward_row(c.out + i * r.n, in(c, 0) + i * r.n, r.n, eps);
  });
}

void layer_norm_rule(graph::BackwardCtx& c) {
  const LayerNormAttrs a = c.node().attr<LayerNormAttrs>();
  c.set(0, layer_norm_backward(c.dy, c.input(0), a));
}

void layer_norm_backward_ref(const KernelCtx& c) {
  const float eps = c.node.attr<LayerNormAttrs>().eps;
  const Rows  r   = rows_of(out_shape(c));
  for (std::int64_t i = 0; i < r.count; ++i)
    backward_row(c.out + i * r.n, in(c, 0) + i * r.n, in(c, 1) + i * r.n, r.n, eps);
}

void layer_norm_backward_fast(const KernelCtx& c) {
  const float eps = c.node.attr<LayerNormAttrs>().eps;
  const Rows  r   = rows_of(out_shape(c));
  c.par.for_range(r.count, grain_for(r.n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t i = lo; i < hi; ++i)
      backward_row(c.out + i * r.n, in(c, 0) + i * r.n, in(c, 1) + i * r.n, r.n, eps);
  });
}

}  // namespace

Tensor layer_norm(Tensor x, float eps) {
  graph::Graph& g = x.graph();
  if (x.rank() < 1 || x.dim(-1) < 1) g.fail("layer_norm", "input must be [..., D] with D >= 1, got {}", x.shape().str());
  return g.add_node(&layer_norm_op, {x}, x.shape(), LayerNormAttrs{eps});
}

Tensor layer_norm_backward(Tensor dy, Tensor x, const LayerNormAttrs& a) {
  if (!(dy.shape() == x.shape()))
    dy.graph().fail("layer_norm_backward", "dy {} and x {} differ", dy.shape().str(), x.shape().str());
  return dy.graph().add_node(&layer_norm_backward_op, {dy, x}, x.shape(), a);
}

Tensor layer_norm(const graph::Scope& s, Tensor x, float eps) {
  auto         guard = s.enter();
  const Tensor xhat  = layer_norm(x, eps);  // [..., D]
  const Tensor w     = s.param("weight", {x.dim(-1)}, graph::ParamInit::constant_(1.0f));
  const Tensor b     = s.param("bias", {x.dim(-1)}, graph::ParamInit::constant_(0.0f));
  return add(mul(xhat, w), b);  // [D] broadcasts over the leading dimensions
}

const graph::OpDef layer_norm_op          = {"layer_norm", layer_norm_ref, layer_norm_fast, layer_norm_rule};
const graph::OpDef layer_norm_backward_op = {"layer_norm_backward", layer_norm_backward_ref, layer_norm_backward_fast};

}  // namespace loom::ops
