// The ClothFold env: its contract (fields, seeding, determinism at 1 and 2 threads), the task's
// picker rules (start poses, workspace and y >= 0.05 clamp, nearest-particle picking, kinematic
// hold), cached variations with a train/eval split, and the failure path.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <random>

#include "common/error.h"
#include "common/atomic_file.h"
#include "common/hash.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_variations.h"
#include "runtime/env_pool.h"
#include "runtime/threads.h"
#include "tests/test_util.h"

namespace loom::envs::cloth {
namespace {

// The cpu preset on small cloths (SoftGym counts 60..67 -> 15..18 per side) so debug tests stay fast.
ClothFoldConfig small_config() {
  ClothFoldConfig c = ClothFoldConfig::cpu();
  c.max_side_sg     = 67;
  return c;
}

struct Single {
  explicit Single(const ClothFoldConfig& cfg) : batch(cfg, 1), env(batch.env(0)) {}
  Batch<ClothFold> batch;
  ClothFold&       env;
  Slot             slot() { return batch.buffers().slot(0); }
  float            field(const std::string& name, int k = 0) { return batch.buffers().field<float>(name)[static_cast<std::size_t>(k)]; }
};

TEST(ClothFold, SpecListsTheFields) {
  const EnvSpec s = ClothFold::spec(small_config());
  EXPECT_EQ(s.task, "clothfold");
  EXPECT_EQ(s.action_dim, 8);
  EXPECT_EQ(s.max_steps, 100);
  for (const char* f : {"key_point", "performance", "normalized_performance", "reward", "failure", "variation"})
    EXPECT_GE(s.field_index(f), 0) << f;
  EXPECT_EQ(s.fields[static_cast<std::size_t>(s.field_index("key_point"))].shape, std::vector<int>{18});
  EXPECT_LT(s.field_index("particles"), 0);
  ClothFoldConfig priv = small_config();
  priv.privileged      = true;
  const EnvSpec sp     = ClothFold::spec(priv);
  ASSERT_GE(sp.field_index("particles"), 0);
  const int side = priv.side_count(67);  // round(66 * 0.00625 / 0.025) + 1 = 18
  EXPECT_EQ(side, 18);
  EXPECT_EQ(sp.fields[static_cast<std::size_t>(sp.field_index("particles"))].shape, (std::vector<int>{side * side, 3}));
}

// The particle grid (issue 25): K x K particles at evenly spaced rows and columns of the cloth's
// own dims, whose corners are the key points' corners, for cloths of several sizes; the env's
// particle_grid field holds exactly those particles' positions.
TEST(ClothFold, ParticleGridCornersAreTheClothsCorners) {
  struct Case {
    int dimx, dimy, k;
  };
  for (const Case c : {Case{16, 16, 8}, Case{23, 17, 5}, Case{31, 19, 16}, Case{18, 27, 2}}) {
    SCOPED_TRACE(::testing::Message() << c.dimx << "x" << c.dimy << " cloth, K = " << c.k);
    const auto idx = particle_grid_indices(c.dimx, c.dimy, c.k);
    ASSERT_EQ(idx.size(), static_cast<std::size_t>(c.k * c.k));
    const std::int64_t k = c.k, dx = c.dimx, dy = c.dimy;
    EXPECT_EQ(idx[0], 0);
    EXPECT_EQ(idx[static_cast<std::size_t>(k - 1)], dx - 1);
    EXPECT_EQ(idx[static_cast<std::size_t>(k * (k - 1))], dx * (dy - 1));
    EXPECT_EQ(idx[static_cast<std::size_t>(k * k - 1)], dx * dy - 1);
    // rows and columns: strictly increasing, each within half a cell of the even spacing
    for (std::int64_t i = 0; i < k; ++i)
      for (std::int64_t j = 0; j < k; ++j) {
        const std::int64_t p = idx[static_cast<std::size_t>(i * k + j)], row = p / dx, col = p % dx;
        EXPECT_LE(std::abs(static_cast<double>(row) - static_cast<double>(i * (dy - 1)) / static_cast<double>(k - 1)), 0.5);
        EXPECT_LE(std::abs(static_cast<double>(col) - static_cast<double>(j * (dx - 1)) / static_cast<double>(k - 1)), 0.5);
        if (j > 0) {
          EXPECT_GT(col, idx[static_cast<std::size_t>(i * k + j - 1)] % dx);
        }
        if (i > 0) {
          EXPECT_GT(row, idx[static_cast<std::size_t>((i - 1) * k + j)] / dx);
        }
      }
    // the env's field: those particles' positions; its corners are the key points' corners
    ClothFoldConfig cfg = small_config();
    cfg.max_side_sg     = 119;  // the cpu preset's largest cloth, 31 per side
    cfg.particle_grid   = c.k;
    Single          s(cfg);
    Eigen::VectorXd x0(3 * dx * dy);  // flat, a different height per particle so no two agree
    for (std::int64_t r = 0; r < dy; ++r)
      for (std::int64_t col = 0; col < dx; ++col)
        x0.segment<3>(3 * (r * dx + col)) = Eigen::Vector3d(col * cfg.spacing, 0.005 + 1e-4 * (r * dx + col), r * cfg.spacing);
    s.env.reset_to(c.dimx, c.dimy, x0, s.slot());
    const auto grid = s.batch.buffers().field<float>("particle_grid");
    const auto kp   = s.batch.buffers().field<float>("key_point");
    ASSERT_EQ(grid.size(), static_cast<std::size_t>(3 * k * k));
    const Eigen::VectorXd x = s.env.positions();
    for (std::size_t g = 0; g < idx.size(); ++g)
      for (int d = 0; d < 3; ++d) EXPECT_EQ(grid[3 * g + static_cast<std::size_t>(d)], static_cast<float>(x[3 * idx[g] + d]));
    // key points: corners 0, dimx (dimy - 1), dimx - 1, dimx dimy - 1
    const std::array<std::int64_t, 4> at = {0, k * (k - 1), k - 1, k * k - 1};
    for (std::size_t corner = 0; corner < 4; ++corner)
      for (std::size_t d = 0; d < 3; ++d) EXPECT_EQ(grid[3 * static_cast<std::size_t>(at[corner]) + d], kp[3 * corner + d]);
  }
}

// K out of range is one line naming the field (at cpu the smallest cloth is 16 per side); 0 is off.
TEST(ClothFold, ParticleGridOutOfRangeIsRefused) {
  ClothFoldConfig cfg = ClothFoldConfig::cpu();
  EXPECT_EQ(cfg.max_grid_side(), 16);
  EXPECT_LT(ClothFold::spec(cfg).field_index("particle_grid"), 0);
  for (int k : {1, 17, -2}) {
    auto j             = config::to_json(cfg);
    j["particle_grid"] = k;
    try {
      (void)config::from_json<ClothFoldConfig>(j, "env");
      ADD_FAILURE() << "K = " << k << " accepted";
    } catch (const Error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find("particle_grid"), std::string::npos) << m;
      EXPECT_NE(m.find("[2, 16]"), std::string::npos) << m;
      EXPECT_EQ(m.find('\n'), std::string::npos) << m;
    }
  }
  // written only when on: a default config's JSON has no such key (its bytes are unchanged)
  EXPECT_FALSE(config::to_json(cfg).contains("particle_grid"));
  cfg.particle_grid = 4;
  EXPECT_EQ(config::to_json(cfg).at("particle_grid"), 4);
}

TEST(ClothFold, ResolutionsKeepThePhysicalSizes) {
  const auto cpu = ClothFoldConfig::named("cpu"), sg = ClothFoldConfig::named("softgym");
  EXPECT_EQ(sg.side_count(60), 60);
  EXPECT_EQ(sg.side_count(119), 119);
  for (int n : {60, 77, 96, 119})  // same side length within half a coarse cell
    EXPECT_NEAR((cpu.side_count(n) - 1) * cpu.spacing, (n - 1) * 0.00625, 0.5 * cpu.spacing + 1e-12);
  EXPECT_THROW(ClothFoldConfig::named("gpu"), Error);
}

TEST(ClothFold, ResetPlacesClothAndPickersAsSoftGym) {
  Single s(small_config());
  s.batch.env(0).reset(11, s.slot());
  const ClothFold& e = s.env;
  EXPECT_GE(e.dimx(), 15);
  EXPECT_LE(e.dimx(), 18);
  const Eigen::VectorXd x  = e.positions();
  const Eigen::Vector3d p0 = x.segment<3>(0), p1 = x.segment<3>(3 * e.dimx() * (e.dimy() - 1));
  Eigen::Vector3d       c  = 0.5 * (p0 + p1);
  c.y()                    = 0.1;
  // (placed from the variation's positions; the reset frame then moves the cloth by ~1e-8 m)
  EXPECT_LT((e.pickers()[0] - (c + Eigen::Vector3d(0, 0, 0.1))).norm(), 1e-6);
  EXPECT_LT((e.pickers()[1] - (c - Eigen::Vector3d(0, 0, 0.1))).norm(), 1e-6);
  // settled flat near y = 0.005 (sunk by the smoothed contact's sqrt(2 delta g / kappa)) and
  // centred on the origin
  const ClothPhysics ph;
  const double       rest = 0.005 - std::sqrt(2.0 * ph.contact_smooth * ph.gravity / ph.contact_kappa);
  Eigen::Vector3d    mean = Eigen::Vector3d::Zero();
  for (int p = 0; p < e.dimx() * e.dimy(); ++p) {
    EXPECT_NEAR(x[3 * p + 1], rest, 2e-4);
    mean += x.segment<3>(3 * p);
  }
  mean /= e.dimx() * e.dimy();
  EXPECT_LT(std::hypot(mean.x(), mean.z()), 1e-3);
  EXPECT_FLOAT_EQ(s.field("normalized_performance"), 0.0f);
  EXPECT_LT(e.initial_performance(), 0.0);
  // key points: corners 0, dimx*(dimy-1), dimx-1, n-1, then the pickers
  const std::array<int, 4> corners{0, e.dimx() * (e.dimy() - 1), e.dimx() - 1, e.dimx() * e.dimy() - 1};
  for (int k = 0; k < 4; ++k)
    EXPECT_FLOAT_EQ(s.field("key_point", 3 * k + 2), static_cast<float>(x[3 * corners[static_cast<std::size_t>(k)] + 2]));
  EXPECT_FLOAT_EQ(s.field("key_point", 12 + 1), 0.1f);
}

TEST(ClothFold, PickerHeightAndWorkspaceAreClamped) {
  Single s(small_config());
  s.env.reset(3, s.slot());
  const Eigen::Vector3d start = s.env.pickers()[0];
  const std::vector<float> down_left{-1, -1, -1, -1, 1, 1, 1, -1};
  for (int t = 0; t < 12; ++t) ASSERT_FALSE(s.env.step(down_left, s.slot()).failed) << s.env.last_failure();
  // y >= low + radius = 0.05; x >= (centre - 0.7) + 0.05; z >= (centre - 0.4) + 0.05
  EXPECT_DOUBLE_EQ(s.env.pickers()[0].y(), 0.05);
  EXPECT_DOUBLE_EQ(s.env.pickers()[0].x(), start.x() - 0.7 + 0.05);
  EXPECT_DOUBLE_EQ(s.env.pickers()[0].z(), start.z() - 0.1 - 0.4 + 0.05);
  EXPECT_DOUBLE_EQ(s.env.pickers()[1].y(), 0.45);
  // 12 steps x 8 frames x 0.01 m = 0.96 m > the 0.6 m to the far x bound
  EXPECT_DOUBLE_EQ(s.env.pickers()[1].x(), start.x() + 0.7 - 0.05);
}

TEST(ClothFold, PicksTheNearestParticleAndCarriesIt) {
  Single s(small_config());
  ClothFold&         e = s.env;
  std::vector<float> a{0, -1, 0, -1, 0, 0, 0, -1};
  Eigen::VectorXd    x;
  int                best = -1;
  double             bd   = 1e9;
  // picker 0 starts 0.1 m from the column-0 edge's midpoint along z; on a rotated cloth it may
  // not be over the cloth: take the first episode seed where, lowered to its floor (y = 0.05), it
  // has a particle clearly within reach (0.06125 m)
  for (std::uint64_t seed = 5; seed < 25 && !(bd < 0.06); ++seed) {
    e.reset(seed, s.slot());
    e.step(a, s.slot());  // lower picker 0, pick off
    ASSERT_DOUBLE_EQ(e.pickers()[0].y(), 0.05);
    EXPECT_EQ(e.held()[0], -1);
    // the particle the env must pick: nearest to the picker centre
    x  = e.positions();
    bd = 1e9;
    for (int p = 0; p < e.dimx() * e.dimy(); ++p) {
      const double d = (x.segment<3>(3 * p) - e.pickers()[0]).norm();
      if (d < bd) bd = d, best = p;
    }
  }
  ASSERT_LT(bd, 0.06);
  const Eigen::Vector3d before = e.pickers()[0];
  const Eigen::Vector3d xp     = x.segment<3>(3 * best);
  a                            = {0, 1, 0, 1, 0, 0, 0, -1};  // pick and lift 8 cm
  ASSERT_FALSE(e.step(a, s.slot()).failed) << e.last_failure();
  EXPECT_EQ(e.held()[0], best);
  EXPECT_EQ(e.held()[1], -1);  // picker 1 never asked
  const Eigen::Vector3d moved = e.pickers()[0] - before;
  EXPECT_NEAR(moved.y(), 0.08, 1e-12);
  // kinematic while held: displaced by exactly the picker's displacement
  EXPECT_LT((e.positions().segment<3>(3 * best) - (xp + moved)).norm(), 1e-6);
  // release: it falls back
  a = {0, 0, 0, -1, 0, 0, 0, -1};
  for (int t = 0; t < 3; ++t) e.step(a, s.slot());
  EXPECT_EQ(e.held()[0], -1);
  EXPECT_LT(e.positions()[3 * best + 1], 0.03);
}

// max_hold_stretch: two pickers holding two particles and pulled apart stop where the particles
// are that many rest distances apart (random actions tore cloths this way and failed the solver,
// docs/journal/clothfold_simulator.md); off, SoftGym's rule, they go on.
double held_stretch_after_pulling_apart(double max_hold_stretch) {
  ClothFoldConfig cfg  = small_config();
  cfg.max_hold_stretch = max_hold_stretch;
  Single          s(cfg);
  ClothFold&      e    = s.env;
  const int       dimx = 12, dimy = 12;
  const double    h    = cfg.spacing;
  Eigen::VectorXd x0(3 * dimx * dimy);  // flat on the ground, the column-0 edge along z at x = 0
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx; ++c) x0.segment<3>(3 * (r * dimx + c)) = Eigen::Vector3d(c * h, 0.0046, r * h);
  e.reset_to(dimx, dimy, x0, s.slot());
  // both pickers start over the column-0 edge, 0.2 m apart along z: down, pick, lift, then pull
  // apart along z at full speed for one env step (0.16 m more)
  const auto act = [&](std::vector<float> a) { return e.step(a, s.slot()); };
  act({0, -1, 0, -1, 0, -1, 0, -1});
  for (int t = 0; t < 2; ++t) act({0, 0.5f, 0, 1, 0, 0.5f, 0, 1});
  EXPECT_GE(e.held()[0], 0);
  EXPECT_GE(e.held()[1], 0);
  const auto grid = [&](int p) -> Eigen::Vector2d { return Eigen::Vector2d(p % dimx, p / dimx) * h; };
  const double rest = (grid(e.held()[0]) - grid(e.held()[1])).norm();
  const double before = (e.positions().segment<3>(3 * e.held()[0]) - e.positions().segment<3>(3 * e.held()[1])).norm();
  EXPECT_LT(before, 1.5 * rest) << "the test needs a pair not yet stretched";
  EXPECT_FALSE(act({0, 0, 1, 1, 0, 0, -1, 1}).failed) << e.last_failure();
  const Eigen::VectorXd x = e.positions();
  return (x.segment<3>(3 * e.held()[0]) - x.segment<3>(3 * e.held()[1])).norm() / rest;
}

