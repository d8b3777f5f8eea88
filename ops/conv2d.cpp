#include "ops/conv2d.h"

#include <cmath>
#include <optional>
#include <vector>

#include "ops/binary.h"
#include "ops/conv2d_dnnl.h"
#include "ops/conv2d_winograd.h"
#include "ops/gemm.h"
#include "ops/kernel.h"
#include "ops/op_table.h"
#include "ops/shape_ops.h"

namespace loom::ops {

namespace {

constexpr std::int64_t kMinCols     = 144;   // conv2d, conv2d_dx: GEMM columns per item (at least)
constexpr std::int64_t kDwBlock     = 64;    // conv2d_dw: (ci, kh, kw) columns of dw per item (at most)
constexpr std::int64_t kDwInnerCols = 4096;  // conv2d_dw: GEMM inner size per step (images x Ho*Wo)

struct Geo {
  std::int64_t b, ci, h, w, co, ho, wo, kh, kw;
  int          s, p;
  std::int64_t hw() const { return ho * wo; }        // output positions per image
  std::int64_t cik() const { return ci * kh * kw; }  // im2col rows
};

// x: [B, Ci, H, W] (or dx), y: [B, Co, Ho, Wo] (or dy), w: [Co, Ci, KH, KW]
Geo geo(const Shape& x, const Shape& y, const Shape& w, const Conv2dAttrs& a) {
  return {x[0], x[1], x[2], x[3], y[1], y[2], y[3], w[2], w[3], a.stride, a.pad};
}

// images per chunk of conv2d / conv2d_dx: a function of the shapes only
std::int64_t chunk_images(const Geo& g) { return std::min(g.b, std::max<std::int64_t>(1, (kMinCols + g.hw() - 1) / g.hw())); }

// a 1x1, stride-1, unpadded conv's im2col matrix is the image itself
bool pointwise(const Geo& g) { return g.kh == 1 && g.kw == 1 && g.s == 1 && g.p == 0; }

// oneDNN's direct kernels (ops/conv2d_dnnl.h) take every kernel larger than 1x1 unless the build
// turns them off (CMake LOOM_DNNL_CONV=OFF); a 1x1 convolution is a GEMM on the image here
bool use_dnnl(const Geo& g) { return LOOM_DNNL_CONV && g.kh * g.kw > 1; }
dnnl_conv::ConvGeometry dnnl_geo(const Geo& g) { return {g.b, g.ci, g.h, g.w, g.co, g.ho, g.wo, g.kh, g.kw, g.s, g.s, g.p, g.p}; }

// The Winograd F(2x2, 3x3) kernels' view of each pass (ops/conv2d_winograd.h), when they serve it:
// conv2d as is; conv2d_dx as the forward of dy with the weights rotated, padding 2 - p; conv2d_dw
// as the weight gradient of x -> y. They take stride-1 3x3 convolutions ahead of oneDNN.
std::optional<winograd2d::Conv2dGeo> winograd_forward(const Geo& g) {
  if (!winograd2d::applies(g.b, g.ho, g.wo, g.kh, g.kw, g.s, g.p)) return std::nullopt;
  return winograd2d::Conv2dGeo{g.b, g.ci, g.h, g.w, g.co, g.ho, g.wo, g.p};
}
std::optional<winograd2d::Conv2dGeo> winograd_adjoint(const Geo& g) {
  if (!winograd2d::applies(g.b, g.h, g.w, g.kh, g.kw, g.s, 2 - g.p)) return std::nullopt;
  return winograd2d::Conv2dGeo{g.b, g.co, g.ho, g.wo, g.ci, g.h, g.w, 2 - g.p};
}

// the output columns ow whose input column iw = ow*s - p + j lies inside [0, W): [lo, hi)
struct Span {
  std::int64_t lo, hi;
};
Span valid_cols(const Geo& g, std::int64_t j) {
  const std::int64_t off = g.p - j;  // iw = ow*s - off
  std::int64_t       lo  = off > 0 ? (off + g.s - 1) / g.s : 0;
  std::int64_t       hi  = (g.w + off + g.s - 1) / g.s;  // first ow with iw >= W
  lo                     = std::min(lo, g.wo);
  hi                     = std::clamp(hi, lo, g.wo);
  return {lo, hi};
}

// one im2col row (ci, i, j) of one image: dst[oh*Wo + ow] = xc[ih, iw] (0 outside), xc = x_b[ci]
void im2col_row(float* dst, const float* xc, const Geo& g, std::int64_t i, std::int64_t j) {
  const Span c = valid_cols(g, j);
  for (std::int64_t oh = 0; oh < g.ho; ++oh, dst += g.wo) {
    const std::int64_t ih = oh * g.s - g.p + i;
    if (ih < 0 || ih >= g.h) {
      std::fill(dst, dst + g.wo, 0.0f);
      continue;
    }
    std::fill(dst, dst + c.lo, 0.0f);
    std::fill(dst + c.hi, dst + g.wo, 0.0f);
    if (c.lo == c.hi) continue;
    const float* src = xc + ih * g.w + (c.lo * g.s - g.p + j);
    if (g.s == 1) std::copy(src, src + (c.hi - c.lo), dst + c.lo);
    else
      for (std::int64_t ow = c.lo; ow < c.hi; ++ow, src += g.s) dst[ow] = *src;
  }
}

// cols [Ci*KH*KW, Ho*Wo] of one image x_b [Ci, H, W], written with row stride ld
void im2col(float* col, std::int64_t ld, const float* xb, const Geo& g) {
  for (std::int64_t ci = 0; ci < g.ci; ++ci)
    for (std::int64_t i = 0; i < g.kh; ++i)
      for (std::int64_t j = 0; j < g.kw; ++j) im2col_row(col + ((ci * g.kh + i) * g.kw + j) * ld, xb + ci * g.h * g.w, g, i, j);
}

// dx_b [Ci, H, W] += col2im(cols [Ci*KH*KW, Ho*Wo] with row stride ld): the adjoint of im2col
void col2im(float* dxb, const float* col, std::int64_t ld, const Geo& g) {
  for (std::int64_t ci = 0; ci < g.ci; ++ci)
    for (std::int64_t i = 0; i < g.kh; ++i)
      for (std::int64_t j = 0; j < g.kw; ++j) {
        const float* row = col + ((ci * g.kh + i) * g.kw + j) * ld;
        float*       dxc = dxb + ci * g.h * g.w;
        const Span   c   = valid_cols(g, j);
        for (std::int64_t oh = 0; oh < g.ho; ++oh) {
          const std::int64_t ih = oh * g.s - g.p + i;
          if (ih < 0 || ih >= g.h || c.lo == c.hi) continue;
          float* dst = dxc + ih * g.w + (c.lo * g.s - g.p + j);
          for (std::int64_t ow = c.lo; ow < c.hi; ++ow, dst += g.s) *dst += row[oh * g.wo + ow];
        }
      }
}

// the input position of output (oh, ow) under kernel tap (i, j), or false if it is padding
bool tap(const Geo& g, std::int64_t oh, std::int64_t ow, std::int64_t i, std::int64_t j, std::int64_t& at) {
  const std::int64_t ih = oh * g.s - g.p + i, iw = ow * g.s - g.p + j;
  if (ih < 0 || ih >= g.h || iw < 0 || iw >= g.w) return false;
  at = ih * g.w + iw;
  return true;
}

// ---- conv2d ----------------------------------------------------------------------------------

void conv2d_ref(const KernelCtx& c) {
  const Geo    g = geo(in_shape(c, 0), out_shape(c), in_shape(c, 1), c.node.attr<Conv2dAttrs>());
  const float *x = in(c, 0), *w = in(c, 1);
  for (std::int64_t b = 0; b < g.b; ++b)
    for (std::int64_t co = 0; co < g.co; ++co)
      for (std::int64_t oh = 0; oh < g.ho; ++oh)
        for (std::int64_t ow = 0; ow < g.wo; ++ow) {
          double acc = 0.0;
          for (std::int64_t ci = 0; ci < g.ci; ++ci)
            for (std::int64_t i = 0; i < g.kh; ++i)
              for (std::int64_t j = 0; j < g.kw; ++j) {
                std::int64_t at;
                if (tap(g, oh, ow, i, j, at))
                  acc += static_cast<double>(w[((co * g.ci + ci) * g.kh + i) * g.kw + j]) * x[(b * g.ci + ci) * g.h * g.w + at];
              }
          c.out[((b * g.co + co) * g.ho + oh) * g.wo + ow] = static_cast<float>(acc);
        }
}

// per chunk of nb images: cols [Ci*KH*KW, nb*Ho*Wo], Y [Co, nb*Ho*Wo] = W cols, Y scattered to
// NCHW (with nb = 1 the GEMM writes y_b directly, and a pointwise conv skips im2col)
void conv2d_fast(const KernelCtx& c) {
  const Geo          g  = geo(in_shape(c, 0), out_shape(c), in_shape(c, 1), c.node.attr<Conv2dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd2d::forward(*wg, in(c, 0), in(c, 1), false, c.out, winograd::Scratch::of(c));
  if (use_dnnl(g)) return dnnl_conv::run(dnnl_conv::Pass::forward, dnnl_geo(g), in(c, 0), in(c, 1), c.out, c);
  const std::int64_t nb = chunk_images(g), hw = g.hw(), cik = g.cik(), img = g.ci * g.h * g.w;
  const float*       W  = in(c, 1);  // [Co, cik]
  c.par.for_range((g.b + nb - 1) / nb, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* col = c.scratch + worker * c.scratch_floats;  // [cik, nb*hw]
    float* y   = nb > 1 ? col + cik * nb * hw : nullptr;  // [Co, nb*hw]
    for (std::int64_t chunk = lo; chunk < hi; ++chunk) {
      const std::int64_t b0 = chunk * nb, n_img = std::min(nb, g.b - b0), n = n_img * hw;
      const float*       x0 = in(c, 0) + b0 * img;
      if (nb == 1) {
        const float* rhs = x0;
        if (!pointwise(g)) im2col(col, hw, x0, g), rhs = col;
        sgemm(false, false, g.co, hw, cik, 1.0f, W, cik, rhs, hw, 0.0f, c.out + b0 * g.co * hw, hw);
        continue;
      }
      for (std::int64_t j = 0; j < n_img; ++j) im2col(col + j * hw, n, x0 + j * img, g);
      sgemm(false, false, g.co, n, cik, 1.0f, W, cik, col, n, 0.0f, y, n);
      for (std::int64_t j = 0; j < n_img; ++j)
        for (std::int64_t co = 0; co < g.co; ++co)
          std::copy(y + co * n + j * hw, y + co * n + (j + 1) * hw, c.out + ((b0 + j) * g.co + co) * hw);
    }
  });
}

Geo conv2d_geo(const graph::Graph& gr, const graph::Node& n) {
  return geo(gr.node(n.inputs[0]).shape, n.shape, gr.node(n.inputs[1]).shape, n.attr<Conv2dAttrs>());
}
std::int64_t conv2d_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = conv2d_geo(gr, n);
  if (const auto wg = winograd_forward(g)) return winograd2d::forward_worker_floats(*wg);
  if (use_dnnl(g)) return dnnl_conv::worker_scratch_floats(dnnl_conv::Pass::forward, dnnl_geo(g));
  const std::int64_t nb = chunk_images(g);
  return nb == 1 ? (pointwise(g) ? 0 : g.cik() * g.hw()) : (g.cik() + g.co) * nb * g.hw();
}
// Frozen-parameter programs keep a Winograd pass's transformed weights across runs (the image
// encoder of sampling transforms the same weights at every call otherwise).
std::int64_t conv2d_cache(const graph::Graph& gr, const graph::Node& n) {
  if (!gr.node(n.inputs[1]).is_param()) return 0;
  const auto wg = winograd_forward(conv2d_geo(gr, n));
  return wg ? winograd2d::forward_shared(*wg) : 0;
}
std::int64_t conv2d_shared(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = conv2d_geo(gr, n);
  if (const auto wg = winograd_forward(g)) return winograd2d::forward_shared(*wg);
  return use_dnnl(g) ? dnnl_conv::shared_scratch_floats(dnnl_conv::Pass::forward, dnnl_geo(g)) : 0;
}

void conv2d_backward(graph::BackwardCtx& c) {
  const Conv2dAttrs a = c.node().attr<Conv2dAttrs>();
  const Tensor      x = c.input(0), w = c.input(1), dy = c.dy;
  if (c.need(0)) c.set(0, conv2d_dx(dy, w, x.dim(2), x.dim(3), a.stride, a.pad));
  if (c.need(1)) c.set(1, conv2d_dw(dy, x, static_cast<int>(w.dim(2)), static_cast<int>(w.dim(3)), a.stride, a.pad));
}

// ---- conv2d_dx -------------------------------------------------------------------------------

void conv2d_dx_ref(const KernelCtx& c) {
  const Geo    g  = geo(out_shape(c), in_shape(c, 0), in_shape(c, 1), c.node.attr<Conv2dAttrs>());
  const float *dy = in(c, 0), *w = in(c, 1);
  std::vector<double> acc(static_cast<std::size_t>(g.h * g.w));
  for (std::int64_t b = 0; b < g.b; ++b)
    for (std::int64_t ci = 0; ci < g.ci; ++ci) {
      std::fill(acc.begin(), acc.end(), 0.0);
      for (std::int64_t co = 0; co < g.co; ++co)
        for (std::int64_t oh = 0; oh < g.ho; ++oh)
          for (std::int64_t ow = 0; ow < g.wo; ++ow)
            for (std::int64_t i = 0; i < g.kh; ++i)
              for (std::int64_t j = 0; j < g.kw; ++j) {
                std::int64_t at;
                if (tap(g, oh, ow, i, j, at))
                  acc[static_cast<std::size_t>(at)] += static_cast<double>(w[((co * g.ci + ci) * g.kh + i) * g.kw + j]) *
                                                       dy[((b * g.co + co) * g.ho + oh) * g.wo + ow];
              }
      for (std::int64_t k = 0; k < g.h * g.w; ++k) c.out[(b * g.ci + ci) * g.h * g.w + k] = static_cast<float>(acc[static_cast<std::size_t>(k)]);
    }
}

// per chunk: dy gathered to [Co, nb*Ho*Wo] (in place for nb = 1), cols = W^T dy, col2im per image
void conv2d_dx_fast(const KernelCtx& c) {
  const Geo          g  = geo(out_shape(c), in_shape(c, 0), in_shape(c, 1), c.node.attr<Conv2dAttrs>());
  if (const auto wg = winograd_adjoint(g)) return winograd2d::forward(*wg, in(c, 0), in(c, 1), true, c.out, winograd::Scratch::of(c));
  if (use_dnnl(g)) return dnnl_conv::run(dnnl_conv::Pass::backward_data, dnnl_geo(g), in(c, 0), in(c, 1), c.out, c);
  const std::int64_t nb = chunk_images(g), hw = g.hw(), cik = g.cik(), img = g.ci * g.h * g.w;
  const float*       W  = in(c, 1);  // [Co, cik]
  c.par.for_range((g.b + nb - 1) / nb, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* col = c.scratch + worker * c.scratch_floats;  // [cik, nb*hw]
    float* dyg = nb > 1 ? col + cik * nb * hw : nullptr;  // [Co, nb*hw]
    for (std::int64_t chunk = lo; chunk < hi; ++chunk) {
      const std::int64_t b0 = chunk * nb, n_img = std::min(nb, g.b - b0), n = n_img * hw;
      const float*       dy0 = in(c, 0) + b0 * g.co * hw;
      if (nb == 1 && pointwise(g)) {
        sgemm(true, false, cik, hw, g.co, 1.0f, W, cik, dy0, hw, 0.0f, c.out + b0 * img, hw);
        continue;
      }
      const float* src = dy0;
      if (nb > 1) {
        for (std::int64_t j = 0; j < n_img; ++j)
          for (std::int64_t co = 0; co < g.co; ++co)
            std::copy(dy0 + (j * g.co + co) * hw, dy0 + (j * g.co + co + 1) * hw, dyg + co * n + j * hw);
        src = dyg;
      }
      sgemm(true, false, cik, n, g.co, 1.0f, W, cik, src, n, 0.0f, col, n);
      for (std::int64_t j = 0; j < n_img; ++j) {
        float* dxb = c.out + (b0 + j) * img;
        std::fill(dxb, dxb + img, 0.0f);
        col2im(dxb, col + j * hw, n, g);
      }
    }
  });
}

