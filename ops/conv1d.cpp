#include "ops/conv1d.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <utility>

#include "ops/binary.h"
#include "ops/conv1d_winograd.h"
#include "ops/broadcast.h"
#include "ops/gemm.h"
#include "ops/kernel.h"
#include "ops/op_table.h"
#include "ops/shape_ops.h"

namespace loom::ops {

namespace {

constexpr std::int64_t kBatchChunk  = 8;     // conv1d, conv1d_dx: batch rows per GEMM (8 vs 16: 2-7 % faster, results.md)
constexpr std::int64_t kDwBlock     = 32;    // conv1d_dw: (ci, kk) columns of dw per item (at most)
constexpr std::int64_t kDwInnerCols = 1024;  // conv1d_dw: GEMM inner size per step (batch rows x To)

struct Geo {
  std::int64_t b, ci, ti, co, to, k;
  int          s, p;
};

// x: [B, Ci, Ti] (or dx), y: [B, Co, To] (or dy), w: [Co, Ci, K]
Geo geo(const Shape& x, const Shape& y, const Shape& w, const Conv1dAttrs& a) {
  return {x[0], x[1], x[2], y[1], y[2], w[2], a.stride, a.pad};
}

// The Winograd kernels' view of each pass (ops/conv1d_winograd.h), when they serve it:
//   conv1d:    x -> y as is;
//   conv1d_dx: dy -> dx, a convolution with the weights flipped and transposed, padding k-1-p;
//   conv1d_dw: the weight gradient of x -> y.
std::optional<winograd::Conv1dGeo> winograd_forward(const Geo& g) {
  if (!winograd::applies(g.b, g.to, static_cast<int>(g.k), g.s, g.p)) return std::nullopt;
  return winograd::Conv1dGeo{g.b, g.ci, g.ti, g.co, g.to, static_cast<int>(g.k), g.p};
}
std::optional<winograd::Conv1dGeo> winograd_adjoint(const Geo& g) {
  const int p = static_cast<int>(g.k) - 1 - g.p;
  if (!winograd::applies(g.b, g.ti, static_cast<int>(g.k), g.s, p)) return std::nullopt;
  return winograd::Conv1dGeo{g.b, g.co, g.to, g.ci, g.ti, static_cast<int>(g.k), p};
}

// cols [Ci*K, To] of one batch row x_b [Ci, Ti], written with row stride ld (the columns of
// several batch rows sit side by side); zero where the window leaves the input
// the output positions t whose input ti = t*s - p + kk lies inside [0, Ti): [lo, hi)
std::pair<std::int64_t, std::int64_t> valid_range(const Geo& g, std::int64_t kk) {
  const std::int64_t off = g.p - kk;  // ti = t*s - off
  const std::int64_t lo  = std::min(g.to, off > 0 ? (off + g.s - 1) / g.s : std::int64_t{0});
  const std::int64_t hi  = std::clamp((g.ti + off + g.s - 1) / g.s, lo, g.to);
  return {lo, hi};
}

void im2col(float* col, std::int64_t ld, const float* xb, const Geo& g) {
  for (std::int64_t kk = 0; kk < g.k; ++kk) {
    const auto [lo, hi] = valid_range(g, kk);  // the same for every channel
    for (std::int64_t ci = 0; ci < g.ci; ++ci) {
      float*       row = col + (ci * g.k + kk) * ld;
      const float* src = xb + ci * g.ti + (lo * g.s - g.p + kk);
      std::fill(row, row + lo, 0.0f);
      if (g.s == 1) std::copy(src, src + (hi - lo), row + lo);
      else
        for (std::int64_t t = lo; t < hi; ++t, src += g.s) row[t] = *src;
      std::fill(row + hi, row + g.to, 0.0f);
    }
  }
}

// dx_b [Ci, Ti] += col2im(cols [Ci*K, To] with row stride ld)
void col2im(float* dxb, const float* col, std::int64_t ld, const Geo& g) {
  for (std::int64_t ci = 0; ci < g.ci; ++ci)
    for (std::int64_t kk = 0; kk < g.k; ++kk) {
      const float* row = col + (ci * g.k + kk) * ld;
      for (std::int64_t t = 0; t < g.to; ++t) {
        const std::int64_t ti = t * g.s - g.p + kk;
        if (ti >= 0 && ti < g.ti) dxb[ci * g.ti + ti] += row[t];
      }
    }
}

// ---- conv1d ----------------------------------------------------------------------------------

void conv1d_ref(const KernelCtx& c) {
  const Geo    g = geo(in_shape(c, 0), out_shape(c), in_shape(c, 1), c.node.attr<Conv1dAttrs>());
  const float *x = in(c, 0), *w = in(c, 1);
  for (std::int64_t b = 0; b < g.b; ++b)
    for (std::int64_t co = 0; co < g.co; ++co)
      for (std::int64_t t = 0; t < g.to; ++t) {
        double acc = 0.0;
        for (std::int64_t ci = 0; ci < g.ci; ++ci)
          for (std::int64_t kk = 0; kk < g.k; ++kk) {
            const std::int64_t ti = t * g.s - g.p + kk;
            if (ti >= 0 && ti < g.ti) acc += static_cast<double>(w[(co * g.ci + ci) * g.k + kk]) * x[(b * g.ci + ci) * g.ti + ti];
          }
        const float y = static_cast<float>(acc);
        c.out[(b * g.co + co) * g.to + t] = c.node.inputs.size() > 2 ? y + in(c, 2)[co] : y;
      }
}

// Work items for small batches: with fewer than kMinItems chunks (sampling at batch 1..47), the
// output channels are split too, so both cores work on a batch-1 convolution; a function of the
// shapes only, never of the thread count.
constexpr std::int64_t kMinItems = 4;
std::int64_t co_blocks(const Geo& g) {
  const std::int64_t chunks = (g.b + kBatchChunk - 1) / kBatchChunk;
  if (chunks == 0 || chunks >= kMinItems) return 1;  // chunks == 0: an empty batch, no work
  return std::min<std::int64_t>((kMinItems + chunks - 1) / chunks, std::max<std::int64_t>(1, g.co / 16));
}

// Below kDotMaxCols output positions (batch rows x To: sampling at batch 1..3) the convolution runs
// as dot products of W's rows with the input windows (ops::dots_nt): W [Co, Ci*K] is already
// contiguous along (ci, kk), so nothing packs it, and it streams once per call, which is what a
// batch-1 denoising step costs (1.3 MB in 62 us vs 143 us through im2col + libxsmm for the 256-
// channel layers at To = 4, tools/bench/bench_dots.cpp). 64 keeps the im2col GEMM from batch 4
// (To = 16) and wherever Winograd does not serve.
constexpr std::int64_t kDotMaxCols = 64;
constexpr std::int64_t kDotRows    = 24;  // output channels per work item: whole 3 x 4 tiles
// sampling-sized: fewer than kDotMaxCols output positions (conv1d) or dy columns (conv1d_dx)
bool sampling_sized(const Geo& g) { return g.b * g.to < kDotMaxCols; }

// the windows of one batch row x_b [Ci, Ti], transposed: win [To, Ci*K], win[t][ci*K + kk] =
// x_b[ci][t*s - p + kk], zero outside the input. K is a template argument for the U-Net's kernel
// sizes so that the inner copies are a few moves, not a memmove call per channel.
template <int K>
void windows_k(float* win, const float* xb, const Geo& g) {
  const std::int64_t k = K > 0 ? K : g.k, cik = g.ci * k;
  for (std::int64_t t = 0; t < g.to; ++t) {
    float*             row = win + t * cik;
    const std::int64_t t0  = t * g.s - g.p;
    const std::int64_t k0 = std::max<std::int64_t>(0, -t0), k1 = std::min<std::int64_t>(k, g.ti - t0);
    if (k0 == 0 && k1 == k) {  // inside the input
      for (std::int64_t ci = 0; ci < g.ci; ++ci)
#pragma GCC unroll 8
        for (std::int64_t kk = 0; kk < k; ++kk) row[ci * k + kk] = xb[ci * g.ti + t0 + kk];
      continue;
    }
    for (std::int64_t ci = 0; ci < g.ci; ++ci)
      for (std::int64_t kk = 0; kk < k; ++kk) row[ci * k + kk] = kk >= k0 && kk < k1 ? xb[ci * g.ti + t0 + kk] : 0.0f;
  }
}

void windows(float* win, const float* xb, const Geo& g) {
  switch (g.k) {
    case 1: return windows_k<1>(win, xb, g);
    case 3: return windows_k<3>(win, xb, g);
    case 5: return windows_k<5>(win, xb, g);
    default: return windows_k<0>(win, xb, g);
  }
}

// The windows of every batch row once (shared scratch [B, To, Ci*K], on the calling thread: a
// few microseconds), then items of kDotRows output channels of one batch row.
void conv1d_dots(const KernelCtx& c, const Geo& g) {
  const std::int64_t cik = g.ci * g.k, nblk = (g.co + kDotRows - 1) / kDotRows;
  const float*       bias = c.node.inputs.size() > 2 ? in(c, 2) : nullptr;  // [Co]
  for (std::int64_t b = 0; b < g.b; ++b) windows(c.shared + b * g.to * cik, in(c, 0) + b * g.ci * g.ti, g);
  c.par.for_range(g.b * nblk, 1, [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t item = lo; item < hi; ++item) {
      const std::int64_t b = item / nblk, co0 = item % nblk * kDotRows, rows = std::min(kDotRows, g.co - co0);
      float*             y = c.out + (b * g.co + co0) * g.to;  // [rows, To]
      dots_nt(rows, g.to, cik, in(c, 1) + co0 * cik, cik, c.shared + b * g.to * cik, cik, y, g.to, 1);
      if (bias != nullptr)
        for (std::int64_t r = 0; r < rows; ++r)
          for (std::int64_t t = 0; t < g.to; ++t) y[r * g.to + t] += bias[co0 + r];
    }
  });
}

// one GEMM per chunk of kBatchChunk batch rows (and block of output channels):
// Y [co rows, nb*To] = W [co rows, Ci*K] cols [Ci*K, nb*To], so W is packed once per chunk rather
// than once per row, then Y is scattered to [B, Co, To]
void conv1d_fast(const KernelCtx& c) {
  const Geo          g   = geo(in_shape(c, 0), out_shape(c), in_shape(c, 1), c.node.attr<Conv1dAttrs>());
  const std::int64_t cik = g.ci * g.k, nco = co_blocks(g), co_per = (g.co + nco - 1) / nco;
  const std::int64_t items = (g.b + kBatchChunk - 1) / kBatchChunk * nco;
  const float*       bias  = c.node.inputs.size() > 2 ? in(c, 2) : nullptr;  // [Co]
  if (const auto wg = winograd_forward(g)) return winograd::forward(*wg, in(c, 0), in(c, 1), false, bias, c.out, winograd::Scratch::of(c));
  if (sampling_sized(g)) return conv1d_dots(c, g);
  c.par.for_range(items, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* col = c.scratch + worker * c.scratch_floats;  // [Ci*K, chunk*To]
    float* y   = col + cik * kBatchChunk * g.to;         // [co rows, chunk*To]
    for (std::int64_t item = lo; item < hi; ++item) {
      const std::int64_t chunk = item / nco, co0 = item % nco * co_per, rows = std::min(co_per, g.co - co0);
      const std::int64_t b0 = chunk * kBatchChunk, nb = std::min(kBatchChunk, g.b - b0), n = nb * g.to;
      if (rows <= 0) continue;
      for (std::int64_t j = 0; j < nb; ++j) im2col(col + j * g.to, n, in(c, 0) + (b0 + j) * g.ci * g.ti, g);
      sgemm(false, false, rows, n, cik, 1.0f, in(c, 1) + co0 * cik, cik, col, n, 0.0f, y, n);
      for (std::int64_t j = 0; j < nb; ++j)
        for (std::int64_t r = 0; r < rows; ++r) {
          const float* src = y + r * n + j * g.to;
          float*       dst = c.out + ((b0 + j) * g.co + co0 + r) * g.to;
          if (bias == nullptr) std::copy(src, src + g.to, dst);
          else
            for (std::int64_t t = 0; t < g.to; ++t) dst[t] = src[t] + bias[co0 + r];
        }
    }
  });
}

