// The geometric guarantee behind the penalty contacts: after every frame, positions and velocities
// are projected so that no particle is below the floor and no particle has passed through a
// triangle of the cloth during the frame.
//
// Why. Penalty contacts inside the implicit solve are soft next to the springs (12.5 N/m per
// particle against 1,000 N/m stretch springs at the `cpu` spacing), so tension pushes particles
// through the floor and drags a particle of one layer through a cell of the other. Stiffer
// penalties make the Newton systems harder everywhere for the rare frames that need them. Robust
// cloth simulators (Bridson et al. 2002; FleX's own position-level collision pass) instead repair
// the state after the step. Here, after every integrator step (CVODE's projection hook):
//   1. vertex-triangle pairs, the candidates found once per frame near the frame's start
//      positions: a particle that passed through a triangle (a crossing: at a root of the triple
//      product over straight-line motion from the frame's start it was inside the triangle), or
//      that is closer than `thickness` on its own side, is moved back to `thickness` on the side it
//      started the frame on; the triangle's particles take the opposite share (equal masses,
//      barycentric weights; none that the share would push below the floor), and the approaching
//      part of the relative normal velocity is removed (an inelastic impulse);
//   2. creases: two particles within `exclude` cells of each other in the rest grid (left out of
//      step 1) nearer than `crease` self distances are pushed apart to it, their approaching
//      velocity removed. A cell folded flat over its neighbour crosses it along the diagonals
//      with no particle passing through a triangle; keeping the crease open prevents most of it;
//   3. the floor: a particle below `floor_min` is lifted to it and its downward velocity removed.
// Both are repeated `iterations` times (a correction may create another); held particles never
// move (infinite mass). A state that needed no correction is left bit for bit as it was.
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "envs/cloth/cloth_mesh.h"

namespace loom::envs::cloth {

struct ProjectionConfig {
  bool   enabled    = true;
  double floor_min  = 0.0025;  // m: the lowest a free particle may be after a frame (penalty contact
                               // starts at ground_offset 0.005 and rests at 0.0046 under gravity)
  double thickness  = 0.25;    // x the model's self_distance: vertex-triangle separation restored
                               // after a frame (below the penalty's own rest separation, so the two
                               // do not fight in a laid fold)
  int    exclude    = 2;       // cells: triangles with a particle this near p in the rest grid are
                               // p's own neighbourhood (a crease), never tested against p; at least
                               // the penalty's own rest-neighbour radius, 1.5 self distances
  int    iterations = 4;       // Gauss-Seidel sweeps of the corrections
  double crease     = 0.5;     // x the model's self_distance: the least distance kept between two
                               // particles of one crease (pairs within `exclude` cells, which the
                               // vertex-triangle test leaves out); 0 = off
  bool   inside     = true;    // with CVODE: repair every internal step (its projection hook);
                               // false: repair the frame's end state and restart the solver
};

// What one projection did.
struct ProjectionStats {
  int crossings = 0;  // vertex-triangle pairs that had crossed during the frame (put back)
  int proximity = 0;  // pairs closer than the thickness on their own side (pushed apart)
  int floor     = 0;  // particles lifted to floor_min
  int crease    = 0;  // crease pairs pushed apart to the crease distance
  bool changed() const { return crossings + proximity + floor + crease > 0; }
};

class ContactProjector {
 public:
  // spacing (m): the rest grid's, for the neighbourhood in cells
  ContactProjector(int dimx, int dimy, double self_distance, double spacing, const ProjectionConfig& cfg);

  // At a frame's start (positions x_start and velocities v_start [3n], the last repaired state):
  // the candidate vertex-triangle pairs and the side of the triangle's plane each particle is on.
  // Candidates come from the frame's particle pairs (ClothModel::self_pairs(), found within a
  // margin that covers the frame's motion): particle p against every triangle of its partner q,
  // and q against p's (a particle within the thickness of a triangle's interior is that near one
  // of its corners), kept if p is within reach of the triangle, reach = thickness + 1 mm + 2
  // frame_dt (|v_p| + the triangle's fastest corner's speed).
  void begin_frame(Eigen::Ref<const Eigen::VectorXd> x_start, Eigen::Ref<const Eigen::VectorXd> v_start, double frame_dt,
                   std::span<const std::array<std::int32_t, 2>> particle_pairs);
  // Projects a state y = [x | v] (each [3n]) of the frame begun last. Particles with fixed[p] != 0
  // (held) are not moved. Returns what it corrected; nothing corrected leaves y untouched.
  ProjectionStats project(Eigen::Ref<Eigen::VectorXd> y, std::span<const std::uint8_t> fixed) const;
  std::size_t     num_pairs() const { return pairs_.size(); }

  const ProjectionConfig& config() const { return cfg_; }
  double                  thickness() const { return h_; }  // m

 private:
  ProjectionConfig cfg_;
  ClothMesh        mesh_;
  double           h_;  // m, thickness x self_distance
  int              exclude_;  // cells, cfg.exclude or the penalty's rest-neighbour radius if larger
  // this frame's: start positions, candidate pairs (particle, triangle, the side +1 / -1 of the
  // triangle's plane the particle started on)
  Eigen::VectorXd                          x_start_;
  std::vector<std::array<std::int32_t, 3>> pairs_;
  std::vector<std::array<std::int32_t, 2>> crease_pairs_;  // particle pairs within `exclude` cells
  double                                   crease_d_ = 0.0;  // m
  std::vector<Eigen::Vector3d>             normal0_;     // [triangles] unit normals at the frame's start
  std::vector<std::uint8_t>                normal0_ok_;  // [triangles] 0: degenerate, no normal
  std::vector<double>                      speed_;  // [n] m/s at the frame's start
  // begin_frame's scratch: each particle's pair partners (CSR) and the last particle that
  // visited each triangle
  std::vector<std::int32_t> partner_start_, partner_items_, partner_cursor_, stamp_;
  std::vector<double>       near_speed_, near_radius_;  // [n] over each particle's triangles
};

}  // namespace loom::envs::cloth
