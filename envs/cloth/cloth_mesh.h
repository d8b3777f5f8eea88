// The cloth grid as a triangle mesh (the renderer's triangulation: two triangles per cell split
// along the (row, col+1)-(row+1, col) diagonal) and the geometric queries on it: which triangles
// lie near a box (a uniform cell grid over triangle bounds) and how often the mesh crosses
// itself. Knows nothing of forces or the integrator.
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <span>
#include <vector>

namespace loom::envs::cloth {

class ClothMesh {
 public:
  ClothMesh(int dimx, int dimy);

  int dimx() const { return dimx_; }
  int dimy() const { return dimy_; }
  const std::vector<std::array<std::int32_t, 3>>& triangles() const { return tris_; }  // [2 (dimx-1)(dimy-1)]
  const std::vector<std::array<std::int32_t, 2>>& edges() const { return edges_; }     // grid + diagonal edges

  // The (at most 6) triangles that have particle p as a corner.
  std::span<const std::int32_t> triangles_of(std::int32_t p) const {
    const auto b = static_cast<std::size_t>(vt_start_[static_cast<std::size_t>(p)]);
    const auto e = static_cast<std::size_t>(vt_start_[static_cast<std::size_t>(p) + 1]);
    return {vt_items_.data() + b, e - b};
  }
  // Grid distance (in cells, Chebyshev) between particles p and q of the rest grid.
  int grid_distance(std::int32_t p, std::int32_t q) const;

  // Builds the triangle lookup for positions x [3n] with every triangle's box grown by `pad` (m).
  // Cell width `cell` (m).
  void build_lookup(Eigen::Ref<const Eigen::VectorXd> x, double pad, double cell);
  // Calls fn(triangle index) once for every triangle whose (grown) box may overlap [lo, hi]
  // (call build_lookup first).
  template <class Fn>
  void for_each_triangle_near(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, Fn&& fn) const;

 private:
  int                                      dimx_, dimy_;
  std::vector<std::array<std::int32_t, 3>> tris_;
  std::vector<std::array<std::int32_t, 2>> edges_;
  std::vector<std::int32_t>                vt_start_, vt_items_;  // particle -> its triangles (CSR)
  // lookup: cells of width cell_ over [origin_, ...), triangles binned by their boxes
  double                    cell_ = 1.0;
  Eigen::Vector3d           origin_ = Eigen::Vector3d::Zero();
  std::array<int, 3>        dim_{1, 1, 1};
  std::vector<std::int32_t> cell_start_, cell_items_;
  mutable std::vector<std::uint32_t> stamp_;  // [triangles] last query that visited each one
  mutable std::uint32_t              query_ = 0;
  int                       cell_coord(double v, int k) const;
};

// Segment [a, b] against triangle (p, q, r): true if the segment passes through the triangle's
// interior (touching an edge or a vertex within `eps` of the barycentric range counts).
bool segment_hits_triangle(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& p,
                           const Eigen::Vector3d& q, const Eigen::Vector3d& r, double eps = 0.0);

// Number of (edge, triangle) pairs of the mesh that intersect, over pairs sharing no particle:
// 0 for a cloth that never passes through itself (however it is folded or crumpled).
int count_self_intersections(ClothMesh& mesh, Eigen::Ref<const Eigen::VectorXd> x);
// The same pairs, as (edge index, triangle index), in a fixed order.
std::vector<std::array<std::int32_t, 2>> self_intersections(ClothMesh& mesh, Eigen::Ref<const Eigen::VectorXd> x);

template <class Fn>
void ClothMesh::for_each_triangle_near(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, Fn&& fn) const {
  ++query_;
  if (query_ == 0) {  // wrapped: forget every stamp
    std::fill(stamp_.begin(), stamp_.end(), 0u);
    query_ = 1;
  }
  const int x0 = cell_coord(lo.x(), 0), x1 = cell_coord(hi.x(), 0);
  const int y0 = cell_coord(lo.y(), 1), y1 = cell_coord(hi.y(), 1);
  const int z0 = cell_coord(lo.z(), 2), z1 = cell_coord(hi.z(), 2);
  for (int cx = x0; cx <= x1; ++cx)
    for (int cy = y0; cy <= y1; ++cy)
      for (int cz = z0; cz <= z1; ++cz) {
        const auto c = static_cast<std::size_t>((cx * dim_[1] + cy) * dim_[2] + cz);
        for (std::int32_t u = cell_start_[c]; u < cell_start_[c + 1]; ++u) {
          const std::int32_t t = cell_items_[static_cast<std::size_t>(u)];
          if (stamp_[static_cast<std::size_t>(t)] == query_) continue;
          stamp_[static_cast<std::size_t>(t)] = query_;
          fn(t);
        }
      }
}

}  // namespace loom::envs::cloth
