// A stack of pre-norm transformer encoder layers (PyTorch nn.TransformerEncoder of
// nn.TransformerEncoderLayer(norm_first=True, batch_first=True), with an optional final
// LayerNorm "norm"), for fusing modality tokens in the privileged policy:
//   transformer_encoder(s, tokens, cfg, mask, d): tokens [B, L, d_model] -> [B, L, d_model]
// mask: additive, [L, L], or [B, 1, L] for key padding (0 = real token, -inf = padding; see
// padding_mask_values). Parameters "layers.<i>.{self_attn, linear1, linear2, norm1, norm2}.*"
// and "norm.{weight, bias}", as the PyTorch module's state_dict.
#pragma once

#include <vector>

#include "models/transformer/transformer_layers.h"

namespace loom::models {

struct TransformerEncoderConfig {
  int        d_model    = 256;
  int        heads      = 4;
  int        layers     = 2;
  int        ffn        = 1024;
  float      dropout    = 0.0f;
  Activation activation = Activation::gelu;
  bool       final_norm = true;  // nn.TransformerEncoder(norm=LayerNorm(d_model))
};

graph::Tensor transformer_encoder(const graph::Scope& s, graph::Tensor tokens, const TransformerEncoderConfig& cfg,
                                  graph::Tensor mask = {}, const DropoutCtx& d = {});

// PyTorch's src_key_padding_mask (true = padding) as loom's additive [B, 1, L] mask values.
std::vector<float> padding_mask_values(const std::vector<bool>& padded);

}  // namespace loom::models
