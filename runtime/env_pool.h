// Runs a batched env's ranges in parallel on oneTBB. Envs are independent and each one draws only
// from its own seed, so the results do not depend on how indices are split among threads.
#pragma once

#include <oneapi/tbb/blocked_range.h>
#include <oneapi/tbb/parallel_for.h>

#include <cstdint>
#include <memory>
#include <span>

#include "envs/batch_env.h"

namespace loom::runtime {

template <typename E>
void reset_all(envs::Batch<E>& batch, std::span<const std::uint64_t> seeds, int grain = 1) {
  LOOM_CHECK(static_cast<int>(seeds.size()) == batch.size(), "need {} seeds, got {}", batch.size(),
             seeds.size());
  oneapi::tbb::parallel_for(oneapi::tbb::blocked_range<int>(0, batch.size(), grain),
                            [&](const auto& r) { batch.reset_range(r.begin(), r.end(), seeds); });
}

template <typename E>
void step_all(envs::Batch<E>& batch, std::span<const float> actions, int grain = 1) {
  LOOM_CHECK(actions.size() == static_cast<std::size_t>(batch.size() * batch.spec().action_dim),
             "actions must be [{}, {}], got {} values", batch.size(), batch.spec().action_dim,
             actions.size());
  oneapi::tbb::parallel_for(oneapi::tbb::blocked_range<int>(0, batch.size(), grain),
                            [&](const auto& r) { batch.step_range(r.begin(), r.end(), actions); });
}

// Any batched env behind one interface, so the rollout, the demo writer and RL code run on every
// task without being templates. Each call covers the whole batch (one virtual call per batch step).
class BatchedEnv {
 public:
  virtual ~BatchedEnv() = default;
  virtual int                           size() const                              = 0;
  virtual const envs::EnvSpec&          spec() const                              = 0;
  virtual envs::BatchBuffers&           buffers()                                 = 0;
  virtual void                          reset(std::span<const std::uint64_t> seeds) = 0;  // every env, in parallel
  virtual void                          step(std::span<const float> actions)      = 0;  // [N, action_dim], in parallel
  virtual std::span<const float>        reward() const                            = 0;
  virtual std::span<const std::uint8_t> terminated() const                        = 0;  // task solved / terminal
  virtual std::span<const std::uint8_t> truncated() const                         = 0;  // the env's time limit
  virtual std::span<const std::uint8_t> failed() const                            = 0;  // numerical failure
};

template <envs::BatchEnv E>
class BatchOf final : public BatchedEnv {
 public:
  BatchOf(const typename E::Config& cfg, int num_envs) : batch_(cfg, num_envs) {}
  envs::Batch<E>&                batch() { return batch_; }
  int                            size() const override { return batch_.size(); }
  const envs::EnvSpec&           spec() const override { return batch_.spec(); }
  envs::BatchBuffers&            buffers() override { return batch_.buffers(); }
  void                           reset(std::span<const std::uint64_t> seeds) override { reset_all(batch_, seeds); }
  void                           step(std::span<const float> actions) override { step_all(batch_, actions); }
  std::span<const float>         reward() const override { return batch_.reward(); }
  std::span<const std::uint8_t>  terminated() const override { return batch_.terminated(); }
  std::span<const std::uint8_t>  truncated() const override { return batch_.truncated(); }
  std::span<const std::uint8_t>  failed() const override { return batch_.failed(); }

 private:
  envs::Batch<E> batch_;
};

}  // namespace loom::runtime