TEST(ClothFold, PickersStopWhereTheyWouldOverstretchWhatTheyHold) {
  const double limited = held_stretch_after_pulling_apart(1.5), free = held_stretch_after_pulling_apart(0.0);
  std::printf("held particles pulled apart: %.4f rest distances with max_hold_stretch 1.5, %.4f without\n", limited, free);
  // the pickers stop at 1.5 exactly; a held particle follows its picker through a velocity change
  // to within half a millimetre (the integrator's history), here 0.2 % of the rest distance
  EXPECT_LE(limited, 1.51);
  EXPECT_GT(limited, 1.4);  // cut short, not refused: the pickers went as far as the limit allows
  EXPECT_GT(free, 1.5);     // the check can fail: without the limit the pair is pulled past it
}

TEST(ClothFold, NothingIsPickedOutOfReach) {
  Single s(small_config());
  s.env.reset(5, s.slot());
  // the pickers start at y = 0.1, 0.095 m above the cloth: out of reach
  const std::vector<float> a{0, 0, 0, 1, 0, 0, 0, 1};
  s.env.step(a, s.slot());
  EXPECT_EQ(s.env.held()[0], -1);
  EXPECT_EQ(s.env.held()[1], -1);
}

std::uint64_t rollout_hash(int threads) {
  const runtime::ThreadLimit limit(threads);
  Batch<ClothFold>           batch(small_config(), 3);
  std::vector<std::uint64_t> seeds{101, 202, 303};
  runtime::reset_all(batch, seeds);
  std::mt19937                          rng(9);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float>                    actions(3 * 8);
  Hasher                                h;
  for (int t = 0; t < 3; ++t) {
    for (float& a : actions) a = u(rng);
    runtime::step_all(batch, actions);
    h.add(std::span<const float>(batch.buffers().field<float>("key_point")));
    h.add(std::span<const float>(batch.buffers().field<float>("normalized_performance")));
    h.add(batch.reward());
    h.add(batch.failed());
  }
  for (int i = 0; i < 3; ++i) {
    const Eigen::VectorXd x = batch.env(i).positions();
    h.add(std::span<const double>(x.data(), static_cast<std::size_t>(x.size())));
  }
  return h.digest();
}

