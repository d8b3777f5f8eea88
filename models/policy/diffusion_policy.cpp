#include "models/policy/diffusion_policy.h"

#include <algorithm>
#include <cstdint>
#include <limits>
#include <utility>

#include "common/error.h"
#include "common/presets.h"
#include "models/limits.h"
#include "models/vision/resnet18_gn.h"
#include "ops/ops.h"

namespace loom::models {

int PolicyConfig::global_cond_dim() const {
  // in 64 bits, saturated: the config table derives this before its range checks reject an
  // absurd width (2 x 2^31-1 overflowed int there)
  const std::int64_t steps = n_obs_steps;
  std::int64_t       dim   = steps * obs_dim;
  if (regime == "image") dim = steps * (std::int64_t{image.feature_dim} + agent_dim);
  if (regime == "privileged") dim = steps * static_cast<std::int64_t>(fusion.modalities.size()) * fusion.d_model;
  return static_cast<int>(std::clamp<std::int64_t>(dim, std::numeric_limits<int>::min(), std::numeric_limits<int>::max()));
}

TransformerForDiffusionConfig PolicyConfig::transformer_model() const {
  return {.input_dim = action_dim, .output_dim = action_dim, .horizon = horizon, .n_obs_steps = n_obs_steps,
          .cond_dim = cond_step_dim(), .n_layer = transformer.n_layer, .n_head = transformer.n_head,
          .n_emb = transformer.n_emb, .p_drop_emb = transformer.p_drop_emb, .p_drop_attn = transformer.p_drop_attn,
          .causal_attn = transformer.causal_attn, .n_cond_layers = transformer.n_cond_layers};
}

namespace {

template <typename T>
auto one_of(std::initializer_list<T> allowed) {
  return [v = std::vector<T>(allowed)](const T& x) { return std::find(v.begin(), v.end(), x) != v.end(); };
}
// A width, count or size: in [lo, hi] (models/limits.h), with the message text to match.
auto between(int lo, int hi) {
  return [lo, hi](int x) { return x >= lo && x <= hi; };
}
std::string range_text(int lo, int hi) { return fmt::format("in [{}, {}]", lo, hi); }
// Smallest image crop: DP's 84-of-96 ratio on ClothFold's 32x32 images is 28 (any size runs; the
// trunk's cells round up).
constexpr int kMinCrop = 16;
bool probability(float p) { return p >= 0.0f && p < 1.0f; }

}  // namespace

const config::Table<ImageEncoderConfig>& config_table(const ImageEncoderConfig*) {
  using C = ImageEncoderConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("width", &C::width, "ResNet-18 stem channels")
        .check([](int w) { return w >= 16 && w % 16 == 0 && w <= kMaxWidth; },
               fmt::format("a multiple of 16 in [16, {}] (GroupNorm groups = channels / 16)", kMaxWidth));
    t.field("image_size", &C::image_size, "raw observation side (px)").check(between(32, kMaxHorizon), range_text(32, kMaxHorizon));
    t.field("crop", &C::crop, "training random crop / inference centre crop (px)");
    t.field("pool", &C::pool, "spatial_softmax (DP) | global_avg")
        .check(one_of<std::string>({"spatial_softmax", "global_avg"}), "\"spatial_softmax\" or \"global_avg\"");
    t.field("keypoints", &C::keypoints, "spatial-softmax keypoints").check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.field("feature_dim", &C::feature_dim, "Linear width after the pooling")
        .check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.check([](const C& m, const std::string& sec) {
      if (m.crop < kMinCrop || m.crop > m.image_size)
        fail("{}: field 'crop' must be in [{}, image_size = {}], got {}", sec, kMinCrop, m.image_size, m.crop);
    });
  });
}

const config::Table<ModalityConfig>& config_table(const ModalityConfig*) {
  using C = ModalityConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("name", &C::name, "modality encoder: image | state")
        .check(one_of<std::string>({"image", "state"}), "the name of a modality encoder (\"image\" or \"state\")");
    t.field("dropout", &C::dropout, "training probability of dropping its features")
        .check([](double p) { return p >= 0.0 && p < 1.0; }, "in [0, 1)");
    t.field("dropout_mode", &C::dropout_mode, "modality: a sample's whole block; element: each value")
        .check(one_of<std::string>({"modality", "element"}), "\"modality\" or \"element\"");
    t.field("absent_at_inference", &C::absent_at_inference, "features are zero at inference");
  });
}