Geo conv2d_dx_geo(const graph::Graph& gr, const graph::Node& n) {
  return geo(n.shape, gr.node(n.inputs[0]).shape, gr.node(n.inputs[1]).shape, n.attr<Conv2dAttrs>());
}
std::int64_t conv2d_dx_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = conv2d_dx_geo(gr, n);
  if (const auto wg = winograd_adjoint(g)) return winograd2d::forward_worker_floats(*wg);
  if (use_dnnl(g)) return dnnl_conv::worker_scratch_floats(dnnl_conv::Pass::backward_data, dnnl_geo(g));
  const std::int64_t nb = chunk_images(g);
  return nb == 1 ? (pointwise(g) ? 0 : g.cik() * g.hw()) : (g.cik() + g.co) * nb * g.hw();
}
std::int64_t conv2d_dx_cache(const graph::Graph& gr, const graph::Node& n) {  // as conv2d_cache
  if (!gr.node(n.inputs[1]).is_param()) return 0;
  const auto wg = winograd_adjoint(conv2d_dx_geo(gr, n));
  return wg ? winograd2d::forward_shared(*wg) : 0;
}
std::int64_t conv2d_dx_shared(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = conv2d_dx_geo(gr, n);
  if (const auto wg = winograd_adjoint(g)) return winograd2d::forward_shared(*wg);
  return use_dnnl(g) ? dnnl_conv::shared_scratch_floats(dnnl_conv::Pass::backward_data, dnnl_geo(g)) : 0;
}

