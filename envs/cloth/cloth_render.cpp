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

// The camera's projection and rays with its basis computed once (ClothCamera's members compute it per call).
Vec3 project_with(const Basis& b, const Vec3& eye, const Vec3& p, int size) {
  const Vec3   d  = p - eye;
  const double zc = d.dot(b.fwd);
  const double nx = d.dot(b.right) / (zc * b.tan_half), ny = d.dot(b.up) / (zc * b.tan_half);
  return {0.5 * (nx + 1.0) * size, 0.5 * (1.0 - ny) * size, zc};
}

Vec3 ray_with(const Basis& b, double px, double py, int size) {
  const double nx = 2.0 * px / size - 1.0, ny = 1.0 - 2.0 * py / size;
  return b.fwd + nx * b.tan_half * b.right + ny * b.tan_half * b.up;  // fwd component 1: t = depth
}

float lambert(const Vec3& n, const Vec3& l, float ambient) {
  return ambient + (1.0f - ambient) * static_cast<float>(std::max(0.0, n.dot(l)));
}

// A triangle's flat two-sided shading: its colour (the side facing the camera) times Lambert's
// term; false for a degenerate triangle.
bool shade_triangle(const ClothRenderConfig& cfg, const Vec3& pa, const Vec3& pb, const Vec3& pc, std::array<float, 3>& rgb) {
  Vec3         nrm = (pc - pa).cross(pb - pa);  // +y on the flat rest grid
  const double len = nrm.norm();
  if (len < 1e-14) return false;
  nrm /= len;
  const bool front = nrm.dot(cfg.camera.position - (pa + pb + pc) / 3.0) >= 0.0;
  if (!front) nrm = -nrm;
  const float lit = lambert(nrm, cfg.light, cfg.ambient);
  const auto& col = front ? cfg.front : cfg.back;
  for (std::size_t k = 0; k < 3; ++k) rgb[k] = col[k] * lit;
  return true;
}

// Where the ray eye + t d (d with view-axis component 1) first meets a picker sphere (oc = eye -
// centre): the depth t, or a value <= 0 for a miss or a sphere behind the camera.
double picker_hit(const Vec3& oc, const Vec3& d, double radius) {
  const double A = d.squaredNorm(), B = 2.0 * oc.dot(d), C = oc.squaredNorm() - radius * radius;
  const double disc = B * B - 4 * A * C;
  return disc < 0 ? -1.0 : (-B - std::sqrt(disc)) / (2 * A);
}

// The picker's colour at that hit: Lambert on the sphere's normal.
void shade_picker(const ClothRenderConfig& cfg, const Vec3& oc, const Vec3& d, double t, double radius, float* rgb) {
  const float lit = lambert((oc + t * d) / radius, cfg.light, cfg.ambient);
  for (std::size_t k = 0; k < 3; ++k) rgb[k] = cfg.picker[k] * lit;
}

// The ground plane (0.1 m checker, sky above the horizon) as full x full RGB samples.
std::vector<float> floor_samples(const ClothRenderConfig& cfg, int full) {
  std::vector<float> rgb(static_cast<std::size_t>(full) * full * 3);
  const Vec3  c   = cfg.camera.position;
  const float lit = lambert(Vec3(0, 1, 0), cfg.light, cfg.ambient);
  for (int py = 0; py < full; ++py)
    for (int px = 0; px < full; ++px) {
      const Vec3 d = cfg.camera.ray(px + 0.5, py + 0.5, full);
      float*     o = &rgb[3 * (static_cast<std::size_t>(py) * full + px)];
      if (d.y() >= 0.0) {  // above the horizon (not in SoftGym's view): sky
        o[0] = 0.8f, o[1] = 0.85f, o[2] = 0.9f;
        continue;
      }
      const double t  = -c.y() / d.y();
      const Vec3   p  = c + t * d;
      const bool   a  = (static_cast<long>(std::floor(p.x() / 0.1)) + static_cast<long>(std::floor(p.z() / 0.1))) % 2 == 0;
      const auto&  fc = a ? cfg.floor_a : cfg.floor_b;
      for (int k = 0; k < 3; ++k) o[k] = fc[static_cast<std::size_t>(k)] * lit;
    }
  return rgb;
}

