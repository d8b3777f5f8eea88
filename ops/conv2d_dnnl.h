// oneDNN's direct convolution kernels behind conv2d, conv2d_dx and conv2d_dw (ops/conv2d.cpp
// decides which geometries take them; the im2col + GEMM kernels remain for the rest, and for
// conv1d: ops/README.md says why).
//
// Why: an im2col + GEMM convolution streams a k*k-times larger matrix through memory; oneDNN's
// JIT direct kernels (what PyTorch uses on CPU) reach ~165 GFLOP/s per core on the ResNet-18 3x3
// shapes against im2col's ~110-130 (docs/results.md).
//
// Bits independent of the thread count: the batch is cut into chunks whose size depends on the
// batch only (chunk_images); every chunk is one oneDNN call made single-threaded (OpenMP team of
// one) inside one loom work item, and the weight gradient sums the chunks' partial gradients in
// chunk order. Primitives are created once per geometry (at plan time, through the scratch
// queries) and kept in a process-wide table; they run with a user scratchpad carved from loom's
// per-worker scratch.
//
// Layouts: loom keeps PyTorch's NCHW / OIHW; the fast kernels want blocked layouts (nChw16c,
// OIhw16i16o, ...), so every call reorders its chunk in and out through per-worker scratch and
// the weights once per op through the op's shared scratch (exact copies: no arithmetic).
#pragma once

#include <cstdint>

#include "graph/graph.h"

namespace loom::ops::dnnl_conv {

// one convolution: x [b, ci, h, w] * w [co, ci, kh, kw] -> y [b, co, ho, wo], strides sh, sw and
// zero padding ph, pw (both sides) per axis; a 1-D convolution over t is h = ho = kh = 1, ph = 0
struct ConvGeometry {
  std::int64_t b, ci, h, w, co, ho, wo, kh, kw;
  int          sh, sw, ph, pw;
};

enum class Pass {
  forward,           // (x, w) -> y
  backward_data,     // (dy, w) -> dx
  backward_weights,  // (dy, x) -> dw
};

// images per oneDNN call for a batch of b: half the batch up to 64 images (two items for two
// cores), then chunks of 32 or more so that at most 8 partial weight gradients exist
std::int64_t chunk_images(std::int64_t b);

// scratch the pass needs, in floats: per worker (chunk layouts + oneDNN scratchpad) and shared
// (blocked weights, or the chunks' partial weight gradients)
std::int64_t worker_scratch_floats(Pass pass, const ConvGeometry& g);
std::int64_t shared_scratch_floats(Pass pass, const ConvGeometry& g);

// runs the pass over the whole batch: a and b are the pass's inputs in the order above, out its
// output; scratch as KernelCtx provides it (sized by the two functions above)
void run(Pass pass, const ConvGeometry& g, const float* a, const float* b, float* out, const graph::KernelCtx& c);

}  // namespace loom::ops::dnnl_conv
