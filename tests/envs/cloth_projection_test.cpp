// The cloth's contact guarantees (envs/cloth/cloth_projection.h): the mesh self-intersection
// count, the projection putting back a particle that passed through the other layer of a fold and
// lifting particles to the floor, and the env keeping a fold pressed and dragged by a picker
// uncrossed and above the floor. Each env check is run with the projection off as well, to show
// the check can fail.
#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>

#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_mesh.h"
#include "envs/cloth/cloth_model.h"
#include "envs/cloth/cloth_projection.h"
#include "runtime/env_pool.h"

namespace loom::envs::cloth {
namespace {

constexpr double kSpacing = 0.025;  // m, the cpu preset's

// A laid fold: rows [0, dimy/2) flat at y0 along +z, rows [dimy/2, dimy) folded back over them
// `gap` higher (row dimy-1 above row 0). Positions [3 dimx dimy].
Eigen::VectorXd laid_fold(int dimx, int dimy, double y0, double gap) {
  Eigen::VectorXd x(3 * dimx * dimy);
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx; ++c) {
      const bool top = r >= dimy / 2;
      const int  zr  = top ? dimy - 1 - r : r;
      x.segment<3>(3 * (r * dimx + c)) = Eigen::Vector3d(c * kSpacing, top ? y0 + gap : y0, zr * kSpacing);
    }
  return x;
}

double lowest(const Eigen::VectorXd& x) {
  double low = 1e9;
  for (Eigen::Index p = 1; p < x.size(); p += 3) low = std::min(low, x[p]);
  return low;
}

TEST(ClothMesh, CountsALayerPushedThroughTheOther) {
  const int       dimx = 6, dimy = 8;
  ClothMesh       mesh(dimx, dimy);
  Eigen::VectorXd x = laid_fold(dimx, dimy, 0.005, 0.02);
  EXPECT_EQ(count_self_intersections(mesh, x), 0);
  EXPECT_EQ(mesh.triangles().size(), 2u * (dimx - 1) * (dimy - 1));
  const int p = 6 * dimx + 2;  // top layer, over row 1
  x[3 * p + 1] = -0.005;       // below the bottom layer
  EXPECT_GT(count_self_intersections(mesh, x), 0);
}

struct FoldFrame {
  static constexpr int dimx = 8, dimy = 10;
  ClothPhysics         phys;
  ClothModel           model{dimx, dimy, kSpacing, phys};
  ProjectionConfig     cfg;
  Eigen::VectorXd      x0 = laid_fold(dimx, dimy, 0.005, 0.018);
  Eigen::VectorXd      y  = Eigen::VectorXd::Zero(6 * dimx * dimy);
  std::vector<std::uint8_t> fixed = std::vector<std::uint8_t>(dimx * dimy, 0);
  ContactProjector     projector{dimx, dimy, model.self_distance(), kSpacing, cfg};

