#include "ops/pool2d.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "ops/binary.h"
#include "ops/broadcast.h"
#include "ops/kernel.h"
#include "ops/op_table.h"
#include "ops/shape_ops.h"

namespace loom::ops {

namespace {

struct Geo {
  std::int64_t planes, h, w, ho, wo;
  int          k, s, p;
};
// x: [B, C, H, W], y: [B, C, Ho, Wo]
Geo geo(const Shape& x, const Shape& y, const Pool2dAttrs& a) { return {x[0] * x[1], x[2], x[3], y[2], y[3], a.k, a.stride, a.pad}; }

// index (ih*W + iw) of the first maximum of output (oh, ow)'s window in plane xp
std::int64_t argmax(const float* xp, const Geo& g, std::int64_t oh, std::int64_t ow) {
  const std::int64_t h0 = oh * g.s - g.p, w0 = ow * g.s - g.p;
  const std::int64_t h1 = std::min(h0 + g.k, g.h), w1 = std::min(w0 + g.k, g.w);
  std::int64_t       best = -1;
  float              v    = -std::numeric_limits<float>::infinity();
  for (std::int64_t ih = std::max<std::int64_t>(h0, 0); ih < h1; ++ih)
    for (std::int64_t iw = std::max<std::int64_t>(w0, 0); iw < w1; ++iw) {
      const float t = xp[ih * g.w + iw];
      if (best < 0 || t > v || std::isnan(t)) {
        best = ih * g.w + iw;
        v    = t;  // after a NaN only a later NaN replaces it (PyTorch keeps scanning)
      }
    }
  return best;  // >= 0: a window always holds a real tap when p <= k/2
}

// argmax() for a window wholly inside the plane, with the kernel size known at compile time: the
// same scan order and tie/NaN rule, without bounds or a branch per tap (the 3x3 stride-2 stem pool
// of the ResNet is ~8 % of an image training step with the generic scan)
template <int K>
std::int64_t argmax_inner(const float* xp, std::int64_t w, std::int64_t h0, std::int64_t w0) {
  std::int64_t best = h0 * w + w0;
  float        v    = xp[best];
  for (int i = 0; i < K; ++i)
    for (int j = (i == 0 ? 1 : 0); j < K; ++j) {
      const std::int64_t at   = (h0 + i) * w + (w0 + j);
      const float        t    = xp[at];
      const bool         take = t > v || t != t;
      best                    = take ? at : best;
      v                       = take ? t : v;
    }
  return best;
}

// The first maxima of the windows (oh, ow0 .. ow0+n-1) of one output row, all wholly inside the
// plane, for a K x K kernel at stride S: argmax_inner()'s scan order and tie/NaN rule, but one tap
// at a time across the n columns, so the compiler vectorizes over ow (the scalar scan is a chain
// of dependent selects per output: the ResNet's stem pool took ~8 % of an image training step)
template <int K, int S>
void argmax_inner_row(const float* xp, std::int64_t w, std::int64_t h0, std::int64_t w0, std::int64_t n, std::int32_t* best,
                      float* v) {
  const auto first = static_cast<std::int32_t>(h0 * w + w0);
  for (std::int64_t q = 0; q < n; ++q) {
    best[q] = first + static_cast<std::int32_t>(q * S);
    v[q]    = xp[first + q * S];
  }
  for (int i = 0; i < K; ++i)
    for (int j = (i == 0 ? 1 : 0); j < K; ++j) {
      const auto   base = static_cast<std::int32_t>((h0 + i) * w + (w0 + j));
      const float* row  = xp + base;
      for (std::int64_t q = 0; q < n; ++q) {
        const float t    = row[q * S];
        const bool  take = (t > v[q]) | (t != t);
        best[q]          = take ? base + static_cast<std::int32_t>(q * S) : best[q];
        v[q]             = take ? t : v[q];
      }
    }
}

// the output rows/columns whose windows lie wholly inside the plane: [lo, hi)
struct Span {
  std::int64_t lo, hi;
};
Span inner_outputs(std::int64_t n_in, std::int64_t n_out, const Geo& g) {
  const std::int64_t lo = std::min<std::int64_t>(n_out, (g.p + g.s - 1) / g.s);               // o*s - p >= 0
  const std::int64_t hi = std::clamp<std::int64_t>((n_in - g.k + g.p) / g.s + 1, lo, n_out);  // o*s - p + k <= n
  return {lo, hi};
}

constexpr std::int64_t kRowBlock = 64;  // inner columns per argmax_inner_row call

// calls f(oh, ow, index of the window's first maximum) for every output of the plane, in row-major
// output order (the backward's accumulation order)
template <typename F>
void for_each_argmax(const float* xp, const Geo& g, F&& f) {
  const Span   rows = inner_outputs(g.h, g.ho, g), cols = inner_outputs(g.w, g.wo, g);
  const bool   rowwise = g.k == 3 && (g.s == 1 || g.s == 2) && g.h * g.w <= INT32_MAX;  // plane indices as int32
  std::int32_t best[kRowBlock];
  float        v[kRowBlock];
  for (std::int64_t oh = 0; oh < g.ho; ++oh) {
    const bool inner_row = oh >= rows.lo && oh < rows.hi && g.k == 3;
    if (!inner_row) {
      for (std::int64_t ow = 0; ow < g.wo; ++ow) f(oh, ow, argmax(xp, g, oh, ow));
      continue;
    }
    for (std::int64_t ow = 0; ow < cols.lo; ++ow) f(oh, ow, argmax(xp, g, oh, ow));
    const std::int64_t h0 = oh * g.s - g.p;
    if (!rowwise)
      for (std::int64_t ow = cols.lo; ow < cols.hi; ++ow) f(oh, ow, argmax_inner<3>(xp, g.w, h0, ow * g.s - g.p));
    else
      for (std::int64_t ow0 = cols.lo; ow0 < cols.hi; ow0 += kRowBlock) {
        const std::int64_t n = std::min(kRowBlock, cols.hi - ow0), w0 = ow0 * g.s - g.p;
        if (g.s == 2) argmax_inner_row<3, 2>(xp, g.w, h0, w0, n, best, v);
        else argmax_inner_row<3, 1>(xp, g.w, h0, w0, n, best, v);
        for (std::int64_t q = 0; q < n; ++q) f(oh, ow0 + q, static_cast<std::int64_t>(best[q]));
      }
    for (std::int64_t ow = cols.hi; ow < g.wo; ++ow) f(oh, ow, argmax(xp, g, oh, ow));
  }
}

void forward_plane(float* yp, const float* xp, const Geo& g) {
  for_each_argmax(xp, g, [&](std::int64_t oh, std::int64_t ow, std::int64_t at) { yp[oh * g.wo + ow] = xp[at]; });
}

void backward_plane(float* dxp, const float* dyp, const float* xp, const Geo& g) {
  std::fill(dxp, dxp + g.h * g.w, 0.0f);
  for_each_argmax(xp, g, [&](std::int64_t oh, std::int64_t ow, std::int64_t at) { dxp[at] += dyp[oh * g.wo + ow]; });
}

// reference: a direct scan of every window with its own tie rule, written apart from argmax()
void max_pool2d_ref(const KernelCtx& c) {
  const Geo g = geo(in_shape(c, 0), out_shape(c), c.node.attr<Pool2dAttrs>());
  for (std::int64_t pl = 0; pl < g.planes; ++pl) {
    const float* xp = in(c, 0) + pl * g.h * g.w;
    for (std::int64_t oh = 0; oh < g.ho; ++oh)
      for (std::int64_t ow = 0; ow < g.wo; ++ow) {
        float m = -std::numeric_limits<float>::infinity();
        for (int i = 0; i < g.k; ++i)
          for (int j = 0; j < g.k; ++j) {
            const std::int64_t ih = oh * g.s - g.p + i, iw = ow * g.s - g.p + j;
            if (ih >= 0 && ih < g.h && iw >= 0 && iw < g.w) m = std::max(m, xp[ih * g.w + iw]);
          }
        c.out[(pl * g.ho + oh) * g.wo + ow] = m;
      }
  }
}

void max_pool2d_fast(const KernelCtx& c) {
  const Geo g = geo(in_shape(c, 0), out_shape(c), c.node.attr<Pool2dAttrs>());
  c.par.for_range(g.planes, grain_for(g.h * g.w), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t pl = lo; pl < hi; ++pl) forward_plane(c.out + pl * g.ho * g.wo, in(c, 0) + pl * g.h * g.w, g);
  });
}