// z = A_w^T u  =>  du = A_w dz = conv2d(dz, w),  dw = conv2d_dw(u, dz)
void conv2d_dx_backward(graph::BackwardCtx& c) {
  const Conv2dAttrs a = c.node().attr<Conv2dAttrs>();
  const Tensor      u = c.input(0), w = c.input(1), dz = c.dy;
  if (c.need(0)) c.set(0, conv2d(dz, w, a.stride, a.pad));
  if (c.need(1)) c.set(1, conv2d_dw(u, dz, static_cast<int>(w.dim(2)), static_cast<int>(w.dim(3)), a.stride, a.pad));
}

// ---- conv2d_dw -------------------------------------------------------------------------------

void conv2d_dw_ref(const KernelCtx& c) {
  const Geo    g  = geo(in_shape(c, 1), in_shape(c, 0), out_shape(c), c.node.attr<Conv2dAttrs>());
  const float *dy = in(c, 0), *x = in(c, 1);
  for (std::int64_t co = 0; co < g.co; ++co)
    for (std::int64_t ci = 0; ci < g.ci; ++ci)
      for (std::int64_t i = 0; i < g.kh; ++i)
        for (std::int64_t j = 0; j < g.kw; ++j) {
          double acc = 0.0;
          for (std::int64_t b = 0; b < g.b; ++b)
            for (std::int64_t oh = 0; oh < g.ho; ++oh)
              for (std::int64_t ow = 0; ow < g.wo; ++ow) {
                std::int64_t at;
                if (tap(g, oh, ow, i, j, at))
                  acc += static_cast<double>(dy[((b * g.co + co) * g.ho + oh) * g.wo + ow]) * x[(b * g.ci + ci) * g.h * g.w + at];
              }
          c.out[((co * g.ci + ci) * g.kh + i) * g.kw + j] = static_cast<float>(acc);
        }
}