TEST(ClothFold, SameHashAtOneAndTwoThreads) { EXPECT_EQ(rollout_hash(1), rollout_hash(2)); }

// variation_by_index: reset(k) starts the k-th id of the split (`loom demos`: demo i on id i / 8),
// and an explicit training count (VariationSet::train) replaces SoftGym's 80 %; an index past the
// split is an error naming it.
TEST(ClothFold, VariationByIndexStartsTheSeedthIdOfTheSplit) {
  ClothFoldConfig cfg = small_config();
  auto            set = std::make_shared<VariationSet>(generate_variations(cfg, 3, 7));
  set->train          = 2;
  cfg.variations      = set;
  cfg.variation_by_index = true;
  ClothFoldConfig ev  = cfg;
  ev.eval             = true;
  Single tr(cfg), e(ev);
  for (std::uint64_t k = 0; k < 2; ++k) {
    tr.env.reset(k, tr.slot());
    EXPECT_EQ(tr.env.variation_id(), static_cast<int>(k));
    EXPECT_EQ(tr.env.dimx(), set->items[k].dimx);
  }
  e.env.reset(0, e.slot());
  EXPECT_EQ(e.env.variation_id(), 2);
  try {
    tr.env.reset(2, tr.slot());
    ADD_FAILURE() << "expected an error";
  } catch (const Error& err) {
    EXPECT_NE(std::string(err.what()).find("variation index 2 is outside the 2 training ids"), std::string::npos) << err.what();
  }
}