std::uint8_t to_byte(float v) { return static_cast<std::uint8_t>(std::clamp(std::lround(v * 255.0f), 0L, 255L)); }

}  // namespace

Vec3 ClothCamera::project(const Vec3& p, int size) const { return project_with(basis(*this), position, p, size); }

Vec3 ClothCamera::ray(double px, double py, int size) const { return ray_with(basis(*this), px, py, size); }

ClothRenderer::ClothRenderer(const ClothRenderConfig& cfg) : cfg_(cfg) {
  LOOM_CHECK(cfg.supersample >= 1 && cfg.supersample <= 16, "supersample must be in [1, 16], got {}", cfg.supersample);
  cfg_.light.normalize();
}

void ClothRenderer::ensure_floor(int size) {
  if (floor_size_ == size) return;
  const int full = size * cfg_.supersample;
  floor_size_    = size;
  floor_rgb_     = floor_samples(cfg_, full);
  floor_out_.resize(static_cast<std::size_t>(size) * size * 3);
  box_filter(floor_rgb_, full, 0, size, 0, size, size, floor_out_);
  inv_depth_.assign(static_cast<std::size_t>(full) * full, 0.0f);
  color_.assign(floor_rgb_.size(), 0.0f);
}

// Averages each ss x ss block of `samples` (full x full x 3) into the output pixels [ox0, ox1) x
// [oy0, oy1) of rgb (size x size x 3), one output row at a time (samples summed in the reference's
// order: rows, then columns).
void ClothRenderer::box_filter(std::span<const float> samples, int full, int ox0, int ox1, int oy0, int oy1, int size,
                               std::span<std::uint8_t> rgb) {
  const int   ss = cfg_.supersample, w = ox1 - ox0;
  const float inv = 1.0f / static_cast<float>(ss * ss);
  row_acc_.resize(static_cast<std::size_t>(3 * w));
  for (int oy = oy0; oy < oy1; ++oy) {
    std::fill(row_acc_.begin(), row_acc_.end(), 0.0f);
    for (int dy = 0; dy < ss; ++dy) {
      const float* row = &samples[3 * (static_cast<std::size_t>(oy * ss + dy) * full + static_cast<std::size_t>(ox0 * ss))];
      for (int i = 0; i < w; ++i)
        for (int dx = 0; dx < ss; ++dx)
          for (int k = 0; k < 3; ++k) row_acc_[static_cast<std::size_t>(3 * i + k)] += row[3 * (i * ss + dx) + k];
    }
    std::uint8_t* out = &rgb[3 * (static_cast<std::size_t>(oy) * size + ox0)];
    for (int j = 0; j < 3 * w; ++j) out[j] = to_byte(row_acc_[static_cast<std::size_t>(j)] * inv);
  }
}

