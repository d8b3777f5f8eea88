// Data-parallel training (issue 27): a batch computed as shards equals the whole batch up to float
// rounding, and N ranks computing the shards equal one process computing them all, bit for bit.
// The binary runs as one process (the MPI cases skip) and, where Open MPI is installed, under
// `mpiexec -n 2` (tests/CMakeLists.txt), where every rank runs every case.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "common/error.h"
#include "graph/rng.h"
#include "runtime/dist/communicator.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/eval/rollout.h"
#include "runtime/train/train_config.h"
#include "tests/runtime/two_demos.h"
#include "tests/test_util.h"

namespace loom::runtime {
namespace {

namespace fs = std::filesystem;
using dist::Communicator;

const Communicator& world() { return Communicator::world(); }

// Shard s of n floats: a fixed pseudo-random vector of mixed magnitudes (so the order of the sum
// changes its rounding).
std::vector<float> shard_values(int s, std::size_t n) {
  graph::Rng         rng = graph::Rng(5).split(static_cast<std::uint64_t>(s));
  std::vector<float> v(n);
  for (float& x : v) x = rng.normal() * std::exp2(static_cast<float>(rng.below(40)) - 20.0f);
  return v;
}

// The run directory every rank shares: made (emptied) by rank 0, then seen by all.
fs::path shared_scratch_dir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const fs::path dir = fs::path(LOOM_TEST_TMP) / (std::string(info->test_suite_name()) + "." + info->name());
  if (world().rank() == 0) test::scratch_dir();
  world().barrier();
  return dir;
}

TEST(Communicator, OneProcessSumsItsShardsLeftToRightInShardOrder) {
  const std::size_t  n = 1001;
  std::vector<float> mine;
  for (int s = 0; s < 3; ++s) {
    const auto v = shard_values(s, n);
    mine.insert(mine.end(), v.begin(), v.end());
  }
  std::vector<float> out(n);
  Communicator::single().ordered_sum(mine, 3, out);
  bool order_matters = false;
  for (std::size_t i = 0; i < n; ++i) {
    const float a = mine[i], b = mine[n + i], c = mine[2 * n + i];
    ASSERT_EQ(out[i], (a + b) + c) << i;
    order_matters |= (a + b) + c != a + (b + c);
  }
  EXPECT_TRUE(order_matters) << "the test values must be ones whose sum depends on the order";
  EXPECT_THROW(Communicator::single().ordered_sum(mine, 2, out), Error);
}

TEST(DataParallel, BatchShardsMustDivideTheBatch) {
  auto j = tiny_regime_train(1).to_json();
  j["batch_shards"] = 3;  // batch 4
  try {
    TrainConfig::from_json(j, "cfg.json");
    FAIL() << "accepted 3 shards of a batch of 4";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("batch_shards"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("a divisor of batch_size"), std::string::npos) << e.what();
  }
  // At their default the key is not written: configs and checkpoints made before it keep their bytes.
  EXPECT_FALSE(tiny_regime_train(1).to_json().contains("batch_shards"));
}

// The first step's gradients (after the shards' ordered sum) and every step's loss.
struct Trace {
  std::vector<float>  grad0;
  std::vector<double> losses;
};

Trace train_traced(const models::PolicyConfig& policy, TrainConfig tc, int shards, const fs::path& dir) {
  tc.batch_shards = shards;
  Trace      t;
  TrainHooks hooks;
  hooks.on_gradients = [&](std::span<const std::span<float>> grads) {
    if (!t.grad0.empty()) return;
    for (const auto& g : grads) t.grad0.insert(t.grad0.end(), g.begin(), g.end());
  };
  hooks.on_progress = [&](const TrainProgress& p) { t.losses.push_back(p.loss); };
  train_policy(pusht(), policy, tc, two_demos(policy.uses_images()), dir, false, hooks, Communicator::single());
  return t;
}

// |a - b| / |b| in the L2 norm.
double relative_difference(const std::vector<float>& a, const std::vector<float>& b) {
  EXPECT_EQ(a.size(), b.size());
  double d = 0, n = 0;
  for (std::size_t i = 0; i < a.size() && i < b.size(); ++i) {
    d += (static_cast<double>(a[i]) - b[i]) * (static_cast<double>(a[i]) - b[i]);
    n += static_cast<double>(b[i]) * b[i];
  }
  return std::sqrt(d / n);
}

// Same windows, noise, timesteps, crops and dropout masks; only the sums' rounding differs. The
// tolerances are 30-1000x the float32 rounding seen (first gradients 1e-7..3e-6), far below what one
// other draw would give (a different dropout mask moves the step-1 loss by ~5e-4).
TEST(DataParallel, ShardedBatchEqualsTheWholeBatchUpToRounding) {
  if (world().rank() != 0) GTEST_SKIP() << "one-process case: rank 0 runs it";
  const auto root = test::scratch_dir();
  for (const auto& [regime, backbone] : std::vector<std::pair<std::string, std::string>>{
           {"state", "unet"}, {"state", "transformer"}, {"image", "unet"}, {"privileged", "transformer"}}) {
    const auto policy = tiny_regime_policy(regime, backbone);
    const auto tc     = tiny_regime_train(2);
    const auto whole  = train_traced(policy, tc, 1, root / (regime + backbone + "1"));
    for (int shards : {2, 4}) {
      const auto part = train_traced(policy, tc, shards, root / (regime + backbone + std::to_string(shards)));
      const std::string what = regime + " " + backbone + ", " + std::to_string(shards) + " shards";
      const double d = relative_difference(part.grad0, whole.grad0);
      std::printf("%s: first gradients differ by %.1e (relative L2)\n", what.c_str(), d);
      EXPECT_LT(d, 1e-4) << what;
      EXPECT_NE(part.grad0, whole.grad0) << what << ": bit-identical sums would mean the shards were not used";
      ASSERT_EQ(part.losses.size(), whole.losses.size()) << what;
      for (std::size_t i = 0; i < whole.losses.size(); ++i)
        EXPECT_NEAR(part.losses[i], whole.losses[i], 1e-5 * std::fabs(whole.losses[i])) << what << ", step " << i + 1;
    }
  }
}

// An evaluation in parts (`loom eval --shards`, or spread over ranks): each part runs a range of
// the episodes as its own batch, with its env seeds and the whole batch's sampling noise for its
// rows. loom's kernels do not promise the same bits for another batch size (vector tails fall
// elsewhere), so a part's episodes equal the whole evaluation's up to rounding, not bit for bit;
// `loom eval --shards S` makes S parts in one process exactly what S ranks compute (MpiCli.*).
TEST(DataParallel, AnEvaluationInPartsMatchesTheWholeEvaluationUpToRounding) {
  if (world().rank() != 0) GTEST_SKIP() << "one-process case: rank 0 runs it";
  const auto root = test::scratch_dir();
  EvalProtocol protocol = pusht().protocol;
  protocol.test_episodes  = 5;
  protocol.train_episodes = 2;
  protocol.max_steps      = 24;
  for (const std::string regime : {"state", "image"}) {
    const auto policy = tiny_regime_policy(regime);
    train_policy(pusht(), policy, tiny_regime_train(2), two_demos(policy.uses_images()), root / regime, false);
    auto evaluate_range = [&](std::size_t first, int count) {
      PolicyRunner runner(root / regime / "checkpoint.safetensors", count, 2);
      runner.set_sampler("ddpm", 4);  // per-step noise too
      EvalOptions o;
      o.first_episode = first;
      o.episode_count = count;
      return evaluate(pusht(), protocol, runner, o);
    };
    const auto whole = evaluate_range(0, 7);
    EvalResult parts = evaluate_range(0, 3);
    for (const auto& e : evaluate_range(3, 4).episodes) parts.episodes.push_back(e);
    ASSERT_EQ(parts.episodes.size(), whole.episodes.size());
    for (std::size_t i = 0; i < whole.episodes.size(); ++i) {
      const auto &p = parts.episodes[i], &w = whole.episodes[i];
      EXPECT_EQ(p.seed, w.seed) << regime << " " << i;
      EXPECT_EQ(p.test, w.test) << regime << " " << i;
      EXPECT_EQ(p.steps, w.steps) << regime << " " << i;
      EXPECT_NEAR(p.score, w.score, 1e-4) << regime << " " << i;
    }
    EXPECT_GT(whole.test_mean_score, 0.0) << regime << ": a score of 0 everywhere would compare nothing";
    // Another sampling seed changes the episodes by more than that tolerance (the test can fail).
    PolicyRunner other(root / regime / "checkpoint.safetensors", 7, 2);
    other.set_sampler("ddpm", 4);
    EvalOptions o;
    o.sample_seed = 1;
    const auto reseeded = evaluate(pusht(), protocol, other, o);
    double     moved    = 0;
    for (std::size_t i = 0; i < whole.episodes.size(); ++i)
      moved = std::max(moved, std::fabs(reseeded.episodes[i].score - whole.episodes[i].score));
    EXPECT_GT(moved, 1e-3) << regime;
  }
}

// ---- cases for 2 ranks (skipped in one process) -----------------------------------------------

TEST(DataParallel, OrderedSumOverRanksIsTheOneProcessSumBitForBit) {
  if (!world().distributed()) GTEST_SKIP() << "needs an MPI job (mpiexec -n 2)";
  const int ranks = world().size();
  for (const std::size_t n : {std::size_t{1}, std::size_t{7}, std::size_t{1001}}) {  // 1: a rank owns no segment
    for (const int here : {1, 2}) {
      std::vector<float> mine, all;
      for (int s = 0; s < ranks * here; ++s) {
        const auto v = shard_values(s, n);
        all.insert(all.end(), v.begin(), v.end());
        if (s / here == world().rank()) mine.insert(mine.end(), v.begin(), v.end());
      }
      std::vector<float> got(n), want(n);
      world().ordered_sum(mine, here, got);
      Communicator::single().ordered_sum(all, ranks * here, want);
      EXPECT_EQ(got, want) << "n " << n << ", " << here << " shard(s) per rank, rank " << world().rank();
    }
  }
}

// Every regime and backbone: N ranks x k shards against one process computing the N k shards.
TEST(DataParallel, RanksTrainAsOneProcessWithTheSameShardsBitForBit) {
  if (!world().distributed()) GTEST_SKIP() << "needs an MPI job (mpiexec -n 2)";
  const auto root = shared_scratch_dir();
  for (const auto& regime : {"state", "image", "privileged"}) {
    for (const auto& backbone : {"unet", "transformer"}) {
      const auto policy = tiny_regime_policy(regime, backbone);
      const auto data   = two_demos(policy.uses_images());
      for (const int per_rank : {1, 2}) {
        auto tc         = tiny_regime_train(1);
        tc.batch_shards = world().size() * per_rank;
        const std::string name = std::string(regime) + "_" + backbone + "_" + std::to_string(tc.batch_shards);
        train_policy(pusht(), policy, tc, data, root / (name + "_ranks"), false, {}, world());
        if (world().rank() == 0) {
          train_policy(pusht(), policy, tc, data, root / (name + "_one"), false, {}, Communicator::single());
          EXPECT_EQ(test::slurp(root / (name + "_ranks/checkpoint.safetensors")),
                    test::slurp(root / (name + "_one/checkpoint.safetensors")))
              << name;
        }
        world().barrier();
      }
    }
  }
}

TEST(DataParallel, ShardsThatDoNotSplitOverTheRanksAreRefusedOnEveryRank) {
  if (!world().distributed()) GTEST_SKIP() << "needs an MPI job (mpiexec -n 2)";
  auto tc         = tiny_regime_train(1);
  tc.batch_shards = world().size() + 1;  // 3 of a batch of 4 over 2 ranks: not a multiple
  tc.batch_size   = 4 * tc.batch_shards;
  try {
    train_policy(pusht(), tiny_regime_policy("state"), tc, two_demos(false), shared_scratch_dir() / "run", false, {},
                 world());
    ADD_FAILURE() << "accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("must be a multiple of the rank count"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace loom::runtime

// MPI for the whole run when an MPI launcher started the binary (as the CLI's main does).
// LOOM_TEST_EXPECT_RANKS (set by the mpiexec test): the job size the rank cases must see, so a
// launch that silently gave single processes fails instead of skipping them.
int main(int argc, char** argv) {
  loom::runtime::dist::MpiSession mpi(&argc, &argv);
  ::testing::InitGoogleTest(&argc, argv);
  if (const char* want = std::getenv("LOOM_TEST_EXPECT_RANKS");
      want != nullptr && std::atoi(want) != loom::runtime::dist::Communicator::world().size()) {
    std::fprintf(stderr, "expected a job of %s ranks, this process is in one of %d\n", want,
                 loom::runtime::dist::Communicator::world().size());
    return 1;
  }
  return RUN_ALL_TESTS();
}