TEST(ClothFold, VariationsRoundTripAndSplitTrainFromEval) {
  const ClothFoldConfig cfg = small_config();
  const VariationSet    set = generate_variations(cfg, 5, 42);
  ASSERT_EQ(set.items.size(), 5u);
  EXPECT_EQ(set.train_count(), 4);
  const auto path = test::scratch_dir() / "vars.bin";
  save_variations(path, set);
  const VariationSet back = load_variations(path);
  ASSERT_EQ(back.items.size(), 5u);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(back.items[i].dimx, set.items[i].dimx);
    EXPECT_EQ(back.items[i].angle, set.items[i].angle);
    EXPECT_EQ(back.items[i].positions, set.items[i].positions);
    EXPECT_GE(set.items[i].angle, -M_PI / 4);
    EXPECT_LT(set.items[i].angle, M_PI / 4);
    // SoftGym's rotate_particles (x' = c x - s z, z' = s x + c z) turns the grid's +x (columns)
    // toward (cos a, sin a) in world (x, z): row 0's first and last particles
    const auto&  q  = set.items[i].positions;
    const auto   l  = static_cast<Eigen::Index>(3 * (set.items[i].dimx - 1));
    const double dx = q[l] - q[0], dz = q[l + 2] - q[2];
    EXPECT_NEAR(std::atan2(dz, dx), set.items[i].angle, 0.01) << "variation " << i;
  }
  // reproducible from the seed: item 2 regenerated alone is identical
  EXPECT_EQ(generate_variation(cfg, variation_seed(42, 2)).positions, set.items[2].positions);

  auto shared = std::make_shared<const VariationSet>(back);
  ClothFoldConfig train = cfg, eval = cfg;
  train.variations = eval.variations = shared;
  eval.eval                          = true;
  Single tr(train), ev(eval);
  for (std::uint64_t seed = 0; seed < 12; ++seed) {
    tr.env.reset(seed, tr.slot());
    ev.env.reset(seed, ev.slot());
    EXPECT_LT(tr.env.variation_id(), 4);
    EXPECT_EQ(ev.env.variation_id(), 4);
    EXPECT_EQ(tr.field("variation"), static_cast<float>(tr.env.variation_id()));
  }
  // a corrupt file is a clear error naming it
  {
    std::string bytes(64, 'x');
    write_file_atomically(path, bytes);
    try {
      load_variations(path);
      ADD_FAILURE() << "expected an error";
    } catch (const Error& err) {
      EXPECT_NE(std::string(err.what()).find("vars.bin"), std::string::npos) << err.what();
    }
  }
  ClothFoldConfig wrong = train;
  wrong.spacing         = 0.0125;
  EXPECT_THROW(ClothFold{wrong}, Error);
}

