#include "models/transformer/transformer_encoder.h"

#include <limits>

#include "ops/ops.h"

namespace loom::models {

graph::Tensor transformer_encoder(const graph::Scope& s, graph::Tensor tokens, const TransformerEncoderConfig& cfg,
                                  graph::Tensor mask, const DropoutCtx& d) {
  auto guard = s.enter();
  if (cfg.layers < 1) tokens.graph().fail("transformer_encoder", "needs at least one layer, got {}", cfg.layers);
  const TransformerLayerConfig layer{.d_model = cfg.d_model, .heads = cfg.heads, .ffn = cfg.ffn, .dropout = cfg.dropout,
                                     .activation = cfg.activation};
  graph::Tensor x = tokens;
  for (int i = 0; i < cfg.layers; ++i) x = encoder_layer(s / "layers" / i, x, layer, mask, d);  // [B, L, d]
  if (cfg.final_norm) x = ops::layer_norm(s / "norm", x);
  graph::check_shape(x, tokens.shape(), "TransformerEncoder output");
  return x;
}

std::vector<float> padding_mask_values(const std::vector<bool>& padded) {
  std::vector<float> m(padded.size());
  for (std::size_t i = 0; i < padded.size(); ++i) m[i] = padded[i] ? -std::numeric_limits<float>::infinity() : 0.0f;
  return m;
}

}  // namespace loom::models