const config::Table<FusionConfig>& config_table(const FusionConfig*) {
  using C = FusionConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("d_model", &C::d_model, "token width").check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.field("heads", &C::heads).check([](const C& f, int h) { return h >= 1 && f.d_model % h == 0; },
                                      "a divisor of 'd_model' (>= 1)");
    t.field("layers", &C::layers, "pre-LayerNorm encoder layers").check(between(0, kMaxLayers), range_text(0, kMaxLayers));
    t.field("ffn_dim", &C::ffn_dim).check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.field("state_mlp", &C::state_mlp, "hidden widths of the state encoder MLP")
        .check([](const std::vector<int>& w) {
                 return w.size() <= kMaxLayers && std::all_of(w.begin(), w.end(), between(1, kMaxWidth));
               },
               fmt::format("at most {} widths, each {}", kMaxLayers, range_text(1, kMaxWidth)));
    t.field("modalities", &C::modalities).check([](const std::vector<ModalityConfig>& m) { return !m.empty(); },
                                                "a non-empty list");
    t.check([](const C& f, const std::string& sec) {
      for (std::size_t i = 0; i < f.modalities.size(); ++i)
        for (std::size_t k = 0; k < i; ++k)
          if (f.modalities[k].name == f.modalities[i].name)
            fail("{}.modalities[{}]: modality \"{}\" is listed twice", sec, i, f.modalities[i].name);
      bool any_present = false;
      for (const auto& m : f.modalities) any_present |= !m.absent_at_inference;
      if (!any_present) fail("{}: every modality is absent at inference; the policy would see nothing", sec);
    });
  });
}

const config::Table<CondUnet1dConfig>& config_table(const CondUnet1dConfig*) {
  using C = CondUnet1dConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("step_embed_dim", &C::step_embed_dim, "diffusion step embedding width")
        .check([](int d) { return d >= 2 && d % 2 == 0 && d <= kMaxWidth; }, fmt::format("even and in [2, {}]", kMaxWidth));
    t.field("kernel_size", &C::kernel_size)
        .check([](int k) { return k >= 1 && k % 2 == 1 && k <= kMaxHorizon; }, fmt::format("odd and in [1, {}]", kMaxHorizon));
    t.field("n_groups", &C::n_groups, "GroupNorm groups").check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.field("down_dims", &C::down_dims, "channels per level")
        .check([](const C& u, const std::vector<int>& d) {
                 return !d.empty() && d.size() <= kMaxLayers && u.n_groups >= 1 &&
                        std::all_of(d.begin(), d.end(), [&](int x) { return x > 0 && x <= kMaxWidth && x % u.n_groups == 0; });
               },
               fmt::format("a list of 1 to {} multiples of 'n_groups', each in [1, {}]", kMaxLayers, kMaxWidth));
    t.field("cond_predict_scale", &C::cond_predict_scale, "FiLM scale and bias (else bias only)");
  });
}

const config::Table<TransformerBackboneConfig>& config_table(const TransformerBackboneConfig*) {
  using C = TransformerBackboneConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("n_layer", &C::n_layer, "decoder layers").check(between(1, kMaxLayers), range_text(1, kMaxLayers));
    t.field("n_head", &C::n_head, "attention heads").check(between(1, kMaxLayers), range_text(1, kMaxLayers));
    t.field("n_emb", &C::n_emb, "token width")
        .check([](const C& c, int n) { return n >= 2 && n <= kMaxWidth && n % 2 == 0 && c.n_head >= 1 && n % c.n_head == 0; },
               "even and a multiple of 'n_head' (the sinusoidal time embedding has n_emb / 2 frequencies)");
    t.field("p_drop_emb", &C::p_drop_emb, "embedding dropout (training)").check(probability, "in [0, 1)");
    t.field("p_drop_attn", &C::p_drop_attn, "attention/residual/FFN dropout (training)").check(probability, "in [0, 1)");
    t.field("causal_attn", &C::causal_attn);
    t.field("time_as_cond", &C::time_as_cond)
        .check([](bool b) { return b; }, "true (the time token; DP's encoder-only form with time as an input token is not implemented)");
    t.field("obs_as_cond", &C::obs_as_cond)
        .check([](bool b) { return b; }, "true (observation tokens; DP's inpainting form is not implemented)");
    t.field("n_cond_layers", &C::n_cond_layers, "0: the condition MLP; > 0: encoder layers")
        .check(between(0, kMaxLayers), range_text(0, kMaxLayers));
  });
}

const config::Table<NoiseSchedulerConfig>& config_table(const NoiseSchedulerConfig*) {
  using C = NoiseSchedulerConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("num_train_timesteps", &C::num_train_timesteps)
        .check(between(1, kMaxTrainTimesteps), range_text(1, kMaxTrainTimesteps));
    t.field("beta_schedule", &C::beta_schedule, "squaredcos_cap_v2 | linear")
        .check(one_of<std::string>({"squaredcos_cap_v2", "linear"}), "\"squaredcos_cap_v2\" or \"linear\"");
    t.field("clip_sample", &C::clip_sample, "clip the predicted x0");
  });
}