// A failure ends the episode (the env no longer starts another cloth by itself: envs/batch_env.h):
// it is reported and counted, the env is back in its state before the failed step, further steps
// do not simulate and report failed again, and a reset starts a new episode.
TEST(ClothFold, FailureEndsTheEpisodeInItsLastGoodState) {
  ClothFoldConfig cfg = small_config();
  cfg.max_speed       = 0.05;  // any real motion counts as a runaway
  Single s(cfg);
  s.env.reset(8, s.slot());
  // pick the edge and yank it up at 1 m/s
  const std::vector<float> a{0, -1, 0, 1, 0, -1, 0, 1};
  const std::vector<float> b{0, 1, 0, 1, 0, 1, 0, 1};
  Eigen::VectorXd          before     = s.env.positions();
  auto                     kp_before  = s.batch.buffers().field<float>("key_point");
  std::vector<float>       key_before(kp_before.begin(), kp_before.end());
  int                      step_before = s.env.step_count();
  StepOutcome              out         = s.env.step(a, s.slot());
  if (!out.failed) {
    before      = s.env.positions();
    key_before.assign(kp_before.begin(), kp_before.end());
    step_before = s.env.step_count();
    out         = s.env.step(b, s.slot());
  }
  ASSERT_TRUE(out.failed);
  EXPECT_TRUE(out.truncated);  // cut short by the failure, not the task's end: a learner may bootstrap
  EXPECT_FALSE(out.terminated);
  EXPECT_EQ(s.field("failure"), static_cast<float>(Failure::runaway));
  EXPECT_EQ(s.env.failure_counts()[static_cast<std::size_t>(Failure::runaway)], 1u);
  EXPECT_NE(s.env.last_failure().find("speed"), std::string::npos) << s.env.last_failure();
  EXPECT_EQ(s.env.step_count(), step_before);  // the same episode, not a fresh one
  EXPECT_EQ(s.env.positions(), before);        // the cloth before the failed step
  auto kp = s.batch.buffers().field<float>("key_point");
  EXPECT_EQ(std::vector<float>(kp.begin(), kp.end()), key_before);
  // the episode is over: a still step moves nothing and reports failed again, not counted again
  const std::vector<float> still(8, 0.0f);
  const StepOutcome again = s.env.step(still, s.slot());
  EXPECT_TRUE(again.failed && again.truncated);
  EXPECT_EQ(s.env.positions(), before);
  EXPECT_EQ(s.env.failure_counts()[static_cast<std::size_t>(Failure::runaway)], 1u);
  // a reset starts the next episode
  s.env.reset(9, s.slot());
  EXPECT_EQ(s.env.step_count(), 0);
  EXPECT_EQ(s.field("failure"), 0.0f);
  EXPECT_FALSE(s.env.step(still, s.slot()).failed);
  EXPECT_EQ(s.field("failure"), 0.0f);
}

}  // namespace
}  // namespace loom::envs::cloth
