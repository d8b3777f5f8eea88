// 1-D convolution over time, its two adjoints, and the layers built from them (PyTorch layouts).
//   conv1d(x, w[, b]):     x [B, Ci, Ti], w [Co, Ci, K] (, b [Co])  ->  y [B, Co, To], To = (Ti + 2p - K)/s + 1
//   conv1d_dx(dy, w, Ti):  dy [B, Co, To], w [Co, Ci, K] ->  dx [B, Ci, Ti]  (adjoint in x)
//   conv1d_dw(dy, x, K):   dy [B, Co, To], x [B, Ci, Ti] ->  dw [Co, Ci, K]  (adjoint in w)
// ConvTranspose1d is conv1d_dx with the transposed conv's weight [Ci, Co, K] read as [Co', Ci', K]:
// PyTorch's layout for it is exactly the adjoint's, so no weight shuffle is needed.
//
// Fast kernels. Stride 1, k = 3 or 5, at least 16 tiles of 4 outputs in the batch (training and
// batched sampling): Winograd F(4, k) for all three passes (conv1d_winograd.h; 2.5x fewer flops
// for k = 5). Otherwise (batch-1 sampling, stride 2, other k): im2col + GEMM (ops/gemm.h), work
// items fixed so bits do not depend on threads:
//   conv1d, conv1d_dx: one chunk of 16 batch rows per item: one GEMM with N = 16*To over the
//                      chunk's im2col columns in per-worker scratch;
//   conv1d_dw:         dy regathered once to [Co, B*To]; then one block of 128 (ci, kk) columns of
//                      dw per item, one GEMM with inner size B*To: no cross-thread reduction.
#pragma once

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::ops {

struct Conv1dAttrs {
  int          stride = 1;
  int          pad    = 0;
  std::int64_t t_in   = 0;  // conv1d_dx: the input length to reconstruct
  int          k      = 0;  // conv1d_dw: the kernel size
};

// bias [Co] (optional): added to every output position in the same pass (y + bias, the result of
// a separate broadcast add bit for bit, one memory pass fewer)
graph::Tensor conv1d(graph::Tensor x, graph::Tensor w, int stride = 1, int pad = 0, graph::Tensor bias = {});
graph::Tensor conv1d_dx(graph::Tensor dy, graph::Tensor w, std::int64_t t_in, int stride, int pad);
graph::Tensor conv1d_dw(graph::Tensor dy, graph::Tensor x, int k, int stride, int pad);

struct Conv1dDef {
  int  stride = 1;
  int  pad    = -1;  // -1: k / 2 ("same" for odd k at stride 1)
  bool bias   = true;
};
// nn.Conv1d(in, out, k): parameters "weight" [out, in, k], "bias" [out], U(+-1/sqrt(in*k)).
graph::Tensor conv1d(const graph::Scope& s, graph::Tensor x, int out, int k, const Conv1dDef& def = {});

struct ConvTranspose1dDef {
  int  stride = 2;
  int  pad    = 1;
  bool bias   = true;
};
// nn.ConvTranspose1d(in, out, k): "weight" [in, out, k], "bias" [out], U(+-1/sqrt(out*k))
// (PyTorch takes fan_in from dimension 1 of the weight). x [B, Ci, T] -> [B, out, (T-1)s - 2p + k].
graph::Tensor conv_transpose1d(const graph::Scope& s, graph::Tensor x, int out, int k,
                               const ConvTranspose1dDef& def = {});

}  // namespace loom::ops
