// The sample-efficiency study (issue 5; the seed's Figures 1-3): regimes x demonstration counts x
// seeds, each run a directory <out>/<regime>/demos<N>/seed<S>/ trained on the first N demos
// (envs/dataset/subsets.h) by the same library code as `loom train`, then evaluated once more at
// the end with the evaluation settings (the config's train.eval: the task's protocol) into eval.json (reused from the last
// periodic eval when that one evaluated the final checkpoint with the same settings). A run with an
// eval.json is finished and skipped; one without is resumed from its checkpoint (or started).
// A task with a scripted expert (ClothFold) also gets <out>/expert/eval.json: the expert on the same
// evaluation episodes, the line every policy is compared with.
// The report (study_report.cpp) is rebuilt from the directories alone: results.md and PNG plots.
#pragma once

#include <cstdint>
#include <optional>
#include <filesystem>
#include <string>
#include <vector>

#include "runtime/dist/communicator.h"
#include "runtime/train/periodic_eval.h"

namespace loom::runtime {

struct StudyConfig {
  std::string                task    = "pusht";
  std::vector<std::string>   regimes = {"state"};
  std::vector<std::int64_t>  demos   = {10, 25, 50, 90, 206};  // first-N demonstration counts
  std::vector<std::uint64_t> seeds   = {0, 1, 2};
  std::string                config  = "cpu";  // preset or JSON file (runtime/train/run_config.h)
  std::string                backbone;         // "unet" | "transformer"; empty: the task's default (presets)
  std::vector<std::string>   sets;             // --set assignments on it (each run's config.json has the result)
  // Overrides of the config's train section; unset = the config's.
  std::optional<std::int64_t> steps;         // optimizer steps per run
  std::optional<int>          batch;
  std::optional<std::int64_t> warmup_steps;  // LR warm-up steps
  // Periodic evals (every = 0: off) and the final evaluation use the config's train.eval (the
  // presets hold the task's protocol: PushT DP's 50 test + 6 train episodes of 300 steps, ClothFold
  // DMfD's 100 episodes of 100 steps; the policy's DDPM 100) with these replacements.
  PeriodicEvalOverrides      eval;
  int                        threads = 0;      // 0 = all cores
  std::filesystem::path      dataset;          // loom HDF5 (`loom import`)
  std::filesystem::path      out;
};

std::filesystem::path study_run_dir(const std::filesystem::path& out, const std::string& regime, std::int64_t demos,
                                    std::uint64_t seed);

struct StudyRunStatus {
  std::filesystem::path dir;
  bool                  skipped = false;  // already had eval.json
};

// Runs (or resumes, or skips) every run, then writes the report. Returns one status per run this
// process took. In a job of N ranks (mpirun -np N loom study), run i of the study's order
// (regimes, then demonstration counts, then seeds) is rank i mod N's, trained and evaluated by that
// rank alone with its own threads; a run's result does not depend on which rank ran it, so a rerun
// on any rank count skips the finished runs and resumes the others. Rank 0 writes study.json and
// the expert's evaluation, and the report once every rank has finished.
std::vector<StudyRunStatus> run_study(const StudyConfig& cfg,
                                      const dist::Communicator& comm = dist::Communicator::single());

// Rebuilds <out>/results.md and <out>/plots/*.png from the run directories (`--report-only`).
// Throws loom::Error if no finished run is found.
void write_study_report(const std::filesystem::path& out);

}  // namespace loom::runtime
