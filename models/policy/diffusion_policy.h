// Diffusion Policy (Chi et al. 2023) as loom builds it: observation encoding -> global condition ->
// ConditionalUnet1D denoiser over an action horizon, trained with DDPM noise prediction and sampled
// with DDPM or DDIM. Timing as every PushT config (pusht.md 3.1): horizon 16, 2 observation steps,
// 8 executed actions (indices 1..8 of the 16).
//
// Regimes (issue 5), each an observation encoder in front of the same denoiser (obs_encoder.h):
// - "state": the low-dim observation of the last 2 steps (keypoints + agent, 20 values each) is the
//   global condition (40), as DP's low-dim U-Net policy;
// - "image": DP's image encoder (ResNet-18-GN, spatial softmax, Linear 64 + ReLU) on 84x84 crops of
//   each step's image, with the normalized agent position: 66 per step, 132 for 2 steps;
// - "privileged": the fusion block: per modality an encoder to d_model tokens per step (image:
//   ResNet features + agent position; state: an MLP of the 20-D state), modality and step
//   embeddings, a shared transformer encoder, flattened as the condition. Modalities marked
//   absent_at_inference (state, by default) are dropped while training (rate 0.37) and zero at
//   inference, so the policy needs only images and the agent position at test time.
//
// Backbones (the denoiser), chosen in build_denoiser only:
// - "unet" (default): ConditionalUnet1D, FiLM-conditioned on the flattened condition [B, To*F];
// - "transformer": DP's TransformerForDiffusion (pusht.md 3.5) with obs_as_cond, as DP's
//   transformer policies: one condition token per observation step from that step's features
//   [B, To, F] (state: the 20-D obs, cond_dim 20; image: 66; privileged: the step's fused tokens,
//   modalities x d_model), after the time token. Its parameters live under "model." (DP's policy
//   state_dict keys), away from the encoder's, so DP's init and weight-decay groups apply to it alone.
#pragma once

#include <nlohmann/json.hpp>

#include <string>

#include "common/config.h"
#include "graph/graph.h"
#include "graph/scope.h"
#include "models/cond_unet1d.h"
#include "models/diffusion/noise_scheduler.h"
#include "models/transformer/transformer_for_diffusion.h"

namespace loom::models {

// DP's robomimic image encoder (pusht.md 3.3), width and size configurable for CPU configs.
struct ImageEncoderConfig {
  int         width       = 64;                 // ResNet-18 stem channels (stages x1, x2, x4, x8)
  int         image_size  = 96;                 // raw observation side (px)
  int         crop        = 84;                 // random crop in training, centre crop at inference (px, >= 16)
  // spatial_softmax (DP) | global_avg (the PyTorch peer; ClothFold's 32 px, where the trunk's map is
  // 1x1 and a spatial softmax would not depend on the image: rejected there)
  std::string pool        = "spatial_softmax";
  int         keypoints   = 32;                 // spatial-softmax keypoints
  int         feature_dim = 64;                 // Linear after the pooling, then ReLU
};

// One modality of the fusion block; `name` picks a registered encoder (obs_encoder.h).
struct ModalityConfig {
  std::string name;                          // "image" | "state"
  double      dropout             = 0.0;     // training probability of dropping its features
  std::string dropout_mode        = "modality";  // modality: a sample's whole block; element: each value
  bool        absent_at_inference = false;   // features are zero at inference (never observed)
};

struct FusionConfig {
  int                         d_model   = 128;  // token width
  int                         heads     = 4;
  int                         layers    = 2;    // pre-LayerNorm transformer encoder layers
  int                         ffn_dim   = 512;
  std::vector<int>            state_mlp = {256};  // hidden widths of the state encoder MLP
  std::vector<ModalityConfig> modalities = {{"image", 0.0, "modality", false}, {"state", 0.37, "modality", true}};
};

// DP's TransformerForDiffusion arguments (defaults: the low-dim PushT config, pusht.md 3.5).
struct TransformerBackboneConfig {
  int   n_layer       = 8;      // decoder layers over the action tokens
  int   n_head        = 4;      // attention heads; n_emb % n_head == 0
  int   n_emb         = 256;    // token width (FFN 4 x n_emb)
  float p_drop_emb    = 0.0f;   // dropout on token + position embeddings (training only)
  float p_drop_attn   = 0.01f;  // dropout on attention weights, residuals and FFN (training only)
  bool  causal_attn   = true;   // action t sees actions <= t and condition tokens <= t + 1
  bool  time_as_cond  = true;   // diffusion step as the first condition token (DP's only PushT form)
  bool  obs_as_cond   = true;   // one condition token per obs step (DP's only PushT form)
  int   n_cond_layers = 0;      // 0: the condition MLP (PushT); > 0: encoder layers over the tokens
};

struct PolicyConfig {
  std::string          regime              = "state";  // state | image | privileged
  std::string          backbone            = "unet";   // unet | transformer
  int                  horizon             = 16;       // predicted actions per sample (Tp)
  int                  n_obs_steps         = 2;        // observation steps conditioned on (To)
  int                  n_action_steps      = 8;        // actions executed per call (Ta)
  int                  action_dim          = 2;        // PushT: target x, y (px)
  int                  obs_dim             = 20;       // low-dim state: 9 keypoints + agent (px)
  // The task input the "state" field reads (runtime::policy_task): "state" is the task's own
  // (PushT's keypoints + agent, ClothFold's key points); ClothFold's "particle_grid" is a K x K
  // subsample of the cloth (obs_dim 3 K K). Written only when not "state".
  std::string          state_input         = "state";
  int                  agent_dim           = 2;        // agent position beside the image (px); 0: images only
  ImageEncoderConfig   image;                          // image and privileged regimes
  FusionConfig         fusion;                         // privileged regime
  CondUnet1dConfig     unet;                           // global_cond_dim() wide condition
  TransformerBackboneConfig transformer;               // backbone "transformer"
  NoiseSchedulerConfig scheduler;
  std::string          sampler             = "ddpm";   // ddpm | ddim
  int                  num_inference_steps = 100;

