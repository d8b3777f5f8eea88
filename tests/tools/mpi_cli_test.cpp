// `mpiexec -n 2 loom train` and `loom study` (issue 27), through the CLI as a user runs them: the
// two ranks' run equals one process computing the same two shards byte for byte; a killed rank
// ends the job on every rank with a message (no hang), and `--resume` then continues to the
// uninterrupted run's bytes; a study's runs spread over the ranks give the one-process study.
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

// The 7 episodes as 2 shards of 3 and 4: the ranks' evaluation equals one process's with --shards 2.
TEST(MpiCli, AnEvaluationOverTwoRanksWritesTheOneProcessEvaluationWithTheSameShards) {
  const auto dir = scratch_dir();
  ASSERT_EQ(run_loom({"--threads", "2", "train", "--config", write_tiny_config(dir, 10).string(), "--dataset",
                      pusht_dataset_h5().string(), "--demos", "4", "--out", (dir / "run").string()})
                .exit_code,
            0);
  const std::vector<std::string> eval{"eval", "--checkpoint", (dir / "run/checkpoint.safetensors").string(),
                                      "--test-episodes", "5", "--train-episodes", "2", "--max-steps", "30",
                                      "--sampler", "ddpm", "--inference-steps", "5"};
  auto one_args = eval;
  one_args.insert(one_args.end(), {"--shards", "2", "--out", (dir / "one").string()});
  const auto one = run_loom(one_args);
  ASSERT_EQ(one.exit_code, 0) << one.err;
  auto two_args = eval;
  two_args.insert(two_args.end(), {"--out", (dir / "two").string()});
  const auto two = run_program(LOOM_MPIEXEC, two_ranks(two_args));
  ASSERT_EQ(two.exit_code, 0) << two.err;
  auto j_one = nlohmann::json::parse(slurp(dir / "one/eval.json")), j_two = nlohmann::json::parse(slurp(dir / "two/eval.json"));
  j_one.erase("seconds");
  j_two.erase("seconds");
  EXPECT_EQ(j_two, j_one);
  EXPECT_EQ(j_two.at("episodes").size(), 7u);
  // The per-episode table is printed once, by rank 0.
  std::size_t tables = 0;
  for (std::size_t at = 0; (at = two.out.find("test  mean score", at)) != std::string::npos; ++at) ++tables;
  EXPECT_EQ(tables, 1u) << two.out;
}

TEST(MpiCli, ACommandThatCannotShareWorkIsRefusedUnderMpirun) {
  const auto dir = scratch_dir();
  const auto r   = run_program(LOOM_MPIEXEC, two_ranks({"env", "pusht", "--seed", "0", "--policy", "random", "--out",
                                                        (dir / "episode.csv").string()}));
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.err.find("`loom env` runs in one process: start it without mpirun"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(dir / "episode.csv"));
}

// eval.json without its wall time.
nlohmann::json untimed_eval(const fs::path& run) {
  auto j = nlohmann::json::parse(slurp(run / "eval.json"));
  j.erase("seconds");
  return j;
}

TEST(MpiCli, StudyOverTwoRanksEqualsTheOneProcessStudyAndARerunSkipsEveryRun) {
  const auto dir = scratch_dir();
  auto       study = [&](const fs::path& out) {
    return std::vector<std::string>{
        "study", "--task", "pusht", "--regimes", "state", "--demos", "10,25", "--seeds", "0,1", "--config",
        write_tiny_config(dir, 6).string(), "--steps", "6", "--eval-episodes", "2", "--eval-train-episodes", "1",
        "--eval-max-steps", "16", "--eval-sampler", "ddim", "--eval-inference-steps", "2", "--dataset",
        pusht_dataset_h5().string(), "--out", out.string()};
  };
  // Same directory name (the report's title), different parents.
  auto one_args = study(dir / "one/study");
  one_args.insert(one_args.begin(), {"--threads", "2"});
  const auto one = run_loom(one_args);
  ASSERT_EQ(one.exit_code, 0) << one.err;
  const auto two = run_program(LOOM_MPIEXEC, two_ranks(study(dir / "two/study")));
  ASSERT_EQ(two.exit_code, 0) << two.err;
  // Run i is rank i mod 2's: each rank logs its own two runs.
  EXPECT_NE(two.err.find("[rank 0] [info] [1/4]"), std::string::npos) << two.err;
  EXPECT_NE(two.err.find("[rank 1] [info] [2/4]"), std::string::npos) << two.err;
  for (int n : {10, 25})
    for (int seed : {0, 1}) {
      const fs::path run = fs::path("state") / ("demos" + std::to_string(n)) / ("seed" + std::to_string(seed));
      EXPECT_EQ(slurp(dir / "two/study" / run / "checkpoint.safetensors"),
                slurp(dir / "one/study" / run / "checkpoint.safetensors"))
          << run;
      EXPECT_EQ(untimed_eval(dir / "two/study" / run), untimed_eval(dir / "one/study" / run)) << run;
    }
  EXPECT_EQ(slurp(dir / "two/study/results.md"), slurp(dir / "one/study/results.md"));
  const auto again = run_program(LOOM_MPIEXEC, two_ranks(study(dir / "two/study")));
  ASSERT_EQ(again.exit_code, 0) << again.err;
  std::size_t skipped = 0;
  for (std::size_t at = 0; (at = again.err.find("finished, skipped", at)) != std::string::npos; ++at) ++skipped;
  EXPECT_EQ(skipped, 4u) << again.err;
}

}  // namespace
}  // namespace loom::test
