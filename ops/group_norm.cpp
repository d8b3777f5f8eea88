#include "ops/group_norm.h"

#include <cmath>

#include "ops/binary.h"
#include "ops/broadcast.h"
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

// w, b: the group's first channel's affine weight and bias (nullptr: none); `spatial` positions
// per channel
void forward_group(float* y, const float* x, std::int64_t n, float eps, const float* w = nullptr,
                   const float* b = nullptr, std::int64_t spatial = 1) {
  const Stats st = stats(x, n, eps);
  if (w == nullptr) {
    for (std::int64_t i = 0; i < n; ++i) y[i] = static_cast<float>((x[i] - st.mean) * st.rstd);
    return;
  }
  for (std::int64_t ch = 0, i = 0; i < n; ++ch)
    for (std::int64_t e = i + spatial; i < e; ++i) {
      const float xhat = static_cast<float>((x[i] - st.mean) * st.rstd);
      y[i]             = xhat * w[ch] + b[ch];
    }
}

// the affine inputs of a group_norm node (nullptr when it has none) and the layout they need
struct Affine {
  const float* w = nullptr;
  const float* b = nullptr;
  std::int64_t channels_per_group = 0, spatial = 1, groups = 1;
  const float* w_of(std::int64_t group) const { return w ? w + group % groups * channels_per_group : nullptr; }
  const float* b_of(std::int64_t group) const { return b ? b + group % groups * channels_per_group : nullptr; }
};
// x_at: which input is x; w_at / b_at: the affine weight and bias inputs (b_at < 0: none)
Affine affine_inputs(const KernelCtx& c, int groups, int x_at, int w_at, int b_at) {
  Affine a;
  if (c.node.inputs.size() < 3) return a;
  const Shape& x = in_shape(c, x_at);
  a.w = in(c, w_at), a.b = b_at >= 0 ? in(c, b_at) : nullptr, a.groups = groups, a.channels_per_group = x[1] / groups;
  a.spatial = x.numel() / (x[0] * x[1]);
  return a;
}
// group_norm's inputs: x, then optionally weight and bias
Affine affine_of(const KernelCtx& c, int groups) { return affine_inputs(c, groups, 0, 1, 2); }

// w: the group's first channel's affine weight (nullptr: none). dy w is first written into dx (the
// same float products mul(dy, w) would store) and the rest reads it from there: each element's
// last read and its write are at the same index, so working in place is safe
void backward_group(float* dx, const float* dy, const float* x, std::int64_t n, float eps, const float* w = nullptr,
                    std::int64_t spatial = 1) {
  const Stats st = stats(x, n, eps);
  if (w != nullptr) {
    for (std::int64_t ch = 0, i = 0; i < n; ++ch)
      for (std::int64_t e = i + spatial; i < e; ++i) dx[i] = dy[i] * w[ch];
    dy = dx;
  }
  const double sdy  = lane_sum(n, [&](std::int64_t i) { return static_cast<double>(dy[i]); });
  const double sdyx = lane_sum(n, [&](std::int64_t i) { return dy[i] * ((x[i] - st.mean) * st.rstd); });
  const double mdy = sdy / static_cast<double>(n), mdyx = sdyx / static_cast<double>(n);
  for (std::int64_t i = 0; i < n; ++i)
    dx[i] = static_cast<float>(st.rstd * (dy[i] - mdy - (x[i] - st.mean) * st.rstd * mdyx));
}

// one sample's per-channel sums over its positions: sdyx[c] = sum dy xhat, sdy[c] = sum dy, with
// xhat in float as group_norm stores it
void param_sums_sample(double* sdyx, double* sdy, const float* dy, const float* x, std::int64_t channels,
                       std::int64_t spatial, int groups, float eps) {
  const std::int64_t cpg = channels / groups, n = cpg * spatial;
  for (int gr = 0; gr < groups; ++gr) {
    const float* xg  = x + gr * n;
    const float* dyg = dy + gr * n;
    const Stats  st  = stats(xg, n, eps);
    for (std::int64_t ch = 0; ch < cpg; ++ch) {
      const float* xc  = xg + ch * spatial;
      const float* dyc = dyg + ch * spatial;
      sdyx[gr * cpg + ch] = lane_sum(spatial, [&](std::int64_t i) {
        return static_cast<double>(dyc[i] * static_cast<float>((xc[i] - st.mean) * st.rstd));
      });
      sdy[gr * cpg + ch] = lane_sum(spatial, [&](std::int64_t i) { return static_cast<double>(dyc[i]); });
    }
  }
}

