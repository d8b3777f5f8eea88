// The reusable training pieces: TrainStep (several steps sharing one ParamStore, each training its
// own parameters and reading the others, the gradient hook between backward and AdamW) and the
// BatchSampler (epochs of a seeded shuffle, rank shards that tile the global batch).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>

#include "graph/rng.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "runtime/train/batch_sampler.h"
#include "runtime/train/train_step.h"

namespace loom::runtime {
namespace {

std::vector<float> values(const graph::ParamStore& ps, const std::string& name) {
  const auto& e = ps.at(name);
  return {e.value.data(), e.value.data() + e.value.size()};
}

// An actor-critic pair on one store: the critic regresses Q = x W_c to a target; the actor's
// action a = x W_a is scored by the critic (its loss reads W_c) and a frozen target network W_t
// no step trains.
struct ActorCritic {
  graph::Graph      gc, ga;
  graph::Tensor     xc, yc, xa;
  graph::ParamStore ps;
  std::unique_ptr<TrainStep> critic, actor;

  ActorCritic() {
    graph::Scope c(gc);
    xc = gc.input("x", {8, 4});
    yc = gc.input("y", {8, 1});
    const auto wc = (c / "critic").param("w", {4, 1}, graph::ParamInit::uniform(0.5f));
    const auto wt = (c / "target").param("w", {4, 1}, graph::ParamInit::uniform(0.5f));
    const auto q  = ops::add(ops::matmul(xc, wc), ops::scale(ops::matmul(xc, wt), 0.0f));  // reads the target
    TrainStepConfig cc;
    cc.adamw.lr    = 1e-2;
    cc.workers     = 2;
    cc.trainable   = name_prefix("critic.");
    critic         = std::make_unique<TrainStep>(gc, ops::mse_loss(q, yc), ps, cc, 1);

    graph::Scope a(ga);
    xa = ga.input("x", {8, 4});
    const auto wa = (a / "actor").param("w", {4, 4}, graph::ParamInit::uniform(0.5f));
    const auto wq = (a / "critic").param("w", {4, 1}, graph::ParamInit::uniform(0.5f));  // the same store entry
    const auto qa = ops::matmul(ops::matmul(xa, wa), wq);
    TrainStepConfig ac;
    ac.adamw.lr    = 1e-2;
    ac.workers     = 2;
    ac.trainable   = name_prefix("actor.");
    actor          = std::make_unique<TrainStep>(ga, ops::scale(ops::mean(qa), -1.0f), ps, ac, 1);
    graph::Rng rng(4);
    for (auto* p : {&critic->program(), &actor->program()})
      for (float& v : p->input("x")) v = rng.normal();
    for (float& v : critic->program().input("y")) v = rng.normal();
  }
};

TEST(TrainStep, StepsShareOneStoreAndTrainOnlyTheirOwnParameters) {
  ActorCritic        ac;
  const TbbParallel  par(2);
  EXPECT_EQ(ac.critic->trainable(), std::vector<std::string>{"critic.w"});
  EXPECT_EQ(ac.actor->trainable(), std::vector<std::string>{"actor.w"});
  EXPECT_EQ(ac.ps.size(), 3u);  // critic.w is one entry for both programs
  const auto actor0 = values(ac.ps, "actor.w"), critic0 = values(ac.ps, "critic.w"), target0 = values(ac.ps, "target.w");

  ac.critic->forward_backward(par);
  ac.critic->apply(par, 1e-2);
  EXPECT_NE(values(ac.ps, "critic.w"), critic0);
  EXPECT_EQ(values(ac.ps, "actor.w"), actor0);

  const auto critic1 = values(ac.ps, "critic.w");
  const float before = ac.actor->forward_backward(par);
  ac.actor->apply(par, 1e-2);
  EXPECT_NE(values(ac.ps, "actor.w"), actor0);
  EXPECT_EQ(values(ac.ps, "critic.w"), critic1);  // read, not trained, by the actor
  EXPECT_EQ(values(ac.ps, "target.w"), target0);  // trained by nobody
  EXPECT_LT(ac.actor->forward_backward(par), before);  // the actor climbs the critic's Q
  // The actor program reads the critic's current weights: a change in the store shows in its loss.
  const float l0 = ac.actor->forward_backward(par);
  ac.ps.at("critic.w").value.data()[0] += 1.0f;
  EXPECT_NE(ac.actor->forward_backward(par), l0);
}

TEST(TrainStep, GradientsCanBeChangedBeforeTheUpdate) {
  ActorCritic       a, b;
  const TbbParallel par(1);
  const auto        w0 = values(a.ps, "critic.w");
  a.critic->forward_backward(par);
  b.critic->forward_backward(par);
  for (const auto& g : b.critic->gradients())
    for (float& v : g) v = -v;  // what the hook may do in place (an all-reduce, clipping)
  a.critic->apply(par, 1e-2);
  b.critic->apply(par, 1e-2);
  // The update used the changed gradients: b moved the other way from a.
  const auto wa = values(a.ps, "critic.w"), wb = values(b.ps, "critic.w");
  for (std::size_t i = 0; i < w0.size(); ++i) {
    EXPECT_GT(std::abs(wa[i] - w0[i]), 1e-3);
    EXPECT_NEAR(wa[i] - w0[i], -(wb[i] - w0[i]), 1e-5);
  }
}

TEST(TrainStep, NoTrainableParameterIsAnError) {
  graph::Graph g;
  const auto   x = g.input("x", {2, 2});
  const auto   w = graph::Scope(g).param("w", {2, 2}, graph::ParamInit::uniform(0.5f));
  graph::ParamStore ps;
  TrainStepConfig   c;
  c.trainable = name_prefix("nothing.");
  EXPECT_THROW(TrainStep(g, ops::mean(ops::matmul(x, w)), ps, c, 1), Error);
}

TEST(BatchSampler, EpochsArePermutationsAndShardsTileTheBatch) {
  BatchSampler s(103, 10, 7);  // 10 steps per epoch, 3 items dropped
  EXPECT_EQ(s.steps_per_epoch(), 10u);
  std::set<std::uint32_t> seen;
  for (std::int64_t step = 0; step < 10; ++step)
    for (auto i : s.batch_at(step)) EXPECT_TRUE(seen.insert(i).second) << "item " << i << " twice in epoch 0";
  EXPECT_EQ(seen.size(), 100u);
  const auto e0 = std::vector<std::uint32_t>(s.batch_at(0).begin(), s.batch_at(0).end());
  const auto e1 = std::vector<std::uint32_t>(s.batch_at(10).begin(), s.batch_at(10).end());
  EXPECT_NE(e0, e1);  // a new shuffle per epoch
  EXPECT_EQ(std::vector<std::uint32_t>(s.batch_at(0).begin(), s.batch_at(0).end()), e0);  // a function of the step
  BatchSampler other(103, 10, 7);
  EXPECT_EQ(std::vector<std::uint32_t>(other.batch_at(10).begin(), other.batch_at(10).end()), e1);  // resumable
  for (int ranks : {1, 2, 3, 4}) {
    std::size_t next = 0;
    for (int r = 0; r < ranks; ++r) {
      const auto sh = s.shard(r, ranks);
      EXPECT_EQ(sh.lo, next);
      EXPECT_LE(sh.hi - sh.lo, 10u / static_cast<std::size_t>(ranks) + 1);
      next = sh.hi;
    }
    EXPECT_EQ(next, 10u);
  }
  EXPECT_THROW(BatchSampler(5, 10, 0), Error);
}

}  // namespace
}  // namespace loom::runtime
