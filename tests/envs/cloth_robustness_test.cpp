// Random and extreme actions (full-speed bang-bang, NaN and out-of-range values, picks
// everywhere) never crash the cloth env or leave NaN in its outputs; every failed step is reported
// and counted, and the batch's auto-reset starts the env's next episode. A larger run is `loom_cloth_bench --policy extreme`
// (envs/cloth/README.md).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "envs/cloth/cloth_fold.h"
#include "runtime/env_pool.h"

namespace loom::envs::cloth {
namespace {

TEST(ClothFoldRobustness, RandomAndExtremeActionsNeverCrash) {
  ClothFoldConfig cfg = ClothFoldConfig::cpu();
  cfg.max_side_sg     = 67;  // small cloths: the debug build stays fast
  const int        num_envs = 2, episodes = 2, steps = 5;
  Batch<ClothFold> batch(cfg, num_envs, AutoReset::on_episode_end);
  std::mt19937_64  rng(2024);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float>         actions(static_cast<std::size_t>(num_envs) * 8);
  std::uint64_t              reported = 0;
  for (int e = 0; e < episodes; ++e) {
    std::vector<std::uint64_t> seeds{rng(), rng()};
    runtime::reset_all(batch, seeds);
    for (int t = 0; t < steps; ++t) {
      for (float& a : actions) {
        switch (rng() % 6) {
          case 0: a = std::numeric_limits<float>::quiet_NaN(); break;
          case 1: a = 1e6f; break;
          case 2: a = (rng() & 1) ? 1.0f : -1.0f; break;
          default: a = u(rng);
        }
      }
      runtime::step_all(batch, actions);
      for (int i = 0; i < num_envs; ++i) {
        const auto u8 = static_cast<std::size_t>(i);
        reported += batch.failed()[u8];
        const float fail_code = batch.buffers().field<float>("failure")[u8];
        EXPECT_EQ(fail_code != 0.0f, batch.failed()[u8] != 0);
        if (batch.restarted()[u8]) {
          EXPECT_EQ(batch.env(i).step_count(), 0);  // a new episode, not a step
        }
      }
      for (float v : batch.buffers().field<float>("key_point")) ASSERT_TRUE(std::isfinite(v));
      for (float v : batch.buffers().field<float>("normalized_performance")) ASSERT_TRUE(std::isfinite(v));
      for (float r : batch.reward()) ASSERT_TRUE(std::isfinite(r));
    }
  }
  std::uint64_t counted = 0;
  for (int i = 0; i < num_envs; ++i)
    for (std::uint64_t c : batch.env(i).failure_counts()) counted += c;
  EXPECT_EQ(counted, reported);  // every failure is both reported and counted
  std::uint64_t batch_count = 0;
  for (std::uint32_t c : batch.failures()) batch_count += c;
  EXPECT_EQ(batch_count, reported);
  std::printf("robustness: %d episodes x %d envs x %d steps, %llu failed steps\n", episodes, num_envs, steps,
              static_cast<unsigned long long>(reported));
}

}  // namespace
}  // namespace loom::envs::cloth
