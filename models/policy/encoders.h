// The networks the observation encoders are built from, behind one small interface each so the
// regimes (obs_encoder.cpp) do not depend on the zoo's config structs.
#pragma once

#include <vector>

#include "graph/graph.h"
#include "graph/scope.h"
#include "models/policy/diffusion_policy.h"

namespace loom::models {

// image [N, 3, crop, crop] in [-1, 1] -> [N, feature_dim]: DP's robomimic image encoder (ResNet-18
// with GroupNorm, spatial softmax or global average pooling, Linear, ReLU), parameters under `s`
// with DP's key names (s = "obs_encoder.obs_nets.image" gives DP's state_dict keys).
graph::Tensor image_features(const graph::Scope& s, graph::Tensor image, const ImageEncoderConfig& cfg);

// x [N, in] -> [N, widths.back()]: Linear layers with ReLU between them (none after the last).
graph::Tensor state_mlp(const graph::Scope& s, graph::Tensor x, const std::vector<int>& widths);

// tokens [B, L, d_model] -> [B, L, d_model]: the fusion block's pre-LayerNorm transformer encoder.
graph::Tensor fusion_encoder(const graph::Scope& s, graph::Tensor x, const FusionConfig& cfg);

}  // namespace loom::models
