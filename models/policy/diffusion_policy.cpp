#include "models/policy/diffusion_policy.h"

#include <set>

#include "common/error.h"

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

nlohmann::json PolicyConfig::to_json() const {
  return {
      {"regime", regime},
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
      {"unet",
       {{"down_dims", unet.down_dims},
        {"step_embed_dim", unet.step_embed_dim},
        {"kernel_size", unet.kernel_size},
        {"n_groups", unet.n_groups},
        {"cond_predict_scale", unet.cond_predict_scale}}},
      {"scheduler",
       {{"num_train_timesteps", scheduler.num_train_timesteps},
        {"beta_schedule", scheduler.beta_schedule},
        {"clip_sample", scheduler.clip_sample}}},
      {"sampler", sampler},
      {"num_inference_steps", num_inference_steps},
  };
}

namespace {

void reject_unknown(const nlohmann::json& j, const std::set<std::string>& known, const std::string& what) {
  for (const auto& [k, v] : j.items())
    if (!known.count(k)) fail("{}: unknown field '{}'", what, k);
}

template <typename T>
void read(const nlohmann::json& j, const char* key, T& out, const std::string& what) {
  if (!j.contains(key)) return;
  try {
    out = j.at(key).get<T>();
  } catch (const nlohmann::json::exception&) {
    fail("{}: field '{}' has the wrong type ({})", what, key, j.at(key).dump());
  }
}

}  // namespace

PolicyConfig PolicyConfig::from_json(const nlohmann::json& j, const std::string& what) {
  if (!j.is_object()) fail("{}: policy config must be a JSON object", what);
  reject_unknown(j, {"regime", "horizon", "n_obs_steps", "n_action_steps", "action_dim", "obs_dim", "agent_dim",
                     "image", "fusion", "unet", "scheduler", "sampler", "num_inference_steps"},
                 what);
  PolicyConfig c;
  read(j, "regime", c.regime, what);
  read(j, "horizon", c.horizon, what);
  read(j, "n_obs_steps", c.n_obs_steps, what);
  read(j, "n_action_steps", c.n_action_steps, what);
  read(j, "action_dim", c.action_dim, what);
  read(j, "obs_dim", c.obs_dim, what);
  read(j, "agent_dim", c.agent_dim, what);
  read(j, "sampler", c.sampler, what);
  if (j.contains("image")) {
    const auto& m = j["image"];
    const auto  w = what + ".image";
    reject_unknown(m, {"width", "image_size", "crop", "pool", "keypoints", "feature_dim"}, w);
    read(m, "width", c.image.width, w);
    read(m, "image_size", c.image.image_size, w);
    read(m, "crop", c.image.crop, w);
    read(m, "pool", c.image.pool, w);
    read(m, "keypoints", c.image.keypoints, w);
    read(m, "feature_dim", c.image.feature_dim, w);
    if (c.image.width < 16 || c.image.width % 16 != 0)
      fail("{}: field 'width' must be a positive multiple of 16 (GroupNorm groups = channels / 16), got {}", w,
           c.image.width);
    if (c.image.crop < 32 || c.image.crop > c.image.image_size)
      fail("{}: field 'crop' must be in [32, image_size = {}], got {}", w, c.image.image_size, c.image.crop);
    if (c.image.pool != "spatial_softmax" && c.image.pool != "global_avg")
      fail("{}: field 'pool' must be \"spatial_softmax\" or \"global_avg\", got \"{}\"", w, c.image.pool);
    if (c.image.keypoints < 1 || c.image.feature_dim < 1) fail("{}: 'keypoints' and 'feature_dim' must be >= 1", w);
  }
  if (j.contains("fusion")) {
    const auto& f = j["fusion"];
    const auto  w = what + ".fusion";
    reject_unknown(f, {"d_model", "heads", "layers", "ffn_dim", "state_mlp", "modalities"}, w);
    read(f, "d_model", c.fusion.d_model, w);
    read(f, "heads", c.fusion.heads, w);
    read(f, "layers", c.fusion.layers, w);
    read(f, "ffn_dim", c.fusion.ffn_dim, w);
    read(f, "state_mlp", c.fusion.state_mlp, w);
    if (f.contains("modalities")) {
      if (!f["modalities"].is_array() || f["modalities"].empty()) fail("{}: field 'modalities' must be a non-empty list", w);
      c.fusion.modalities.clear();
      for (std::size_t i = 0; i < f["modalities"].size(); ++i) {
        const auto&    m  = f["modalities"][i];
        const auto     wm = w + ".modalities[" + std::to_string(i) + "]";
        ModalityConfig mc;
        reject_unknown(m, {"name", "dropout", "dropout_mode", "absent_at_inference"}, wm);
        read(m, "name", mc.name, wm);
        read(m, "dropout", mc.dropout, wm);
        read(m, "dropout_mode", mc.dropout_mode, wm);
        read(m, "absent_at_inference", mc.absent_at_inference, wm);
        if (mc.name != "image" && mc.name != "state")
          fail("{}: field 'name' must name a modality encoder (\"image\" or \"state\"), got \"{}\"", wm, mc.name);
        if (!(mc.dropout >= 0.0 && mc.dropout < 1.0)) fail("{}: field 'dropout' must be in [0, 1), got {}", wm, mc.dropout);
        if (mc.dropout_mode != "modality" && mc.dropout_mode != "element")
          fail("{}: field 'dropout_mode' must be \"modality\" or \"element\", got \"{}\"", wm, mc.dropout_mode);
        for (const auto& prev : c.fusion.modalities)
          if (prev.name == mc.name) fail("{}: modality \"{}\" is listed twice", wm, mc.name);
        c.fusion.modalities.push_back(mc);
      }
    }
    if (c.fusion.d_model < 1 || c.fusion.heads < 1 || c.fusion.d_model % c.fusion.heads != 0)
      fail("{}: 'd_model' must be a positive multiple of 'heads'", w);
    if (c.fusion.layers < 0 || c.fusion.ffn_dim < 1) fail("{}: 'layers' must be >= 0 and 'ffn_dim' >= 1", w);
    bool any_present = false;
    for (const auto& m : c.fusion.modalities) any_present |= !m.absent_at_inference;
    if (!any_present) fail("{}: every modality is absent at inference; the policy would see nothing", w);
  }
  read(j, "num_inference_steps", c.num_inference_steps, what);
  if (j.contains("unet")) {
    const auto& u = j["unet"];
    reject_unknown(u, {"down_dims", "step_embed_dim", "kernel_size", "n_groups", "cond_predict_scale"}, what + ".unet");
    read(u, "down_dims", c.unet.down_dims, what + ".unet");
    read(u, "step_embed_dim", c.unet.step_embed_dim, what + ".unet");
    read(u, "kernel_size", c.unet.kernel_size, what + ".unet");
    read(u, "n_groups", c.unet.n_groups, what + ".unet");
    read(u, "cond_predict_scale", c.unet.cond_predict_scale, what + ".unet");
  }
  if (j.contains("scheduler")) {
    const auto& s = j["scheduler"];
    reject_unknown(s, {"num_train_timesteps", "beta_schedule", "clip_sample"}, what + ".scheduler");
    read(s, "num_train_timesteps", c.scheduler.num_train_timesteps, what + ".scheduler");
    read(s, "beta_schedule", c.scheduler.beta_schedule, what + ".scheduler");
    read(s, "clip_sample", c.scheduler.clip_sample, what + ".scheduler");
  }
  if (c.regime != "state" && c.regime != "image" && c.regime != "privileged")
    fail("{}: field 'regime' must be \"state\", \"image\" or \"privileged\", got \"{}\"", what, c.regime);
  if (c.horizon < 4 || c.horizon % 4 != 0) fail("{}: field 'horizon' must be a positive multiple of 4, got {}", what, c.horizon);
  if (c.n_obs_steps < 1 || c.n_obs_steps > c.horizon) fail("{}: field 'n_obs_steps' must be in [1, horizon]", what);
  if (c.n_action_steps < 1 || c.n_obs_steps - 1 + c.n_action_steps > c.horizon)
    fail("{}: field 'n_action_steps' must be in [1, horizon - n_obs_steps + 1]", what);
  if (c.sampler != "ddpm" && c.sampler != "ddim") fail("{}: field 'sampler' must be \"ddpm\" or \"ddim\"", what);
  if (c.num_inference_steps < 1 || c.num_inference_steps > c.scheduler.num_train_timesteps)
    fail("{}: field 'num_inference_steps' must be in [1, {}]", what, c.scheduler.num_train_timesteps);
  if (c.unet.down_dims.empty()) fail("{}: field 'unet.down_dims' must not be empty", what);
  for (int d : c.unet.down_dims)
    if (d <= 0 || d % c.unet.n_groups != 0) fail("{}: unet.down_dims entries must be positive multiples of n_groups", what);
  c.unet.input_dim       = c.action_dim;
  c.unet.global_cond_dim = c.global_cond_dim();
  return c;
}