const config::Table<PolicyConfig>& config_table(const PolicyConfig*) {
  using C = PolicyConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("regime", &C::regime, "state | image | privileged")
        .check(one_of<std::string>({"state", "image", "privileged"}), "\"state\", \"image\" or \"privileged\"");
    t.field("backbone", &C::backbone, "unet | transformer")
        .check(one_of<std::string>({"unet", "transformer"}), "\"unet\" or \"transformer\"");
    t.field("horizon", &C::horizon, "predicted actions per sample (Tp)")
        .check([](int h) { return h >= 4 && h % 4 == 0 && h <= kMaxHorizon; }, fmt::format("a multiple of 4 in [4, {}]", kMaxHorizon));
    t.field("n_obs_steps", &C::n_obs_steps, "observation steps conditioned on (To)")
        .check([](const C& c, int n) { return n >= 1 && n <= c.horizon; }, "in [1, horizon]");
    t.field("n_action_steps", &C::n_action_steps, "actions executed per call (Ta)")
        .check([](const C& c, int n) { return n >= 1 && c.n_obs_steps - 1 + n <= c.horizon; },
               "in [1, horizon - n_obs_steps + 1]");
    t.field("action_dim", &C::action_dim).check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.field("obs_dim", &C::obs_dim, "low-dim state width").check(between(1, kMaxWidth), range_text(1, kMaxWidth));
    t.field("state_input", &C::state_input, "the task input the state field reads (default: the task's \"state\")")
        .check([](const std::string& n) { return !n.empty() && n != "action" && n != "image"; },
               "the name of a vector task input (not \"action\" or \"image\")")
        .written_unless_default();
    t.field("agent_dim", &C::agent_dim, "agent position width beside the image (0: images only)")
        .check(between(0, kMaxWidth), range_text(0, kMaxWidth));
    t.field("image", &C::image, "image encoder (image and privileged regimes)");
    t.field("fusion", &C::fusion, "fusion block (privileged regime)");
    // Only the chosen backbone's section is written (the resolved config says what was built);
    // both are read (a copied config may keep the other).
    t.field("unet", &C::unet).write_if([](const C& c) { return c.backbone != "transformer"; });
    t.field("transformer", &C::transformer).write_if([](const C& c) { return c.backbone == "transformer"; });
    t.field("scheduler", &C::scheduler);
    t.field("sampler", &C::sampler, "ddpm | ddim").check(one_of<std::string>({"ddpm", "ddim"}), "\"ddpm\" or \"ddim\"");
    t.field("num_inference_steps", &C::num_inference_steps)
        .check([](const C& c, int n) { return n >= 1 && n <= c.scheduler.num_train_timesteps; },
               "in [1, num_train_timesteps]");
    // DP's trunk halves the crop five times (rounding up): a crop of 32 or less ends in one cell,
    // where the spatial softmax's keypoint is always that cell's centre, so its features would not
    // depend on the image at all (ClothFold's 32x32 observations: its presets pool globally).
    t.check([](const C& c, const std::string& sec) {
      if (!c.uses_images() || c.image.pool != "spatial_softmax") return;
      const auto [h, w] = resnet18_gn_feature_size({.width = c.image.width, .image_h = c.image.crop, .image_w = c.image.crop});
      if (h * w == 1)
        fail("{}.image: a {}x{} crop leaves a 1x1 feature map, where the spatial softmax ignores the image; use "
             "pool \"global_avg\" or a crop of at least 33", sec, c.image.crop, c.image.crop);
    });
    t.finish([](C& c) {
      c.unet.input_dim       = c.action_dim;
      c.unet.global_cond_dim = c.global_cond_dim();
    });
  });
}

nlohmann::json PolicyConfig::to_json() const { return config::to_json(*this); }

PolicyConfig PolicyConfig::from_json(const nlohmann::json& j, const std::string& what) {
  return config::from_json<PolicyConfig>(j, what);
}

PolicyConfig policy_preset(const std::string& name, const std::string& regime, const std::string& backbone) {
  if (name != "paper" && name != "cpu")
    fail("unknown policy preset \"{}\" (expected \"paper\" or \"cpu\", or a JSON config file)", name);
  if (backbone != "unet" && backbone != "transformer")
    fail("unknown backbone \"{}\" (expected \"unet\" or \"transformer\")", backbone);
  const std::string preset = "pusht/" + regime + "_" + backbone + "_" + name;
  if (!config::embedded_configs().count(preset))
    fail("no policy preset {} (regime \"{}\": expected \"state\", \"image\" or \"privileged\")", preset, regime);
  const auto j = config::load_json(preset);
  return PolicyConfig::from_json(j.at("policy"), "preset " + preset + ": policy");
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
