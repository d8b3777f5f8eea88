// The position-based solver (cloth_xpbd.h, IntegratorConfig::method = xpbd): it hangs from two
// corners within a small stretch, rests on the ground at FleX's collision distance, keeps a laid
// fold apart, gives the same bits twice and at 1 and 2 threads, and runs a ClothFold expert
// episode with finite fields. Its speed and the expert's score are benchmarks (docs/results.md).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>

#include "common/hash.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_xpbd.h"
#include "runtime/env_pool.h"
#include "runtime/threads.h"

namespace loom::envs::cloth {
namespace {

// Frames of 0.01 s with the self-contact candidates rebuilt each frame, as the env does.
void run_frames(ClothModel& m, ClothXpbd& solver, int frames) {
  for (int f = 0; f < frames; ++f) {
    m.begin_frame(solver.state().head(3 * m.num_particles()));
    ASSERT_TRUE(solver.advance(solver.time() + 0.01)) << solver.last_error();
  }
}

double max_stretch_strain(const ClothModel& m, Eigen::Ref<const Eigen::VectorXd> y) {
  double worst = 0.0;
  for (const Spring& s : m.springs()) {
    if (s.kind != SpringKind::stretch) continue;
    worst = std::max(worst, (y.segment<3>(3 * s.i) - y.segment<3>(3 * s.j)).norm() / s.rest - 1.0);
  }
  return worst;
}

TEST(ClothXpbd, HangsFromTwoCornersWithLittleStretch) {
  ClothModel m(17, 17, 0.025, {});  // 0.4 m square at the cpu spacing
  ClothXpbd  solver(m, {});
  solver.state().head(3 * m.num_particles()) = m.flat_positions(0.6);
  const std::vector<std::int32_t> held{0, m.dimx() - 1};
  m.set_kinematic(held);
  solver.restart(0.0);
  run_frames(m, solver, 150);
  const auto   y      = solver.state();
  const double strain = max_stretch_strain(m, y);
  double       low    = 1.0;
  for (int p = 0; p < m.num_particles(); ++p) low = std::min(low, y[3 * p + 1]);
  std::printf("xpbd hang: max stretch strain %.4f, lowest point %.3f m below the corners\n", strain, 0.6 - low);
  EXPECT_EQ(y[1], 0.6);  // held corners do not move
  EXPECT_LT(strain, 0.02);
  EXPECT_GT(0.6 - low, 0.37);  // it hangs: the free edge drops by about the side length
  EXPECT_LT(0.6 - low, 0.42);
}

TEST(ClothXpbd, RestsOnTheGroundAtTheCollisionDistance) {
  ClothModel m(30, 24, 0.0125, {});
  ClothXpbd  solver(m, {});
  const auto n = m.num_particles();
  solver.state().head(3 * n) = m.flat_positions(0.03);  // dropped from 3 cm
  solver.restart(0.0);
  run_frames(m, solver, 50);
  const auto y    = solver.state();
  double     ymin = 1, ymax = -1;
  for (int p = 0; p < n; ++p) {
    ymin = std::min(ymin, y[3 * p + 1]);
    ymax = std::max(ymax, y[3 * p + 1]);
  }
  std::printf("xpbd rest: y in [%.6f, %.6f] m, max |v| %.2e m/s\n", ymin, ymax, max_abs(y.tail(3 * n)));
  EXPECT_GE(ymin, 0.005 - 1e-8);  // FleX collisionDistance: never below (but for float rounding)
  EXPECT_LT(ymax, 0.005 + 1e-5);
  EXPECT_LT(max_abs(y.tail(3 * n)), 0.02);  // at rest (asleep)
  EXPECT_LT(max_stretch_strain(m, y), 1e-3);
}

// A cloth laid folded in half, the top layer one contact distance up: self-contact keeps the
// layers apart and friction keeps the top from sliding off.
TEST(ClothXpbd, FoldStaysApart) {
  const int  dimx = 40, dimy = 20;
  ClothModel m(dimx, dimy, 0.00625, {});  // SoftGym's spacing
  ClothXpbd  solver(m, {});
  auto       y = solver.state();
  const double h = m.spacing(), ds = m.self_distance();
  const double crease = std::sqrt(std::max(0.0, h * h - ds * ds));
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx; ++c) {
      const bool   top = c < dimx / 2;
      const double x   = top ? (dimx / 2) * h - crease + (dimx / 2 - 1 - c) * h : c * h;
      y.segment<3>(3 * (r * dimx + c)) = Eigen::Vector3d(x, 0.005 + (top ? ds : 0.0), r * h);
    }
  const Eigen::VectorXd x0 = y.head(3 * m.num_particles());
  solver.restart(0.0);
  run_frames(m, solver, 50);
  double min_gap = 1.0, max_slide = 0.0;
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx / 2 - 2; ++c) {  // away from the crease
      const int a = r * dimx + c, b = r * dimx + dimx - 1 - c;
      min_gap   = std::min(min_gap, y[3 * a + 1] - y[3 * b + 1]);
      max_slide = std::max(max_slide, (y.segment<3>(3 * a) - x0.segment<3>(3 * a)).norm());
    }
  std::printf("xpbd fold: min layer gap %.4f m (contact distance %.4f), max slide %.4f m\n", min_gap, ds, max_slide);
  EXPECT_GT(min_gap, 0.5 * ds);
  EXPECT_LT(max_slide, 0.02);
}

