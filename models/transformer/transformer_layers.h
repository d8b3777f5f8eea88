// The pre-norm transformer layers of PyTorch (nn.TransformerEncoderLayer / nn.TransformerDecoderLayer
// with norm_first=True, batch_first=True), parameter names as their state_dict keys:
//
//   encoder_layer:  x = x + dropout1(self_attn(norm1(x), mask))
//                   x = x + dropout2(linear2(dropout(act(linear1(norm2(x))))))
//   decoder_layer:  x = x + dropout1(self_attn(norm1(x), tgt_mask))
//                   x = x + dropout2(multihead_attn(norm2(x), memory, memory_mask))
//                   x = x + dropout3(linear2(dropout(act(linear1(norm3(x))))))
//
// The attention weights get the same dropout rate inside the attention op. Dropout is recorded only
// when a DropoutCtx with a seed is given (training graphs); inference graphs have none. Each
// dropout's salt is the hash of its module path, so every layer draws an independent mask.
#pragma once

#include "graph/graph.h"
#include "graph/scope.h"
#include "models/transformer/mlp.h"

namespace loom::models {

struct DropoutCtx {
  graph::Tensor seed;  // ops::dropout_seed input, fed per step; invalid = inference (no dropout)
  bool active() const { return seed.valid(); }
};

struct TransformerLayerConfig {
  int        d_model    = 256;
  int        heads      = 4;
  int        ffn        = 1024;              // dim_feedforward
  float      dropout    = 0.0f;              // residual, FFN and attention-weight dropout
  Activation activation = Activation::gelu;
  float      eps        = 1e-5f;             // LayerNorm
};

// nn.Dropout at module path s (identity when d is inactive or p = 0).
graph::Tensor dropout_at(const graph::Scope& s, graph::Tensor x, float p, const DropoutCtx& d);

// x [B, L, d] -> [B, L, d]; mask: additive, [L, L] or [B|1, L|1, L] (key padding), or invalid.
graph::Tensor encoder_layer(const graph::Scope& s, graph::Tensor x, const TransformerLayerConfig& cfg,
                            graph::Tensor mask = {}, const DropoutCtx& d = {});
// x [B, T, d], memory [B, S, d] -> [B, T, d]; masks additive [T, T] and [T, S] (or invalid).
graph::Tensor decoder_layer(const graph::Scope& s, graph::Tensor x, graph::Tensor memory, const TransformerLayerConfig& cfg,
                            graph::Tensor tgt_mask = {}, graph::Tensor memory_mask = {}, const DropoutCtx& d = {});

}  // namespace loom::models
