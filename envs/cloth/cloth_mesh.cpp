#include "envs/cloth/cloth_mesh.h"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

Vec3 at(Eigen::Ref<const Eigen::VectorXd> x, std::int32_t p) { return x.segment<3>(3 * p); }

}  // namespace

ClothMesh::ClothMesh(int dimx, int dimy) : dimx_(dimx), dimy_(dimy) {
  LOOM_CHECK(dimx >= 2 && dimy >= 2, "a cloth mesh needs at least 2x2 particles, got {}x{}", dimx, dimy);
  for (int r = 0; r + 1 < dimy; ++r)
    for (int c = 0; c + 1 < dimx; ++c) {
      const std::int32_t p00 = r * dimx + c, p01 = p00 + 1, p10 = p00 + dimx, p11 = p10 + 1;
      tris_.push_back({p00, p01, p10});
      tris_.push_back({p11, p10, p01});
    }
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx; ++c) {
      const std::int32_t p = r * dimx + c;
      if (c + 1 < dimx) edges_.push_back({p, p + 1});
      if (r + 1 < dimy) edges_.push_back({p, p + dimx});
      if (c + 1 < dimx && r + 1 < dimy) edges_.push_back({p + 1, p + dimx});
    }
  stamp_.assign(tris_.size(), 0u);
  vt_start_.assign(static_cast<std::size_t>(dimx) * dimy + 1, 0);
  for (const auto& t : tris_)
    for (std::int32_t p : t) ++vt_start_[static_cast<std::size_t>(p) + 1];
  for (std::size_t p = 0; p + 1 < vt_start_.size(); ++p) vt_start_[p + 1] += vt_start_[p];
  vt_items_.resize(static_cast<std::size_t>(vt_start_.back()));
  std::vector<std::int32_t> cursor(vt_start_.begin(), vt_start_.end() - 1);
  for (std::size_t t = 0; t < tris_.size(); ++t)
    for (std::int32_t p : tris_[t]) vt_items_[static_cast<std::size_t>(cursor[static_cast<std::size_t>(p)]++)] = static_cast<std::int32_t>(t);
}

int ClothMesh::grid_distance(std::int32_t p, std::int32_t q) const {
  return std::max(std::abs(p % dimx_ - q % dimx_), std::abs(p / dimx_ - q / dimx_));
}

int ClothMesh::cell_coord(double v, int k) const {
  const double c = std::floor((v - origin_[k]) / cell_);
  return std::isfinite(c) ? std::clamp(static_cast<int>(c), 0, dim_[static_cast<std::size_t>(k)] - 1) : 0;
}

void ClothMesh::build_lookup(Eigen::Ref<const Eigen::VectorXd> x, double pad, double cell) {
  const std::size_t nt = tris_.size();
  std::vector<Vec3> lo(nt), hi(nt);
  Vec3              all_lo = Vec3::Constant(std::numeric_limits<double>::infinity()), all_hi = -all_lo;
  for (std::size_t t = 0; t < nt; ++t) {
    lo[t] = Vec3::Constant(std::numeric_limits<double>::infinity());
    hi[t] = -lo[t];
    for (std::int32_t p : tris_[t]) {
      lo[t] = lo[t].cwiseMin(at(x, p)), hi[t] = hi[t].cwiseMax(at(x, p));
    }
    lo[t].array() -= pad;
    hi[t].array() += pad;
    if (!lo[t].allFinite() || !hi[t].allFinite()) continue;  // a non-finite triangle is found nowhere
    all_lo = all_lo.cwiseMin(lo[t]), all_hi = all_hi.cwiseMax(hi[t]);
  }
  if (!(all_lo.x() <= all_hi.x())) all_lo = all_hi = Vec3::Zero();
  // as many cells as the box needs at `cell`, coarsened when a stray particle stretches the box
  cell_               = cell;
  const double max_cells = std::max(4096.0, 8.0 * static_cast<double>(nt));
  for (;;) {
    double cells = 1.0;
    for (int k = 0; k < 3; ++k) cells *= std::floor((all_hi[k] - all_lo[k]) / cell_) + 1.0;
    if (cells <= max_cells) break;
    cell_ *= 1.01 * std::cbrt(cells / max_cells);
  }
  origin_ = all_lo;
  for (int k = 0; k < 3; ++k)
    dim_[static_cast<std::size_t>(k)] = static_cast<int>(std::floor((all_hi[k] - all_lo[k]) / cell_)) + 1;
  const auto ncells = static_cast<std::size_t>(dim_[0]) * dim_[1] * dim_[2];
  cell_start_.assign(ncells + 1, 0);
  auto visit = [&](std::size_t t, auto&& fn) {
    if (!lo[t].allFinite() || !hi[t].allFinite()) return;
    const int x0 = cell_coord(lo[t].x(), 0), x1 = cell_coord(hi[t].x(), 0);
    const int y0 = cell_coord(lo[t].y(), 1), y1 = cell_coord(hi[t].y(), 1);
    const int z0 = cell_coord(lo[t].z(), 2), z1 = cell_coord(hi[t].z(), 2);
    for (int cx = x0; cx <= x1; ++cx)
      for (int cy = y0; cy <= y1; ++cy)
        for (int cz = z0; cz <= z1; ++cz) fn(static_cast<std::size_t>((cx * dim_[1] + cy) * dim_[2] + cz));
  };
  for (std::size_t t = 0; t < nt; ++t) visit(t, [&](std::size_t c) { ++cell_start_[c + 1]; });
  for (std::size_t c = 0; c < ncells; ++c) cell_start_[c + 1] += cell_start_[c];
  cell_items_.resize(static_cast<std::size_t>(cell_start_[ncells]));
  std::vector<std::int32_t> cursor(cell_start_.begin(), cell_start_.end() - 1);
  for (std::size_t t = 0; t < nt; ++t)
    visit(t, [&](std::size_t c) { cell_items_[static_cast<std::size_t>(cursor[c]++)] = static_cast<std::int32_t>(t); });
}