ClothFoldConfig small_xpbd_config() {
  ClothFoldConfig c = load_cloth_config("cpu", {"env.integrator.method=xpbd"}).env;
  c.max_side_sg     = 67;  // 15..18 particles per side: fast in a debug build
  return c;
}

std::uint64_t rollout_hash(int threads) {
  const runtime::ThreadLimit limit(threads);
  Batch<ClothFold>           batch(small_xpbd_config(), 2);
  runtime::reset_all(batch, std::vector<std::uint64_t>{101, 202});
  std::mt19937                          rng(9);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float>                    actions(2 * 8);
  Hasher                                h;
  for (int t = 0; t < 3; ++t) {
    for (float& a : actions) a = u(rng);
    runtime::step_all(batch, actions);
    h.add(std::span<const float>(batch.buffers().field<float>("key_point")));
    h.add(batch.failed());
  }
  for (int i = 0; i < 2; ++i) {
    const Eigen::VectorXd x = batch.env(i).positions();
    h.add(std::span<const double>(x.data(), static_cast<std::size_t>(x.size())));
  }
  return h.digest();
}

TEST(ClothXpbd, SameBitsTwiceAndAtOneAndTwoThreads) {
  const std::uint64_t one = rollout_hash(1);
  EXPECT_EQ(one, rollout_hash(1));
  EXPECT_EQ(one, rollout_hash(2));
}

// The named solver through the config tables: the preset's --set picks it, the default stays CVODE.
TEST(ClothXpbd, SelectedByTheIntegratorMethod) {
  EXPECT_EQ(load_cloth_config("cpu").env.integrator.method, Method::cvode_bdf);
  EXPECT_EQ(load_cloth_config("softgym").env.integrator.method, Method::cvode_bdf);
  EXPECT_EQ(load_cloth_config("softgym_xpbd").env.integrator.method, Method::xpbd);
  EXPECT_EQ(load_cloth_config("softgym_xpbd").env.spacing, 0.00625);
  const auto c = load_cloth_config("cpu", {"env.integrator.method=xpbd", "env.integrator.xpbd.iterations=7"});
  EXPECT_EQ(c.env.integrator.xpbd.iterations, 7);
  Batch<ClothFold> batch(small_xpbd_config(), 1);
  batch.env(0).reset(3, batch.buffers().slot(0));
  EXPECT_EQ(batch.env(0).integrator_diag().rfind("xpbd", 0), 0u) << batch.env(0).integrator_diag();
}

// The same seed gives both solvers the same initial cloth (variations settle with the reference).
TEST(ClothXpbd, SameInitialClothAsTheReference) {
  ClothFoldConfig ref = small_xpbd_config();
  ref.integrator.method = Method::cvode_bdf;
  Batch<ClothFold> a(ref, 1), b(small_xpbd_config(), 1);
  a.env(0).reset(5, a.buffers().slot(0));
  b.env(0).reset(5, b.buffers().slot(0));
  ASSERT_EQ(a.env(0).dimx(), b.env(0).dimx());
  ASSERT_EQ(a.env(0).dimy(), b.env(0).dimy());
  EXPECT_EQ(a.env(0).save().start, b.env(0).save().start);  // the positions each episode starts from
}

TEST(ClothXpbd, ExpertEpisodeHasFiniteFieldsAndLiftsTheCorners) {
  Batch<ClothFold> batch(small_xpbd_config(), 1);
  ClothFold&       env  = batch.env(0);
  const Slot       slot = batch.buffers().slot(0);
  env.reset(17, slot);
  ClothFoldExpert    expert(ClothExpertConfig{});
  std::vector<float> a(8);
  expert.reset(env);
  double top = 0.0;
  for (int t = 0; t < 30; ++t) {
    expert.act(env, a);
    ASSERT_FALSE(env.step(a, slot).failed) << "step " << t << ": " << env.last_failure();
    for (const char* f : {"key_point", "performance", "normalized_performance", "reward"})
      for (float x : batch.buffers().field<float>(f)) ASSERT_TRUE(std::isfinite(x)) << f << " at step " << t;
    const Eigen::VectorXd x = env.positions();
    for (int p = 0; p < env.dimx() * env.dimy(); ++p) top = std::max(top, x[3 * p + 1]);
  }
  std::printf("xpbd expert: highest particle %.3f m, normalized performance %.3f after 30 steps\n", top,
              batch.buffers().field<float>("normalized_performance")[0]);
  EXPECT_GT(top, 0.08);  // the expert picked corners up and lifted them
}

}  // namespace
}  // namespace loom::envs::cloth