std::int64_t conv1d_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = geo(gr.node(n.inputs[0]).shape, n.shape, gr.node(n.inputs[1]).shape, n.attr<Conv1dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd::forward_worker_floats(*wg);
  if (sampling_sized(g)) return 0;
  return (g.ci * g.k + g.co) * kBatchChunk * g.to;  // cols + Y of one chunk
}
// Frozen-parameter programs keep a Winograd forward's transformed weights across runs (sampling
// at batch 4 and up: every denoising step would otherwise transform the same weights again).
std::int64_t conv1d_cache(const graph::Graph& gr, const graph::Node& n) {
  if (!gr.node(n.inputs[1]).is_param()) return 0;
  const auto wg = winograd_forward(geo(gr.node(n.inputs[0]).shape, n.shape, gr.node(n.inputs[1]).shape, n.attr<Conv1dAttrs>()));
  return wg ? winograd::forward_shared(*wg) : 0;
}
std::int64_t conv1d_shared(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = geo(gr.node(n.inputs[0]).shape, n.shape, gr.node(n.inputs[1]).shape, n.attr<Conv1dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd::forward_shared(*wg);
  return sampling_sized(g) ? g.b * g.to * g.ci * g.k : 0;  // the windows
}

void conv1d_backward(graph::BackwardCtx& c) {
  const Conv1dAttrs a = c.node().attr<Conv1dAttrs>();
  const Tensor      x = c.input(0), w = c.input(1), dy = c.dy;
  if (c.need(0)) c.set(0, conv1d_dx(dy, w, x.dim(2), a.stride, a.pad));
  if (c.need(1)) c.set(1, conv1d_dw(dy, x, static_cast<int>(w.dim(2)), a.stride, a.pad));
  if (c.node().inputs.size() > 2 && c.need(2)) c.set(2, reshape(sum_to(dy, {1, w.dim(0), 1}), {w.dim(0)}));
}

// ---- conv1d_dx -------------------------------------------------------------------------------

void conv1d_dx_ref(const KernelCtx& c) {
  const Geo    g = geo(out_shape(c), in_shape(c, 0), in_shape(c, 1), c.node.attr<Conv1dAttrs>());
  const float *dy = in(c, 0), *w = in(c, 1);
  for (std::int64_t b = 0; b < g.b; ++b)
    for (std::int64_t ci = 0; ci < g.ci; ++ci)
      for (std::int64_t ti = 0; ti < g.ti; ++ti) {
        double acc = 0.0;
        for (std::int64_t co = 0; co < g.co; ++co)
          for (std::int64_t kk = 0; kk < g.k; ++kk) {
            const std::int64_t num = ti + g.p - kk;  // = t * s
            if (num < 0 || num % g.s != 0 || num / g.s >= g.to) continue;
            acc += static_cast<double>(w[(co * g.ci + ci) * g.k + kk]) * dy[(b * g.co + co) * g.to + num / g.s];
          }
        c.out[(b * g.ci + ci) * g.ti + ti] = static_cast<float>(acc);
      }
}

// Sampling's transposed convolutions (fewer than kDotMaxCols columns of dy: the U-Net's upsampling
// at batch 1..3): per batch row and block of kDxBlockCi input channels, cols^T [To, w] = dy^T
// [To, Co] W[:, block] -- an NN product that streams W's rows, where the whole-batch path's W^T dy
// runs libxsmm's transposed case on one core -- then col2im of the block's channels. dy^T of every
// batch row is built once (shared scratch [B, To, Co], on the calling thread).
constexpr std::int64_t kDxBlockCi = 16;

void conv1d_dx_small_batch(const KernelCtx& c, const Geo& g) {
  const std::int64_t cik = g.ci * g.k, nblk = (g.ci + kDxBlockCi - 1) / kDxBlockCi;
  for (std::int64_t b = 0; b < g.b; ++b) {
    const float* dy  = in(c, 0) + b * g.co * g.to;
    float*       dyt = c.shared + b * g.to * g.co;
    for (std::int64_t co = 0; co < g.co; ++co)
      for (std::int64_t t = 0; t < g.to; ++t) dyt[t * g.co + co] = dy[co * g.to + t];
  }
  c.par.for_range(g.b * nblk, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* colt = c.scratch + worker * c.scratch_floats;  // [To, kDxBlockCi*K]
    for (std::int64_t item = lo; item < hi; ++item) {
      const std::int64_t b = item / nblk, ci0 = item % nblk * kDxBlockCi, nci = std::min(kDxBlockCi, g.ci - ci0);
      const std::int64_t w = nci * g.k;
      sgemm(false, false, g.to, w, g.co, 1.0f, c.shared + b * g.to * g.co, g.co, in(c, 1) + ci0 * g.k, cik, 0.0f, colt, w);
      float* dx = c.out + (b * g.ci + ci0) * g.ti;  // [nci, Ti]
      std::fill(dx, dx + nci * g.ti, 0.0f);
      for (std::int64_t t = 0; t < g.to; ++t)
        for (std::int64_t r = 0; r < nci; ++r)
          for (std::int64_t kk = 0; kk < g.k; ++kk) {
            const std::int64_t ti = t * g.s - g.p + kk;
            if (ti >= 0 && ti < g.ti) dx[r * g.ti + ti] += colt[t * w + r * g.k + kk];
          }
    }
  });
}