  FoldFrame() {
    y.head(3 * dimx * dimy) = x0;
    model.build_self_pairs(x0, 0.5 * model.self_distance());
    projector.begin_frame(x0, y.tail(3 * dimx * dimy), 0.01, model.self_pairs());
  }
};

TEST(ClothProjection, PutsBackAParticleThatPassedThroughTheOtherLayer) {
  FoldFrame    f;
  const int    n = f.dimx * f.dimy;
  const int    p = 7 * f.dimx + 3;  // top layer, over row 2
  const double bottom = 0.005;
  // moving down at 2 m/s at the frame's start, it ends the frame 1 mm through the bottom layer
  f.y[3 * (n + p) + 1] = -2.0;
  f.projector.begin_frame(f.x0, f.y.tail(3 * n), 0.01, f.model.self_pairs());
  f.y[3 * p + 1]       = bottom - 0.001;
  f.y[3 * (n + p) + 1] = -0.8;  // and is still moving down
  ClothMesh mesh(f.dimx, f.dimy);
  ASSERT_GT(count_self_intersections(mesh, f.y.head(3 * n)), 0);
  const ProjectionStats st = f.projector.project(f.y, f.fixed);
  EXPECT_GE(st.crossings, 1);
  EXPECT_EQ(count_self_intersections(mesh, f.y.head(3 * n)), 0);
  EXPECT_GT(f.y[3 * p + 1], bottom + 0.5 * f.projector.thickness());  // back on its own side, apart
  const int q = 2 * f.dimx + 3;  // the bottom particle p is over
  EXPECT_GE(f.y[3 * (n + p) + 1] - f.y[3 * (n + q) + 1], -1e-9);  // no longer approaching the layer below
  EXPECT_GT(f.y[3 * (n + p) + 1], -0.8);
}

// A crease folded shut: particle (4,4) laid 3 mm beside (2,4), two cells away in the rest grid
// (so no vertex-triangle pair sees them). The crease step opens it to `crease` self distances;
// a held particle stays put and the other takes the whole correction; crease 0 leaves it shut.
TEST(ClothProjection, KeepsACreaseFromClosingFlat) {
  for (const double crease : {0.5, 0.0}) {
    for (const bool held : {false, true}) {
      constexpr int    dimx = 8, dimy = 10, n = dimx * dimy;
      ClothPhysics     phys;
      ClothModel       model{dimx, dimy, kSpacing, phys};
      ProjectionConfig cfg;
      cfg.crease = crease;
      ContactProjector projector{dimx, dimy, model.self_distance(), kSpacing, cfg};
      Eigen::VectorXd  x0 = model.flat_positions(0.05);
      const int        p = 4 * dimx + 2, q = 4 * dimx + 4;
      x0.segment<3>(3 * q) = x0.segment<3>(3 * p) + Eigen::Vector3d(0.0, 0.003, 0.0);
      Eigen::VectorXd y = Eigen::VectorXd::Zero(6 * n);
      y.head(3 * n)     = x0;
      y[3 * (n + q) + 1] = -0.5;  // closing further
      model.build_self_pairs(x0, 0.5 * model.self_distance());
      projector.begin_frame(x0, y.tail(3 * n), 0.01, model.self_pairs());
      std::vector<std::uint8_t> fixed(n, 0);
      fixed[static_cast<std::size_t>(p)] = held ? 1 : 0;
      const Eigen::Vector3d xp = x0.segment<3>(3 * p);
      const ProjectionStats st = projector.project(y, fixed);
      const double          d  = (y.segment<3>(3 * q) - y.segment<3>(3 * p)).norm();
      if (crease == 0.0) {
        EXPECT_EQ(st.crease, 0);
        EXPECT_NEAR(d, 0.003, 1e-12);
        continue;
      }
      EXPECT_EQ(st.crease, 1);
      EXPECT_NEAR(d, crease * model.self_distance(), 1e-9) << "held " << held;
      EXPECT_GE(y[3 * (n + q) + 1] - y[3 * (n + p) + 1], -1e-12);  // no longer closing
      if (held) {
        EXPECT_EQ(Eigen::Vector3d(y.segment<3>(3 * p)), xp);
      } else {
        EXPECT_LT(y[3 * p + 1], xp.y());  // both sides move
      }
    }
  }
}

// Random episode 10 of seed 8, step 6 (the twentieth session's trace): a steep triangle moving
// fast past a particle 4.7 cm from its plane turns its plane past the particle, which goes round
// it, not through it. Where the linearly interpolated plane distance was zero the particle's
// foot on the plane was inside the triangle, so the former test called it a crossing and moved
// particle and triangle 2.5 cm into their stretch springs (a runaway of 22 m/s followed). The
// frame's positions are the trace's, the rest of the cloth far above; nothing may be corrected.
TEST(ClothProjection, LeavesAParticleATurningTriangleSweptPast) {
  constexpr int    dimx = 8, dimy = 24, n = dimx * dimy;
  ClothPhysics     phys;
  ClothModel       model{dimx, dimy, kSpacing, phys};
  ProjectionConfig cfg;
  ContactProjector projector{dimx, dimy, model.self_distance(), kSpacing, cfg};
  auto             id = [](int c, int r) { return r * dimx + c; };
  const std::array<int, 4> ps = {id(0, 23), id(4, 23), id(3, 23), id(4, 22)};  // p, then the triangle
  const std::array<Eigen::Vector3d, 4> from = {Eigen::Vector3d(-0.365617, 0.004416, 0.009000),
                                               Eigen::Vector3d(-0.294561, 0.025926, 0.067382),
                                               Eigen::Vector3d(-0.310819, 0.007884, 0.059980),
                                               Eigen::Vector3d(-0.285922, 0.025736, 0.044116)};
  const std::array<Eigen::Vector3d, 4> to = {Eigen::Vector3d(-0.366584, 0.016807, 0.018355),
                                             Eigen::Vector3d(-0.321447, 0.025045, 0.049806),
                                             Eigen::Vector3d(-0.305982, 0.009030, 0.061198),
                                             Eigen::Vector3d(-0.308823, 0.021967, 0.028568)};
  Eigen::VectorXd x0 = model.flat_positions(1.0);
  Eigen::VectorXd y  = Eigen::VectorXd::Zero(6 * n);
  for (int k = 0; k < 4; ++k) {
    x0.segment<3>(3 * ps[k])      = from[k];
    y.segment<3>(3 * (n + ps[k])) = (to[k] - from[k]) / 0.01;  // the frame's motion, 1.5-3.6 m/s
  }
  model.build_self_pairs(x0, 0.1);
  projector.begin_frame(x0, y.tail(3 * n), 0.01, model.self_pairs());
  y.head(3 * n) = x0;
  for (int k = 0; k < 4; ++k) y.segment<3>(3 * ps[k]) = to[k];
  // the particle is on the other side of the triangle's plane now (the triangle keeps its sides as
  // it turns over, as the projection's do), 4 cm from it
  const Eigen::Vector3d n0 = (from[2] - from[1]).cross(from[3] - from[1]).normalized();
  Eigen::Vector3d       nr = (to[2] - to[1]).cross(to[3] - to[1]).normalized();
  if (nr.dot(n0) < 0.0) nr = -nr;
  ASSERT_LT(n0.dot(from[0] - from[1]) * nr.dot(to[0] - to[1]), 0.0);
  ASSERT_GT(std::abs(nr.dot(to[0] - to[1])), 0.04);
  const Eigen::VectorXd before = y;
  std::vector<std::uint8_t> fixed(n, 0);
  const ProjectionStats st = projector.project(y, fixed);
  EXPECT_EQ(st.crossings, 0);
  EXPECT_EQ(y, before);
}

// A picker holding a particle 3 mm over a layer lying on the floor (thickness 5 mm): only the
// layer could make room, and only by going into the floor. The projection used to push the
// layer's corners down by the whole shortfall over their barycentric weights, and the floor
// lifted them back, in every CVODE step (random episode 44 of seed 8: mxstep). Now the layer
// on the floor is left where it is (the two layers keep their order).
TEST(ClothProjection, DoesNotPushALayerIntoTheFloorUnderAHeldParticle) {
  constexpr int    dimx = 8, dimy = 10, n = dimx * dimy;
  ClothPhysics     phys;
  ClothModel       model{dimx, dimy, kSpacing, phys};
  ProjectionConfig cfg;
  ContactProjector projector{dimx, dimy, model.self_distance(), kSpacing, cfg};
  const double     bottom = cfg.floor_min + 1e-6;  // resting on the floor (within rounding)
  Eigen::VectorXd  x0     = laid_fold(dimx, dimy, bottom, 0.012);  // apart by more than thickness and crease
  const int        p      = 7 * dimx + 3;  // top layer, pressed down over a bottom cell's interior
  x0[3 * p] += 0.3 * kSpacing;
  x0[3 * p + 1] = bottom + 0.6 * projector.thickness();
  x0[3 * p + 2] += 0.2 * kSpacing;
  Eigen::VectorXd y = Eigen::VectorXd::Zero(6 * n);
  y.head(3 * n)     = x0;
  model.build_self_pairs(x0, 0.5 * model.self_distance());
  projector.begin_frame(x0, y.tail(3 * n), 0.01, model.self_pairs());
  std::vector<std::uint8_t> fixed(n, 0);
  fixed[static_cast<std::size_t>(p)] = 1;
  const Eigen::VectorXd before = y;
  const ProjectionStats st     = projector.project(y, fixed);
  EXPECT_EQ(st.floor, 0);
  const int bottom_n = dimx * (dimy / 2);  // rows [0, dimy / 2)
  EXPECT_EQ(y.head(3 * bottom_n), before.head(3 * bottom_n));
  EXPECT_EQ(y.segment(3 * n, 3 * bottom_n), before.segment(3 * n, 3 * bottom_n));
  // a free particle there is lifted to the thickness instead (the layer stays on the floor)
  fixed[static_cast<std::size_t>(p)] = 0;
  const ProjectionStats free = projector.project(y, fixed);
  EXPECT_GE(free.proximity, 1);
  EXPECT_EQ(free.floor, 0);
  EXPECT_GT(y[3 * p + 1], bottom + 0.99 * projector.thickness());
  EXPECT_GE(lowest(y.head(3 * n)), cfg.floor_min);
}

TEST(ClothProjection, LiftsParticlesToTheFloorButNotHeldOnes) {
  FoldFrame f;
  const int n    = f.dimx * f.dimy;
  f.y[3 * 1 + 1] = -0.004;  // bottom layer particles pushed into the ground
  f.y[3 * 2 + 1] = -0.004;
  f.y[3 * (n + 1) + 1] = -0.3;
  f.fixed[2]           = 1;  // held by a picker: the picker decides where it is
  const ProjectionStats st = f.projector.project(f.y, f.fixed);
  EXPECT_EQ(st.floor, 1);
  EXPECT_DOUBLE_EQ(f.y[3 * 1 + 1], f.cfg.floor_min);
  EXPECT_GE(f.y[3 * (n + 1) + 1], 0.0);
  EXPECT_DOUBLE_EQ(f.y[3 * 2 + 1], -0.004);
}

TEST(ClothProjection, AStateNeedingNothingIsLeftBitForBit) {
  FoldFrame             f;
  const Eigen::VectorXd before = f.y;
  const ProjectionStats st     = f.projector.project(f.y, f.fixed);
  EXPECT_FALSE(st.changed());
  EXPECT_EQ(f.y, before);
}

// The env: a hand-built fold on the ground, one picker pressed onto it at its lowest height and
// dragged across it and back, the other picker holding the fold's crease edge.
struct PressedFold {
  int    self_intersecting_steps = 0;
  double lowest_particle         = 1e9;  // m, over every step
};

// lifted: the `cpu` preset's picker contact, whose shell stays above the ground; otherwise
// SoftGym's, reaching 5 mm into it at the picker's lowest height. inside: the repair in CVODE's
// steps (the default); otherwise on each frame's end state, then a restart.
PressedFold press_fold(bool projection, bool lifted, bool inside = true) {
  ClothFoldConfig cfg    = ClothFoldConfig::cpu();
  cfg.projection.enabled = projection;
  cfg.projection.inside  = inside;
  if (!lifted) cfg.physics.picker_contact_min_y = 0.0;
  Batch<ClothFold> batch(cfg, 1);
  ClothFold&       env  = batch.env(0);
  const Slot       slot = batch.buffers().slot(0);
  const int        dimx = 12, dimy = 16;
  env.reset_to(dimx, dimy, laid_fold(dimx, dimy, 0.0046, 0.018), slot);
  ClothMesh   mesh(dimx, dimy);
  PressedFold out;
  auto        step = [&](const std::vector<float>& a) {
    env.step(a, slot);
    const Eigen::VectorXd x = env.positions();
    out.self_intersecting_steps += count_self_intersections(mesh, x) > 0 ? 1 : 0;
    out.lowest_particle = std::min(out.lowest_particle, lowest(x));
  };
  // picker 0 starts at the reset centre +z 0.1 at y 0.1; move it over the fold's middle, press
  // it to its lowest height (y 0.05: the sphere's contact zone reaches 5 mm below the ground)
  const Eigen::Vector3d target(0.5 * (dimx - 1) * kSpacing, 0.05, 0.25 * (dimy - 1) * kSpacing);
  for (int t = 0; t < 12; ++t) {
    const Eigen::Vector3d d = (target - env.pickers()[0]) / (8 * cfg.max_delta);
    std::vector<float>    a(8, 0.0f);
    for (int k = 0; k < 3; ++k) a[static_cast<std::size_t>(k)] = static_cast<float>(std::clamp(d[k], -1.0, 1.0));
    step(a);
  }
  // drag it along x across the fold and back, pressed down
  for (int t = 0; t < 16; ++t) step({t < 8 ? 0.6f : -0.6f, -1.0f, 0.0f, 0.0f, 0, 0, 0, 0});
  return out;
}

TEST(ClothFoldContact, AFoldPressedAndDraggedByAPickerNeitherCrossesNorSinks) {
  for (const bool lifted : {true, false}) {
    const PressedFold on = press_fold(true, lifted);
    std::printf("pressed fold, projection on, %s picker contact: %d self-intersecting steps, lowest particle %.5f m\n",
                lifted ? "lifted" : "SoftGym's", on.self_intersecting_steps, on.lowest_particle);
    EXPECT_EQ(on.self_intersecting_steps, 0);
    EXPECT_GE(on.lowest_particle, -1e-3);
  }
  const PressedFold after_frames = press_fold(true, true, false);
  std::printf("pressed fold, projection after each frame: %d self-intersecting steps, lowest particle %.5f m\n",
              after_frames.self_intersecting_steps, after_frames.lowest_particle);
  EXPECT_EQ(after_frames.self_intersecting_steps, 0);
  EXPECT_GE(after_frames.lowest_particle, -1e-3);
  const PressedFold off = press_fold(false, false);
  std::printf("pressed fold, projection off, SoftGym's picker contact: %d self-intersecting steps, lowest particle %.5f m\n",
              off.self_intersecting_steps, off.lowest_particle);
  EXPECT_LT(off.lowest_particle, -1e-3);  // the check can fail: the penalty alone lets the cloth sink
}

// A cloth picked by the two corners of one edge, lifted and dragged away at full speed: the
// rest slides over the ground, pulled taut where it bends onto it.
double drag_over_the_ground(bool projection) {
  ClothFoldConfig cfg    = ClothFoldConfig::cpu();
  cfg.projection.enabled = projection;
  cfg.max_side_sg        = 67;
  Batch<ClothFold> batch(cfg, 1);
  ClothFold&       env  = batch.env(0);
  const Slot       slot = batch.buffers().slot(0);
  const int        dimx = 12, dimy = 12;
  Eigen::VectorXd  x0(3 * dimx * dimy);  // flat on the ground, the column-0 edge along z at x = 0
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx; ++c) x0.segment<3>(3 * (r * dimx + c)) = Eigen::Vector3d(c * kSpacing, 0.0046, r * kSpacing);
  env.reset_to(dimx, dimy, x0, slot);
  double low = 1e9;
  auto   step = [&](const std::vector<float>& a) {
    env.step(a, slot);
    low = std::min(low, lowest(env.positions()));
  };
  // the pickers start over the column-0 edge (x = 0) at y 0.1: go down, pick its particles, lift
  // them 0.2 m and drag them away from the cloth along -x
  for (int t = 0; t < 5; ++t) step({0, -1, 0, 0, 0, -1, 0, 0});
  for (int t = 0; t < 20; ++t) step({0, 1, 0, 1, 0, 1, 0, 1});
  for (int t = 0; t < 15; ++t) step({-1, -0.2f, 0, 1, -1, -0.2f, 0, 1});
  return low;
}

TEST(ClothFoldContact, AClothDraggedTautOverTheGroundStaysAboveIt) {
  const double on = drag_over_the_ground(true), off = drag_over_the_ground(false);
  std::printf("cloth dragged taut over the ground: lowest particle %.5f m with the projection, %.5f m without\n", on, off);
  EXPECT_GE(on, -1e-3);
  EXPECT_LT(off, -1e-3);  // the check can fail: the penalty alone lets the taut cloth sink
}

}  // namespace
}  // namespace loom::envs::cloth
