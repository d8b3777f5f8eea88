#include "models/policy/diffusion_policy.h"

#include <algorithm>
#include <set>
#include <utility>

#include "common/error.h"
#include "ops/ops.h"

namespace loom::models {

namespace {

nlohmann::json fusion_json(const FusionConfig& f) {
  nlohmann::json mods = nlohmann::json::array();
  for (const auto& m : f.modalities)
    mods.push_back({{"name", m.name},
                    {"dropout", m.dropout},
                    {"dropout_mode", m.dropout_mode},
                    {"absent_at_inference", m.absent_at_inference}});
  return {{"d_model", f.d_model}, {"heads", f.heads},         {"layers", f.layers},
          {"ffn_dim", f.ffn_dim}, {"state_mlp", f.state_mlp}, {"modalities", mods}};
}

}  // namespace

int PolicyConfig::global_cond_dim() const {
  if (regime == "image") return n_obs_steps * (image.feature_dim + agent_dim);
  if (regime == "privileged") return n_obs_steps * static_cast<int>(fusion.modalities.size()) * fusion.d_model;
  return n_obs_steps * obs_dim;
}

TransformerForDiffusionConfig PolicyConfig::transformer_model() const {
  return {.input_dim = action_dim, .output_dim = action_dim, .horizon = horizon, .n_obs_steps = n_obs_steps,
          .cond_dim = cond_step_dim(), .n_layer = transformer.n_layer, .n_head = transformer.n_head,
          .n_emb = transformer.n_emb, .p_drop_emb = transformer.p_drop_emb, .p_drop_attn = transformer.p_drop_attn,
          .causal_attn = transformer.causal_attn, .n_cond_layers = transformer.n_cond_layers};
}

nlohmann::json PolicyConfig::to_json() const {
  nlohmann::json j = {
      {"regime", regime},
      {"backbone", backbone},
      {"horizon", horizon},
      {"n_obs_steps", n_obs_steps},
      {"n_action_steps", n_action_steps},
      {"action_dim", action_dim},
      {"obs_dim", obs_dim},
      {"agent_dim", agent_dim},
      {"image",
       {{"width", image.width},
        {"image_size", image.image_size},
        {"crop", image.crop},
        {"pool", image.pool},
        {"keypoints", image.keypoints},
        {"feature_dim", image.feature_dim}}},
      {"fusion", fusion_json(fusion)},
      {"scheduler",
       {{"num_train_timesteps", scheduler.num_train_timesteps},
        {"beta_schedule", scheduler.beta_schedule},
        {"clip_sample", scheduler.clip_sample}}},
      {"sampler", sampler},
      {"num_inference_steps", num_inference_steps},
  };
  // Only the chosen backbone's section: the resolved config says what was built.
  if (backbone == "transformer") {
    const auto& t = transformer;
    j["transformer"] = {{"n_layer", t.n_layer},         {"n_head", t.n_head},
                        {"n_emb", t.n_emb},             {"p_drop_emb", t.p_drop_emb},
                        {"p_drop_attn", t.p_drop_attn}, {"causal_attn", t.causal_attn},
                        {"time_as_cond", t.time_as_cond}, {"obs_as_cond", t.obs_as_cond},
                        {"n_cond_layers", t.n_cond_layers}};
  } else {
    j["unet"] = {{"down_dims", unet.down_dims},
                 {"step_embed_dim", unet.step_embed_dim},
                 {"kernel_size", unet.kernel_size},
                 {"n_groups", unet.n_groups},
                 {"cond_predict_scale", unet.cond_predict_scale}};
  }
  return j;
}

namespace {

// One JSON object of a config: unknown keys are rejected up front, and every error names the
// section and field ("cfg.json.transformer: field 'n_head' must be >= 1, got 0").
class Section {
 public:
  Section(const nlohmann::json& j, std::string what, const std::set<std::string>& known) : j_(j), what_(std::move(what)) {
    if (!j_.is_object()) fail("{}: must be a JSON object, got {}", what_, j_.dump());
    for (const auto& [k, v] : j_.items())
      if (!known.count(k)) fail("{}: unknown field '{}'", what_, k);
  }
  const std::string& what() const { return what_; }
  bool               has(const char* key) const { return j_.contains(key); }
  const nlohmann::json& at(const char* key) const { return j_.at(key); }

