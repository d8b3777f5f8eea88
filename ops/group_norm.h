// Group normalization (Wu & He 2018): each sample's channels are split into G groups and each
// group is normalized over its C/G channels x all positions. Biased variance, as PyTorch.
//   group_norm(x, G, eps):          x [B, C, ...] -> xhat [B, C, ...] (no affine part)
//   group_norm(x, G, eps, w, b):    xhat * w + b with w, b [C], in the same pass over the data
//   group_norm_backward(dy, x, ..): dx = rstd * (dy - mean(dy) - xhat * mean(dy * xhat)) per group
//   group_norm(s, x, G):            nn.GroupNorm(G, C): the affine form, weight [C] = 1, bias
//                                   [C] = 0. Its backward is built from primitives (dxhat = dy w,
//                                   dw = sum(dy xhat), db = sum(dy), xhat recomputed), so the
//                                   gradients are those of the unfused mul/add form.
// Work items are (b, g) groups: one writer each, statistics in double, deterministic.
// The backward recomputes mean and rstd from x (one extra read of x) instead of saving them.
#pragma once

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::ops {

struct GroupNormAttrs {
  int   groups = 8;
  float eps    = 1e-5f;
};

graph::Tensor group_norm(graph::Tensor x, int groups, float eps = 1e-5f, graph::Tensor weight = {},
                         graph::Tensor bias = {});
graph::Tensor group_norm_backward(graph::Tensor dy, graph::Tensor x, const GroupNormAttrs& a);
graph::Tensor group_norm(const graph::Scope& s, graph::Tensor x, int groups, float eps = 1e-5f);

}  // namespace loom::ops
