// The batched-env contract on a tiny env: rows land in the right slots, and results are the same
// at any thread count and grain size.
#include "runtime/env_pool.h"

#include <gtest/gtest.h>

#include <random>

#include "common/hash.h"
#include "runtime/threads.h"

namespace loom {
namespace {

// A random walk: state += action + noise from the env's own seed; fails when |state| > limit.
class WalkEnv {
 public:
  struct Config {
    float limit = 50.0f;
  };
  struct State {
    std::mt19937 rng;
    float        pos = 0.0f;
  };
  static envs::EnvSpec spec(const Config&) {
    return {.task = "walk", .action_dim = 1, .max_steps = 100,
            .fields = {{.name = "pos", .shape = {1}}, {.name = "pixels", .shape = {2, 2}, .dtype = envs::DType::u8}}};
  }
  explicit WalkEnv(const Config& cfg) : cfg_(cfg) {}
  void reset(std::uint64_t seed, const envs::Slot& out) {
    rng_.seed(seed);
    pos_ = 0.0f;
    write(out);
  }
  envs::StepOutcome step(std::span<const float> action, const envs::Slot& out) {
    pos_ += action[0] + std::normal_distribution<float>(0.0f, 1.0f)(rng_);
    write(out);
    return {.reward = -std::abs(pos_), .terminated = false, .truncated = false, .failed = std::abs(pos_) > cfg_.limit};
  }
  State save() const { return {rng_, pos_}; }
  void  restore(const State& s, const envs::Slot& out) {
    rng_ = s.rng;
    pos_ = s.pos;
    write(out);
  }

 private:
  void write(const envs::Slot& out) const {
    out.f32(0)[0] = pos_;
    for (int k = 0; k < 4; ++k) out.u8(1)[k] = static_cast<std::uint8_t>(static_cast<int>(pos_) & 0xff);
  }
  Config       cfg_;
  std::mt19937 rng_;
  float        pos_ = 0.0f;
};

std::uint64_t run(int threads, int grain) {
  const runtime::ThreadLimit limit(threads);
  envs::Batch<WalkEnv>       batch({.limit = 20.0f}, 37);
  std::vector<std::uint64_t> seeds(37);
  for (int i = 0; i < 37; ++i) seeds[static_cast<std::size_t>(i)] = 1000 + static_cast<std::uint64_t>(i);
  runtime::reset_all(batch, seeds, grain);
  std::vector<float> actions(37, 0.5f);
  Hasher             h;
  for (int t = 0; t < 50; ++t) {
    runtime::step_all(batch, actions, grain);
    h.add(std::span<const float>(batch.buffers().field<float>("pos")));
    h.add(std::span<const std::uint8_t>(batch.buffers().field<std::uint8_t>("pixels")));
    h.add(batch.reward());
    h.add(batch.failed());
  }
  return h.digest();
}

TEST(EnvPool, RowsLandInTheirEnvsSlots) {
  envs::Batch<WalkEnv>       batch({}, 3);
  std::vector<std::uint64_t> seeds{1, 2, 1};
  runtime::reset_all(batch, seeds);
  std::vector<float> actions{1.0f, 2.0f, 1.0f};
  runtime::step_all(batch, actions);
  const auto pos = batch.buffers().field<float>("pos");
  EXPECT_EQ(pos[0], pos[2]);  // same seed, same action
  EXPECT_NE(pos[0], pos[1]);
  EXPECT_EQ(batch.reward()[0], -std::abs(pos[0]));
}

TEST(EnvPool, SameHashAtAnyThreadCountAndGrain) {
  const std::uint64_t ref = run(1, 1);
  EXPECT_EQ(run(2, 1), ref);
  EXPECT_EQ(run(2, 5), ref);
  EXPECT_EQ(run(4, 3), ref);
}

TEST(EnvPool, FailuresAreCountedPerEnv) {
  envs::Batch<WalkEnv>       batch({.limit = 0.5f}, 4);
  std::vector<std::uint64_t> seeds{1, 2, 3, 4};
  runtime::reset_all(batch, seeds);
  std::vector<float> actions(4, 10.0f);
  runtime::step_all(batch, actions);
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(batch.failed()[static_cast<std::size_t>(i)], 1);
    EXPECT_EQ(batch.failures()[static_cast<std::size_t>(i)], 1u);
  }
}

TEST(EnvPool, WrongActionCountIsAnError) {
  envs::Batch<WalkEnv> batch({}, 4);
  std::vector<float>   actions(3, 0.0f);
  EXPECT_THROW(runtime::step_all(batch, actions), Error);
}

}  // namespace
}  // namespace loom
