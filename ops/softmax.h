// Softmax over the last dimension (torch.softmax(x, -1)), numerically stable: each row is shifted
// by its maximum before exp, and the sum is taken in double.
//   softmax(x):               x [..., N] -> y [..., N], rows sum to 1
//   softmax_backward(dy, y):  dx = y * (dy - sum(dy * y)) per row (uses the output, not x)
// A row of all -inf gives NaN, as PyTorch's. Work items are rows: one writer each, deterministic.
#pragma once

#include "graph/graph.h"

namespace loom::ops {

graph::Tensor softmax(graph::Tensor x);
graph::Tensor softmax_backward(graph::Tensor dy, graph::Tensor y);

// The row kernels, shared with the fused attention op (attention.cpp).
void softmax_row(float* y, const float* x, std::int64_t n);
void softmax_backward_row(float* dx, const float* dy, const float* y, std::int64_t n);

}  // namespace loom::ops