// per chunk of batch rows: gather dy [Co, nb*To], cols = W^T dy [Ci*K, nb*To], col2im per row
void conv1d_dx_fast(const KernelCtx& c) {
  const Geo          g   = geo(out_shape(c), in_shape(c, 0), in_shape(c, 1), c.node.attr<Conv1dAttrs>());
  const std::int64_t cik = g.ci * g.k;
  if (const auto wg = winograd_adjoint(g)) return winograd::forward(*wg, in(c, 0), in(c, 1), true, nullptr, c.out, winograd::Scratch::of(c));
  if (sampling_sized(g)) return conv1d_dx_small_batch(c, g);
  c.par.for_range((g.b + kBatchChunk - 1) / kBatchChunk, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* col = c.scratch + worker * c.scratch_floats;  // [Ci*K, chunk*To]
    float* dyg = col + cik * kBatchChunk * g.to;         // [Co, chunk*To]
    for (std::int64_t chunk = lo; chunk < hi; ++chunk) {
      const std::int64_t b0 = chunk * kBatchChunk, nb = std::min(kBatchChunk, g.b - b0), n = nb * g.to;
      for (std::int64_t j = 0; j < nb; ++j)
        for (std::int64_t co = 0; co < g.co; ++co) {
          const float* src = in(c, 0) + ((b0 + j) * g.co + co) * g.to;
          std::copy(src, src + g.to, dyg + co * n + j * g.to);
        }
      sgemm(true, false, cik, n, g.co, 1.0f, in(c, 1), cik, dyg, n, 0.0f, col, n);
      for (std::int64_t j = 0; j < nb; ++j) {
        float* dxb = c.out + (b0 + j) * g.ci * g.ti;
        std::fill(dxb, dxb + g.ci * g.ti, 0.0f);
        col2im(dxb, col + j * g.to, n, g);
      }
    }
  });
}

