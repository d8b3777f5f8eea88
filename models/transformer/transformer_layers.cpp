#include "models/transformer/transformer_layers.h"

#include "ops/ops.h"

namespace loom::models {

using graph::Scope;
using graph::Tensor;

Tensor dropout_at(const Scope& s, Tensor x, float p, const DropoutCtx& d) {
  if (!d.active() || p <= 0.0f) return x;
  auto guard = s.enter();
  return ops::dropout(x, d.seed, p, ops::dropout_salt(s.path()));
}

namespace {

ops::AttentionDropout attn_dropout(const Scope& s, float p, const DropoutCtx& d) {
  if (!d.active() || p <= 0.0f) return {};
  return {d.seed, p, ops::dropout_salt(s.path() + "/weights")};
}

// _ff_block: linear2(dropout(act(linear1(x))))
Tensor feed_forward(const Scope& s, Tensor x, const TransformerLayerConfig& cfg, const DropoutCtx& d) {
  Tensor h = activate(linear_last(s / "linear1", x, cfg.ffn), cfg.activation);  // [B, L, ffn]
  h        = dropout_at(s / "dropout", h, cfg.dropout, d);
  return linear_last(s / "linear2", h, cfg.d_model);                            // [B, L, d]
}

void check_tokens(const Scope& s, Tensor x, const TransformerLayerConfig& cfg, const char* what) {
  auto guard = s.enter();
  if (x.rank() != 3 || x.dim(2) != cfg.d_model)
    x.graph().fail(what, "tokens must be [B, L, {}], got {}", cfg.d_model, x.shape().str());
}

}  // namespace

Tensor encoder_layer(const Scope& s, Tensor x, const TransformerLayerConfig& cfg, Tensor mask, const DropoutCtx& d) {
  check_tokens(s, x, cfg, "encoder_layer");
  auto   guard = s.enter();
  Tensor h     = ops::layer_norm(s / "norm1", x, cfg.eps);
  h = ops::multihead_attention(s / "self_attn", h, h, h, cfg.heads, mask, attn_dropout(s / "self_attn", cfg.dropout, d));
  x = x + dropout_at(s / "dropout1", h, cfg.dropout, d);
  h = feed_forward(s, ops::layer_norm(s / "norm2", x, cfg.eps), cfg, d);
  x = x + dropout_at(s / "dropout2", h, cfg.dropout, d);
  return x;  // [B, L, d]
}

Tensor decoder_layer(const Scope& s, Tensor x, Tensor memory, const TransformerLayerConfig& cfg, Tensor tgt_mask,
                     Tensor memory_mask, const DropoutCtx& d) {
  check_tokens(s, x, cfg, "decoder_layer");
  check_tokens(s, memory, cfg, "decoder_layer");
  auto   guard = s.enter();
  Tensor h     = ops::layer_norm(s / "norm1", x, cfg.eps);
  h = ops::multihead_attention(s / "self_attn", h, h, h, cfg.heads, tgt_mask, attn_dropout(s / "self_attn", cfg.dropout, d));
  x = x + dropout_at(s / "dropout1", h, cfg.dropout, d);
  h = ops::layer_norm(s / "norm2", x, cfg.eps);
  h = ops::multihead_attention(s / "multihead_attn", h, memory, memory, cfg.heads, memory_mask,
                               attn_dropout(s / "multihead_attn", cfg.dropout, d));
  x = x + dropout_at(s / "dropout2", h, cfg.dropout, d);
  h = feed_forward(s, ops::layer_norm(s / "norm3", x, cfg.eps), cfg, d);
  x = x + dropout_at(s / "dropout3", h, cfg.dropout, d);
  return x;  // [B, T, d]
}

}  // namespace loom::models