std::int64_t dw_block(const Geo& g) { return std::min(kDwBlock, g.cik()); }
// images per inner step of conv2d_dw: a GEMM with inner size B*Ho*Wo streams operands far larger
// than the caches (measured 21-26 GFLOP/s against ~120 at inner size 4K, one thread), so the
// batch is taken in steps of about kDwInnerCols columns, accumulated in a fixed order
std::int64_t dw_step_images(const Geo& g) { return std::clamp<std::int64_t>(kDwInnerCols / g.hw(), 1, g.b); }

// (1) dy [B, Co, Ho*Wo] transposed into dyt [B*Ho*Wo, Co] (shared scratch, one image per item);
// (2) each item owns a block of (ci, kh, kw) columns of dw and walks the batch in steps of
// dw_step_images: the block's im2col rows for the step's images, cols [w, nb*Ho*Wo], then
// dwt [w, Co] (+)= cols dyt[step] -- a plain NN product (libxsmm's fast case), one writer per
// element, steps summed in order -- and finally dw[:, block] = dwt^T
void conv2d_dw_fast(const KernelCtx& c) {
  const Geo          g  = geo(in_shape(c, 1), in_shape(c, 0), out_shape(c), c.node.attr<Conv2dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd2d::weight_grad(*wg, in(c, 0), in(c, 1), c.out, winograd::Scratch::of(c));
  if (use_dnnl(g)) return dnnl_conv::run(dnnl_conv::Pass::backward_weights, dnnl_geo(g), in(c, 0), in(c, 1), c.out, c);
  const std::int64_t hw = g.hw(), cik = g.cik(), blk_w = dw_block(g), step = dw_step_images(g);
  float*             dyt = c.shared;
  c.par.for_range(g.b, 1, [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t b = lo; b < hi; ++b) {
      const float* src = in(c, 0) + b * g.co * hw;
      float*       dst = dyt + b * hw * g.co;
      for (std::int64_t co = 0; co < g.co; ++co)
        for (std::int64_t p = 0; p < hw; ++p) dst[p * g.co + co] = src[co * hw + p];
    }
  });
  c.par.for_range((cik + blk_w - 1) / blk_w, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* col = c.scratch + worker * c.scratch_floats;  // [w, step*hw]
    float* dwt = col + blk_w * step * hw;                 // [w, Co]
    for (std::int64_t blk = lo; blk < hi; ++blk) {
      const std::int64_t r0 = blk * blk_w, w = std::min(blk_w, cik - r0);
      for (std::int64_t b0 = 0; b0 < g.b; b0 += step) {
        const std::int64_t nb = std::min(step, g.b - b0), kn = nb * hw;
        for (std::int64_t r = 0; r < w; ++r) {
          const std::int64_t ci = (r0 + r) / (g.kh * g.kw), i = (r0 + r) / g.kw % g.kh, j = (r0 + r) % g.kw;
          for (std::int64_t b = 0; b < nb; ++b)
            im2col_row(col + r * kn + b * hw, in(c, 1) + ((b0 + b) * g.ci + ci) * g.h * g.w, g, i, j);
        }
        sgemm(false, false, w, g.co, kn, 1.0f, col, kn, dyt + b0 * hw * g.co, g.co, b0 == 0 ? 0.0f : 1.0f, dwt, g.co);
      }
      for (std::int64_t co = 0; co < g.co; ++co)
        for (std::int64_t r = 0; r < w; ++r) c.out[co * cik + r0 + r] = dwt[r * g.co + co];
    }
  });
}