std::int64_t conv1d_dx_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = geo(n.shape, gr.node(n.inputs[0]).shape, gr.node(n.inputs[1]).shape, n.attr<Conv1dAttrs>());
  if (const auto wg = winograd_adjoint(g)) return winograd::forward_worker_floats(*wg);
  if (sampling_sized(g)) return g.to * kDxBlockCi * g.k;  // one block's cols^T
  return (g.ci * g.k + g.co) * kBatchChunk * g.to;
}

std::int64_t conv1d_dx_cache(const graph::Graph& gr, const graph::Node& n) {  // as conv1d_cache
  if (!gr.node(n.inputs[1]).is_param()) return 0;
  const auto wg = winograd_adjoint(geo(n.shape, gr.node(n.inputs[0]).shape, gr.node(n.inputs[1]).shape, n.attr<Conv1dAttrs>()));
  return wg ? winograd::forward_shared(*wg) : 0;
}
std::int64_t conv1d_dx_shared(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = geo(n.shape, gr.node(n.inputs[0]).shape, gr.node(n.inputs[1]).shape, n.attr<Conv1dAttrs>());
  if (const auto wg = winograd_adjoint(g)) return winograd::forward_shared(*wg);
  return sampling_sized(g) ? g.b * g.to * g.co : 0;  // dy^T of every batch row
}

