// A training step of the small U-Net (forward, loss, backward, AdamW) allocates nothing once it
// has run twice. malloc and friends are interposed for this binary (glibc exports __libc_*), so
// every allocation -- operator new, Eigen, libxsmm, oneTBB -- is counted while `g_counting` is set.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>

#include "graph/optim.h"
#include "graph/program.h"
#include "common/rng.h"
#include "models/cond_unet1d.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "runtime/train/train_step.h"

extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
}

namespace {
std::atomic<bool>      g_counting{false};
std::atomic<long long> g_allocs{0};
void                   count() {
  if (g_counting.load(std::memory_order_relaxed)) g_allocs.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

extern "C" {
void* malloc(std::size_t n) {
  count();
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  count();
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  count();
  return __libc_realloc(p, n);
}
void* aligned_alloc(std::size_t a, std::size_t n) {
  count();
  return __libc_memalign(a, n);
}
void* memalign(std::size_t a, std::size_t n) {
  count();
  return __libc_memalign(a, n);
}
int posix_memalign(void** p, std::size_t a, std::size_t n) {
  count();
  *p = __libc_memalign(a, n);
  return *p ? 0 : 12;  // ENOMEM
}
}

namespace loom::models {
namespace {

TEST(Allocation, SmallUnetTrainingStepAllocatesNothingAfterWarmup) {
  CondUnet1dConfig cfg;
  cfg.down_dims       = {64, 128, 256};
  cfg.step_embed_dim  = 128;
  cfg.global_cond_dim = 10;
  const std::int64_t b = 16;
  graph::Graph       g;
  const graph::Tensor x = g.input("noisy_action", {b, 16, 2}), t = g.input("timestep", {b});
  const graph::Tensor cond = g.input("global_cond", {b, 10}), noise = g.input("noise", {b, 16, 2});
  const graph::Tensor loss  = ops::mse_loss(cond_unet1d(graph::Scope(g), x, t, cond, cfg), noise);
  graph::ParamStore        ps;
  runtime::TrainStepConfig sc;
  sc.workers = 2;
  runtime::TrainStep   train(g, loss, ps, sc, 1);  // the training loop's step, as runtime/train/trainer.cpp uses it
  runtime::TbbParallel par(2);
  graph::Program&      p = train.program();
  Rng           rng(2);
  for (float& v : p.input(x)) v = rng.normal();
  for (float& v : p.input(noise)) v = rng.normal();
  for (float& v : p.input(cond)) v = rng.uniform(-1, 1);
  for (float& v : p.input(t)) v = static_cast<float>(rng.below(100));
  auto step = [&] {
    train.forward_backward(par);
    train.apply(par, -1.0);
  };
  for (int i = 0; i < 3; ++i) step();  // warm-up: packing buffers, JIT kernels, worker threads
  g_allocs = 0;
  g_counting = true;
  for (int i = 0; i < 3; ++i) step();
  g_counting = false;
  EXPECT_EQ(g_allocs.load(), 0) << "allocations in 3 training steps after warm-up";
  // the counter works: an allocation made now is seen
  g_counting = true;
  void* volatile probe = std::malloc(64);
  g_counting = false;
  std::free(probe);
  EXPECT_EQ(g_allocs.load(), 1);
}

}  // namespace
}  // namespace loom::models