Geo conv2d_dw_geo(const graph::Graph& gr, const graph::Node& n) {
  return geo(gr.node(n.inputs[1]).shape, gr.node(n.inputs[0]).shape, n.shape, n.attr<Conv2dAttrs>());
}
std::int64_t conv2d_dw_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = conv2d_dw_geo(gr, n);
  if (const auto wg = winograd_forward(g)) return winograd2d::weight_grad_worker_floats(*wg);
  if (use_dnnl(g)) return dnnl_conv::worker_scratch_floats(dnnl_conv::Pass::backward_weights, dnnl_geo(g));
  return dw_block(g) * (dw_step_images(g) * g.hw() + g.co);
}
std::int64_t conv2d_dw_shared(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = conv2d_dw_geo(gr, n);
  if (const auto wg = winograd_forward(g)) return winograd2d::weight_grad_shared(*wg);
  if (use_dnnl(g)) return dnnl_conv::shared_scratch_floats(dnnl_conv::Pass::backward_weights, dnnl_geo(g));
  return gr.node(n.inputs[0]).shape.numel();  // dyt [B*Ho*Wo, Co]
}

// dw = sum dy (x) x  =>  d(dy) = conv2d(x, ddw),  d(x) = conv2d_dx(dy, ddw)
void conv2d_dw_backward(graph::BackwardCtx& c) {
  const Conv2dAttrs a = c.node().attr<Conv2dAttrs>();
  const Tensor      dy = c.input(0), x = c.input(1), ddw = c.dy;
  if (c.need(0)) c.set(0, conv2d(x, ddw, a.stride, a.pad));
  if (c.need(1)) c.set(1, conv2d_dx(dy, ddw, x.dim(2), x.dim(3), a.stride, a.pad));
}

