#include "ops/group_norm.h"

#include <cmath>

#include "ops/binary.h"
#include "ops/kernel.h"
#include "ops/op_table.h"
#include "ops/shape_ops.h"

namespace loom::ops {

namespace {

// group (b, g) is the contiguous run [(b*G + g) * n, +n) with n = C/G * spatial
struct Groups {
  std::int64_t count, n;
};
Groups groups_of(const Shape& x, int g) { return {x[0] * g, x.numel() / (x[0] * g)}; }

// sum of f(i) over [0, n) in double with kLanes partial sums (lane i % kLanes), added in a fixed
// order: the same bits on every call, and no serial chain of dependent double adds (which made
// these loops latency-bound at one element per ~4 cycles)
constexpr int kLanes = 8;
template <typename F>
double lane_sum(std::int64_t n, F&& f) {
  double             acc[kLanes] = {};
  const std::int64_t nv          = n / kLanes * kLanes;
  for (std::int64_t i = 0; i < nv; i += kLanes)
    for (int l = 0; l < kLanes; ++l) acc[l] += f(i + l);
  for (std::int64_t i = nv; i < n; ++i) acc[i - nv] += f(i);
  double s = 0.0;
  for (int l = 0; l < kLanes; ++l) s += acc[l];
  return s;
}

struct Stats {
  double mean, rstd;
};
Stats stats(const float* x, std::int64_t n, float eps) {
  const double mean = lane_sum(n, [&](std::int64_t i) { return static_cast<double>(x[i]); }) / static_cast<double>(n);
  const double v    = lane_sum(n, [&](std::int64_t i) { return (x[i] - mean) * (x[i] - mean); });
  return {mean, 1.0 / std::sqrt(v / static_cast<double>(n) + eps)};
}

void forward_group(float* y, const float* x, std::int64_t n, float eps) {
  const Stats st = stats(x, n, eps);
  for (std::int64_t i = 0; i < n; ++i) y[i] = static_cast<float>((x[i] - st.mean) * st.rstd);
}

void backward_group(float* dx, const float* dy, const float* x, std::int64_t n, float eps) {
  const Stats  st   = stats(x, n, eps);
  const double sdy  = lane_sum(n, [&](std::int64_t i) { return static_cast<double>(dy[i]); });
  const double sdyx = lane_sum(n, [&](std::int64_t i) { return dy[i] * ((x[i] - st.mean) * st.rstd); });
  const double mdy = sdy / static_cast<double>(n), mdyx = sdyx / static_cast<double>(n);
  for (std::int64_t i = 0; i < n; ++i)
    dx[i] = static_cast<float>(st.rstd * (dy[i] - mdy - (x[i] - st.mean) * st.rstd * mdyx));
}

void group_norm_ref(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  for (std::int64_t i = 0; i < gs.count; ++i) forward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, gs.n, a.eps);
}

// fast: the same per-group arithmetic (statistics in double need no vector tricks at these
// sizes); Eigen is not used because the double accumulation is what keeps the error at 1e-7
void group_norm_fast(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  c.par.for_range(gs.count, grain_for(gs.n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t i = lo; i < hi; ++i) forward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, gs.n, a.eps);
  });
}

void group_norm_rule(graph::BackwardCtx& c) {
  const GroupNormAttrs a = c.node().attr<GroupNormAttrs>();
  c.set(0, group_norm_backward(c.dy, c.input(0), a));
}

void group_norm_backward_ref(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  for (std::int64_t i = 0; i < gs.count; ++i)
    backward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, in(c, 1) + i * gs.n, gs.n, a.eps);
}

void group_norm_backward_fast(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  c.par.for_range(gs.count, grain_for(gs.n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t i = lo; i < hi; ++i)
      backward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, in(c, 1) + i * gs.n, gs.n, a.eps);
  });
}

}  // namespace

Tensor group_norm(Tensor x, int groups, float eps) {
  graph::Graph& g = x.graph();
  if (x.rank() < 2) g.fail("group_norm", "input must be [B, C, ...], got {}", x.shape().str());
  if (groups < 1 || x.dim(1) % groups != 0) g.fail("group_norm", "{} channels do not split into {} groups", x.dim(1), groups);
  return g.add_node(&group_norm_op, {x}, x.shape(), GroupNormAttrs{groups, eps});
}

Tensor group_norm_backward(Tensor dy, Tensor x, const GroupNormAttrs& a) {
  if (!(dy.shape() == x.shape())) dy.graph().fail("group_norm_backward", "dy {} and x {} differ", dy.shape().str(), x.shape().str());
  return dy.graph().add_node(&group_norm_backward_op, {dy, x}, x.shape(), a);
}

Tensor group_norm(const graph::Scope& s, Tensor x, int groups, float eps) {
  auto  guard = s.enter();
  Tensor xhat = group_norm(x, groups, eps);  // [B, C, ...]
  Shape  pshape{1, x.dim(1)};
  for (int i = 2; i < x.rank(); ++i) pshape.push_back(1);
  const Tensor w = s.param("weight", {x.dim(1)}, graph::ParamInit::constant_(1.0f));
  const Tensor b = s.param("bias", {x.dim(1)}, graph::ParamInit::constant_(0.0f));
  return add(mul(xhat, reshape(w, pshape)), reshape(b, pshape));
}

const graph::OpDef group_norm_op          = {"group_norm", group_norm_ref, group_norm_fast, group_norm_rule};
const graph::OpDef group_norm_backward_op = {"group_norm_backward", group_norm_backward_ref, group_norm_backward_fast};

}  // namespace loom::ops