// z = A_w^T u  =>  du = A_w dz = conv1d(dz, w),  dw = conv1d_dw(u, dz)
void conv1d_dx_backward(graph::BackwardCtx& c) {
  const Conv1dAttrs a = c.node().attr<Conv1dAttrs>();
  const Tensor      u = c.input(0), w = c.input(1), dz = c.dy;
  if (c.need(0)) c.set(0, conv1d(dz, w, a.stride, a.pad));
  if (c.need(1)) c.set(1, conv1d_dw(u, dz, static_cast<int>(w.dim(2)), a.stride, a.pad));
}

// ---- conv1d_dw -------------------------------------------------------------------------------

void conv1d_dw_ref(const KernelCtx& c) {
  const Geo    g = geo(in_shape(c, 1), in_shape(c, 0), out_shape(c), c.node.attr<Conv1dAttrs>());
  const float *dy = in(c, 0), *x = in(c, 1);
  for (std::int64_t co = 0; co < g.co; ++co)
    for (std::int64_t ci = 0; ci < g.ci; ++ci)
      for (std::int64_t kk = 0; kk < g.k; ++kk) {
        double acc = 0.0;
        for (std::int64_t b = 0; b < g.b; ++b)
          for (std::int64_t t = 0; t < g.to; ++t) {
            const std::int64_t ti = t * g.s - g.p + kk;
            if (ti >= 0 && ti < g.ti) acc += static_cast<double>(dy[(b * g.co + co) * g.to + t]) * x[(b * g.ci + ci) * g.ti + ti];
          }
        c.out[(co * g.ci + ci) * g.k + kk] = static_cast<float>(acc);
      }
}

