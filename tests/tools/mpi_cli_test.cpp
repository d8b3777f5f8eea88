// `mpiexec -n 2 loom train` (issue 27), through the CLI as a user runs it: the two ranks' run equals
// one process computing the same two shards byte for byte; a killed rank ends the job on every
// rank with a message (no hang), and `--resume` then continues to the uninterrupted run's bytes.
// Built only where Open MPI is found (LOOM_MPIEXEC names its launcher).
#include <dirent.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "tests/test_util.h"
#include "tests/tools/train_cli_util.h"

namespace loom::test {
namespace {

namespace fs = std::filesystem;

// mpiexec as root on one machine (../shared/reference/deps.md): 2 ranks, 1 thread each.
std::vector<std::string> two_ranks(const std::vector<std::string>& loom_args) {
  std::vector<std::string> a{"--allow-run-as-root", "--oversubscribe", "-n", "2", LOOM_BINARY, "--threads", "1"};
  a.insert(a.end(), loom_args.begin(), loom_args.end());
  return a;
}

std::vector<std::string> train_args(const fs::path& cfg, const fs::path& out) {
  return {"train", "--config", cfg.string(), "--dataset", pusht_dataset_h5().string(), "--demos", "4", "--out", out.string()};
}

// The run's metrics lines without their timing.
std::vector<nlohmann::json> untimed_metrics(const fs::path& run) {
  auto m = read_metrics(run);
  for (auto& line : m) line.erase("steps_per_s");
  return m;
}

// The pid of rank `rank` among the launcher's children (its environment names the rank), or -1.
int rank_pid(int launcher, int rank) {
  DIR* proc = opendir("/proc");
  if (proc == nullptr) return -1;
  int found = -1;
  while (dirent* e = readdir(proc)) {
    const int pid = std::atoi(e->d_name);
    if (pid <= 0) continue;
    std::ifstream stat(fs::path("/proc") / e->d_name / "stat");
    std::string   pid_s, comm, state;
    int           ppid = 0;
    if (!(stat >> pid_s >> comm >> state >> ppid) || ppid != launcher) continue;
    const std::string env = slurp(fs::path("/proc") / e->d_name / "environ");
    if (env.find(std::string("OMPI_COMM_WORLD_RANK=") + std::to_string(rank) + '\0') != std::string::npos) found = pid;
  }
  closedir(proc);
  return found;
}

TEST(MpiCli, TwoRanksTrainAsOneProcessWithTwoShardsByteForByte) {
  const auto dir = scratch_dir();
  const auto cfg = write_tiny_config(dir, 10);
  auto one_args  = train_args(cfg, dir / "one");
  one_args.insert(one_args.end(), {"--set", "train.batch_shards=2"});
  one_args.insert(one_args.begin(), {"--threads", "1"});
  const auto one = run_loom(one_args);
  ASSERT_EQ(one.exit_code, 0) << one.err;
  const auto two = run_program(LOOM_MPIEXEC, two_ranks(train_args(cfg, dir / "two")));
  ASSERT_EQ(two.exit_code, 0) << two.err;
  EXPECT_NE(two.err.find("2 ranks: train.batch_shards = 2"), std::string::npos) << two.err;
  EXPECT_NE(two.err.find("[rank 0]"), std::string::npos) << "log lines name their rank: " << two.err;
  EXPECT_EQ(slurp(dir / "two/checkpoint.safetensors"), slurp(dir / "one/checkpoint.safetensors"));
  EXPECT_EQ(slurp(dir / "two/config.json"), slurp(dir / "one/config.json"));
  EXPECT_EQ(untimed_metrics(dir / "two"), untimed_metrics(dir / "one"));
  // Two shards are another run than one pass of the batch: the config says which.
  EXPECT_NE(slurp(dir / "one/config.json").find("\"batch_shards\": 2"), std::string::npos);
}

TEST(MpiCli, AKilledRankEndsTheJobWithAMessageAndResumeContinuesToTheSameBytes) {
  const auto dir   = scratch_dir();
  const int  steps = 150;
  const auto cfg   = write_tiny_config(dir, steps);
  auto       ref   = train_args(cfg, dir / "uninterrupted");
  ref.insert(ref.end(), {"--set", "train.batch_shards=2"});
  ref.insert(ref.begin(), {"--threads", "1"});
  ASSERT_EQ(run_loom(ref).exit_code, 0);

  Spawned job = spawn_program(LOOM_MPIEXEC, two_ranks(train_args(cfg, dir / "run")));
  ASSERT_GT(job.pid, 0);
  // Kill rank 1 (kill -9: no chance to clean up) once the run has checkpointed at least once.
  int        victim   = -1;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  while (std::chrono::steady_clock::now() < deadline) {
    if (fs::exists(dir / "run/checkpoint.safetensors") && (victim = rank_pid(job.pid, 1)) > 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_GT(victim, 0) << "no checkpoint or no rank 1 within 120 s";
  ASSERT_EQ(kill(victim, SIGKILL), 0);
  const auto killed = wait_program(job, 120);
  ASSERT_FALSE(killed.timed_out) << "the job hung after a rank died";
  EXPECT_NE(killed.exit_code, 0);
  EXPECT_NE(killed.err.find("rank 0 of 2 stopped by its launcher"), std::string::npos) << killed.err;
  EXPECT_NE(killed.err.find("--resume"), std::string::npos) << killed.err;
  const auto ck = read_metrics(dir / "run");
  ASSERT_FALSE(ck.empty());
  EXPECT_LT(ck.back().at("step").get<int>(), steps) << "the kill came after the run ended: nothing was tested";

  auto resume = train_args(cfg, dir / "run");
  resume.push_back("--resume");
  const auto resumed = run_program(LOOM_MPIEXEC, two_ranks(resume));
  ASSERT_EQ(resumed.exit_code, 0) << resumed.err;
  EXPECT_NE(resumed.err.find("resuming"), std::string::npos) << resumed.err;
  EXPECT_EQ(slurp(dir / "run/checkpoint.safetensors"), slurp(dir / "uninterrupted/checkpoint.safetensors"));
}

}  // namespace
}  // namespace loom::test
