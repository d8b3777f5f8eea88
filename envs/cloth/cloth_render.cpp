#include "envs/cloth/cloth_render.h"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

struct Basis {
  Vec3   right, up, fwd;
  double tan_half;
};

// FleX's camera looks along its -z; pitch rotates it about +x (negative: looking down).
Basis basis(const ClothCamera& c) {
  const double th = c.pitch_deg * std::numbers::pi / 180.0;
  return {Vec3(1, 0, 0), Vec3(0, std::cos(th), std::sin(th)), Vec3(0, std::sin(th), -std::cos(th)),
          std::tan(0.5 * c.fov_deg * std::numbers::pi / 180.0)};
}

float lambert(const Vec3& n, const Vec3& l, float ambient) {
  return ambient + (1.0f - ambient) * static_cast<float>(std::max(0.0, n.dot(l)));
}

}  // namespace

Vec3 ClothCamera::project(const Vec3& p, int size) const {
  const Basis  b  = basis(*this);
  const Vec3   d  = p - position;
  const double zc = d.dot(b.fwd);
  const double nx = d.dot(b.right) / (zc * b.tan_half), ny = d.dot(b.up) / (zc * b.tan_half);
  return {0.5 * (nx + 1.0) * size, 0.5 * (1.0 - ny) * size, zc};
}

Vec3 ClothCamera::ray(double px, double py, int size) const {
  const Basis  b  = basis(*this);
  const double nx = 2.0 * px / size - 1.0, ny = 1.0 - 2.0 * py / size;
  return b.fwd + nx * b.tan_half * b.right + ny * b.tan_half * b.up;  // fwd component 1: t = depth
}

ClothRenderer::ClothRenderer(const ClothRenderConfig& cfg) : cfg_(cfg) {
  LOOM_CHECK(cfg.supersample >= 1 && cfg.supersample <= 16, "supersample must be in [1, 16], got {}", cfg.supersample);
  cfg_.light.normalize();
}

void ClothRenderer::ensure_floor(int full) {
  if (floor_size_ == full) return;
  floor_size_ = full;
  floor_rgb_.assign(static_cast<std::size_t>(full) * full * 3, 0.0f);
  depth_.assign(static_cast<std::size_t>(full) * full, 0.0f);
  color_.assign(floor_rgb_.size(), 0.0f);
  const Vec3  c   = cfg_.camera.position;
  const float lit = lambert(Vec3(0, 1, 0), cfg_.light, cfg_.ambient);
  for (int py = 0; py < full; ++py)
    for (int px = 0; px < full; ++px) {
      const Vec3  d  = cfg_.camera.ray(px + 0.5, py + 0.5, full);
      const auto  u  = static_cast<std::size_t>(py) * full + px;
      float*      o  = &floor_rgb_[3 * u];
      if (d.y() >= 0.0) {  // above the horizon (not in SoftGym's view): sky
        o[0] = 0.8f, o[1] = 0.85f, o[2] = 0.9f;
        continue;
      }
      const double t  = -c.y() / d.y();
      const Vec3   p  = c + t * d;
      const bool   a  = (static_cast<long>(std::floor(p.x() / 0.1)) + static_cast<long>(std::floor(p.z() / 0.1))) % 2 == 0;
      const auto&  fc = a ? cfg_.floor_a : cfg_.floor_b;
      for (int k = 0; k < 3; ++k) o[k] = fc[static_cast<std::size_t>(k)] * lit;
    }
}

