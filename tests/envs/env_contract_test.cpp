// The env contract of envs/batch_env.h on both envs: the compile-time check, terminated /
// truncated / failed, the batch's auto-reset with derived episode seeds, and save/restore
// (restore then step = the uninterrupted run, bit for bit, in a fresh env and in a used one).
#include <gtest/gtest.h>

#include <cstring>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "common/error.h"
#include "envs/batch_env.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/pusht/pusht.h"
#include "runtime/env_pool.h"

namespace loom::envs {
namespace {

using cloth::ClothFold;
using cloth::ClothFoldConfig;
using pusht::PushT;
using pusht::PushTConfig;

// A type missing save/restore is not an env: Batch<NotAnEnv> would not compile.
struct NotAnEnv {
  struct Config {};
  static EnvSpec spec(const Config&) { return {}; }
  explicit NotAnEnv(const Config&) {}
  void        reset(std::uint64_t, const Slot&) {}
  StepOutcome step(std::span<const float>, const Slot&) { return {}; }
};
static_assert(BatchEnv<PushT>);
static_assert(BatchEnv<ClothFold>);
static_assert(!BatchEnv<NotAnEnv>);

// Everything one step shows a caller: every field's bytes, the reward and the three flags.
template <typename E>
std::vector<std::byte> observe(Batch<E>& batch, int i, const StepOutcome& out) {
  std::vector<std::byte> b;
  for (std::size_t k = 0; k < batch.spec().fields.size(); ++k) {
    const std::byte* row = batch.buffers().row(static_cast<int>(k), i);
    b.insert(b.end(), row, row + batch.spec().fields[k].bytes());
  }
  const float r = out.reward;
  b.insert(b.end(), reinterpret_cast<const std::byte*>(&r), reinterpret_cast<const std::byte*>(&r) + sizeof r);
  for (bool f : {out.terminated, out.truncated, out.failed}) b.push_back(std::byte{f});
  return b;
}

// Steps env i of `batch` through actions[from, to) (each action_dim wide), one observation each.
template <typename E>
std::vector<std::vector<std::byte>> run(Batch<E>& batch, int i, const std::vector<float>& actions, int from, int to) {
  const auto                          a = static_cast<std::size_t>(batch.spec().action_dim);
  std::vector<std::vector<std::byte>> obs;
  for (int t = from; t < to; ++t) {
    const StepOutcome out = batch.env(i).step(std::span(actions).subspan(static_cast<std::size_t>(t) * a, a),
                                              batch.buffers().slot(i));
    obs.push_back(observe(batch, i, out));
  }
  return obs;
}

// The save/restore property for env type E: an episode of n steps saved at step k; the saved state
// restored into a fresh env and into a used one (stepped elsewhere since) gives the same steps
// k..n, bit for bit, and the observation restore() writes is the one at step k.
template <typename E>
void expect_restore_replays_exactly(const typename E::Config& cfg, std::uint64_t seed, std::uint64_t other_seed,
                                    const std::vector<float>& actions, int k, int n) {
  Batch<E> batch(cfg, 3);  // env 0: the uninterrupted run; 1: fresh; 2: used
  std::vector<std::uint64_t> seeds{seed, seed, other_seed};
  runtime::reset_all(batch, seeds);
  run(batch, 0, actions, 0, k);
  const std::vector<std::byte> at_k = observe(batch, 0, {});
  const typename E::State      saved = batch.env(0).save();
  const auto                   ref   = run(batch, 0, actions, k, n);

  run(batch, 2, actions, 0, n);  // env 2 steps another episode first
  for (int i : {1, 2}) {
    batch.env(i).restore(saved, batch.buffers().slot(i));
    EXPECT_EQ(observe(batch, i, {}), at_k) << "env " << i << ": the observation restore() writes";
    const auto got = run(batch, i, actions, k, n);
    ASSERT_EQ(got.size(), ref.size());
    for (std::size_t t = 0; t < ref.size(); ++t)
      ASSERT_EQ(got[t], ref[t]) << "env " << i << " (" << (i == 1 ? "fresh" : "used") << "), step " << k + static_cast<int>(t) + 1;
  }
  // and once more into the env that saved it, after it went on to step n
  batch.env(0).restore(saved, batch.buffers().slot(0));
  EXPECT_EQ(run(batch, 0, actions, k, n), ref) << "the saving env itself";
}

// Targets near the block so the agent pushes it: contacts and Chipmunk's warm-started impulses
// carry over the saved step.
std::vector<float> pushing_targets(std::uint64_t seed, int n) {
  const pusht::PushTState s = pusht::reference_reset_draw(seed);
  std::mt19937                          rng(5);
  std::normal_distribution<float>       jitter(0.0f, 40.0f);
  std::vector<float>                    a;
  for (int t = 0; t < n; ++t) {
    a.push_back(static_cast<float>(s.block_x) + jitter(rng));
    a.push_back(static_cast<float>(s.block_y) + jitter(rng));
  }
  return a;
}

TEST(EnvContract, PushTRestoreThenStepIsTheUninterruptedRun) {
  const std::vector<float> a = pushing_targets(3, 80);
  // Saved at steps 1, 6 and 16 the block is being pushed: setting the bodies' positions and
  // velocities in a new space (no contact cache) already differs at the next step there.
  for (int k : {1, 6, 16, 30, 79}) {
    SCOPED_TRACE("saved at step " + std::to_string(k));
    expect_restore_replays_exactly<PushT>(PushTConfig{}, 3, 17, a, k, 80);
  }
  PushTConfig image;
  image.render_image = true;  // the image field too
  expect_restore_replays_exactly<PushT>(image, 3, 17, a, 30, 40);
}

TEST(EnvContract, PushTEpisodeContactsTheBlock) {  // the restore test above is not a trivial one
  PushT                    env({});
  const std::vector<float> a = pushing_targets(3, 30);
  env.reset(3, Slot{});
  const pusht::PushTState s0 = env.state();
  int                     contacts = 0;
  for (int t = 0; t < 30; ++t) {
    env.step(std::span(a).subspan(2 * static_cast<std::size_t>(t), 2), Slot{});
    contacts += env.n_contacts();
  }
  EXPECT_GT(contacts, 0);
  EXPECT_NE(env.state().block_x, s0.block_x);
}

ClothFoldConfig small_cloth() {
  ClothFoldConfig c = ClothFoldConfig::cpu();
  c.max_side_sg     = 67;  // 15..18 particles per side: the debug build stays fast
  c.privileged      = true;
  return c;
}

// Pick near the pickers' start and drag: picks, releases and a held particle around step k.
std::vector<float> cloth_actions(int n) {
  std::mt19937                          rng(11);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float>                    a;
  for (int t = 0; t < n; ++t)
    for (int p = 0; p < 2; ++p) {
      a.push_back(u(rng));
      a.push_back(t < 2 ? -1.0f : u(rng));  // down to the cloth first
      a.push_back(u(rng));
      a.push_back(t % 3 == 2 ? -1.0f : 1.0f);  // pick, release every third step
    }
  return a;
}

TEST(EnvContract, ClothFoldRestoreThenStepIsTheUninterruptedRun) {
  expect_restore_replays_exactly<ClothFold>(small_cloth(), 4, 8, cloth_actions(7), 4, 7);
}

TEST(EnvContract, RestoringAStateFromAnotherConfigIsAnError) {
  PushT a({});
  a.reset(1, Slot{});
  PushTConfig other;
  other.legacy_set_state = false;
  PushT b(other);
  try {
    b.restore(a.save(), Slot{});
    ADD_FAILURE() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("legacy_set_state"), std::string::npos) << e.what();
  }
  EXPECT_THROW(b.restore(PushT(other).save(), Slot{}), Error);  // never reset