bool segment_hits_triangle(const Vec3& a, const Vec3& b, const Vec3& p, const Vec3& q, const Vec3& r, double eps) {
  // Moller-Trumbore on the segment a + s (b - a), s in [0, 1]
  const Vec3   d  = b - a, e1 = q - p, e2 = r - p;
  const Vec3   h  = d.cross(e2);
  const double det = e1.dot(h);
  if (std::abs(det) < 1e-18) return false;  // parallel (or degenerate): a coplanar overlap is not a crossing
  const double inv = 1.0 / det;
  const Vec3   s0  = a - p;
  const double u   = inv * s0.dot(h);
  if (u < -eps || u > 1.0 + eps) return false;
  const Vec3   qv = s0.cross(e1);
  const double v  = inv * d.dot(qv);
  if (v < -eps || u + v > 1.0 + eps) return false;
  const double s = inv * e2.dot(qv);
  return s >= 0.0 && s <= 1.0;
}

std::vector<std::array<std::int32_t, 2>> self_intersections(ClothMesh& mesh, Eigen::Ref<const Eigen::VectorXd> x) {
  const auto& tris  = mesh.triangles();
  const auto& edges = mesh.edges();
  // cells about one edge long (the answer does not depend on the width, only the time does)
  double len = 0.0;
  for (const auto& e : edges) len += (at(x, e[0]) - at(x, e[1])).norm();
  len /= static_cast<double>(edges.size());
  mesh.build_lookup(x, 0.0, std::isfinite(len) && len > 1e-6 ? len : 1.0);
  std::vector<std::array<std::int32_t, 2>> hits;
  for (std::size_t k = 0; k < edges.size(); ++k) {
    const auto& e = edges[k];
    const Vec3  a = at(x, e[0]), b = at(x, e[1]);
    mesh.for_each_triangle_near(a.cwiseMin(b), a.cwiseMax(b), [&](std::int32_t t) {
      const auto& tr = tris[static_cast<std::size_t>(t)];
      for (std::int32_t v : tr)
        if (v == e[0] || v == e[1]) return;  // adjacent: they meet at a shared particle by construction
      if (segment_hits_triangle(a, b, at(x, tr[0]), at(x, tr[1]), at(x, tr[2])))
        hits.push_back({static_cast<std::int32_t>(k), t});
    });
  }
  std::sort(hits.begin(), hits.end());
  return hits;
}

int count_self_intersections(ClothMesh& mesh, Eigen::Ref<const Eigen::VectorXd> x) {
  return static_cast<int>(self_intersections(mesh, x).size());
}

}  // namespace loom::envs::cloth
