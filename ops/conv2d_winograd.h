// Winograd F(2x2, 3x3) kernels for stride-1 3x3 convolutions (the ResNet's BasicBlock convolutions):
// the fast path of conv2d, conv2d_dx and conv2d_dw (ops/conv2d.cpp) ahead of oneDNN's direct kernels.
//
// Why: on AVX2-only CPUs oneDNN's direct weight-gradient kernels for the deep ResNet layers run at
// 16-37 GFLOP/s (docs/results.md, "Seventh session"), and the 3x3 stride-1 convolutions are ~80 %
// of the ResNet's flops. Per tile of 2x2 outputs, F(2x2, 3x3) multiplies 16 transformed inputs by
// 16 transformed weights instead of 36 taps, so each pass is 16 channel GEMMs (ops/gemm.h) with
// 2.25x fewer flops (less where the output is small: 3x3 outputs take 4 tiles):
//   y = A^T [ (G w G^T) (.) (B^T d B) ] A    A^T [2, 4], G [4, 3], B^T [4, 4]
// with the matrices of F(2, 3) at the points 0, 1, -1 and infinity (ops/winograd_transforms.h),
// applied along rows and then columns. dx is the forward of dy with the weights rotated by 180
// degrees and transposed in channels (padding 2 - p); dw is the exact gradient of the transformed
// forward: dU_pq = dM_pq V_pq^T with dM = A dy A^T per tile, then dw = G^T dU G. Channels are the
// contiguous axis of every transformed tensor. The same determinism rule as conv1d_winograd.h: one
// writer per element, fixed orders, so bits do not depend on threads.
#pragma once

#include <cstdint>

#include "graph/parallel.h"
#include "ops/conv1d_winograd.h"  // Scratch

namespace loom::ops::winograd2d {

using winograd::Scratch;

// The effective convolution: x [b, ci, h, w] -> y [b, co, ho, wo], 3x3 kernel, stride 1, padding
// p on every side (ho = h + 2p - 2, wo = w + 2p - 2).
struct Conv2dGeo {
  std::int64_t b = 0, ci = 0, h = 0, w = 0, co = 0, ho = 0, wo = 0;
  int          p = 0;
  std::int64_t th() const { return (ho + 1) / 2; }  // tile rows per image
  std::int64_t tw() const { return (wo + 1) / 2; }  // tile columns per image
  std::int64_t tiles() const { return th() * tw(); }
  std::int64_t cols() const { return b * tiles(); }
};

// stride 1, 3x3, padding 0..2, at least kMinCols tiles in the batch (conv1d_winograd.h's
// threshold, not measured separately in 2-D: the image model's batches are far above it)
constexpr std::int64_t kMinCols = 16;
bool applies(std::int64_t b, std::int64_t ho, std::int64_t wo, std::int64_t kh, std::int64_t kw, int stride, int p);

std::int64_t forward_shared(const Conv2dGeo& g);
std::int64_t forward_worker_floats(const Conv2dGeo& g);
std::int64_t weight_grad_shared(const Conv2dGeo& g);
std::int64_t weight_grad_worker_floats(const Conv2dGeo& g);

// y [b, co, ho, wo] = conv(x [b, ci, h, w], w). w is [co, ci, 3, 3] (flipped = false), or
// [ci, co, 3, 3] read rotated by 180 degrees (flipped = true: the adjoint's weights, for conv2d_dx).
void forward(const Conv2dGeo& g, const float* x, const float* w, bool flipped, float* y, const Scratch& s);

// dw [co, ci, 3, 3] = the weight gradient of y = conv(x, w) for dy [b, co, ho, wo], x [b, ci, h, w].
void weight_grad(const Conv2dGeo& g, const float* dy, const float* x, float* dw, const Scratch& s);

}  // namespace loom::ops::winograd2d