std::int64_t out_len(std::int64_t n, std::int64_t k, int s, int p) { return (n + 2 * p - k) / s + 1; }

void check_geometry(graph::Graph& g, const char* op, std::int64_t h, std::int64_t w, std::int64_t kh, std::int64_t kw,
                    int stride, int pad) {
  if (stride < 1 || pad < 0 || kh < 1 || kw < 1) g.fail(op, "stride {} must be >= 1, padding {} >= 0 and the kernel {}x{} non-empty", stride, pad, kh, kw);
  if (h + 2 * pad < kh || w + 2 * pad < kw)
    g.fail(op, "input {}x{} padded by {} is smaller than the kernel {}x{}", h, w, pad, kh, kw);
}

}  // namespace

Tensor conv2d(Tensor x, Tensor w, int stride, int pad) {
  graph::Graph& g = x.graph();
  if (x.rank() != 4 || w.rank() != 4)
    g.fail("conv2d", "needs x [B, Ci, H, W] and w [Co, Ci, KH, KW], got {} and {}", x.shape().str(), w.shape().str());
  if (x.dim(1) != w.dim(1)) g.fail("conv2d", "x has {} channels, w expects {}", x.dim(1), w.dim(1));
  check_geometry(g, "conv2d", x.dim(2), x.dim(3), w.dim(2), w.dim(3), stride, pad);
  const Conv2dAttrs a{stride, pad, x.dim(2), x.dim(3), static_cast<int>(w.dim(2)), static_cast<int>(w.dim(3))};
  return g.add_node(&conv2d_op, {x, w},
                    {x.dim(0), w.dim(0), out_len(x.dim(2), w.dim(2), stride, pad), out_len(x.dim(3), w.dim(3), stride, pad)}, a);
}