  bool           uses_images() const { return regime != "state"; }
  int            global_cond_dim() const;   // observation features of all To steps
  int            cond_step_dim() const { return global_cond_dim() / n_obs_steps; }  // per step
  // The backbone "transformer"'s model: action tokens in/out, cond_dim = cond_step_dim().
  TransformerForDiffusionConfig transformer_model() const;
  nlohmann::json to_json() const;
  // Parses and validates (unknown keys are an error naming them; `what` names the source).
  static PolicyConfig from_json(const nlohmann::json& j, const std::string& what);
};

// The field tables JSON read/write come from (common/config.h); key names are DP's.
const config::Table<ImageEncoderConfig>&        config_table(const ImageEncoderConfig*);
const config::Table<ModalityConfig>&            config_table(const ModalityConfig*);
const config::Table<FusionConfig>&              config_table(const FusionConfig*);
const config::Table<CondUnet1dConfig>&          config_table(const CondUnet1dConfig*);
const config::Table<TransformerBackboneConfig>& config_table(const TransformerBackboneConfig*);
const config::Table<NoiseSchedulerConfig>&      config_table(const NoiseSchedulerConfig*);
const config::Table<PolicyConfig>&              config_table(const PolicyConfig*);

// Named presets: "paper" (DP's low-dim PushT U-Net: 256/512/1024, step embedding 256) and "cpu"
// (64/128/256, embedding 128: the PyTorch peer's small U-Net, sized for a 2-core machine). With
// backbone "transformer": "paper" is pusht.md 3.5 exactly for state (8,965,122 denoiser
// parameters) and DP's generic hybrid-image transformer for image/privileged (attention dropout
// 0.3; horizon and crop stay PushT's 16 and 84); "cpu" is 4 layers of width 128 (a deviation,
// sized for a 2-core machine; heads and dropout as "paper"). The files configs/pusht/<regime>_<backbone>_<name>.json
// hold them (this returns their policy section).
PolicyConfig policy_preset(const std::string& name, const std::string& regime, const std::string& backbone = "unet");

// The denoiser's graph at a fixed batch: eps_hat = backbone(noisy [B, Tp, A], t [B], cond [B, D]),
// cond step-major (D = To x F). Without `cond` given, the condition is a graph input (inference:
// the observation encoder runs once per call in its own program); training passes the encoder's
// output and sets `training`, which records the transformer's dropout, fed by `dropout_seed`
// (ops/dropout.h; invalid when the graph has no dropout).
struct DenoiserGraph {
  graph::Tensor noisy, timestep, cond, eps_hat;
  graph::Tensor dropout_seed;  // [8] training graphs of a transformer with dropout
};
DenoiserGraph build_denoiser(graph::Graph& g, const PolicyConfig& cfg, std::int64_t batch,
                             graph::Tensor cond = {}, bool training = false);

// Sampling with the U-Net backbone (models/cond_unet1d.h): the trunk on a FiLM input [B, W]
// (W = film_width(cfg.unet)), which the sampler sets at every step to the step term of that
// timestep plus the observation term of the call; `timestep` and `cond` stay invalid. The step
// terms of all num_train_timesteps come from cond_unet1d_step_film (once per policy), the
// observation terms from cond_unet1d_obs_film on the encoder's condition (once per call).
struct DenoiserTrunkGraph {
  graph::Tensor noisy, film, eps_hat;
};
bool               samples_with_film_split(const PolicyConfig& cfg);  // the U-Net backbone
DenoiserTrunkGraph build_denoiser_trunk(graph::Graph& g, const PolicyConfig& cfg, std::int64_t batch);

// The parameter-name prefix of the denoiser's parameters ("" for the U-Net, whose names are
// DP's ConditionalUnet1D keys at the root; "model" for the transformer).
std::string denoiser_prefix(const PolicyConfig& cfg);

}  // namespace loom::models
