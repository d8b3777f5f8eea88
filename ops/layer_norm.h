// Layer normalization over the last dimension (Ba et al. 2016; PyTorch nn.LayerNorm(D)):
// each row of D values is normalized with its own mean and biased variance.
//   layer_norm(x, eps):          x [..., D] -> xhat [..., D] (no affine part)
//   layer_norm_backward(dy, x):  dx = rstd * (dy - mean(dy) - xhat * mean(dy * xhat)) per row
//   layer_norm(s, x, eps):       nn.LayerNorm(D): xhat * weight + bias, weight [D] = 1, bias [D] = 0
//                                (broadcasting mul/add: dweight and dbias come from their rules)
// Work items are rows, one writer each, statistics in double: deterministic at any thread count.
// The backward recomputes the statistics from x rather than saving them (one extra read).
#pragma once

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::ops {

struct LayerNormAttrs {
  float eps = 1e-5f;
};

graph::Tensor layer_norm(graph::Tensor x, float eps = 1e-5f);
graph::Tensor layer_norm_backward(graph::Tensor dy, graph::Tensor x, const LayerNormAttrs& a);
graph::Tensor layer_norm(const graph::Scope& s, graph::Tensor x, float eps = 1e-5f);

}  // namespace loom::ops