  Batch<ClothFold> cloth(small_cloth(), 1);
  std::vector<std::uint64_t> seeds{2};
  runtime::reset_all(cloth, seeds);
  ClothFoldConfig coarse = small_cloth();
  coarse.frame_dt        = 0.02;
  Batch<ClothFold> wrong(coarse, 1);
  try {
    wrong.env(0).restore(cloth.env(0).save(), wrong.buffers().slot(0));
    ADD_FAILURE() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("frame_dt 0.01"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("frame_dt 0.02"), std::string::npos) << e.what();
  }
}

TEST(EnvContract, PushTTruncatesAtMaxStepsAndTerminatesOnSuccess) {
  PushTConfig cfg;
  cfg.max_steps = 4;
  PushT env(cfg);
  env.reset(1, Slot{});
  for (int t = 1; t <= 5; ++t) {
    const StepOutcome o = env.step(100, 100, Slot{});
    EXPECT_FALSE(o.terminated);
    EXPECT_EQ(o.truncated, t >= 4) << "step " << t;
    if (t == 4) {
      EXPECT_NO_THROW(env.save());
    }
  }
  EXPECT_THROW(env.save(), Error);  // past the limit the replay log (reserved for max_steps) has ended
  // the block on the goal pose (origin set after the angle): success, so terminated, not truncated
  cfg.legacy_set_state = false;
  PushT on_goal(cfg);
  on_goal.reset_to_state({60, 60, 256, 256, M_PI / 4}, Slot{});
  for (int t = 1; t <= 4; ++t) {
    const StepOutcome o = on_goal.step(60, 60, Slot{});
    EXPECT_TRUE(o.terminated);
    EXPECT_FALSE(o.truncated);
  }
}

TEST(EnvContract, EpisodeSeedsDeriveFromTheEnvSeedAndIndex) {
  EXPECT_EQ(episode_seed(123, 0), 123u);  // episode 0 is the reset seed itself
  std::set<std::uint64_t> seen;
  for (std::uint64_t e = 1; e <= 1000; ++e) {
    const std::uint64_t s = episode_seed(123, e, 32);
    EXPECT_LT(s, 1ull << 32);
    EXPECT_EQ(s, episode_seed(123, e, 32));
    seen.insert(s);
  }
  EXPECT_EQ(seen.size(), 1000u);
  EXPECT_NE(episode_seed(123, 1), episode_seed(124, 1));
}

// AutoReset::on_episode_end: the step after the one that ended an episode resets the env with the
// next episode seed (its action ignored); the ending step keeps its final observation. Off: the
// env is stepped on.
TEST(EnvContract, BatchAutoResetsPushTAfterTruncation) {
  PushTConfig cfg;
  cfg.max_steps = 3;
  Batch<PushT> on(cfg, 2, AutoReset::on_episode_end), off(cfg, 2);
  std::vector<std::uint64_t> seeds{7, 8};
  runtime::reset_all(on, seeds);
  runtime::reset_all(off, seeds);
  const std::vector<float> still{200, 200, 300, 300};
  for (int t = 1; t <= 3; ++t) {
    runtime::step_all(on, still);
    runtime::step_all(off, still);
  }
  EXPECT_EQ(on.truncated()[0], 1);
  EXPECT_EQ(on.truncated()[1], 1);
  const auto state = [](Batch<PushT>& b, int i) {
    const auto f = b.buffers().field<float>("state");
    return std::vector<float>(f.begin() + 5 * i, f.begin() + 5 * i + 5);
  };
  const std::vector<float> final0 = state(on, 0);
  EXPECT_EQ(final0, state(off, 0));  // the final observation is still there

  runtime::step_all(on, still);
  runtime::step_all(off, still);
  Batch<PushT> ref(cfg, 1);
  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    EXPECT_EQ(on.restarted()[u], 1);
    EXPECT_EQ(on.episode()[u], 1u);
    EXPECT_EQ(on.truncated()[u] | on.terminated()[u] | on.failed()[u], 0);
    EXPECT_EQ(on.current_seed(i), episode_seed(seeds[u], 1, 32));
    std::vector<std::uint64_t> s1{episode_seed(seeds[u], 1, 32)};
    runtime::reset_all(ref, s1);
    EXPECT_EQ(state(on, i), state(ref, 0)) << "env " << i << ": the next episode's first observation";
    EXPECT_EQ(off.restarted()[u], 0);
    EXPECT_EQ(off.episode()[u], 0u);
    EXPECT_EQ(off.truncated()[u], 1);  // stepped on past the limit
  }
  EXPECT_NE(state(on, 0), final0);
  runtime::step_all(on, still);  // an ordinary step of episode 1
  EXPECT_EQ(on.restarted()[0], 0);
  EXPECT_EQ(on.truncated()[0], 0);
}