PolicyConfig policy_preset(const std::string& name, const std::string& regime) {
  PolicyConfig c;
  c.regime = regime;
  if (name == "paper") {
    // DP's own sizes: the low-dim U-Net for state, the image U-Net and the full-width ResNet-18 otherwise.
    c.unet = regime == "state" ? unet_lowdim_pusht() : unet_image_pusht();
  } else if (name == "cpu") {
    // The PyTorch peer's small U-Net; the image encoder at half width (a quarter of the FLOPs), with
    // DP's crop, keypoints and feature width.
    c.unet.down_dims      = {64, 128, 256};
    c.unet.step_embed_dim = 128;
    c.image.width         = 32;
  } else {
    fail("unknown policy preset \"{}\" (expected \"paper\" or \"cpu\", or a JSON config file)", name);
  }
  return PolicyConfig::from_json(c.to_json(), "preset " + name);
}

DenoiserGraph build_denoiser(graph::Graph& g, const PolicyConfig& cfg, std::int64_t batch, graph::Tensor cond) {
  DenoiserGraph d;
  d.noisy    = g.input("noisy_action", {batch, cfg.horizon, cfg.action_dim});  // [B, Tp, A]
  d.timestep = g.input("timestep", {batch});                                   // [B]
  d.cond     = cond.valid() ? cond : g.input("global_cond", {batch, cfg.global_cond_dim()});  // [B, D]
  d.eps_hat  = cond_unet1d(graph::Scope(g), d.noisy, d.timestep, d.cond, cfg.unet);  // [B, Tp, A]
  return d;
}

}  // namespace loom::models
