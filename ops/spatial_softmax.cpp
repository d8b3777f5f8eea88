#include "ops/spatial_softmax.h"

#include <cmath>

#include "ops/conv2d.h"
#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

// np.linspace(-1, 1, n)[i]: start + i * step with step = 2 / (n - 1), the last point exactly 1
double linspace(std::int64_t i, std::int64_t n) {
  if (n == 1) return -1.0;
  if (i == n - 1) return 1.0;
  return -1.0 + static_cast<double>(i) * (2.0 / static_cast<double>(n - 1));
}

struct Geo {
  std::int64_t maps, h, w;
  std::int64_t n() const { return h * w; }
};
Geo geo(const Shape& x) { return {x[0] * x[1], x[2], x[3]}; }

// the float buffers, as robomimic's .float() rounds them
float pos_x(const Geo& g, std::int64_t j) { return static_cast<float>(linspace(j % g.w, g.w)); }
float pos_y(const Geo& g, std::int64_t j) { return static_cast<float>(linspace(j / g.w, g.h)); }

// p [H*W] = softmax(x / T) in double; returns (ex, ey)
std::pair<double, double> softmax_map(double* p, const float* x, const Geo& g, float t) {
  const std::int64_t n = g.n();
  double             m = -INFINITY;
  for (std::int64_t j = 0; j < n; ++j) m = std::max(m, static_cast<double>(x[j] / t));
  double z = 0.0;
  for (std::int64_t j = 0; j < n; ++j) z += p[j] = std::exp(static_cast<double>(x[j] / t) - m);
  double ex = 0.0, ey = 0.0;
  for (std::int64_t j = 0; j < n; ++j) {
    p[j] /= z;
    ex += p[j] * pos_x(g, j);
    ey += p[j] * pos_y(g, j);
  }
  return {ex, ey};
}

void forward_map(float* y, const float* x, double* p, const Geo& g, float t) {
  const auto [ex, ey] = softmax_map(p, x, g, t);
  y[0]                = static_cast<float>(ex);
  y[1]                = static_cast<float>(ey);
}

void backward_map(float* dx, const float* dy, const float* x, double* p, const Geo& g, float t) {
  const auto [ex, ey] = softmax_map(p, x, g, t);
  for (std::int64_t j = 0; j < g.n(); ++j)
    dx[j] = static_cast<float>(p[j] * (dy[0] * (pos_x(g, j) - ex) + dy[1] * (pos_y(g, j) - ey)) / t);
}

void spatial_softmax_ref(const KernelCtx& c) {
  const Geo           g = geo(in_shape(c, 0));
  const float         t = c.node.attr<SpatialSoftmaxAttrs>().temperature;
  std::vector<double> p(static_cast<std::size_t>(g.n()));
  for (std::int64_t m = 0; m < g.maps; ++m) forward_map(c.out + 2 * m, in(c, 0) + m * g.n(), p.data(), g, t);
}

// the softmax weights live in per-worker scratch (as doubles: two floats each)
void spatial_softmax_fast(const KernelCtx& c) {
  const Geo   g = geo(in_shape(c, 0));
  const float t = c.node.attr<SpatialSoftmaxAttrs>().temperature;
  c.par.for_range(g.maps, grain_for(g.n()), [&](std::int64_t lo, std::int64_t hi, int worker) {
    double* p = reinterpret_cast<double*>(c.scratch + worker * c.scratch_floats);
    for (std::int64_t m = lo; m < hi; ++m) forward_map(c.out + 2 * m, in(c, 0) + m * g.n(), p, g, t);
  });
}

// per worker: H*W doubles, plus one float so an odd float offset can be rounded up to 8 bytes
std::int64_t spatial_softmax_scratch(const graph::Graph& gr, const graph::Node& n) {
  const Shape& x = gr.node(n.inputs.back()).shape;
  return 2 * x[2] * x[3] + 2;
}

void spatial_softmax_rule(graph::BackwardCtx& c) {
  c.set(0, spatial_softmax_backward(c.dy, c.input(0), c.node().attr<SpatialSoftmaxAttrs>()));
}

void spatial_softmax_backward_ref(const KernelCtx& c) {
  const Geo           g = geo(in_shape(c, 1));
  const float         t = c.node.attr<SpatialSoftmaxAttrs>().temperature;
  std::vector<double> p(static_cast<std::size_t>(g.n()));
  for (std::int64_t m = 0; m < g.maps; ++m) backward_map(c.out + m * g.n(), in(c, 0) + 2 * m, in(c, 1) + m * g.n(), p.data(), g, t);
}

void spatial_softmax_backward_fast(const KernelCtx& c) {
  const Geo   g = geo(in_shape(c, 1));
  const float t = c.node.attr<SpatialSoftmaxAttrs>().temperature;
  c.par.for_range(g.maps, grain_for(g.n()), [&](std::int64_t lo, std::int64_t hi, int worker) {
    double* p = reinterpret_cast<double*>(c.scratch + worker * c.scratch_floats);
    for (std::int64_t m = lo; m < hi; ++m) backward_map(c.out + m * g.n(), in(c, 0) + 2 * m, in(c, 1) + m * g.n(), p, g, t);
  });
}

}  // namespace

Tensor spatial_softmax(Tensor x, float temperature) {
  graph::Graph& g = x.graph();
  if (x.rank() != 4) g.fail("spatial_softmax", "input must be keypoint maps [B, K, H, W], got {}", x.shape().str());
  if (!(temperature > 0.0f)) g.fail("spatial_softmax", "temperature {} must be > 0", temperature);
  return g.add_node(&spatial_softmax_op, {x}, {x.dim(0), x.dim(1) * 2}, SpatialSoftmaxAttrs{temperature});
}

Tensor spatial_softmax_backward(Tensor dy, Tensor x, const SpatialSoftmaxAttrs& a) {
  graph::Graph& g = dy.graph();
  if (x.rank() != 4 || !(dy.shape() == graph::Shape{x.dim(0), x.dim(1) * 2}))
    g.fail("spatial_softmax_backward", "dy {} does not match maps {}", dy.shape().str(), x.shape().str());
  return g.add_node(&spatial_softmax_backward_op, {dy, x}, x.shape(), a);
}

Tensor spatial_softmax_pool(const graph::Scope& s, Tensor x, int num_kp, float temperature) {
  auto         guard = s.enter();
  const Tensor maps  = conv2d(s / "nets", x, num_kp, 1, {.pad = 0});  // [B, num_kp, H, W]
  return spatial_softmax(maps, temperature);                          // [B, num_kp * 2]
}

std::vector<float> spatial_softmax_pos_x(std::int64_t h, std::int64_t w) {
  std::vector<float> v(static_cast<std::size_t>(h * w));
  for (std::int64_t j = 0; j < h * w; ++j) v[static_cast<std::size_t>(j)] = pos_x({1, h, w}, j);
  return v;
}
std::vector<float> spatial_softmax_pos_y(std::int64_t h, std::int64_t w) {
  std::vector<float> v(static_cast<std::size_t>(h * w));
  for (std::int64_t j = 0; j < h * w; ++j) v[static_cast<std::size_t>(j)] = pos_y({1, h, w}, j);
  return v;
}

const graph::OpDef spatial_softmax_op          = {"spatial_softmax", spatial_softmax_ref, spatial_softmax_fast,
                                                  spatial_softmax_rule, spatial_softmax_scratch};
const graph::OpDef spatial_softmax_backward_op = {"spatial_softmax_backward", spatial_softmax_backward_ref,
                                                  spatial_softmax_backward_fast, nullptr, spatial_softmax_scratch};

}  // namespace loom::ops
