// 2-D convolution (NCHW, PyTorch layouts), its two adjoints and the nn.Conv2d layer.
//   conv2d(x, w, s, p):            x [B, Ci, H, W], w [Co, Ci, KH, KW] -> y [B, Co, Ho, Wo],
//                                  Ho = (H + 2p - KH)/s + 1, Wo likewise (zero padding, no groups)
//   conv2d_dx(dy, w, H, W, s, p):  dy [B, Co, Ho, Wo] -> dx [B, Ci, H, W]   (adjoint in x)
//   conv2d_dw(dy, x, KH, KW, s, p): dy, x [B, Ci, H, W] -> dw [Co, Ci, KH, KW] (adjoint in w)
// The same stride and padding apply to both spatial axes (all ResNet convs are so).
//
// Fast kernels: every kernel larger than 1x1 runs on oneDNN's direct convolutions, in batch chunks
// fixed by the shapes (ops/conv2d_dnnl.h; CMake LOOM_DNNL_CONV=OFF turns them off). 1x1 kernels,
// and all kernels in such a build, use im2col into per-worker planner scratch + a GEMM
// (single-threaded inside one work item), work items fixed by the shapes so bits do not depend on threads:
//   conv2d, conv2d_dx: one chunk of nb images per item, nb = ceil(144 / (Ho*Wo)) so that even
//                      the 3x3 maps of ResNet's last stage give a GEMM at least 144 columns wide;
//                      with nb = 1 the GEMM writes straight into y (NCHW is [Co, Ho*Wo] per image);
//   conv2d_dw:         dy regathered once to [Co, B*Ho*Wo] (shared scratch); then one block of
//                      64 (ci, kh, kw) columns of dw per item: im2col rows and a GEMM per step of
//                      ~4096 inner columns (whole images), accumulated in batch order -- one
//                      writer per element, no reduction across items, cache-sized operands.
#pragma once

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::ops {

struct Conv2dAttrs {
  int          stride = 1;
  int          pad    = 0;
  std::int64_t h_in = 0, w_in = 0;  // input spatial size (conv2d_dx: the size to reconstruct)
  int          kh = 0, kw = 0;      // kernel size (conv2d_dw: the kernel to produce)
};

graph::Tensor conv2d(graph::Tensor x, graph::Tensor w, int stride = 1, int pad = 0);
graph::Tensor conv2d_dx(graph::Tensor dy, graph::Tensor w, std::int64_t h_in, std::int64_t w_in, int stride, int pad);
graph::Tensor conv2d_dw(graph::Tensor dy, graph::Tensor x, int kh, int kw, int stride, int pad);

struct Conv2dDef {
  int  stride = 1;
  int  pad    = -1;  // -1: k / 2 ("same" for odd k at stride 1)
  bool bias   = true;
  // weight init: false = nn.Conv2d's default U(+-1/sqrt(in*k*k)); true = torchvision ResNet's
  // kaiming_normal_(mode="fan_out", nonlinearity="relu"): N(0, sqrt(2 / (out*k*k)))
  bool kaiming_fan_out = false;
};
// nn.Conv2d(in, out, k): parameters "weight" [out, in, k, k] and (if bias) "bias" [out] under s,
// bias U(+-1/sqrt(in*k*k)).  x [B, in, H, W] -> [B, out, Ho, Wo]
graph::Tensor conv2d(const graph::Scope& s, graph::Tensor x, int out, int k, const Conv2dDef& def = {});

}  // namespace loom::ops
