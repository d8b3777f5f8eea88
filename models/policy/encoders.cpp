#include "models/policy/encoders.h"

#include "common/error.h"
#include "models/transformer/mlp.h"
#include "models/transformer/transformer_encoder.h"
#include "models/vision/resnet18_gn.h"

namespace loom::models {

graph::Tensor image_features(const graph::Scope& s, graph::Tensor image, const ImageEncoderConfig& cfg) {
  ResNet18GnConfig r;
  r.width       = cfg.width;
  r.image_h     = cfg.crop;
  r.image_w     = cfg.crop;
  r.pooling     = cfg.pool == "global_avg" ? ImagePooling::global_avg : ImagePooling::spatial_softmax;
  r.num_kp      = cfg.keypoints;
  r.feature_dim = cfg.feature_dim;  // Linear + ReLU after either pooling
  r.relu_out    = true;
  return resnet18_gn(s, image, r);  // [N, feature_dim]
}

graph::Tensor state_mlp(const graph::Scope& s, graph::Tensor x, const std::vector<int>& widths) {
  return mlp(s, x, MlpConfig{.widths = widths, .activation = Activation::relu, .activate_last = false});
}

graph::Tensor fusion_encoder(const graph::Scope& s, graph::Tensor x, const FusionConfig& cfg) {
  if (cfg.layers == 0) return x;
  const TransformerEncoderConfig t{.d_model = cfg.d_model, .heads = cfg.heads, .layers = cfg.layers,
                                   .ffn = cfg.ffn_dim, .dropout = 0.0f, .activation = Activation::gelu,
                                   .final_norm = true};
  return transformer_encoder(s, x, t);
}

}  // namespace loom::models