// Columns (ci, kk) of dw per item, and batch rows per inner step: a function of the shapes only.
std::int64_t dw_block(const Geo& g) { return std::min(kDwBlock, g.ci * g.k); }
std::int64_t dw_step_rows(const Geo& g) { return std::clamp<std::int64_t>(kDwInnerCols / g.to, 1, g.b); }

// The structure of conv2d_dw (ops/conv2d.cpp). (1) dy [B, Co, To] transposed into dyt [B*To, Co]
// (shared scratch, one batch row per item). (2) Each item owns a block of (ci, kk) columns of dw
// and walks the batch in steps of dw_step_rows: the block's im2col rows for the step, cols
// [w, nb*To], then dwt [w, Co] (+)= cols dyt[step] -- an NN product, libxsmm's fast case (the NT
// product dyg cols^T went to Eigen: 108 GFLOP/s in the small U-Net) -- steps summed in order, one
// writer per element; finally dw[:, block] = dwt^T.
void conv1d_dw_fast(const KernelCtx& c) {
  const Geo          g   = geo(in_shape(c, 1), in_shape(c, 0), out_shape(c), c.node.attr<Conv1dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd::weight_grad(*wg, in(c, 0), in(c, 1), c.out, winograd::Scratch::of(c));
  const std::int64_t cik = g.ci * g.k, blk_w = dw_block(g), step = dw_step_rows(g);
  float*             dyt = c.shared;
  c.par.for_range(g.b, 1, [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t b = lo; b < hi; ++b) {
      const float* src = in(c, 0) + b * g.co * g.to;
      float*       dst = dyt + b * g.to * g.co;
      for (std::int64_t co = 0; co < g.co; ++co)
        for (std::int64_t t = 0; t < g.to; ++t) dst[t * g.co + co] = src[co * g.to + t];
    }
  });
  c.par.for_range((cik + blk_w - 1) / blk_w, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* col = c.scratch + worker * c.scratch_floats;  // [w, step*To]
    float* dwt = col + blk_w * step * g.to;               // [w, Co]
    for (std::int64_t blk = lo; blk < hi; ++blk) {
      const std::int64_t r0 = blk * blk_w, w = std::min(blk_w, cik - r0);
      for (std::int64_t b0 = 0; b0 < g.b; b0 += step) {
        const std::int64_t nb = std::min(step, g.b - b0), kn = nb * g.to;
        for (std::int64_t r = 0; r < w; ++r) {
          const std::int64_t ci = (r0 + r) / g.k, kk = (r0 + r) % g.k;
          const auto [tlo, thi] = valid_range(g, kk);
          for (std::int64_t b = 0; b < nb; ++b) {
            float*       row = col + r * kn + b * g.to;
            const float* src = in(c, 1) + ((b0 + b) * g.ci + ci) * g.ti + (tlo * g.s - g.p + kk);
            std::fill(row, row + tlo, 0.0f);
            if (g.s == 1) std::copy(src, src + (thi - tlo), row + tlo);
            else
              for (std::int64_t t = tlo; t < thi; ++t, src += g.s) row[t] = *src;
            std::fill(row + thi, row + g.to, 0.0f);
          }
        }
        sgemm(false, false, w, g.co, kn, 1.0f, col, kn, dyt + b0 * g.to * g.co, g.co, b0 == 0 ? 0.0f : 1.0f, dwt, g.co);
      }
      for (std::int64_t co = 0; co < g.co; ++co)
        for (std::int64_t r = 0; r < w; ++r) c.out[co * cik + r0 + r] = dwt[r * g.co + co];
    }
  });
}