// Batch::save/restore: env i back to the saved step, its row rewritten and its flags cleared.
TEST(EnvContract, BatchRestoresOneEnvAndClearsItsFlags) {
  PushTConfig cfg;
  cfg.max_steps = 6;
  Batch<PushT>               batch(cfg, 2);
  std::vector<std::uint64_t> seeds{3, 4};
  runtime::reset_all(batch, seeds);
  const std::vector<float> a = pushing_targets(3, 6);
  auto step = [&](int t) {
    const std::vector<float> both{a[2 * static_cast<std::size_t>(t)], a[2 * static_cast<std::size_t>(t) + 1], 250, 250};
    runtime::step_all(batch, both);
    return observe(batch, 0, {.reward     = batch.reward()[0],
                              .terminated = batch.terminated()[0] != 0,
                              .truncated  = batch.truncated()[0] != 0,
                              .failed     = batch.failed()[0] != 0});
  };
  for (int t = 0; t < 3; ++t) step(t);
  const PushT::State saved = batch.save(0);
  std::vector<std::vector<std::byte>> ref;
  for (int t = 3; t < 6; ++t) ref.push_back(step(t));
  ASSERT_EQ(batch.truncated()[0], 1);
  batch.restore(0, saved);
  EXPECT_EQ(batch.truncated()[0], 0);
  EXPECT_EQ(batch.reward()[0], 0.0f);
  for (int t = 3; t < 6; ++t) EXPECT_EQ(step(t), ref[static_cast<std::size_t>(t - 3)]) << "step " << t + 1;
}

