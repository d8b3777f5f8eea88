// `loom train` as a process: a run killed with SIGKILL once its first checkpoint exists and then
// rerun with --resume ends with the same bytes (weights, AdamW moments, EMA, step counters) as an
// uninterrupted run, and its metrics show it continued from the checkpoint rather than restarting.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <thread>

#include "common/hash.h"
#include "common/shared_data.h"
#include "tests/tools/train_cli_util.h"
#include "tests/test_util.h"

extern char** environ;

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

constexpr int kSteps = 150;

std::uint64_t file_hash(const fs::path& p) {
  const std::string s = test::slurp(p);
  Hasher            h;
  h.add_bytes(s.data(), s.size());
  return h.digest();
}

TEST(TrainCli, SigkillThenResumeIsBitIdentical) {
  const fs::path dir     = test::scratch_dir();
  const fs::path cfg     = test::write_tiny_config(dir, kSteps);
  const fs::path dataset = test::pusht_dataset_h5();
  auto args = [&](const fs::path& out) {
    return std::vector<std::string>{"train", "--config", cfg.string(), "--dataset", dataset.string(), "--demos", "10",
                                    "--seed", "3", "--threads", "2", "--out", out.string()};
  };

  const auto straight = run_loom(args(dir / "straight"));
  ASSERT_EQ(straight.exit_code, 0) << straight.err;

  // Start the run as a child and SIGKILL it as soon as its first checkpoint is on disk.
  std::vector<std::string> argv_s{LOOM_BINARY};
  for (const auto& a : args(dir / "killed")) argv_s.push_back(a);
  std::vector<char*> argv;
  for (auto& a : argv_s) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 2, "/dev/null", O_WRONLY, 0);
  pid_t pid = 0;
  ASSERT_EQ(posix_spawn(&pid, LOOM_BINARY, &fa, nullptr, argv.data(), environ), 0);
  posix_spawn_file_actions_destroy(&fa);
  const fs::path ckpt     = dir / "killed/checkpoint.safetensors";
  const auto     deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  int            status   = 0;
  bool           exited   = false;
  while (!fs::exists(ckpt) && std::chrono::steady_clock::now() < deadline) {
    if (waitpid(pid, &status, WNOHANG) == pid) {
      exited = true;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  ASSERT_FALSE(exited) << "the run ended before it could be killed";
  ASSERT_TRUE(fs::exists(ckpt)) << "no checkpoint after 120 s";
  ::kill(pid, SIGKILL);
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << "the run finished before SIGKILL arrived";
  const auto before = test::read_metrics(dir / "killed");
  ASSERT_FALSE(before.empty());
  EXPECT_LT(before.back().at("step").get<int>(), kSteps);

  const auto resumed_args = [&] {
    auto a = args(dir / "killed");
    a.push_back("--resume");
    return a;
  }();
  const auto resumed = run_loom(resumed_args);
  ASSERT_EQ(resumed.exit_code, 0) << resumed.err;

  // The resumed run started from the checkpoint (a step > 0), not from scratch.
  const auto after = test::read_metrics(dir / "killed");
  std::int64_t resumed_from = -1;
  for (const auto& m : after)
    if (m.contains("resumed_from")) resumed_from = m["resumed_from"].get<std::int64_t>();
  EXPECT_GT(resumed_from, 0);
  EXPECT_LT(resumed_from, kSteps);
  EXPECT_EQ(resumed_from % 5, 0);

  EXPECT_EQ(file_hash(dir / "straight/checkpoint.safetensors"), file_hash(ckpt));
  // Every logged loss matches the uninterrupted run's.
  std::vector<double> a, b;
  for (const auto& m : test::read_metrics(dir / "straight"))
    if (m.contains("loss")) a.push_back(m["loss"].get<double>());
  for (const auto& m : after)
    if (m.contains("loss")) b.push_back(m["loss"].get<double>());
  EXPECT_EQ(a, b);
  EXPECT_EQ(a.size(), static_cast<std::size_t>(kSteps / 5));
}

}  // namespace
}  // namespace loom