std::int64_t conv1d_dw_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = geo(gr.node(n.inputs[1]).shape, gr.node(n.inputs[0]).shape, n.shape, n.attr<Conv1dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd::weight_grad_worker_floats(*wg);
  return dw_block(g) * (dw_step_rows(g) * g.to + g.co);  // cols of one step + dwt
}
std::int64_t conv1d_dw_shared(const graph::Graph& gr, const graph::Node& n) {
  const Geo g = geo(gr.node(n.inputs[1]).shape, gr.node(n.inputs[0]).shape, n.shape, n.attr<Conv1dAttrs>());
  if (const auto wg = winograd_forward(g)) return winograd::weight_grad_shared(*wg);
  return gr.node(n.inputs[0]).shape.numel();  // dyt [B*To, Co]
}

// dw = sum dy (x) x  =>  d(dy) = conv1d(x, ddw),  d(x) = conv1d_dx(dy, ddw)
void conv1d_dw_backward(graph::BackwardCtx& c) {
  const Conv1dAttrs a = c.node().attr<Conv1dAttrs>();
  const Tensor      dy = c.input(0), x = c.input(1), ddw = c.dy;
  if (c.need(0)) c.set(0, conv1d(x, ddw, a.stride, a.pad));
  if (c.need(1)) c.set(1, conv1d_dx(dy, ddw, x.dim(2), a.stride, a.pad));
}

std::int64_t out_len(std::int64_t ti, std::int64_t k, int s, int p) { return (ti + 2 * p - k) / s + 1; }

}  // namespace

Tensor conv1d(Tensor x, Tensor w, int stride, int pad, Tensor bias) {
  graph::Graph& g = x.graph();
  if (x.rank() != 3 || w.rank() != 3) g.fail("conv1d", "needs x [B, Ci, T] and w [Co, Ci, K], got {} and {}", x.shape().str(), w.shape().str());
  if (x.dim(1) != w.dim(1)) g.fail("conv1d", "x has {} channels, w expects {}", x.dim(1), w.dim(1));
  if (stride < 1 || pad < 0) g.fail("conv1d", "stride {} must be >= 1 and padding {} >= 0", stride, pad);
  if (x.dim(2) + 2 * pad < w.dim(2)) g.fail("conv1d", "input length {} + 2*{} is shorter than the kernel {}", x.dim(2), pad, w.dim(2));
  const graph::Shape y{x.dim(0), w.dim(0), out_len(x.dim(2), w.dim(2), stride, pad)};
  const Conv1dAttrs  a{stride, pad, x.dim(2), static_cast<int>(w.dim(2))};
  if (!bias.valid()) return g.add_node(&conv1d_op, {x, w}, y, a);
  if (bias.rank() != 1 || bias.dim(0) != w.dim(0))
    g.fail("conv1d", "bias must be [{}] (one per output channel), got {}", w.dim(0), bias.shape().str());
  return g.add_node(&conv1d_op, {x, w, bias}, y, a);
}