void group_norm_ref(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  const Affine af = affine_of(c, a.groups);
  for (std::int64_t i = 0; i < gs.count; ++i)
    forward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, gs.n, a.eps, af.w_of(i), af.b_of(i), af.spatial);
}

// fast: the same per-group arithmetic (statistics in double need no vector tricks at these
// sizes); Eigen is not used because the double accumulation is what keeps the error at 1e-7
void group_norm_fast(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  const Affine af = affine_of(c, a.groups);
  c.par.for_range(gs.count, grain_for(gs.n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t i = lo; i < hi; ++i)
      forward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, gs.n, a.eps, af.w_of(i), af.b_of(i), af.spatial);
  });
}

// with the affine part: what the rules of xhat * w + b (broadcasting mul and add) would give
void group_norm_rule(graph::BackwardCtx& c) {
  const GroupNormAttrs a = c.node().attr<GroupNormAttrs>();
  const Tensor         x = c.input(0);
  if (c.node().inputs.size() < 3) {
    c.set(0, group_norm_backward(c.dy, x, a));
    return;
  }
  Shape pshape{1, x.dim(1)};
  for (int i = 2; i < x.rank(); ++i) pshape.push_back(1);
  if (c.need(0)) c.set(0, group_norm_backward(c.dy, x, a, c.input(1)));
  if (!c.need(1) && !c.need(2)) return;
  const Tensor grads = group_norm_param_grads(c.dy, x, a);  // [2, C]
  if (c.need(1)) c.set(1, reshape(slice(grads, 0, 0, 1), {x.dim(1)}));
  if (c.need(2)) c.set(2, reshape(slice(grads, 0, 1, 1), {x.dim(1)}));
}

// group_norm_backward's inputs: dy, x and optionally the affine weight w [C]
Affine backward_affine_of(const KernelCtx& c, int groups) { return affine_inputs(c, groups, 1, 2, -1); }

void group_norm_backward_ref(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  const Affine af = backward_affine_of(c, a.groups);
  for (std::int64_t i = 0; i < gs.count; ++i)
    backward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, in(c, 1) + i * gs.n, gs.n, a.eps, af.w_of(i), af.spatial);
}

void group_norm_backward_fast(const KernelCtx& c) {
  const auto&  a  = c.node.attr<GroupNormAttrs>();
  const Groups gs = groups_of(out_shape(c), a.groups);
  const Affine af = backward_affine_of(c, a.groups);
  c.par.for_range(gs.count, grain_for(gs.n), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t i = lo; i < hi; ++i)
      backward_group(c.out + i * gs.n, in(c, 0) + i * gs.n, in(c, 1) + i * gs.n, gs.n, a.eps, af.w_of(i), af.spatial);
  });
}

// out [2, C]: row 0 = sum over samples and positions of dy xhat (the weight's gradient), row 1 =
// sum of dy (the bias's); reference: plain loops in double, recomputing each group's statistics
void group_norm_param_grads_ref(const KernelCtx& c) {
  const auto&        a = c.node.attr<GroupNormAttrs>();
  const Shape&       x = in_shape(c, 1);
  const std::int64_t C = x[1], spatial = x.numel() / (x[0] * C), cpg = C / a.groups;
  for (std::int64_t ch = 0; ch < C; ++ch) {
    double sdyx = 0.0, sdy = 0.0;
    for (std::int64_t b = 0; b < x[0]; ++b) {
      const float* xg = in(c, 1) + (b * C + ch / cpg * cpg) * spatial;
      const Stats  st = stats(xg, cpg * spatial, a.eps);
      for (std::int64_t i = 0; i < spatial; ++i) {
        const std::int64_t at = (b * C + ch) * spatial + i;
        sdyx += static_cast<double>(in(c, 0)[at] * static_cast<float>((in(c, 1)[at] - st.mean) * st.rstd));
        sdy += in(c, 0)[at];
      }
    }
    c.out[ch] = static_cast<float>(sdyx), c.out[C + ch] = static_cast<float>(sdy);
  }
}

