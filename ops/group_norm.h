// Group normalization (Wu & He 2018): each sample's channels are split into G groups and each
// group is normalized over its C/G channels x all positions. Biased variance, as PyTorch.
//   group_norm(x, G, eps):          x [B, C, ...] -> xhat [B, C, ...] (no affine part)
//   group_norm(x, G, eps, w, b):    xhat * w + b with w, b [C], in the same pass over the data
//   group_norm_backward(dy, x, ..): dx = rstd * (dy - mean(dy) - xhat * mean(dy * xhat)) per group
//   group_norm_backward(dy, x, .., w): the same for dxhat = dy w (w [C]), without storing dy w
//   group_norm_param_grads(dy, x, ..): [2, C]: sum(dy xhat) and sum(dy) over samples and positions
//   group_norm(s, x, G):            nn.GroupNorm(G, C): the affine form, weight [C] = 1, bias
//                                   [C] = 0. Its backward: group_norm_backward with w for dx and
//                                   group_norm_param_grads for dw, db (xhat recomputed, not saved).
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
graph::Tensor group_norm_backward(graph::Tensor dy, graph::Tensor x, const GroupNormAttrs& a, graph::Tensor weight = {});
graph::Tensor group_norm_param_grads(graph::Tensor dy, graph::Tensor x, const GroupNormAttrs& a);
graph::Tensor group_norm(const graph::Scope& s, graph::Tensor x, int groups, float eps = 1e-5f);

}  // namespace loom::ops
