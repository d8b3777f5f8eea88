// DMfD's scripted expert: corner selection and pairing, and its first phases on a small cloth
// (reach the pick corners, descend, pick them up). The full-episode score is a benchmark
// (`loom_cloth_bench --policy expert`), not a test.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>

#include "common/error.h"

#include "envs/cloth/cloth_expert.h"

namespace loom::envs::cloth {
namespace {

// One env reset to variation seed 17 and an expert reset on it.
struct ExpertEpisode {
  Batch<ClothFold> batch;
  ClothFold&       env;
  Slot             slot;
  ClothFoldExpert  expert;
  ExpertEpisode(const ClothFoldConfig& cfg, const ClothExpertConfig& ec)
      : batch(cfg, 1), env(batch.env(0)), slot(batch.buffers().slot(0)), expert(ec) {
    env.reset(17, slot);
    expert.reset(env);
  }
};

Eigen::Vector3d particle(const Eigen::VectorXd& x, std::int32_t i) { return Eigen::Vector3d(x.segment<3>(3 * i)); }

// The drop corner paired with pick corner c: the nearer G_b corner of the grid at reset.
std::int32_t drop_corner(const ClothFold& env, std::int32_t c) {
  const Eigen::VectorXd x0 = env.initial_positions();
  const std::int32_t    g1 = env.dimx() - 1, g2 = env.dimx() * env.dimy() - 1;
  return (particle(x0, g1) - particle(x0, c)).norm() < (particle(x0, g2) - particle(x0, c)).norm() ? g1 : g2;
}

TEST(ClothFoldExpert, PicksTheGaCornersAndCarriesThemUp) {
  ClothFoldConfig cfg = ClothFoldConfig::cpu();
  cfg.max_side_sg     = 64;  // 15..16 particles per side
  cfg.privileged      = true;
  ExpertEpisode      ep(cfg, ClothExpertConfig{});
  auto&              [batch, env, slot, expert] = ep;
  std::vector<float> a(8);
  int                t = 0;
  for (; t < 14 && expert.phase() < 3; ++t) {
    expert.act(env, a);
    ASSERT_FALSE(env.step(a, slot).failed) << env.last_failure();
  }
  ASSERT_GE(expert.phase(), 3) << "after " << t << " steps";
  // both pickers hold a corner of G_a (column < dimx / 2) and lifted it well above the ground
  const int                   dx   = env.dimx(), dy = env.dimy();
  const std::vector<int>      ga_corners{0, dx * (dy - 1)};
  const auto                  held = env.held();
  for (int i = 0; i < 2; ++i) {
    const std::int32_t p = held[static_cast<std::size_t>(i)];
    ASSERT_GE(p, 0) << "picker " << i;
    EXPECT_TRUE(p == ga_corners[0] || p == ga_corners[1]) << "picker " << i << " holds " << p;
    EXPECT_GT(env.positions()[3 * p + 1], 0.08);
  }
  EXPECT_NE(held[0], held[1]);
  // the privileged particle field mirrors the simulator state
  const auto parts = batch.buffers().field<float>("particles");
  EXPECT_FLOAT_EQ(parts[static_cast<std::size_t>(3 * held[0] + 1)], static_cast<float>(env.positions()[3 * held[0] + 1]));
  EXPECT_FLOAT_EQ(batch.buffers().field<float>("cloth_dims")[0], static_cast<float>(dx));
}

// The named configs differ only in phase 2: dmfd lifts at full picker speed (1 m/s) and, by DMfD's
// switch rule (within 0.06125 m of y = 0.2), ends the lift at 0.21 m; gentle lifts at half speed and
// ends at 0.17 m. Both hold the same corners. As DMfD's code, each step aims at the target of the
// phase it starts in: phase 2's first step picks pressing down (no lift), phase 3's first step
// still aims at the lifted pick corner (a small xz move); with fresh targets both aim ahead.
TEST(ClothFoldExpert, GentleLiftsAtHalfTheReferenceSpeed) {
  ClothFoldConfig cfg = ClothFoldConfig::cpu();
  cfg.max_side_sg     = 64;
  struct Lift {
    float  max_up = 0.0f;       // largest upward action of either picker in phase 2
    float  first_up = 0.0f;     // picker 0's upward action on phase 2's first step
    double to_pick = 0.0, to_drop = 0.0;  // phase 3's first xz action: cosine to picker 0's pick / drop corner
    double carry_y = 0.0;       // picker 0's height when phase 3 starts
    std::array<std::int32_t, 2> held{};
  };
  auto run = [&](const ClothExpertConfig& ec) {
    ExpertEpisode      ep(cfg, ec);
    auto&              [batch, env, slot, expert] = ep;
    std::vector<float> a(8);
    Lift               lift;
    for (int t = 0, prev = 0; t < 20 && expert.phase() < 3; ++t) {
      expert.act(env, a);
      if (expert.phase() == 2) lift.max_up = std::max({lift.max_up, a[1], a[5]});
      if (expert.phase() == 2 && prev < 2) lift.first_up = a[1];
      if (expert.phase() == 3) {
        const Eigen::Vector3d& p = env.pickers()[0];
        const std::int32_t     c = env.held()[0];  // a pick corner; its drop corner is the nearer G_b corner
        const Eigen::VectorXd  x = env.positions(), x0 = env.initial_positions();
        auto xz = [](const Eigen::Vector3d& v) { return Eigen::Vector2d(v.x(), v.z()); };
        const std::int32_t d = drop_corner(env, c);
        const Eigen::Vector2d act(a[0], a[2]);
        auto cosine = [&](const Eigen::Vector2d& v) { return act.dot(v) / (act.norm() * v.norm() + 1e-12); };
        lift.carry_y = p.y();
        lift.to_pick = cosine(xz(particle(x0, c)) - xz(p));
        lift.to_drop = cosine(xz(particle(x, d)) - xz(p));
      }
      prev = expert.phase();
      EXPECT_FALSE(env.step(a, slot).failed) << env.last_failure();
    }
    EXPECT_EQ(expert.phase(), 3) << ec.name;
    lift.held = {env.held()[0], env.held()[1]};
    return lift;
  };
  ClothExpertConfig fresh = ClothExpertConfig::dmfd();
  fresh.stale_targets     = false;
  const Lift ref = run(ClothExpertConfig::dmfd()), gentle = run(ClothExpertConfig::gentle()), ahead = run(fresh);
  EXPECT_NEAR(ref.max_up, 1.0f, 0.02f);
  EXPECT_NEAR(gentle.max_up, 0.5f, 0.01f);
  EXPECT_NEAR(ref.carry_y, 0.21, 0.011);
  EXPECT_NEAR(gentle.carry_y, 0.17, 0.011);
  EXPECT_EQ(ref.held, gentle.held);
  EXPECT_GE(gentle.held[0], 0);
  EXPECT_LE(ref.first_up, 0.0f);    // pressed down while picking
  EXPECT_GT(ref.to_pick, 0.99);     // still aiming at the (lifted) pick corner
  EXPECT_GT(ahead.first_up, 0.9f);  // fresh targets: lifts at once
  EXPECT_GT(ahead.to_drop, 0.99);   // and carries toward the drop corner at once
  EXPECT_EQ(ClothExpertConfig::named("dmfd").lift_speed, 1.0);
  EXPECT_THROW(ClothExpertConfig::named("fast"), Error);
  ClothExpertConfig bad = ClothExpertConfig::gentle();
  bad.lift_speed        = 0.0;
  EXPECT_THROW(ClothFoldExpert{bad}, Error);
  bad.lift_speed  = 0.5;
  bad.carry_speed = 1.5;
  EXPECT_THROW(ClothFoldExpert{bad}, Error);
}

// lift_inward (a sweep knob, not a named config): phase 2 then also moves toward the drop corner,
// at 45 degrees for lift_inward = 1; 0 keeps DMfD's straight-up lift.
TEST(ClothFoldExpert, LiftInwardMovesTowardTheDropCorner) {
  ClothFoldConfig cfg = ClothFoldConfig::cpu();
  cfg.max_side_sg     = 64;
  struct Lift {
    double xz = 0.0, up = 0.0, to_drop = 0.0;  // picker 0's second phase-2 action: |xz|, y, cosine to its drop corner
    bool   carried = false;
  };
  auto run = [&](double inward) {
    ClothExpertConfig ec = ClothExpertConfig::gentle();
    ec.lift_inward       = inward;
    ExpertEpisode      ep(cfg, ec);
    auto&              [batch, env, slot, expert] = ep;
    std::vector<float> a(8);
    Lift               lift;
    for (int t = 0, in_lift = 0; t < 30 && expert.phase() < 3; ++t) {
      expert.act(env, a);
      if (expert.phase() == 2 && ++in_lift == 2) {  // the first lift step still aims at the pick corner
        const std::int32_t c = env.held()[0];
        const Eigen::VectorXd x0 = env.initial_positions();
        const Eigen::Vector3d pc = particle(x0, c), pd = particle(x0, drop_corner(env, c));
        const Eigen::Vector2d act(a[0], a[2]), toward(pd.x() - pc.x(), pd.z() - pc.z());
        lift.xz      = act.norm();
        lift.up      = a[1];
        lift.to_drop = act.dot(toward) / (act.norm() * toward.norm() + 1e-12);
      }
      EXPECT_FALSE(env.step(a, slot).failed) << env.last_failure();
    }
    lift.carried = expert.phase() == 3;
    return lift;
  };
  const Lift straight = run(0.0), diagonal = run(1.0);
  EXPECT_EQ(straight.xz, 0.0);
  EXPECT_NEAR(straight.up, 0.5, 0.01);
  EXPECT_GT(diagonal.to_drop, 0.98);
  EXPECT_NEAR(diagonal.xz / diagonal.up, 1.0, 0.35);  // about 45 degrees (the target is 0.2 m up and 0.2 m in)
  EXPECT_NEAR(std::hypot(diagonal.xz, diagonal.up), 0.5, 0.01);
  EXPECT_TRUE(straight.carried);
  EXPECT_TRUE(diagonal.carried);
  ClothExpertConfig bad = ClothExpertConfig::gentle();
  bad.lift_inward       = -0.1;
  EXPECT_THROW(ClothFoldExpert{bad}, Error);
}

}  // namespace
}  // namespace loom::envs::cloth