TEST(EnvContract, BatchAutoResetsAFailedClothFoldWithTheNextEpisodeSeed) {
  ClothFoldConfig cfg = small_cloth();
  cfg.max_speed       = 0.05;  // any real motion is a runaway
  Batch<ClothFold> batch(cfg, 1, AutoReset::on_episode_end);
  std::vector<std::uint64_t> seeds{8};
  runtime::reset_all(batch, seeds);
  const std::vector<float> yank{0, -1, 0, 1, 0, -1, 0, 1}, up{0, 1, 0, 1, 0, 1, 0, 1};
  runtime::step_all(batch, yank);
  if (!batch.failed()[0]) runtime::step_all(batch, up);
  ASSERT_EQ(batch.failed()[0], 1);
  EXPECT_EQ(batch.failures()[0], 1u);
  runtime::step_all(batch, up);
  EXPECT_EQ(batch.restarted()[0], 1);
  EXPECT_EQ(batch.failed()[0], 0);
  EXPECT_EQ(batch.env(0).step_count(), 0);
  Batch<ClothFold>           ref(cfg, 1);
  std::vector<std::uint64_t> s1{episode_seed(8, 1)};
  runtime::reset_all(ref, s1);
  const Eigen::VectorXd got = batch.env(0).positions(), want = ref.env(0).positions();
  EXPECT_EQ(std::vector<double>(got.begin(), got.end()), std::vector<double>(want.begin(), want.end()));
  EXPECT_EQ(batch.failures()[0], 1u);
}

}  // namespace
}  // namespace loom::envs
