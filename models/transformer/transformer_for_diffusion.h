// Diffusion Policy's TransformerForDiffusion (DP transformer_for_diffusion.py; pusht.md 3.5), the
// time_as_cond + obs_as_cond variant every DP config uses, recorded into a graph with DP's
// state_dict keys (../shared/reference/dp_keys/transformer_lowdim.txt) under the given scope.
//
//   sample [B, T, input_dim], timestep [B] (float), cond [B, n_obs_steps, cond_dim]
//     -> [B, T, output_dim]
//
// Condition tokens: [sin/cos time embedding (n_emb), Linear(cond_dim, n_emb) per obs step] +
// cond_pos_emb, then dropout `drop` (p_drop_emb), then the encoder: an MLP Linear(n, 4n) -> Mish ->
// Linear(4n, n) when n_cond_layers = 0 (the PushT config), else n_cond_layers pre-norm encoder
// layers. Action tokens: Linear(input_dim, n_emb) + pos_emb, `drop`; n_layer pre-norm decoder
// layers (FFN 4 n_emb, GELU, dropout p_drop_attn) with the causal `mask` on self-attention and
// `memory_mask` (action t sees condition tokens s <= t + 1) on cross-attention when causal_attn;
// final LayerNorm ln_f and Linear head. DP's quirks kept: the memory is not normalized, the
// time token has no learned projection, and cond_pos_emb is N(0, 0.02)-initialised only with
// obs conditioning.
#pragma once

#include <string>
#include <vector>

#include "graph/graph.h"
#include "graph/scope.h"
#include "models/transformer/transformer_layers.h"

namespace loom::models {

struct TransformerForDiffusionConfig {
  int   input_dim     = 2;
  int   output_dim    = 2;
  int   horizon       = 16;    // T: action tokens
  int   n_obs_steps   = 2;     // condition tokens = 1 (time) + n_obs_steps
  int   cond_dim      = 20;    // per-step observation features; 0 = time token only
  int   n_layer       = 8;
  int   n_head        = 4;
  int   n_emb         = 256;
  float p_drop_emb    = 0.0f;
  float p_drop_attn   = 0.01f;
  bool  causal_attn   = true;
  int   n_cond_layers = 0;
};

// pusht.md 3.5: 8 layers, 4 heads, 256 wide: 8,965,122 parameters.
TransformerForDiffusionConfig transformer_lowdim_pusht();

graph::Tensor transformer_for_diffusion(const graph::Scope& s, graph::Tensor sample, graph::Tensor timestep, graph::Tensor cond,
                                        const TransformerForDiffusionConfig& cfg, const DropoutCtx& d = {});

// The state_dict entries that are not trainable parameters, with their values: `_dummy_variable`
// [0] (ModuleAttrMixin's empty parameter) and, with causal_attn, the buffers `mask` [T, T] and
// `memory_mask` [T, 1 + n_obs_steps] (the latter only with obs conditioning).
struct StateEntry {
  std::string        name;
  graph::Shape       shape;
  std::vector<float> values;
};
std::vector<StateEntry> transformer_for_diffusion_buffers(const TransformerForDiffusionConfig& cfg);

// Sets the ParamInit of the model's parameters under `prefix` to DP's _init_weights: Linear and
// attention weights N(0, 0.02), biases 0, LayerNorm 1/0, pos_emb (and cond_pos_emb with obs
// conditioning) N(0, 0.02). Call after building, before ParamStore::init_from.
void apply_dp_transformer_init(graph::Graph& g, const TransformerForDiffusionConfig& cfg, const std::string& prefix = "");

// DP get_optim_groups: weight decay only on Linear/attention weights (the rank-2 parameters);
// biases, LayerNorm weights and position embeddings are undecayed. Returns the undecayed names.
std::vector<std::string> transformer_no_decay_params(graph::Graph& g, const std::string& prefix = "");

}  // namespace loom::models