Tensor conv2d_dx(Tensor dy, Tensor w, std::int64_t h_in, std::int64_t w_in, int stride, int pad) {
  graph::Graph& g = dy.graph();
  if (dy.rank() != 4 || w.rank() != 4 || dy.dim(1) != w.dim(0))
    g.fail("conv2d_dx", "needs dy [B, Co, Ho, Wo] and w [Co, Ci, KH, KW], got {} and {}", dy.shape().str(), w.shape().str());
  check_geometry(g, "conv2d_dx", h_in, w_in, w.dim(2), w.dim(3), stride, pad);
  if (out_len(h_in, w.dim(2), stride, pad) != dy.dim(2) || out_len(w_in, w.dim(3), stride, pad) != dy.dim(3))
    g.fail("conv2d_dx", "input {}x{} with kernel {}x{}, stride {}, pad {} does not give {}x{} outputs", h_in, w_in, w.dim(2),
           w.dim(3), stride, pad, dy.dim(2), dy.dim(3));
  const Conv2dAttrs a{stride, pad, h_in, w_in, static_cast<int>(w.dim(2)), static_cast<int>(w.dim(3))};
  return g.add_node(&conv2d_dx_op, {dy, w}, {dy.dim(0), w.dim(1), h_in, w_in}, a);
}