// per sample: its per-channel sums into shared scratch [B, 2C] (doubles); then per channel: the
// samples' sums added in sample order -- the same bits at any thread count
void group_norm_param_grads_fast(const KernelCtx& c) {
  const auto&        a = c.node.attr<GroupNormAttrs>();
  const Shape&       x = in_shape(c, 1);
  const std::int64_t B = x[0], C = x[1], spatial = x.numel() / (B * C);
  double*            part = reinterpret_cast<double*>(c.shared);  // [B][2][C]
  c.par.for_range(B, grain_for(C * spatial), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t b = lo; b < hi; ++b)
      param_sums_sample(part + b * 2 * C, part + b * 2 * C + C, in(c, 0) + b * C * spatial, in(c, 1) + b * C * spatial, C,
                        spatial, a.groups, a.eps);
  });
  c.par.for_range(2 * C, 64, [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t j = lo; j < hi; ++j) {
      double s = 0.0;
      for (std::int64_t b = 0; b < B; ++b) s += part[b * 2 * C + j];
      c.out[j] = static_cast<float>(s);
    }
  });
}

std::int64_t group_norm_param_grads_shared(const graph::Graph& gr, const graph::Node& n) {
  const Shape& x = gr.node(n.inputs[1]).shape;
  return 2 * (x[0] * 2 * x[1]);  // [B, 2C] doubles (the arena aligns scratch to 64 bytes)
}

}  // namespace

Tensor group_norm(Tensor x, int groups, float eps, Tensor weight, Tensor bias) {
  graph::Graph& g = x.graph();
  if (x.rank() < 2) g.fail("group_norm", "input must be [B, C, ...], got {}", x.shape().str());
  if (groups < 1 || x.dim(1) % groups != 0) g.fail("group_norm", "{} channels do not split into {} groups", x.dim(1), groups);
  if (!weight.valid() && !bias.valid()) return g.add_node(&group_norm_op, {x}, x.shape(), GroupNormAttrs{groups, eps});
  const Shape c{x.dim(1)};
  if (!weight.valid() || !bias.valid() || !(weight.shape() == c) || !(bias.shape() == c))
    g.fail("group_norm", "the affine weight and bias must both be [{}], got {} and {}", x.dim(1),
           weight.valid() ? weight.shape().str() : "none", bias.valid() ? bias.shape().str() : "none");
  return g.add_node(&group_norm_op, {x, weight, bias}, x.shape(), GroupNormAttrs{groups, eps});
}

Tensor group_norm_backward(Tensor dy, Tensor x, const GroupNormAttrs& a, Tensor weight) {
  graph::Graph& g = dy.graph();
  if (!(dy.shape() == x.shape())) g.fail("group_norm_backward", "dy {} and x {} differ", dy.shape().str(), x.shape().str());
  if (a.groups < 1 || x.rank() < 2 || x.dim(1) % a.groups != 0) g.fail("group_norm_backward", "x {} does not split into {} groups", x.shape().str(), a.groups);
  if (!weight.valid()) return g.add_node(&group_norm_backward_op, {dy, x}, x.shape(), a);
  if (!(weight.shape() == Shape{x.dim(1)})) g.fail("group_norm_backward", "the weight must be [{}], got {}", x.dim(1), weight.shape().str());
  return g.add_node(&group_norm_backward_op, {dy, x, weight}, x.shape(), a);
}

Tensor group_norm_param_grads(Tensor dy, Tensor x, const GroupNormAttrs& a) {
  graph::Graph& g = dy.graph();
  if (!(dy.shape() == x.shape())) g.fail("group_norm_param_grads", "dy {} and x {} differ", dy.shape().str(), x.shape().str());
  if (a.groups < 1 || x.rank() < 2 || x.dim(1) % a.groups != 0) g.fail("group_norm_param_grads", "x {} does not split into {} groups", x.shape().str(), a.groups);
  return g.add_node(&group_norm_param_grads_op, {dy, x}, {2, x.dim(1)}, a);
}

Tensor group_norm(const graph::Scope& s, Tensor x, int groups, float eps) {
  auto         guard = s.enter();
  const Tensor w     = s.param("weight", {x.dim(1)}, graph::ParamInit::constant_(1.0f));
  const Tensor b     = s.param("bias", {x.dim(1)}, graph::ParamInit::constant_(0.0f));
  return group_norm(x, groups, eps, w, b);  // [B, C, ...]
}

const graph::OpDef group_norm_op          = {"group_norm", group_norm_ref, group_norm_fast, group_norm_rule};
const graph::OpDef group_norm_backward_op = {"group_norm_backward", group_norm_backward_ref, group_norm_backward_fast};
const graph::OpDef group_norm_param_grads_op = {"group_norm_param_grads", group_norm_param_grads_ref,
                                                group_norm_param_grads_fast, nullptr, nullptr, false,
                                                group_norm_param_grads_shared};

}  // namespace loom::ops
