// Diffusion Policy's image encoder for PushT (pusht.md 3.3; robomimic 0.2.0 VisualCore as DP
// builds it): torchvision ResNet-18 without avgpool and fc, every BatchNorm replaced by
// GroupNorm(C/16), then SpatialSoftmax(32 keypoints) -> Flatten -> Linear(64, 64) -> ReLU (the
// ReLU is robomimic's ObservationEncoder activation). Parameter names are DP's state_dict keys
// under the given scope (normally "obs_nets.image"; ../shared/reference/dp_keys/vision_encoder.txt):
//   backbone.nets.0        conv1 7x7/s2/p3, no bias        [B, w, H/2, W/2]
//   backbone.nets.1, .2    GroupNorm(w/16), ReLU
//   backbone.nets.3        MaxPool 3/s2/p1                  [B, w, H/4, W/4]
//   backbone.nets.4 .. 7   layer1..4: two BasicBlocks each (conv1/bn1/conv2/bn2, 3x3 no bias;
//                          0.downsample.{0: 1x1/s2 conv, 1: GroupNorm} in layer2..4)
//                          -> [B, 8w, H/32, W/32] (sizes round up: 84 -> 42 -> 21 -> 11 -> 6 -> 3)
//   pool.nets              1x1 conv 8w -> num_kp, then spatial softmax -> [B, 2 num_kp]
//   nets.3                 Linear(2 num_kp, feature_dim)
// DP's checkpoints also hold nets.0.* (= backbone.*), nets.1.* (= pool.*) and the pool's buffers
// temperature / pos_x / pos_y: resnet18_gn_state_dict() lists them for export and import.
//
// Inits are torchvision's and PyTorch's defaults: convs of the trunk kaiming_normal_(fan_out,
// relu), GroupNorm 1 / 0, keypoint conv and Linear U(+-1/sqrt(fan_in)).
#pragma once

#include <string>
#include <vector>

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::models {

enum class ImagePooling { spatial_softmax, global_avg };

struct ResNet18GnConfig {
  int          width       = 64;  // base channels (64: torchvision); a multiple of 16 (GroupNorm C/16)
  int          image_h     = 84;  // input crop size, pixels (any size; DP crops 96x96 frames to 84x84)
  int          image_w     = 84;
  ImagePooling pooling     = ImagePooling::spatial_softmax;
  int          num_kp      = 32;  // spatial-softmax keypoints (pooled features 2 num_kp)
  int          feature_dim = 64;  // Linear(pooled, feature_dim) as nets.3; 0 = no Linear, no ReLU
  bool         relu_out    = true;  // the ObservationEncoder's ReLU after the Linear
};

ResNet18GnConfig resnet18_gn_pusht();  // DP's PushT encoder: 11,197,088 parameters
// The PyTorch peer's encoder (../shared/peers/torch/dp_bench.py): global average pooling to 8w,
// no Linear, no ReLU.
ResNet18GnConfig resnet18_gn_peer();

// Feature-map size after the trunk (each of the 5 stride-2 stages rounds up): {h, w}.
std::pair<std::int64_t, std::int64_t> resnet18_gn_feature_size(const ResNet18GnConfig& cfg);
// Output features per image: feature_dim, or the pooled size without a Linear.
std::int64_t resnet18_gn_out_dim(const ResNet18GnConfig& cfg);

// torchvision BasicBlock with GroupNorm.  x [B, Ci, H, W] -> [B, out, H/stride, W/stride]
graph::Tensor basic_block_gn(const graph::Scope& s, graph::Tensor x, int out, int stride);

// image [B, 3, image_h, image_w] (normalised to [-1, 1] by the caller) -> [B, out_dim]
graph::Tensor resnet18_gn(const graph::Scope& s, graph::Tensor image, const ResNet18GnConfig& cfg);

// One entry of DP's state_dict for this encoder: `key` (scope + DP name), its shape, and either
// the loom parameter holding it (`param`, the full name) or, for a buffer, its values.
struct StateDictEntry {
  std::string        key;
  graph::Shape       shape;
  std::string        param;   // empty for buffers
  std::vector<float> buffer;  // buffers only
};
// Every entry in state_dict order (132 for DP's PushT encoder): the parameters under their own
// names, the pool's buffers, then the nets.0 / nets.1 aliases of backbone / pool, then nets.3.
// `g` must hold the encoder built under `prefix`.
std::vector<StateDictEntry> resnet18_gn_state_dict(const graph::Graph& g, const std::string& prefix,
                                                   const ResNet18GnConfig& cfg);

}  // namespace loom::models