void max_pool2d_rule(graph::BackwardCtx& c) { c.set(0, max_pool2d_backward(c.dy, c.input(0), c.node().attr<Pool2dAttrs>())); }

// reference: for each output, the first tap equal to the window's maximum gets its gradient
void max_pool2d_backward_ref(const KernelCtx& c) {
  const Geo g = geo(out_shape(c), in_shape(c, 0), c.node.attr<Pool2dAttrs>());
  std::fill(c.out, c.out + g.planes * g.h * g.w, 0.0f);
  for (std::int64_t pl = 0; pl < g.planes; ++pl) {
    const float* xp = in(c, 1) + pl * g.h * g.w;
    for (std::int64_t oh = 0; oh < g.ho; ++oh)
      for (std::int64_t ow = 0; ow < g.wo; ++ow) {
        float        m  = -std::numeric_limits<float>::infinity();
        std::int64_t at = -1;
        for (int i = 0; i < g.k; ++i)
          for (int j = 0; j < g.k; ++j) {
            const std::int64_t ih = oh * g.s - g.p + i, iw = ow * g.s - g.p + j;
            if (ih < 0 || ih >= g.h || iw < 0 || iw >= g.w) continue;
            if (at < 0 || xp[ih * g.w + iw] > m) {
              m  = xp[ih * g.w + iw];
              at = ih * g.w + iw;
            }
          }
        c.out[pl * g.h * g.w + at] += in(c, 0)[(pl * g.ho + oh) * g.wo + ow];
      }
  }
}