// Only the screen rectangle holding the cloth and the pickers is rasterized and filtered; the rest of
// the image is the cached ground plane. Each triangle is filled row by row between its edges'
// crossings of the row, and an edge's crossing is computed from its two end points in index order,
// so the two triangles sharing an edge split every sample between them with no gap. Depth is
// compared as 1/z, which is affine in screen space.
void ClothRenderer::render(int dimx, int dimy, std::span<const double> x, std::span<const Vec3> pickers,
                           double picker_radius, int size, std::span<std::uint8_t> rgb) {
  LOOM_CHECK(size > 0 && rgb.size() == static_cast<std::size_t>(size) * size * 3,
             "render target must be [{0}, {0}, 3], got {1} bytes", size, rgb.size());
  LOOM_CHECK(x.size() == static_cast<std::size_t>(3 * dimx * dimy), "render: {}x{} grid needs {} values, got {}",
             dimx, dimy, 3 * dimx * dimy, x.size());
  const int ss = cfg_.supersample, full = size * ss;
  ensure_floor(size);
  std::copy(floor_out_.begin(), floor_out_.end(), rgb.begin());

  // Project; [lo_x, hi_x] x [lo_y, hi_y]: the samples that anything drawn can touch.
  const std::size_t n   = static_cast<std::size_t>(dimx) * dimy;
  const Basis       cam = basis(cfg_.camera);
  const Vec3&       eye = cfg_.camera.position;
  proj_.resize(n);
  double lo_x = std::numeric_limits<double>::infinity(), lo_y = lo_x, hi_x = -lo_x, hi_y = -lo_x;
  for (std::size_t p = 0; p < n; ++p) {
    proj_[p] = project_with(cam, eye, Vec3(x[3 * p], x[3 * p + 1], x[3 * p + 2]), full);
    if (proj_[p].z() <= 0) continue;
    lo_x = std::min(lo_x, proj_[p].x()), hi_x = std::max(hi_x, proj_[p].x());
    lo_y = std::min(lo_y, proj_[p].y()), hi_y = std::max(hi_y, proj_[p].y());
  }
  picker_rect_.resize(pickers.size());
  for (std::size_t i = 0; i < pickers.size(); ++i) {
    const Vec3 cp = project_with(cam, eye, pickers[i], full);
    Rect&      r  = picker_rect_[i];
    r             = {0, -1, 0, -1};  // empty
    if (cp.z() <= picker_radius) continue;
    const double rpx = 1.3 * picker_radius / (cp.z() * cam.tan_half) * 0.5 * full;
    auto         at  = [&](double v) { return static_cast<int>(std::clamp(v, -1.0, static_cast<double>(full))); };
    r = {std::max(0, at(cp.x() - rpx)), std::min(full - 1, at(cp.x() + rpx)), std::max(0, at(cp.y() - rpx)),
         std::min(full - 1, at(cp.y() + rpx))};
    if (r.x0 > r.x1 || r.y0 > r.y1) continue;
    lo_x = std::min(lo_x, double(r.x0)), hi_x = std::max(hi_x, double(r.x1));
    lo_y = std::min(lo_y, double(r.y0)), hi_y = std::max(hi_y, double(r.y1));
  }
  if (!(lo_x <= hi_x && lo_y <= hi_y) || hi_x < 0 || hi_y < 0 || lo_x >= full || lo_y >= full) return;  // nothing in view
  auto block = [&](double v) { return static_cast<int>(std::floor(std::clamp(v, 0.0, full - 1.0))) / ss; };
  const int ox0 = block(lo_x), ox1 = block(hi_x) + 1, oy0 = block(lo_y), oy1 = block(hi_y) + 1;  // output pixels
  const int X0 = ox0 * ss, X1 = ox1 * ss - 1, Y0 = oy0 * ss, Y1 = oy1 * ss - 1;  // inclusive samples
  for (int py = Y0; py <= Y1; ++py) {
    const std::size_t u = static_cast<std::size_t>(py) * full + static_cast<std::size_t>(X0);
    std::copy_n(&floor_rgb_[3 * u], 3 * (X1 - X0 + 1), &color_[3 * u]);
    std::fill_n(&inv_depth_[u], X1 - X0 + 1, 0.0f);  // the floor is behind everything
  }

  auto pos = [&](std::size_t p) { return Vec3(x[3 * p], x[3 * p + 1], x[3 * p + 2]); };
  auto tri = [&](std::size_t ia, std::size_t ib, std::size_t ic) {
    const Vec3 &a = proj_[ia], &b = proj_[ib], &c = proj_[ic];
    if (a.z() <= 0 || b.z() <= 0 || c.z() <= 0) return;
    std::array<float, 3> rgb_tri{};
    if (!shade_triangle(cfg_, pos(ia), pos(ib), pos(ic), rgb_tri)) return;
    const double area = (b.x() - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (b.y() - a.y());
    if (std::abs(area) < 1e-12) return;
    const float cr = rgb_tri[0], cg = rgb_tri[1], cb = rgb_tri[2];
    // 1/z = iz_a + dzx (sx - a.x) + dzy (sy - a.y)
    const double iza = 1.0 / a.z(), dzb = 1.0 / b.z() - iza, dzc = 1.0 / c.z() - iza;
    const double dzx = (dzb * (c.y() - a.y()) - dzc * (b.y() - a.y())) / area;
    const double dzy = (dzc * (b.x() - a.x()) - dzb * (c.x() - a.x())) / area;
    // Edges in index order (u < v) with the side of the third vertex.
    struct Edge { const Vec3 *u, *v; double side; };
    auto edge = [&](std::size_t i, std::size_t j, const Vec3& opposite) {
      const Vec3 *u = &proj_[std::min(i, j)], *v = &proj_[std::max(i, j)];
      const double e = (v->x() - u->x()) * (opposite.y() - u->y()) - (v->y() - u->y()) * (opposite.x() - u->x());
      return Edge{u, v, e > 0 ? 1.0 : (e < 0 ? -1.0 : 0.0)};
    };
    const std::array<Edge, 3> edges{edge(ia, ib, c), edge(ib, ic, a), edge(ic, ia, b)};
    for (const Edge& e : edges)
      if (e.side == 0.0) return;
    const double min_y = std::min({a.y(), b.y(), c.y()}), max_y = std::max({a.y(), b.y(), c.y()});
    const double min_x = std::min({a.x(), b.x(), c.x()}), max_x = std::max({a.x(), b.x(), c.x()});
    const int    y0 = std::max(Y0, static_cast<int>(std::ceil(min_y - 0.5)));
    const int    y1 = std::min(Y1, static_cast<int>(std::floor(max_y - 0.5)));
    for (int py = y0; py <= y1; ++py) {
      const double sy = py + 0.5;
      double       xl = min_x, xr = max_x;
      bool         empty = false;
      for (const Edge& e : edges) {
        const double ex = e.v->x() - e.u->x(), ey = e.v->y() - e.u->y();
        if (ey == 0.0) {  // horizontal edge: the row is wholly inside or outside it
          empty |= e.side * ex * (sy - e.u->y()) < 0.0;
          continue;
        }
        const double cross = e.u->x() + ex * (sy - e.u->y()) / ey;
        if (e.side * ey > 0.0) xr = std::min(xr, cross);
        else xl = std::max(xl, cross);
      }
      if (empty) continue;
      const int px0 = std::max(X0, static_cast<int>(std::ceil(xl - 0.5)));
      const int px1 = std::min(X1, static_cast<int>(std::floor(xr - 0.5)));
      if (px0 > px1) continue;
      const std::size_t row = static_cast<std::size_t>(py) * full;
      const float iz0 = static_cast<float>(iza + dzx * (px0 + 0.5 - a.x()) + dzy * (sy - a.y()));
      const float step = static_cast<float>(dzx);
      for (int px = px0; px <= px1; ++px) {
        const float       iz = iz0 + step * static_cast<float>(px - px0);
        const std::size_t u  = row + static_cast<std::size_t>(px);
        if (iz <= inv_depth_[u]) continue;
        inv_depth_[u] = iz;
        color_[3 * u] = cr, color_[3 * u + 1] = cg, color_[3 * u + 2] = cb;
      }
    }
  };
  for (int r = 0; r + 1 < dimy; ++r)
    for (int c = 0; c + 1 < dimx; ++c) {
      const auto p00 = static_cast<std::size_t>(r * dimx + c), p01 = p00 + 1, p10 = p00 + dimx, p11 = p10 + 1;
      tri(p00, p01, p10);  // (col+1 = b, row+1 = c): normal +y when flat
      tri(p11, p10, p01);
    }

  // Picker spheres: ray casts inside each sphere's screen bounding box (depth along the view axis).
  for (std::size_t i = 0; i < pickers.size(); ++i) {
    const Vec3& s  = pickers[i];
    const Rect& r  = picker_rect_[i];
    const Vec3  oc = eye - s;
    for (int py = r.y0; py <= r.y1; ++py)
      for (int px = r.x0; px <= r.x1; ++px) {
        const Vec3   d = ray_with(cam, px + 0.5, py + 0.5, full);
        const double t = picker_hit(oc, d, picker_radius);
        const auto   u = static_cast<std::size_t>(py) * full + px;
        if (t <= 0 || static_cast<float>(1.0 / t) <= inv_depth_[u]) continue;
        inv_depth_[u] = static_cast<float>(1.0 / t);
        shade_picker(cfg_, oc, d, t, picker_radius, &color_[3 * u]);
      }
  }
  box_filter(color_, full, ox0, ox1, oy0, oy1, size, rgb);
}

void render_reference(const ClothRenderConfig& config, int dimx, int dimy, std::span<const double> x,
                      std::span<const Vec3> pickers, double picker_radius, int size, std::span<std::uint8_t> rgb) {
  ClothRenderConfig cfg = config;
  cfg.light.normalize();
  LOOM_CHECK(cfg.supersample >= 1 && cfg.supersample <= 16, "supersample must be in [1, 16], got {}", cfg.supersample);
  LOOM_CHECK(size > 0 && rgb.size() == static_cast<std::size_t>(size) * size * 3,
             "render target must be [{0}, {0}, 3], got {1} bytes", size, rgb.size());
  LOOM_CHECK(x.size() == static_cast<std::size_t>(3 * dimx * dimy), "render: {}x{} grid needs {} values, got {}",
             dimx, dimy, 3 * dimx * dimy, x.size());
  const int ss = cfg.supersample, full = size * ss;
  std::vector<float> color = floor_samples(cfg, full);
  std::vector<float> depth(static_cast<std::size_t>(full) * full, std::numeric_limits<float>::infinity());  // floor below all
  const std::size_t n = static_cast<std::size_t>(dimx) * dimy;
  std::vector<Vec3>  proj(n);
  for (std::size_t p = 0; p < n; ++p) proj[p] = cfg.camera.project(Vec3(x[3 * p], x[3 * p + 1], x[3 * p + 2]), full);
  auto pos = [&](std::size_t p) { return Vec3(x[3 * p], x[3 * p + 1], x[3 * p + 2]); };

  // One triangle: flat two-sided shading, perspective-correct depth (1/z interpolated).
  auto tri = [&](std::size_t ia, std::size_t ib, std::size_t ic) {
    const Vec3 &a = proj[ia], &b = proj[ib], &c = proj[ic];
    if (a.z() <= 0 || b.z() <= 0 || c.z() <= 0) return;
    std::array<float, 3> shade{};
    if (!shade_triangle(cfg, pos(ia), pos(ib), pos(ic), shade)) return;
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
        if (z >= depth[u]) continue;
        depth[u] = z;
        for (int k = 0; k < 3; ++k) color[3 * u + k] = shade[static_cast<std::size_t>(k)];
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
    const Vec3 cp = cfg.camera.project(s, full);
    if (cp.z() <= picker_radius) continue;
    const double rpx = 1.3 * picker_radius / (cp.z() * basis(cfg.camera).tan_half) * 0.5 * full;
    const int x0 = std::max(0, static_cast<int>(cp.x() - rpx)), x1 = std::min(full - 1, static_cast<int>(cp.x() + rpx));
    const int y0 = std::max(0, static_cast<int>(cp.y() - rpx)), y1 = std::min(full - 1, static_cast<int>(cp.y() + rpx));
    const Vec3 oc = cfg.camera.position - s;
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const Vec3   d = cfg.camera.ray(px + 0.5, py + 0.5, full);
        const double t = picker_hit(oc, d, picker_radius);
        const auto   u = static_cast<std::size_t>(py) * full + px;
        if (t <= 0 || t >= depth[u]) continue;
        depth[u] = static_cast<float>(t);
        shade_picker(cfg, oc, d, t, picker_radius, &color[3 * u]);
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
            acc += color[3 * (static_cast<std::size_t>(oy * ss + dy) * full + static_cast<std::size_t>(ox * ss + dx)) + k];
        rgb[3 * (static_cast<std::size_t>(oy) * size + ox) + k] =
            static_cast<std::uint8_t>(std::clamp(std::lround(acc * inv * 255.0f), 0L, 255L));
      }
}

}  // namespace loom::envs::cloth
