#include "models/transformer/transformer_for_diffusion.h"

#include "models/transformer/transformer_encoder.h"
#include "ops/ops.h"

namespace loom::models {

using graph::Scope;
using graph::Tensor;

TransformerForDiffusionConfig transformer_lowdim_pusht() { return {}; }

namespace {

std::int64_t cond_tokens(const TransformerForDiffusionConfig& cfg) { return 1 + (cfg.cond_dim > 0 ? cfg.n_obs_steps : 0); }

TransformerLayerConfig layer_config(const TransformerForDiffusionConfig& cfg) {
  return {.d_model = cfg.n_emb, .heads = cfg.n_head, .ffn = 4 * cfg.n_emb, .dropout = cfg.p_drop_attn,
          .activation = Activation::gelu};
}

}  // namespace

Tensor transformer_for_diffusion(const Scope& s, Tensor sample, Tensor timestep, Tensor cond,
                                 const TransformerForDiffusionConfig& cfg, const DropoutCtx& d) {
  auto               guard = s.enter();
  graph::Graph&      g     = sample.graph();
  const std::int64_t t = cfg.horizon, tc = cond_tokens(cfg), n = cfg.n_emb;
  if (sample.rank() != 3 || sample.dim(1) != t || sample.dim(2) != cfg.input_dim)
    g.fail("transformer_for_diffusion", "sample must be [B, {}, {}], got {}", t, cfg.input_dim, sample.shape().str());
  const std::int64_t b = sample.dim(0);
  if (!(timestep.shape() == graph::Shape{b}))
    g.fail("transformer_for_diffusion", "timestep must be [{}], got {}", b, timestep.shape().str());
  if (cfg.cond_dim > 0 && !(cond.valid() && cond.shape() == graph::Shape{b, cfg.n_obs_steps, cfg.cond_dim}))
    g.fail("transformer_for_diffusion", "cond must be [{}, {}, {}], got {}", b, cfg.n_obs_steps, cfg.cond_dim,
           cond.valid() ? cond.shape().str() : "none");
  if (n % 2 != 0 || n % cfg.n_head != 0)
    g.fail("transformer_for_diffusion", "n_emb {} must be even and divisible by n_head {}", n, cfg.n_head);

  // ModuleAttrMixin's empty parameter, the token stems and the position embeddings
  const Tensor pos_emb      = s.param("pos_emb", {1, t, n}, graph::ParamInit::constant_(0.0f));        // [1, T, n]
  const Tensor cond_pos_emb = s.param("cond_pos_emb", {1, tc, n}, graph::ParamInit::constant_(0.0f));  // [1, Tc, n]

  // condition tokens -> memory
  Tensor cond_emb = ops::reshape(ops::sinusoidal_embedding(timestep, static_cast<int>(n)), {b, 1, n});  // [B, 1, n]
  if (cfg.cond_dim > 0)
    cond_emb = ops::concat({cond_emb, linear_last(s / "cond_obs_emb", cond, static_cast<int>(n))}, 1);  // [B, Tc, n]
  Tensor memory = dropout_at(s / "drop", cond_emb + cond_pos_emb, cfg.p_drop_emb, d);
  if (cfg.n_cond_layers > 0) {
    const TransformerLayerConfig lc = layer_config(cfg);
    for (int i = 0; i < cfg.n_cond_layers; ++i) memory = encoder_layer(s / "encoder" / "layers" / i, memory, lc, {}, d);
  } else {
    memory = linear_last(s / "encoder" / 0, memory, static_cast<int>(4 * n));          // [B, Tc, 4n]
    memory = linear_last(s / "encoder" / 2, ops::mish(memory), static_cast<int>(n));   // [B, Tc, n]
  }

  // action tokens through the decoder
  Tensor x = linear_last(s / "input_emb", sample, static_cast<int>(n)) + pos_emb;  // [B, T, n]
  x        = dropout_at(s / "drop", x, cfg.p_drop_emb, d);
  Tensor mask, mem_mask;
  if (cfg.causal_attn) {
    mask = ops::causal_mask(g, t);                                     // [T, T]
    if (cfg.cond_dim > 0) mem_mask = ops::memory_mask(g, t, tc);       // [T, Tc]
  }
  const TransformerLayerConfig lc = layer_config(cfg);
  for (int i = 0; i < cfg.n_layer; ++i) x = decoder_layer(s / "decoder" / "layers" / i, x, memory, lc, mask, mem_mask, d);

  x = linear_last(s / "head", ops::layer_norm(s / "ln_f", x), cfg.output_dim);  // [B, T, out]
  graph::check_shape(x, {b, t, cfg.output_dim}, "TransformerForDiffusion output");
  return x;
}

std::vector<StateEntry> transformer_for_diffusion_buffers(const TransformerForDiffusionConfig& cfg) {
  std::vector<StateEntry> e{{"_dummy_variable", graph::Shape{0}, {}}};
  if (cfg.causal_attn) {
    const std::int64_t t = cfg.horizon, tc = cond_tokens(cfg);
    e.push_back({"mask", {t, t}, ops::causal_mask_values(t)});
    if (cfg.cond_dim > 0) e.push_back({"memory_mask", {t, tc}, ops::memory_mask_values(t, tc)});
  }
  return e;
}

namespace {
bool under(const std::string& name, const std::string& prefix) {
  return prefix.empty() || name.rfind(prefix + ".", 0) == 0;
}
std::string leaf_of(const std::string& name, const std::string& prefix) {
  return prefix.empty() ? name : name.substr(prefix.size() + 1);
}
}  // namespace

void apply_dp_transformer_init(graph::Graph& g, const TransformerForDiffusionConfig& cfg, const std::string& prefix) {
  for (const Tensor& p : g.params()) {
    const std::string& name = p.node().name;
    if (!under(name, prefix)) continue;
    const std::string leaf = leaf_of(name, prefix);
    graph::ParamInit  init = graph::ParamInit::constant_(0.0f);  // biases (and in_proj_bias)
    if (leaf == "pos_emb" || (leaf == "cond_pos_emb" && cfg.cond_dim > 0) || p.rank() == 2)
      init = graph::ParamInit::normal(0.02f);  // embeddings, Linear and attention weights
    else if (leaf != "cond_pos_emb" && p.rank() == 1 && leaf.ends_with("weight"))
      init = graph::ParamInit::constant_(1.0f);  // LayerNorm weight
    g.node_mut(p.id()).init = init;
  }
}

std::vector<std::string> transformer_no_decay_params(graph::Graph& g, const std::string& prefix) {
  std::vector<std::string> names;
  for (const Tensor& p : g.params())
    if (under(p.node().name, prefix) && p.rank() != 2) names.push_back(p.node().name);
  return names;
}

}  // namespace loom::models
