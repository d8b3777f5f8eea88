// Winograd (Toom-Cook) F(4, k) kernels for stride-1 1-D convolutions with k = 3 or 5: the fast
// path of conv1d, conv1d_dx and conv1d_dw (ops/conv1d.cpp) on training-sized batches.
//
// Why: the U-Net's Conv1dBlocks (k = 5, stride 1) are ~75 % of a training step, and direct
// (im2col) convolution spends 2 * Co * Ci * k flops per output position. F(4, k) computes 4
// outputs from n = k + 3 inputs with n channel products instead of 4 k: for k = 5, 8 instead of 20
// (2.5x fewer flops; k = 3: 6 instead of 12). Per tile of 4 outputs and n inputs d:
//   y = A^T [ (G w) (.) (B^T d) ]    A^T [4, n], G [n, k], B^T [n, n]
// summed over input channels in the transformed domain, so the work is n GEMMs
//   M_p [Co, cols] = U_p [Co, Ci] V_p [Ci, cols],   U_p = (G w)_p,  V_p = (B^T d)_p,
// one per point p, with cols = B * ceil(To / 4) tiles. The points are 0, +-1, +-2 (, +-1/2) and
// infinity; the matrices are built from them at compile time (a Vandermonde inverse in double)
// and rounded once, so the compiler folds their zeros and ones into the transforms. Rounding: the
// transforms add a few float operations per output; tests hold all three passes to 1e-5 of the
// largest output, at the U-Net's widths too (tests/ops/conv1d_test.cpp).
//
// The adjoints use the same algebra. dx is the forward transform of dy with the weights flipped
// in time and transposed in channels (padding k - 1 - p); dw is the exact gradient of the
// transformed forward: dU_p = dM_p V_p^T with dM_p = A dy (per tile), then dw = G^T dU.
// Inside, channels are the contiguous axis of every transformed tensor, so the transforms are
// vector loops over channels and the point products are plain GEMMs (ops/gemm.h).
//
// Determinism: every phase writes each element from one work item in a fixed order (transforms
// per batch row or block of output channels, one GEMM per (point, block of rows) over the whole
// inner dimension), so the bits do not depend on the thread count or on how ranges are split.
#pragma once

#include <cstdint>

#include "graph/graph.h"
#include "graph/parallel.h"

namespace loom::ops::winograd {

constexpr int kTile = 4;  // outputs per tile (m)

// The effective convolution: x [b, ci, ti] -> y [b, co, to], kernel k, stride 1, padding p
// (to = ti + 2p - k + 1).
struct Conv1dGeo {
  std::int64_t b = 0, ci = 0, ti = 0, co = 0, to = 0;
  int          k = 0, p = 0;
  std::int64_t tiles() const { return (to + kTile - 1) / kTile; }  // per batch row
  std::int64_t cols() const { return b * tiles(); }
  int          points() const { return kTile + k - 1; }
};

// Whether the Winograd kernels serve this convolution: stride 1, k = 3 or 5, padding at most
// k - 1, and at least kMinCols tiles in the batch. Below that (sampling at small batches: 1-3
// rows of 16 positions, 1-15 of 4) each call's weight transform (n/k the size of w) is not paid
// back by the flops saved. 16 rather than 64:
// DDPM sampling at batch 16 and 56 ran faster with 16, batch 4 the same within this host's noise
// (docs/results.md, "Tenth session").
constexpr std::int64_t kMinCols = 16;
bool applies(std::int64_t b, std::int64_t to, int k, int stride, int p);

// Floats of scratch each pass needs: shared by the node's workers, and per worker (one padded row).
std::int64_t forward_shared(const Conv1dGeo& g);
std::int64_t forward_worker_floats(const Conv1dGeo& g);
std::int64_t weight_grad_shared(const Conv1dGeo& g);
std::int64_t weight_grad_worker_floats(const Conv1dGeo& g);

// the kernel context's scratch (graph::KernelCtx): worker w's floats start at worker + w * worker_floats
// shared: the transformed weights of the forward (or the weight gradient's shared scratch); with a
// frozen-parameter program's cache (graph::KernelCtx::cache) the transformed weights live there,
// and weights_ready says an earlier run computed them.
struct Scratch {
  float*                 shared;
  float*                 worker;
  std::int64_t           worker_floats;
  const graph::Parallel& par;
  bool                   weights_ready = false;
  static Scratch of(const graph::KernelCtx& c) {
    return {c.cache != nullptr ? c.cache : c.shared, c.scratch, c.scratch_floats, c.par, c.cache != nullptr && c.cache_valid};
  }
};

// y [b, co, to] = conv(x [b, ci, ti], w) (+ bias [co]). w is [co, ci, k] (flipped = false), or
// [ci, co, k] read flipped in time (flipped = true: the adjoint's weights, for conv1d_dx).
void forward(const Conv1dGeo& g, const float* x, const float* w, bool flipped, const float* bias, float* y,
             const Scratch& s);

// dw [co, ci, k] = the weight gradient of y = conv(x, w) for dy [b, co, to], x [b, ci, ti].
void weight_grad(const Conv1dGeo& g, const float* dy, const float* x, float* dw, const Scratch& s);

}  // namespace loom::ops::winograd
