// A whole training step of a small ConditionalUnet1D (runtime::TrainStep, as training uses it):
// forward, MSE on the noise, backward, AdamW.
// The loss falls on a fixed batch, and parameters after several steps are bit-identical at 1 and
// 2 threads and in the reference kernels up to rounding.
#include <gtest/gtest.h>

#include "common/hash.h"
#include "graph/optim.h"
#include "graph/program.h"
#include "common/rng.h"
#include "models/cond_unet1d.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "runtime/train/train_step.h"

namespace loom::models {
namespace {

struct TrainGraph {
  graph::Graph  g;
  graph::Tensor sample, t, cond, noise, loss;
};

CondUnet1dConfig small_config() {
  CondUnet1dConfig c;
  c.down_dims       = {32, 64, 128};
  c.step_embed_dim  = 64;
  c.global_cond_dim = 10;
  return c;
}

void build(TrainGraph& tg, const CondUnet1dConfig& cfg, std::int64_t b) {
  graph::Graph& g = tg.g;
  tg.sample       = g.input("noisy_action", {b, 16, cfg.input_dim});
  tg.t            = g.input("timestep", {b});
  tg.cond         = g.input("global_cond", {b, cfg.global_cond_dim});
  tg.noise        = g.input("noise", {b, 16, cfg.input_dim});
  const graph::Tensor pred = cond_unet1d(graph::Scope(g), tg.sample, tg.t, tg.cond, cfg);
  tg.loss                  = ops::mse_loss(pred, tg.noise);
}

// Runs `steps` AdamW steps on one fixed batch; returns the losses and a hash of the parameters.
std::pair<std::vector<float>, std::uint64_t> train(const graph::Parallel& par, int steps, bool reference = false) {
  TrainGraph tg;
  build(tg, small_config(), 8);
  graph::ParamStore        ps;
  runtime::TrainStepConfig sc;
  sc.adamw   = {.lr = 1e-3};
  sc.workers = par.workers();
  runtime::TrainStep step(tg.g, tg.loss, ps, sc, 42);
  graph::Program&    p = step.program();
  Rng         rng(3);
  for (float& v : p.input(tg.sample)) v = rng.normal();
  for (float& v : p.input(tg.noise)) v = rng.normal();
  for (float& v : p.input(tg.cond)) v = rng.uniform(-1, 1);
  for (float& v : p.input(tg.t)) v = static_cast<float>(rng.below(100));
  std::vector<float> losses;
  for (int s = 0; s < steps; ++s) {
    losses.push_back(step.forward_backward(par, reference));
    step.apply(par, -1.0);
  }
  Hasher h;
  for (const auto& e : ps) h.add(std::span<const float>(e.value.data(), static_cast<std::size_t>(e.value.size())));
  return {losses, h.digest()};
}

TEST(TrainStep, LossFallsOnAFixedBatch) {
  runtime::TbbParallel par(2);
  const auto [losses, hash] = train(par, 8);
  EXPECT_LT(losses.back(), 0.8f * losses.front()) << "first " << losses.front() << " last " << losses.back();
}

TEST(TrainStep, SameBitsAt1And2Threads) {
  const auto a = train(runtime::TbbParallel(1), 3);
  const auto b = train(runtime::TbbParallel(2), 3);
  EXPECT_EQ(a.first, b.first);
  EXPECT_EQ(a.second, b.second);
}

// Every range loop split into single items, last first, on rotating workers: what any thread
// count could do to the kernels, reproducibly and without threads.
class SplitParallel final : public graph::Parallel {
 public:
  int  workers() const override { return 3; }
  void for_range(std::int64_t n, std::int64_t, graph::RangeFn fn) const override {
    for (std::int64_t i = n - 1; i >= 0; --i) fn(i, i + 1, static_cast<int>(i % 3));
  }
};

TEST(TrainStep, SameBitsUnderAdversarialSplitting) {
  const auto a = train(graph::SerialParallel{}, 2);
  const auto b = train(SplitParallel{}, 2);
  EXPECT_EQ(a.first, b.first);
  EXPECT_EQ(a.second, b.second);
}

TEST(TrainStep, FastKernelsMatchReferenceLoss) {
  const auto fast = train(graph::SerialParallel{}, 2);
  const auto ref  = train(graph::SerialParallel{}, 2, true);
  for (std::size_t i = 0; i < fast.first.size(); ++i) EXPECT_NEAR(fast.first[i], ref.first[i], 1e-4f * ref.first[i]);
}

TEST(TrainStep, MemoryPlanReusesActivations) {
  TrainGraph tg;
  build(tg, small_config(), 8);
  graph::ParamStore ps;
  ps.init_from(tg.g, 1);
  graph::Program           p(tg.g, {tg.loss}, ps);
  runtime::TrainStep       step(tg.g, tg.loss, ps, {}, 1);
  const graph::Program&    pt = step.program();
  EXPECT_LT(p.plan().arena_bytes() * 2, p.plan().naive_bytes());
  EXPECT_LT(pt.plan().arena_bytes() * 2, pt.plan().naive_bytes());
  RecordProperty("train_arena_bytes", std::to_string(pt.plan().arena_bytes()));
  RecordProperty("train_naive_bytes", std::to_string(pt.plan().naive_bytes()));
}

}  // namespace
}  // namespace loom::models