Tensor conv1d_dx(Tensor dy, Tensor w, std::int64_t t_in, int stride, int pad) {
  graph::Graph& g = dy.graph();
  if (dy.rank() != 3 || w.rank() != 3 || dy.dim(1) != w.dim(0))
    g.fail("conv1d_dx", "needs dy [B, Co, To] and w [Co, Ci, K], got {} and {}", dy.shape().str(), w.shape().str());
  if (stride < 1 || pad < 0 || t_in + 2 * pad < w.dim(2) || out_len(t_in, w.dim(2), stride, pad) != dy.dim(2))
    g.fail("conv1d_dx", "input length {} with k {}, stride {}, pad {} does not give {} outputs", t_in, w.dim(2), stride, pad, dy.dim(2));
  return g.add_node(&conv1d_dx_op, {dy, w}, {dy.dim(0), w.dim(1), t_in}, Conv1dAttrs{stride, pad, t_in, static_cast<int>(w.dim(2))});
}

Tensor conv1d_dw(Tensor dy, Tensor x, int k, int stride, int pad) {
  graph::Graph& g = dy.graph();
  if (dy.rank() != 3 || x.rank() != 3 || dy.dim(0) != x.dim(0))
    g.fail("conv1d_dw", "needs dy [B, Co, To] and x [B, Ci, Ti], got {} and {}", dy.shape().str(), x.shape().str());
  if (stride < 1 || pad < 0 || k < 1 || x.dim(2) + 2 * pad < k || out_len(x.dim(2), k, stride, pad) != dy.dim(2))
    g.fail("conv1d_dw", "input length {} with k {}, stride {}, pad {} does not give {} outputs", x.dim(2), k, stride, pad, dy.dim(2));
  return g.add_node(&conv1d_dw_op, {dy, x}, {dy.dim(1), x.dim(1), k}, Conv1dAttrs{stride, pad, x.dim(2), k});
}

Tensor conv1d(const graph::Scope& s, Tensor x, int out, int k, const Conv1dDef& def) {
  auto          guard = s.enter();
  graph::Graph& g     = x.graph();
  if (x.rank() != 3) g.fail("conv1d", "input must be [B, C, T], got {}", x.shape().str());
  const float bound = 1.0f / std::sqrt(static_cast<float>(x.dim(1) * k));
  Tensor      w     = s.param("weight", {out, x.dim(1), k}, graph::ParamInit::uniform(bound));  // [out, in, k]
  Tensor      b     = def.bias ? s.param("bias", {out}, graph::ParamInit::uniform(bound)) : Tensor{};
  return conv1d(x, w, def.stride, def.pad < 0 ? k / 2 : def.pad, b);  // [B, out, To]
}

Tensor conv_transpose1d(const graph::Scope& s, Tensor x, int out, int k, const ConvTranspose1dDef& def) {
  auto          guard = s.enter();
  graph::Graph& g     = x.graph();
  if (x.rank() != 3) g.fail("conv_transpose1d", "input must be [B, C, T], got {}", x.shape().str());
  const float        bound = 1.0f / std::sqrt(static_cast<float>(out * k));
  const std::int64_t t_out = (x.dim(2) - 1) * def.stride - 2 * def.pad + k;
  Tensor             w     = s.param("weight", {x.dim(1), out, k}, graph::ParamInit::uniform(bound));  // [in, out, k]
  Tensor             y     = conv1d_dx(x, w, t_out, def.stride, def.pad);                             // [B, out, T_out]
  if (def.bias) y = add(y, reshape(s.param("bias", {out}, graph::ParamInit::uniform(bound)), {1, out, 1}));
  return y;
}

const graph::OpDef conv1d_op    = {"conv1d", conv1d_ref, conv1d_fast, conv1d_backward, conv1d_scratch, false, conv1d_shared,
                                   conv1d_cache};
const graph::OpDef conv1d_dx_op = {"conv1d_dx", conv1d_dx_ref, conv1d_dx_fast, conv1d_dx_backward, conv1d_dx_scratch,
                                   false, conv1d_dx_shared, conv1d_dx_cache};
const graph::OpDef conv1d_dw_op = {"conv1d_dw", conv1d_dw_ref, conv1d_dw_fast, conv1d_dw_backward, conv1d_dw_scratch,
                                   false, conv1d_dw_shared};

}  // namespace loom::ops
