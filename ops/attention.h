// Multi-head scaled dot-product attention as PyTorch's nn.MultiheadAttention (batch_first).
//
//   attention(q, k, v, heads, mask, drop):  q [B, Lq, E], k and v [B, Lk, E] -> [B, Lq, E]
//     per head h (columns h*dh .. h*dh+dh-1, dh = E / heads):
//       S = Q_h K_h^T / sqrt(dh) + mask;  P = softmax(S) over keys;  O_h = (P o M) V_h
//     mask: additive float mask (0 = may attend, -inf = masked), [Lq, Lk] or [B, Lq, Lk], where
//       an extent of 1 broadcasts (a key-padding mask is [B, 1, Lk]); a query row whose keys are
//       all masked attends to nothing and gets zeros (PyTorch gives NaN there).
//     drop: dropout on the attention weights (P), M = keep / (1 - p), from a seed input
//       (dropout.h); identity when no seed is given.
//   One fused op: work items are (b, h) pairs, each an Eigen GEMM pair on strided maps of the
//   head's columns, so there is no reshape/transpose traffic and one writer per output block.
//   The backward is three ops (dq, dk, dv) that recompute P from q and k instead of storing the
//   [B, H, Lq, Lk] weights: the core is ~1 % of a transformer layer's FLOPs at L = 16.
//
//   multihead_attention(s, query, key, value, heads, mask, drop): the module, parameters
//     in_proj_weight [3E, E] (q, k, v stacked), in_proj_bias [3E], out_proj.{weight [E, E], bias [E]};
//     PyTorch's init (xavier-uniform in_proj, zero biases, U(+-1/sqrt E) out_proj.weight).
//
//   causal_mask(g, T):          [T, T],  0 iff key j <= query i (DP TransformerForDiffusion `mask`)
//   memory_mask(g, T, S):       [T, S],  0 iff t >= s - 1 (DP `memory_mask`: cond token 0 is time)
//   mask_constant(g, S, v):     a constant tensor holding v (not differentiable)
#pragma once

#include <cstdint>
#include <vector>

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::ops {

struct AttentionDropout {
  graph::Tensor seed;           // dropout_seed input; invalid = no dropout
  float         p    = 0.0f;
  std::uint64_t salt = 0;
};

struct AttentionAttrs {
  int           heads    = 1;
  float         p        = 0.0f;   // dropout on the weights
  std::uint64_t salt     = 0;
  bool          has_mask = false;  // inputs: q, k, v [, mask] [, seed]
  bool          has_seed = false;
  int           which    = -1;     // backward ops: the input whose gradient is computed (0 q, 1 k, 2 v)
};

struct MaskConstantAttrs {
  std::vector<float> values;
};

graph::Tensor attention(graph::Tensor q, graph::Tensor k, graph::Tensor v, int heads, graph::Tensor mask = {},
                        const AttentionDropout& drop = {});
// The module's arithmetic with its weights given: w_in [3E, E], b_in [3E], w_out [E, E], b_out [E].
graph::Tensor multihead_attention(graph::Tensor query, graph::Tensor key, graph::Tensor value, int heads,
                                  graph::Tensor w_in, graph::Tensor b_in, graph::Tensor w_out, graph::Tensor b_out,
                                  graph::Tensor mask = {}, const AttentionDropout& drop = {});
graph::Tensor multihead_attention(const graph::Scope& s, graph::Tensor query, graph::Tensor key, graph::Tensor value,
                                  int heads, graph::Tensor mask = {}, const AttentionDropout& drop = {});

graph::Tensor mask_constant(graph::Graph& g, const graph::Shape& shape, std::vector<float> values);
graph::Tensor causal_mask(graph::Graph& g, std::int64_t t);
graph::Tensor memory_mask(graph::Graph& g, std::int64_t t, std::int64_t s);
std::vector<float> causal_mask_values(std::int64_t t);                  // row-major [T, T]
std::vector<float> memory_mask_values(std::int64_t t, std::int64_t s);  // row-major [T, S]

}  // namespace loom::ops
