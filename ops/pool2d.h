// 2-D pooling over NCHW maps.
//   max_pool2d(x, k, s, p):         x [B, C, H, W] -> y [B, C, Ho, Wo], Ho = (H + 2p - k)/s + 1
//                                   (nn.MaxPool2d(k, s, p), floor mode, dilation 1; padding never
//                                   wins: padded taps are -inf)
//   max_pool2d_backward(dy, x, a):  dx: each dy goes to its window's argmax (the argmax is found
//                                   again from x, not stored), summed where windows overlap
//   global_avg_pool2d(x):           x [B, C, H, W] -> [B, C], the mean over H*W (composite)
// Ties go as in PyTorch's CPU kernel: the scan is row-major over the window and a tap replaces
// the current best only if strictly greater (or NaN), so the first maximum wins.
// Work items are (b, c) planes: one writer per element, the same bits at any thread count.
#pragma once

#include "graph/graph.h"

namespace loom::ops {

struct Pool2dAttrs {
  int k = 3, stride = 2, pad = 1;
};

graph::Tensor max_pool2d(graph::Tensor x, int k = 3, int stride = 2, int pad = 1);
graph::Tensor max_pool2d_backward(graph::Tensor dy, graph::Tensor x, const Pool2dAttrs& a);
graph::Tensor global_avg_pool2d(graph::Tensor x);

}  // namespace loom::ops