  // Sets `out` when the key is present (else keeps the default).
  template <typename T>
  void read(const char* key, T& out) const {
    if (!j_.contains(key)) return;
    try {
      out = j_.at(key).get<T>();
    } catch (const nlohmann::json::exception&) {
      fail("{}: field '{}' has the wrong type ({})", what_, key, j_.at(key).dump());
    }
  }
  // Reads, then checks the value (the default too): "field 'key' must be <expected>, got v".
  template <typename T, typename Ok>
  void read(const char* key, T& out, Ok ok, const char* expected) const {
    read(key, out);
    if (!ok(out)) fail("{}: field '{}' must be {}, got {}", what_, key, expected, nlohmann::json(out).dump());
  }

 private:
  const nlohmann::json& j_;
  std::string           what_;
};

template <typename T>
auto one_of(std::initializer_list<T> allowed) {
  return [v = std::vector<T>(allowed)](const T& x) { return std::find(v.begin(), v.end(), x) != v.end(); };
}
auto at_least(int lo) {
  return [lo](int x) { return x >= lo; };
}
bool probability(float p) { return p >= 0.0f && p < 1.0f; }

void read_image(const Section& s, ImageEncoderConfig& m) {
  s.read("width", m.width, [](int w) { return w >= 16 && w % 16 == 0; },
         "a positive multiple of 16 (GroupNorm groups = channels / 16)");
  s.read("image_size", m.image_size);
  s.read("crop", m.crop);
  if (m.crop < 32 || m.crop > m.image_size)
    fail("{}: field 'crop' must be in [32, image_size = {}], got {}", s.what(), m.image_size, m.crop);
  s.read("pool", m.pool, one_of<std::string>({"spatial_softmax", "global_avg"}), "\"spatial_softmax\" or \"global_avg\"");
  s.read("keypoints", m.keypoints, at_least(1), ">= 1");
  s.read("feature_dim", m.feature_dim, at_least(1), ">= 1");
}

ModalityConfig read_modality(const Section& s) {
  ModalityConfig mc;
  s.read("name", mc.name, one_of<std::string>({"image", "state"}),
         "the name of a modality encoder (\"image\" or \"state\")");
  s.read("dropout", mc.dropout, [](double p) { return p >= 0.0 && p < 1.0; }, "in [0, 1)");
  s.read("dropout_mode", mc.dropout_mode, one_of<std::string>({"modality", "element"}), "\"modality\" or \"element\"");
  s.read("absent_at_inference", mc.absent_at_inference);
  return mc;
}

void read_fusion(const Section& s, FusionConfig& f) {
  s.read("d_model", f.d_model, at_least(1), ">= 1");
  s.read("heads", f.heads, [&](int h) { return h >= 1 && f.d_model % h == 0; }, "a divisor of 'd_model' (>= 1)");
  s.read("layers", f.layers, at_least(0), ">= 0");
  s.read("ffn_dim", f.ffn_dim, at_least(1), ">= 1");
  s.read("state_mlp", f.state_mlp);
  if (s.has("modalities")) {
    const auto& list = s.at("modalities");
    if (!list.is_array() || list.empty()) fail("{}: field 'modalities' must be a non-empty list", s.what());
    f.modalities.clear();
    for (std::size_t i = 0; i < list.size(); ++i) {
      const Section  sm(list[i], s.what() + ".modalities[" + std::to_string(i) + "]",
                        {"name", "dropout", "dropout_mode", "absent_at_inference"});
      ModalityConfig mc = read_modality(sm);
      for (const auto& prev : f.modalities)
        if (prev.name == mc.name) fail("{}: modality \"{}\" is listed twice", sm.what(), mc.name);
      f.modalities.push_back(mc);
    }
  }
  bool any_present = false;
  for (const auto& m : f.modalities) any_present |= !m.absent_at_inference;
  if (!any_present) fail("{}: every modality is absent at inference; the policy would see nothing", s.what());
}

void read_unet(const Section& s, CondUnet1dConfig& u) {
  s.read("step_embed_dim", u.step_embed_dim, [](int d) { return d >= 2 && d % 2 == 0; }, "even and >= 2");
  s.read("kernel_size", u.kernel_size, [](int k) { return k >= 1 && k % 2 == 1; }, "odd and >= 1");
  s.read("n_groups", u.n_groups, at_least(1), ">= 1");
  s.read("down_dims", u.down_dims,
         [&](const std::vector<int>& d) {
           return !d.empty() && std::all_of(d.begin(), d.end(), [&](int x) { return x > 0 && x % u.n_groups == 0; });
         },
         "a non-empty list of positive multiples of 'n_groups'");
  s.read("cond_predict_scale", u.cond_predict_scale);
}

void read_transformer(const Section& s, TransformerBackboneConfig& t) {
  s.read("n_layer", t.n_layer, at_least(1), ">= 1");
  s.read("n_head", t.n_head, at_least(1), ">= 1");
  s.read("n_emb", t.n_emb, [&](int n) { return n >= 2 && n % 2 == 0 && n % t.n_head == 0; },
         "even and a multiple of 'n_head' (the sinusoidal time embedding has n_emb / 2 frequencies)");
  s.read("p_drop_emb", t.p_drop_emb, probability, "in [0, 1)");
  s.read("p_drop_attn", t.p_drop_attn, probability, "in [0, 1)");
  s.read("causal_attn", t.causal_attn);
  s.read("time_as_cond", t.time_as_cond, [](bool b) { return b; },
         "true (the time token; DP's encoder-only form with time as an input token is not implemented)");
  s.read("obs_as_cond", t.obs_as_cond, [](bool b) { return b; },
         "true (observation tokens; DP's inpainting form is not implemented)");
  s.read("n_cond_layers", t.n_cond_layers, at_least(0), ">= 0");
}

void read_scheduler(const Section& s, NoiseSchedulerConfig& c) {
  s.read("num_train_timesteps", c.num_train_timesteps);
  s.read("beta_schedule", c.beta_schedule);
  s.read("clip_sample", c.clip_sample);
}

}  // namespace

PolicyConfig PolicyConfig::from_json(const nlohmann::json& j, const std::string& what) {
  if (!j.is_object()) fail("{}: policy config must be a JSON object", what);
  const Section s(j, what, {"regime", "backbone", "horizon", "n_obs_steps", "n_action_steps", "action_dim", "obs_dim",
                            "agent_dim", "image", "fusion", "unet", "transformer", "scheduler", "sampler",
                            "num_inference_steps"});
  PolicyConfig c;
  s.read("regime", c.regime, one_of<std::string>({"state", "image", "privileged"}),
         "\"state\", \"image\" or \"privileged\"");
  s.read("backbone", c.backbone, one_of<std::string>({"unet", "transformer"}), "\"unet\" or \"transformer\"");
  s.read("horizon", c.horizon, [](int h) { return h >= 4 && h % 4 == 0; }, "a positive multiple of 4");
  s.read("n_obs_steps", c.n_obs_steps, [&](int n) { return n >= 1 && n <= c.horizon; }, "in [1, horizon]");
  s.read("n_action_steps", c.n_action_steps, [&](int n) { return n >= 1 && c.n_obs_steps - 1 + n <= c.horizon; },
         "in [1, horizon - n_obs_steps + 1]");
  s.read("action_dim", c.action_dim, at_least(1), ">= 1");
  s.read("obs_dim", c.obs_dim, at_least(1), ">= 1");
  s.read("agent_dim", c.agent_dim, at_least(1), ">= 1");
  if (s.has("image")) read_image(Section(j["image"], what + ".image",
                                         {"width", "image_size", "crop", "pool", "keypoints", "feature_dim"}), c.image);
  if (s.has("fusion"))
    read_fusion(Section(j["fusion"], what + ".fusion", {"d_model", "heads", "layers", "ffn_dim", "state_mlp", "modalities"}),
                c.fusion);
  // Both backbone sections are accepted (a copied config may keep the other); the chosen one is used.
  if (s.has("unet"))
    read_unet(Section(j["unet"], what + ".unet", {"down_dims", "step_embed_dim", "kernel_size", "n_groups", "cond_predict_scale"}),
              c.unet);
  if (s.has("transformer"))
    read_transformer(Section(j["transformer"], what + ".transformer",
                             {"n_layer", "n_head", "n_emb", "p_drop_emb", "p_drop_attn", "causal_attn", "time_as_cond",
                              "obs_as_cond", "n_cond_layers"}),
                     c.transformer);
  if (s.has("scheduler"))
    read_scheduler(Section(j["scheduler"], what + ".scheduler", {"num_train_timesteps", "beta_schedule", "clip_sample"}),
                   c.scheduler);
  s.read("sampler", c.sampler, one_of<std::string>({"ddpm", "ddim"}), "\"ddpm\" or \"ddim\"");
  s.read("num_inference_steps", c.num_inference_steps,
         [&](int n) { return n >= 1 && n <= c.scheduler.num_train_timesteps; }, "in [1, num_train_timesteps]");
  c.unet.input_dim       = c.action_dim;
  c.unet.global_cond_dim = c.global_cond_dim();
  return c;
}

PolicyConfig policy_preset(const std::string& name, const std::string& regime, const std::string& backbone) {
  PolicyConfig c;
  c.regime   = regime;
  c.backbone = backbone;
  if (name != "paper" && name != "cpu")
    fail("unknown policy preset \"{}\" (expected \"paper\" or \"cpu\", or a JSON config file)", name);
  if (backbone == "transformer") {
    // pusht.md 3.5 for state; DP's hybrid-image transformer (train_diffusion_transformer_hybrid_
    // workspace.yaml) drops attention at 0.3.
    c.transformer.p_drop_attn = regime == "state" ? 0.01f : 0.3f;
    if (name == "cpu") {
      c.transformer.n_layer = 4;    // deviation from DP's 8 x 256: about 1/8 of the FLOPs
      c.transformer.n_emb   = 128;
    }
  } else if (backbone != "unet") {
    fail("unknown backbone \"{}\" (expected \"unet\" or \"transformer\")", backbone);
  }
  if (name == "paper") {
    // DP's own sizes: the low-dim U-Net for state, the image U-Net and the full-width ResNet-18 otherwise.
    c.unet = regime == "state" ? unet_lowdim_pusht() : unet_image_pusht();
  } else {
    // The PyTorch peer's small U-Net; the image encoder at half width (a quarter of the FLOPs), with
    // DP's crop, keypoints and feature width.
    c.unet.down_dims      = {64, 128, 256};
    c.unet.step_embed_dim = 128;
    c.image.width         = 32;
  }
  return PolicyConfig::from_json(c.to_json(), "preset " + name);
}

bool samples_with_film_split(const PolicyConfig& cfg) { return cfg.backbone == "unet"; }

DenoiserTrunkGraph build_denoiser_trunk(graph::Graph& g, const PolicyConfig& cfg, std::int64_t batch) {
  LOOM_CHECK(samples_with_film_split(cfg), "build_denoiser_trunk: backbone '{}' has no FiLM trunk", cfg.backbone);
  DenoiserTrunkGraph d;
  d.noisy   = g.input("noisy_action", {batch, cfg.horizon, cfg.action_dim});  // [B, Tp, A]
  d.film    = g.input("film", {batch, film_width(cfg.unet)});                  // [B, W]
  d.eps_hat = cond_unet1d_trunk(graph::Scope(g), d.noisy, d.film, cfg.unet);   // [B, Tp, A]
  return d;
}

std::string denoiser_prefix(const PolicyConfig& cfg) { return cfg.backbone == "transformer" ? "model" : ""; }

DenoiserGraph build_denoiser(graph::Graph& g, const PolicyConfig& cfg, std::int64_t batch, graph::Tensor cond,
                             bool training) {
  DenoiserGraph d;
  d.noisy    = g.input("noisy_action", {batch, cfg.horizon, cfg.action_dim});  // [B, Tp, A]
  d.timestep = g.input("timestep", {batch});                                   // [B]
  d.cond     = cond.valid() ? cond : g.input("global_cond", {batch, cfg.global_cond_dim()});  // [B, To*F]
  if (cfg.backbone == "unet") {
    d.eps_hat = cond_unet1d(graph::Scope(g), d.noisy, d.timestep, d.cond, cfg.unet);  // [B, Tp, A]
    return d;
  }
  // transformer: one condition token per observation step, from that step's features
  const TransformerForDiffusionConfig tc = cfg.transformer_model();
  const bool dropout = training && (tc.p_drop_emb > 0.0f || tc.p_drop_attn > 0.0f);
  if (dropout) d.dropout_seed = ops::dropout_seed(g);
  const graph::Tensor per_step = ops::reshape(d.cond, {batch, cfg.n_obs_steps, cfg.cond_step_dim()});  // [B, To, F]
  d.eps_hat = transformer_for_diffusion(graph::Scope(g, denoiser_prefix(cfg)), d.noisy, d.timestep, per_step, tc,
                                        {d.dropout_seed});                                             // [B, Tp, A]
  apply_dp_transformer_init(g, tc, denoiser_prefix(cfg));
  return d;
}

}  // namespace loom::models