Tensor conv2d_dw(Tensor dy, Tensor x, int kh, int kw, int stride, int pad) {
  graph::Graph& g = dy.graph();
  if (dy.rank() != 4 || x.rank() != 4 || dy.dim(0) != x.dim(0))
    g.fail("conv2d_dw", "needs dy [B, Co, Ho, Wo] and x [B, Ci, H, W], got {} and {}", dy.shape().str(), x.shape().str());
  check_geometry(g, "conv2d_dw", x.dim(2), x.dim(3), kh, kw, stride, pad);
  if (out_len(x.dim(2), kh, stride, pad) != dy.dim(2) || out_len(x.dim(3), kw, stride, pad) != dy.dim(3))
    g.fail("conv2d_dw", "input {}x{} with kernel {}x{}, stride {}, pad {} does not give {}x{} outputs", x.dim(2), x.dim(3), kh,
           kw, stride, pad, dy.dim(2), dy.dim(3));
  return g.add_node(&conv2d_dw_op, {dy, x}, {dy.dim(1), x.dim(1), kh, kw}, Conv2dAttrs{stride, pad, x.dim(2), x.dim(3), kh, kw});
}

Tensor conv2d(const graph::Scope& s, Tensor x, int out, int k, const Conv2dDef& def) {
  auto          guard = s.enter();
  graph::Graph& g     = x.graph();
  if (x.rank() != 4) g.fail("conv2d", "input must be [B, C, H, W], got {}", x.shape().str());
  const float     bound = 1.0f / std::sqrt(static_cast<float>(x.dim(1) * k * k));
  const graph::ParamInit wi    = def.kaiming_fan_out ? graph::ParamInit::normal(std::sqrt(2.0f / static_cast<float>(out * k * k)))
                                              : graph::ParamInit::uniform(bound);
  Tensor w = s.param("weight", {out, x.dim(1), k, k}, wi);  // [out, in, k, k]
  Tensor y = conv2d(x, w, def.stride, def.pad < 0 ? k / 2 : def.pad);  // [B, out, Ho, Wo]
  if (def.bias) y = add(y, reshape(s.param("bias", {out}, graph::ParamInit::uniform(bound)), {1, out, 1, 1}));
  return y;
}

const graph::OpDef conv2d_op    = {"conv2d", conv2d_ref, conv2d_fast, conv2d_backward, conv2d_scratch, false, conv2d_shared,
                                   conv2d_cache};
const graph::OpDef conv2d_dx_op = {"conv2d_dx", conv2d_dx_ref, conv2d_dx_fast, conv2d_dx_backward, conv2d_dx_scratch,
                                   false, conv2d_dx_shared, conv2d_dx_cache};
const graph::OpDef conv2d_dw_op = {"conv2d_dw", conv2d_dw_ref, conv2d_dw_fast, conv2d_dw_backward, conv2d_dw_scratch,
                                   false, conv2d_dw_shared};

}  // namespace loom::ops
