#include "models/zoo.h"

#include <algorithm>

#include "common/error.h"
#include "graph/scope.h"

namespace loom::models {

namespace {

template <typename T>
void read(const nlohmann::json& j, const char* key, T& out, const char* what) {
  if (!j.contains(key)) return;
  try {
    out = j.at(key).get<T>();
  } catch (const nlohmann::json::exception&) {
    fail("{} config: field '{}' has the wrong type ({})", what, key, j.at(key).dump());
  }
}

void reject_unknown(const nlohmann::json& j, std::initializer_list<const char*> known, const char* what) {
  if (!j.is_object()) fail("{} config must be a JSON object, got {}", what, j.dump());
  for (const auto& [key, value] : j.items())
    if (std::none_of(known.begin(), known.end(), [&](const char* k) { return key == k; })) {
      std::string names;
      for (const char* k : known) names += (names.empty() ? "" : ", ") + std::string(k);
      fail("{} config: unknown field '{}' (known: {})", what, key, names);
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

// One entry per model. ResNet-18-GN and TransformerForDiffusion join here when they land.
const std::vector<ZooEntry>& registry() {
  static const std::vector<ZooEntry> entries = {
      {"cond_unet1d",
       "ConditionalUnet1D; inputs sample [B, horizon, input_dim], timestep [B], global_cond [B, global_cond_dim]; "
       "config keys input_dim, global_cond_dim, diffusion_step_embed_dim, down_dims, kernel_size, n_groups, "
       "cond_predict_scale, horizon",
       build_cond_unet1d},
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
  if (c.input_dim < 1 || c.global_cond_dim < 1 || c.step_embed_dim < 2 || c.step_embed_dim % 2 != 0)
    fail("{} config: input_dim and global_cond_dim must be >= 1 and diffusion_step_embed_dim even", what);
  if (c.down_dims.empty()) fail("{} config: field 'down_dims' must not be empty", what);
  for (int d : c.down_dims)
    if (d <= 0 || d % c.n_groups != 0) fail("{} config: down_dims entries must be positive multiples of n_groups ({})", what, c.n_groups);
  if (c.kernel_size < 1 || c.kernel_size % 2 != 1) fail("{} config: field 'kernel_size' must be odd, got {}", what, c.kernel_size);
  if (h < 4 || h % 4 != 0) fail("{} config: field 'horizon' must be a positive multiple of 4, got {}", what, h);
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