void max_pool2d_backward_fast(const KernelCtx& c) {
  const Geo g = geo(out_shape(c), in_shape(c, 0), c.node.attr<Pool2dAttrs>());
  c.par.for_range(g.planes, grain_for(g.h * g.w), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t pl = lo; pl < hi; ++pl)
      backward_plane(c.out + pl * g.h * g.w, in(c, 0) + pl * g.ho * g.wo, in(c, 1) + pl * g.h * g.w, g);
  });
}

std::int64_t out_len(std::int64_t n, int k, int s, int p) { return (n + 2 * p - k) / s + 1; }

}  // namespace

Tensor max_pool2d(Tensor x, int k, int stride, int pad) {
  graph::Graph& g = x.graph();
  if (x.rank() != 4) g.fail("max_pool2d", "input must be [B, C, H, W], got {}", x.shape().str());
  // PyTorch's own rule: pad <= k/2, so every window holds at least one real tap
  if (k < 1 || stride < 1 || pad < 0 || 2 * pad > k)
    g.fail("max_pool2d", "kernel {} must be >= 1, stride {} >= 1 and padding {} in [0, kernel/2]", k, stride, pad);
  if (x.dim(2) + 2 * pad < k || x.dim(3) + 2 * pad < k)
    g.fail("max_pool2d", "input {}x{} padded by {} is smaller than the kernel {}", x.dim(2), x.dim(3), pad, k);
  return g.add_node(&max_pool2d_op, {x},
                    {x.dim(0), x.dim(1), out_len(x.dim(2), k, stride, pad), out_len(x.dim(3), k, stride, pad)},
                    Pool2dAttrs{k, stride, pad});
}

Tensor max_pool2d_backward(Tensor dy, Tensor x, const Pool2dAttrs& a) {
  graph::Graph& g = dy.graph();
  if (x.rank() != 4 || dy.rank() != 4 || dy.dim(0) != x.dim(0) || dy.dim(1) != x.dim(1) ||
      dy.dim(2) != out_len(x.dim(2), a.k, a.stride, a.pad) || dy.dim(3) != out_len(x.dim(3), a.k, a.stride, a.pad))
    g.fail("max_pool2d_backward", "dy {} is not the pooled shape of x {}", dy.shape().str(), x.shape().str());
  return g.add_node(&max_pool2d_backward_op, {dy, x}, x.shape(), a);
}

Tensor global_avg_pool2d(Tensor x) {
  graph::Graph& g = x.graph();
  if (x.rank() != 4) g.fail("global_avg_pool2d", "input must be [B, C, H, W], got {}", x.shape().str());
  const Tensor s = sum_to(x, {x.dim(0), x.dim(1), 1, 1});  // [B, C, 1, 1]
  return reshape(scale(s, 1.0f / static_cast<float>(x.dim(2) * x.dim(3))), {x.dim(0), x.dim(1)});
}

const graph::OpDef max_pool2d_op          = {"max_pool2d", max_pool2d_ref, max_pool2d_fast, max_pool2d_rule};
const graph::OpDef max_pool2d_backward_op = {"max_pool2d_backward", max_pool2d_backward_ref, max_pool2d_backward_fast};

}  // namespace loom::ops
