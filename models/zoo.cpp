#include "models/zoo.h"

#include <algorithm>

#include "common/config.h"
#include "common/error.h"
#include "graph/scope.h"
#include "models/limits.h"
#include "models/transformer/transformer_for_diffusion.h"
#include "models/vision/resnet18_gn.h"

namespace loom::models {

namespace {

// Reads j[key] into out if present, with the config tables' type rules (2.5 is not an int).
template <typename T>
void read(const nlohmann::json& j, const char* key, T& out, const char* what) {
  if (j.contains(key)) config::Codec<T>::read(j.at(key), out, std::string(what) + " config:", key);
}

// "what config: field 'key' must be in [lo, hi], got v" unless lo <= v <= hi.
void in_range(const char* what, const char* key, std::int64_t v, std::int64_t lo, std::int64_t hi) {
  if (v < lo || v > hi) fail("{} config: field '{}' must be in [{}, {}], got {}", what, key, lo, hi, v);
}

void reject_unknown(const nlohmann::json& j, std::initializer_list<const char*> known, const char* what) {
  if (!j.is_object()) fail("{} config must be a JSON object, got {}", what, echo(j.dump()));
  for (const auto& item : j.items()) {
    const std::string& key = item.key();  // not a structured binding: clang 14 cannot capture one
    if (std::none_of(known.begin(), known.end(), [&](const char* k) { return key == k; })) {
      std::string names;
      for (const char* k : known) names += (names.empty() ? "" : ", ") + std::string(k);
      fail("{} config: unknown field '{}' (known: {})", what, echo(key), names);
    }
  }
}

ZooModel build_cond_unet1d(graph::Graph& g, const nlohmann::json& j, std::int64_t batch) {
  int                    horizon = 16;
  const CondUnet1dConfig cfg     = cond_unet1d_config(j, &horizon);
  const graph::Tensor    sample  = g.input("sample", {batch, horizon, cfg.input_dim});
  const graph::Tensor    t       = g.input("timestep", {batch});
  const graph::Tensor    cond    = g.input("global_cond", {batch, cfg.global_cond_dim});
  return {{{"sample", sample}, {"timestep", t}, {"global_cond", cond}},
          {{"output", cond_unet1d(graph::Scope(g), sample, t, cond, cfg)}}};
}

// DP's image encoder under "obs_nets.image" (vision_encoder.txt's keys); input image [B, 3, H, W] in [-1, 1].
ZooModel build_resnet18_gn(graph::Graph& g, const nlohmann::json& j, std::int64_t batch) {
  constexpr const char* what = "resnet18_gn";
  reject_unknown(j, {"width", "image_h", "image_w", "pooling", "num_kp", "feature_dim", "relu_out"}, what);
  ResNet18GnConfig c = resnet18_gn_pusht();
  std::string      pooling = "spatial_softmax";
  read(j, "width", c.width, what);
  read(j, "image_h", c.image_h, what);
  read(j, "image_w", c.image_w, what);
  read(j, "pooling", pooling, what);
  read(j, "num_kp", c.num_kp, what);
  read(j, "feature_dim", c.feature_dim, what);
  read(j, "relu_out", c.relu_out, what);
  if (pooling != "spatial_softmax" && pooling != "global_avg")
    fail("{} config: field 'pooling' must be \"spatial_softmax\" or \"global_avg\", got \"{}\"", what, echo(pooling));
  c.pooling = pooling == "global_avg" ? ImagePooling::global_avg : ImagePooling::spatial_softmax;
  if (c.width < 16 || c.width % 16 != 0) fail("{} config: field 'width' must be a positive multiple of 16", what);
  in_range(what, "width", c.width, 16, kMaxWidth);
  in_range(what, "image_h", c.image_h, 32, kMaxHorizon);
  in_range(what, "image_w", c.image_w, 32, kMaxHorizon);
  in_range(what, "num_kp", c.num_kp, 1, kMaxWidth);
  in_range(what, "feature_dim", c.feature_dim, 1, kMaxWidth);
  const graph::Tensor image = g.input("image", {batch, 3, c.image_h, c.image_w});
  return {{{"image", image}}, {{"output", resnet18_gn(graph::Scope(g, "obs_nets.image"), image, c)}}};
}

// DP's TransformerForDiffusion (transformer_lowdim.txt's keys); inference graph (no dropout).
ZooModel build_transformer_for_diffusion(graph::Graph& g, const nlohmann::json& j, std::int64_t batch) {
  constexpr const char* what = "transformer_for_diffusion";
  reject_unknown(j, {"input_dim", "output_dim", "horizon", "n_obs_steps", "cond_dim", "n_layer", "n_head", "n_emb",
                     "p_drop_emb", "p_drop_attn", "causal_attn", "n_cond_layers"},
                 what);
  TransformerForDiffusionConfig c = transformer_lowdim_pusht();
  read(j, "input_dim", c.input_dim, what);
  read(j, "output_dim", c.output_dim, what);
  read(j, "horizon", c.horizon, what);
  read(j, "n_obs_steps", c.n_obs_steps, what);
  read(j, "cond_dim", c.cond_dim, what);
  read(j, "n_layer", c.n_layer, what);
  read(j, "n_head", c.n_head, what);
  read(j, "n_emb", c.n_emb, what);
  read(j, "p_drop_emb", c.p_drop_emb, what);
  read(j, "p_drop_attn", c.p_drop_attn, what);
  read(j, "causal_attn", c.causal_attn, what);
  read(j, "n_cond_layers", c.n_cond_layers, what);
  in_range(what, "input_dim", c.input_dim, 1, kMaxWidth);
  in_range(what, "output_dim", c.output_dim, 1, kMaxWidth);
  in_range(what, "horizon", c.horizon, 1, kMaxHorizon);
  in_range(what, "n_obs_steps", c.n_obs_steps, 1, kMaxHorizon);
  in_range(what, "cond_dim", c.cond_dim, 0, kMaxWidth);
  in_range(what, "n_layer", c.n_layer, 1, kMaxLayers);
  in_range(what, "n_head", c.n_head, 1, kMaxLayers);
  in_range(what, "n_emb", c.n_emb, 2, kMaxWidth);
  in_range(what, "n_cond_layers", c.n_cond_layers, 0, kMaxLayers);
  if (c.n_emb % c.n_head != 0 || c.n_emb % 2 != 0)
    fail("{} config: field 'n_emb' must be even and a multiple of n_head ({}), got {}", what, c.n_head, c.n_emb);
  if (!(c.p_drop_emb >= 0 && c.p_drop_emb < 1) || !(c.p_drop_attn >= 0 && c.p_drop_attn < 1))
    fail("{} config: fields 'p_drop_emb' and 'p_drop_attn' must be in [0, 1)", what);
  const graph::Tensor sample = g.input("sample", {batch, c.horizon, c.input_dim});
  const graph::Tensor t      = g.input("timestep", {batch});
  std::vector<std::pair<std::string, graph::Tensor>> inputs{{"sample", sample}, {"timestep", t}};
  graph::Tensor cond;
  if (c.cond_dim > 0) {
    cond = g.input("cond", {batch, c.n_obs_steps, c.cond_dim});
    inputs.emplace_back("cond", cond);
  }
  return {inputs, {{"output", transformer_for_diffusion(graph::Scope(g), sample, t, cond, c)}}};
}

// One entry per model.
const std::vector<ZooEntry>& registry() {
  static const std::vector<ZooEntry> entries = {
      {"cond_unet1d",
       "ConditionalUnet1D; inputs sample [B, horizon, input_dim], timestep [B], global_cond [B, global_cond_dim]; "
       "config keys input_dim, global_cond_dim, diffusion_step_embed_dim, down_dims, kernel_size, n_groups, "
       "cond_predict_scale, horizon",
       build_cond_unet1d},
      {"resnet18_gn",
       "DP's ResNet-18-GN image encoder (keys obs_nets.image.*); input image [B, 3, image_h, image_w] in [-1, 1]; "
       "config keys width, image_h, image_w, pooling (spatial_softmax | global_avg), num_kp, feature_dim, relu_out",
       build_resnet18_gn},
      {"transformer_for_diffusion",
       "TransformerForDiffusion; inputs sample [B, horizon, input_dim], timestep [B], cond [B, n_obs_steps, cond_dim]; "
       "config keys input_dim, output_dim, horizon, n_obs_steps, cond_dim, n_layer, n_head, n_emb, p_drop_emb, "
       "p_drop_attn, causal_attn, n_cond_layers",
       build_transformer_for_diffusion},
  };
  return entries;
}

}  // namespace

CondUnet1dConfig cond_unet1d_config(const nlohmann::json& j, int* horizon) {
  constexpr const char* what = "cond_unet1d";
  reject_unknown(j, {"input_dim", "global_cond_dim", "diffusion_step_embed_dim", "down_dims", "kernel_size", "n_groups",
                     "cond_predict_scale", "horizon"},
                 what);
  CondUnet1dConfig c;
  int              h = 16;
  read(j, "input_dim", c.input_dim, what);
  read(j, "global_cond_dim", c.global_cond_dim, what);
  read(j, "diffusion_step_embed_dim", c.step_embed_dim, what);
  read(j, "down_dims", c.down_dims, what);
  read(j, "kernel_size", c.kernel_size, what);
  read(j, "n_groups", c.n_groups, what);
  read(j, "cond_predict_scale", c.cond_predict_scale, what);
  read(j, "horizon", h, what);
  in_range(what, "input_dim", c.input_dim, 1, kMaxWidth);
  in_range(what, "global_cond_dim", c.global_cond_dim, 1, kMaxWidth);
  in_range(what, "diffusion_step_embed_dim", c.step_embed_dim, 2, kMaxWidth);
  if (c.step_embed_dim % 2 != 0)
    fail("{} config: field 'diffusion_step_embed_dim' must be even, got {}", what, c.step_embed_dim);
  in_range(what, "n_groups", c.n_groups, 1, kMaxWidth);  // before any d % n_groups
  if (c.down_dims.empty() || c.down_dims.size() > static_cast<std::size_t>(kMaxLayers))
    fail("{} config: field 'down_dims' must hold 1 to {} levels, got {}", what, kMaxLayers, c.down_dims.size());
  for (int d : c.down_dims)
    if (d <= 0 || d > kMaxWidth || d % c.n_groups != 0)
      fail("{} config: down_dims entries must be multiples of n_groups ({}) in [1, {}], got {}", what, c.n_groups,
           kMaxWidth, d);
  in_range(what, "kernel_size", c.kernel_size, 1, kMaxHorizon);
  if (c.kernel_size % 2 != 1) fail("{} config: field 'kernel_size' must be odd, got {}", what, c.kernel_size);
  in_range(what, "horizon", h, 4, kMaxHorizon);
  if (h % 4 != 0) fail("{} config: field 'horizon' must be a positive multiple of 4, got {}", what, h);
  if (horizon) *horizon = h;
  return c;
}

nlohmann::json to_json(const CondUnet1dConfig& c, int horizon) {
  return {{"input_dim", c.input_dim},       {"global_cond_dim", c.global_cond_dim},
          {"diffusion_step_embed_dim", c.step_embed_dim}, {"down_dims", c.down_dims},
          {"kernel_size", c.kernel_size},   {"n_groups", c.n_groups},
          {"cond_predict_scale", c.cond_predict_scale},   {"horizon", horizon}};
}

std::span<const ZooEntry> zoo() { return registry(); }

const ZooEntry& zoo_find(const std::string& name) {
  for (const ZooEntry& e : registry())
    if (e.name == name) return e;
  std::string names;
  for (const ZooEntry& e : registry()) names += (names.empty() ? "" : ", ") + e.name;
  fail("unknown model '{}' (the zoo has: {})", name, names);
}

}  // namespace loom::models