void ClothRenderer::render(int dimx, int dimy, std::span<const double> x, std::span<const Vec3> pickers,
                           double picker_radius, int size, std::span<std::uint8_t> rgb) {
  LOOM_CHECK(size > 0 && rgb.size() == static_cast<std::size_t>(size) * size * 3,
             "render target must be [{0}, {0}, 3], got {1} bytes", size, rgb.size());
  LOOM_CHECK(x.size() == static_cast<std::size_t>(3 * dimx * dimy), "render: {}x{} grid needs {} values, got {}",
             dimx, dimy, 3 * dimx * dimy, x.size());
  const int ss = cfg_.supersample, full = size * ss;
  ensure_floor(full);
  std::copy(floor_rgb_.begin(), floor_rgb_.end(), color_.begin());
  std::fill(depth_.begin(), depth_.end(), std::numeric_limits<float>::infinity());  // floor drawn below all

  const std::size_t n = static_cast<std::size_t>(dimx) * dimy;
  proj_.resize(n);
  for (std::size_t p = 0; p < n; ++p) proj_[p] = cfg_.camera.project(Vec3(x[3 * p], x[3 * p + 1], x[3 * p + 2]), full);
  auto pos = [&](std::size_t p) { return Vec3(x[3 * p], x[3 * p + 1], x[3 * p + 2]); };

  // One triangle: flat two-sided shading, perspective-correct depth (1/z interpolated).
  auto tri = [&](std::size_t ia, std::size_t ib, std::size_t ic) {
    const Vec3 &a = proj_[ia], &b = proj_[ib], &c = proj_[ic];
    if (a.z() <= 0 || b.z() <= 0 || c.z() <= 0) return;
    Vec3       nrm  = (pos(ic) - pos(ia)).cross(pos(ib) - pos(ia));  // +y on the flat rest grid
    const double len = nrm.norm();
    if (len < 1e-14) return;
    nrm /= len;
    const Vec3  centroid = (pos(ia) + pos(ib) + pos(ic)) / 3.0;
    const bool  front    = nrm.dot(cfg_.camera.position - centroid) >= 0.0;
    if (!front) nrm = -nrm;
    const float lit = lambert(nrm, cfg_.light, cfg_.ambient);
    const auto& col = front ? cfg_.front : cfg_.back;
    const double area = (b.x() - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (b.y() - a.y());
    if (std::abs(area) < 1e-12) return;
    const int x0 = std::max(0, static_cast<int>(std::floor(std::min({a.x(), b.x(), c.x()}))));
    const int x1 = std::min(full - 1, static_cast<int>(std::ceil(std::max({a.x(), b.x(), c.x()}))));
    const int y0 = std::max(0, static_cast<int>(std::floor(std::min({a.y(), b.y(), c.y()}))));
    const int y1 = std::min(full - 1, static_cast<int>(std::ceil(std::max({a.y(), b.y(), c.y()}))));
    const double ia_z = 1.0 / a.z(), ib_z = 1.0 / b.z(), ic_z = 1.0 / c.z();
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const double sx = px + 0.5, sy = py + 0.5;
        const double w0 = ((b.x() - sx) * (c.y() - sy) - (c.x() - sx) * (b.y() - sy)) / area;
        const double w1 = ((c.x() - sx) * (a.y() - sy) - (a.x() - sx) * (c.y() - sy)) / area;
        const double w2 = 1.0 - w0 - w1;
        if (w0 < 0 || w1 < 0 || w2 < 0) continue;
        const auto  u = static_cast<std::size_t>(py) * full + px;
        const float z = static_cast<float>(1.0 / (w0 * ia_z + w1 * ib_z + w2 * ic_z));
        if (z >= depth_[u]) continue;
        depth_[u] = z;
        for (int k = 0; k < 3; ++k) color_[3 * u + k] = col[static_cast<std::size_t>(k)] * lit;
      }
  };
  for (int r = 0; r + 1 < dimy; ++r)
    for (int c = 0; c + 1 < dimx; ++c) {
      const auto p00 = static_cast<std::size_t>(r * dimx + c), p01 = p00 + 1, p10 = p00 + dimx, p11 = p10 + 1;
      tri(p00, p01, p10);  // (col+1 = b, row+1 = c): normal +y when flat
      tri(p11, p10, p01);
    }

  // Picker spheres: ray casts inside each sphere's screen bounding box.
  for (const Vec3& s : pickers) {
    const Vec3 cp = cfg_.camera.project(s, full);
    if (cp.z() <= picker_radius) continue;
    const double rpx = 1.3 * picker_radius / (cp.z() * basis(cfg_.camera).tan_half) * 0.5 * full;
    const int x0 = std::max(0, static_cast<int>(cp.x() - rpx)), x1 = std::min(full - 1, static_cast<int>(cp.x() + rpx));
    const int y0 = std::max(0, static_cast<int>(cp.y() - rpx)), y1 = std::min(full - 1, static_cast<int>(cp.y() + rpx));
    const Vec3 oc = cfg_.camera.position - s;
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const Vec3   d  = cfg_.camera.ray(px + 0.5, py + 0.5, full);
        const double A = d.squaredNorm(), B = 2.0 * oc.dot(d), C = oc.squaredNorm() - picker_radius * picker_radius;
        const double disc = B * B - 4 * A * C;
        if (disc < 0) continue;
        const double t = (-B - std::sqrt(disc)) / (2 * A);
        const auto   u = static_cast<std::size_t>(py) * full + px;
        if (t <= 0 || t >= depth_[u]) continue;
        depth_[u]      = static_cast<float>(t);
        const Vec3 nrm = (oc + t * d) / picker_radius;
        const float lit = lambert(nrm, cfg_.light, cfg_.ambient);
        for (int k = 0; k < 3; ++k) color_[3 * u + k] = cfg_.picker[static_cast<std::size_t>(k)] * lit;
      }
  }

  // Box filter down to the output size.
  const float inv = 1.0f / static_cast<float>(ss * ss);
  for (int oy = 0; oy < size; ++oy)
    for (int ox = 0; ox < size; ++ox)
      for (int k = 0; k < 3; ++k) {
        float acc = 0.0f;
        for (int dy = 0; dy < ss; ++dy)
          for (int dx = 0; dx < ss; ++dx)
            acc += color_[3 * (static_cast<std::size_t>(oy * ss + dy) * full + static_cast<std::size_t>(ox * ss + dx)) + k];
        rgb[3 * (static_cast<std::size_t>(oy) * size + ox) + k] =
            static_cast<std::uint8_t>(std::clamp(std::lround(acc * inv * 255.0f), 0L, 255L));
      }
}

}  // namespace loom::envs::cloth
