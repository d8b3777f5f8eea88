#include "models/vision/resnet18_gn.h"

#include <cmath>

#include "ops/ops.h"

namespace loom::models {

using graph::Scope;
using graph::Tensor;

namespace {

// DP's replace_bn_with_gn: GroupNorm(num_groups = C / 16, C), eps 1e-5, affine
Tensor gn(const Scope& s, Tensor x) { return ops::group_norm(s, x, static_cast<int>(x.dim(1) / 16)); }

// a trunk conv: no bias, torchvision's kaiming_normal_(mode="fan_out", nonlinearity="relu")
Tensor conv(const Scope& s, Tensor x, int out, int k, int stride, int pad) {
  return ops::conv2d(s, x, out, k, {.stride = stride, .pad = pad, .bias = false, .kaiming_fan_out = true});
}

std::int64_t halve_up(std::int64_t n) { return (n + 1) / 2; }  // 3x3/s2/p1, 7x7/s2/p3, 1x1/s2/p0 all give this

}  // namespace

ResNet18GnConfig resnet18_gn_pusht() { return {}; }

ResNet18GnConfig resnet18_gn_peer() {
  ResNet18GnConfig c;
  c.pooling     = ImagePooling::global_avg;
  c.feature_dim = 0;
  c.relu_out    = false;
  return c;
}

std::pair<std::int64_t, std::int64_t> resnet18_gn_feature_size(const ResNet18GnConfig& cfg) {
  std::int64_t h = cfg.image_h, w = cfg.image_w;
  for (int i = 0; i < 5; ++i) h = halve_up(h), w = halve_up(w);
  return {h, w};
}

std::int64_t resnet18_gn_out_dim(const ResNet18GnConfig& cfg) {
  if (cfg.feature_dim > 0) return cfg.feature_dim;
  return cfg.pooling == ImagePooling::spatial_softmax ? 2 * cfg.num_kp : 8 * cfg.width;
}

Tensor basic_block_gn(const Scope& s, Tensor x, int out, int stride) {
  auto   guard = s.enter();
  Tensor h     = ops::relu(gn(s / "bn1", conv(s / "conv1", x, out, 3, stride, 1)));  // [B, out, H/s, W/s]
  h            = gn(s / "bn2", conv(s / "conv2", h, out, 3, 1, 1));
  // torchvision adds the downsample when the stride or the width changes
  const Tensor idn = (stride != 1 || x.dim(1) != out) ? gn(s / "downsample" / 1, conv(s / "downsample" / 0, x, out, 1, stride, 0)) : x;
  Tensor       y   = ops::relu(h + idn);
  graph::check_shape(y, {x.dim(0), out, h.dim(2), h.dim(3)}, "BasicBlock output");
  return y;
}

Tensor resnet18_gn(const Scope& s, Tensor image, const ResNet18GnConfig& cfg) {
  auto          guard = s.enter();
  graph::Graph& g     = image.graph();
  if (cfg.width < 16 || cfg.width % 16 != 0) g.fail("resnet18_gn", "width {} must be a positive multiple of 16 (GroupNorm C/16)", cfg.width);
  if (!(image.shape() == graph::Shape{image.dim(0), 3, cfg.image_h, cfg.image_w}))
    g.fail("resnet18_gn", "image must be [B, 3, {}, {}], got {}", cfg.image_h, cfg.image_w, image.shape().str());
  if (cfg.pooling == ImagePooling::spatial_softmax && cfg.num_kp < 1) g.fail("resnet18_gn", "num_kp {} must be >= 1", cfg.num_kp);
  const std::int64_t b = image.dim(0);

  // trunk: robomimic's ResNet18Conv = resnet18 children[:-2] as backbone.nets.{0..7}
  const Scope bb = s / "backbone" / "nets";
  Tensor      x  = conv(bb / 0, image, cfg.width, 7, 2, 3);  // [B, w, H/2, W/2]
  x              = ops::relu(gn(bb / 1, x));
  x              = ops::max_pool2d(x, 3, 2, 1);  // [B, w, H/4, W/4]
  for (int layer = 0; layer < 4; ++layer) {
    const int out    = cfg.width << layer;  // w, 2w, 4w, 8w
    const int stride = layer == 0 ? 1 : 2;
    x                = basic_block_gn(bb / (4 + layer) / 0, x, out, stride);
    x                = basic_block_gn(bb / (4 + layer) / 1, x, out, 1);
  }
  const auto [fh, fw] = resnet18_gn_feature_size(cfg);
  graph::check_shape(x, {b, 8 * cfg.width, fh, fw}, "ResNet-18 trunk output");

  Tensor f = cfg.pooling == ImagePooling::spatial_softmax ? ops::spatial_softmax_pool(s / "pool", x, cfg.num_kp)  // [B, 2 kp]
                                                          : ops::global_avg_pool2d(x);                            // [B, 8w]
  if (cfg.feature_dim > 0) {
    f = ops::linear(s / "nets" / 3, f, cfg.feature_dim);  // [B, feature_dim]
    if (cfg.relu_out) f = ops::relu(f);
  }
  graph::check_shape(f, {b, resnet18_gn_out_dim(cfg)}, "image encoder output");
  return f;
}

std::vector<StateDictEntry> resnet18_gn_state_dict(const graph::Graph& g, const std::string& prefix, const ResNet18GnConfig& cfg) {
  const std::string p = prefix.empty() ? "" : prefix + ".";
  std::vector<StateDictEntry> backbone, pool, head;
  for (int id = 0; id < g.size(); ++id) {
    const graph::Node& n = g.node(id);
    if (!n.is_param() || n.name.rfind(p, 0) != 0) continue;
    const std::string rel = n.name.substr(p.size());
    StateDictEntry    e{n.name, n.shape, n.name, {}};
    if (rel.rfind("backbone.", 0) == 0) backbone.push_back(e);
    else if (rel.rfind("pool.", 0) == 0) pool.push_back(e);
    else if (rel.rfind("nets.3.", 0) == 0) head.push_back(e);
  }
  LOOM_CHECK(!backbone.empty(), "resnet18_gn_state_dict: the graph holds no encoder under '{}'", prefix);
  if (cfg.pooling == ImagePooling::spatial_softmax) {  // robomimic registers its buffers before the conv child
    const auto [fh, fw] = resnet18_gn_feature_size(cfg);
    pool.insert(pool.begin(), {{p + "pool.temperature", {1}, "", {1.0f}},
                               {p + "pool.pos_x", {1, fh * fw}, "", ops::spatial_softmax_pos_x(fh, fw)},
                               {p + "pool.pos_y", {1, fh * fw}, "", ops::spatial_softmax_pos_y(fh, fw)}});
  }
  std::vector<StateDictEntry> out = backbone;
  out.insert(out.end(), pool.begin(), pool.end());
  for (StateDictEntry e : backbone) {  // nets.0 is the backbone, nets.1 the pool (robomimic's VisualCore)
    e.key = p + "nets.0." + e.key.substr(p.size() + std::string("backbone.").size());
    out.push_back(e);
  }
  for (StateDictEntry e : pool) {
    e.key = p + "nets.1." + e.key.substr(p.size() + std::string("pool.").size());
    out.push_back(e);
  }
  out.insert(out.end(), head.begin(), head.end());
  return out;
}

}  // namespace loom::models
