// Spatial softmax keypoints (Finn et al. 2016), as robomimic 0.2.0's SpatialSoftmax computes them
// after its 1x1 keypoint conv (that conv is an ordinary conv2d; spatial_softmax_pool below adds it):
//   spatial_softmax(x, T):  x [B, K, H, W] -> [B, K*2]: for each map, p = softmax(x / T) over the
//                           H*W positions, then (sum p*pos_x, sum p*pos_y), flattened per keypoint
//                           as (x0, y0, x1, y1, ...) (robomimic's [B, K, 2] then nn.Flatten)
//   pos_x[h*W + w] = linspace(-1, 1, W)[w], pos_y[h*W + w] = linspace(-1, 1, H)[h] (np.meshgrid
//   of the two linspaces; numpy's linspace arithmetic, then rounded to float, as the buffers are)
//   spatial_softmax_backward(dy, x, a): dx_j = p_j (gx (pos_x_j - ex) + gy (pos_y_j - ey)) / T
// The temperature is fixed (learnable_temperature False); no keypoint noise (noise_std 0).
// Work items are the B*K maps; the softmax and the sums run in double: deterministic.
#pragma once

#include <vector>

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::ops {

struct SpatialSoftmaxAttrs {
  float temperature = 1.0f;
};

graph::Tensor spatial_softmax(graph::Tensor x, float temperature = 1.0f);
graph::Tensor spatial_softmax_backward(graph::Tensor dy, graph::Tensor x, const SpatialSoftmaxAttrs& a);

// robomimic's SpatialSoftmax(input_shape, num_kp, temperature): nn.Conv2d(C, num_kp, 1) as
// "nets.{weight, bias}" under s, then spatial_softmax.  x [B, C, H, W] -> [B, num_kp*2]
graph::Tensor spatial_softmax_pool(const graph::Scope& s, graph::Tensor x, int num_kp, float temperature = 1.0f);

// The buffers robomimic registers (pos_x, pos_y: [1, H*W] each), for state_dict export.
std::vector<float> spatial_softmax_pos_x(std::int64_t h, std::int64_t w);
std::vector<float> spatial_softmax_pos_y(std::int64_t h, std::int64_t w);

}  // namespace loom::ops
