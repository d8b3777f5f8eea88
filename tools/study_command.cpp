// `loom study`: the sample-efficiency study (runtime/study/study.h). Every run is a directory
// <out>/<regime>/demos<N>/seed<S>/; rerunning skips finished runs and resumes interrupted ones;
// the report (results.md, plots/*.png) is rebuilt at the end, or alone with --report-only.
// Under mpirun -np N the runs are spread over the ranks (runtime/study/study.h).
#include <spdlog/spdlog.h>

#include <sstream>

#include "common/error.h"
#include "runtime/dist/communicator.h"
#include "runtime/study/study.h"
#include "runtime/task/task.h"
#include "tools/command.h"
#include "tools/eval_flags.h"

namespace loom::tools {

namespace {

struct StudyOptions {
  runtime::StudyConfig cfg;
  std::string          regimes = "state", demos = "10,25,50,90,206", seeds = "0,1,2";
  std::string          report_only;
};

std::vector<std::string> split(const std::string& s, const std::string& flag) {
  std::vector<std::string> out;
  std::stringstream        ss(s);
  std::string              item;
  while (std::getline(ss, item, ',')) {
    if (item.empty()) fail("{}: empty entry in '{}' (expected a comma-separated list)", flag, s);
    out.push_back(item);
  }
  if (out.empty()) fail("{}: expected a comma-separated list, got '{}'", flag, s);
  return out;
}

template <typename T>
std::vector<T> split_numbers(const std::string& s, const std::string& flag, T min) {
  std::vector<T> out;
  for (const auto& item : split(s, flag)) {
    std::size_t used = 0;
    long long   v    = 0;
    try {
      v = std::stoll(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != item.size() || v < static_cast<long long>(min))
      fail("{}: '{}' is not an integer >= {} (in '{}')", flag, item, min, s);
    out.push_back(static_cast<T>(v));
  }
  return out;
}

void run_study_command(StudyOptions& o) {
  const auto& comm = runtime::dist::Communicator::world();
  if (!o.report_only.empty()) {
    if (comm.rank() > 0) return;  // one process writes the report
    runtime::write_study_report(o.report_only);
    spdlog::info("wrote {}/results.md and {}/plots/", o.report_only, o.report_only);
    return;
  }
  if (o.cfg.dataset.empty() || o.cfg.out.empty()) fail("--dataset and --out are required (or --report-only DIR)");
  o.cfg.regimes = split(o.regimes, "--regimes");
  for (const auto& r : o.cfg.regimes)
    if (r != "state" && r != "image" && r != "privileged")
      fail("--regimes: '{}' is not one of state, image, privileged", r);
  o.cfg.demos = split_numbers<std::int64_t>(o.demos, "--demos", 1);
  o.cfg.seeds = split_numbers<std::uint64_t>(o.seeds, "--seeds", 0);
  const auto status = runtime::run_study(o.cfg, comm);
  int        skipped = 0;
  for (const auto& s : status) skipped += s.skipped;
  if (comm.distributed())
    spdlog::info("study done: this rank's {} runs ({} already finished); report in {}/results.md", status.size(),
                 skipped, o.cfg.out.string());
  else
    spdlog::info("study done: {} runs ({} already finished), report in {}/results.md", status.size(), skipped,
                 o.cfg.out.string());
}

}  // namespace

RunFn add_study_command(CLI::App& root) {
  auto  opt = std::make_shared<StudyOptions>();
  auto& c   = opt->cfg;
  auto* cmd = root.add_subcommand("study", "Sample-efficiency study: regimes x demonstration counts x seeds, table and plots");
  cmd->add_option("--task", c.task, "Task (clothfold also evaluates its scripted expert on the same episodes)")
      ->check(CLI::IsMember(runtime::task_names()))->capture_default_str();
  cmd->add_option("--regimes", opt->regimes, "Comma-separated regimes (state, image, privileged)")->capture_default_str();
  cmd->add_option("--demos", opt->demos, "Comma-separated demonstration counts (first N demos)")->capture_default_str();
  cmd->add_option("--seeds", opt->seeds, "Comma-separated training seeds")->capture_default_str();
  cmd->add_option("--config", c.config, "Preset (cpu, paper, or a full name under the task's configs/<task>/) or a JSON file with 'policy' and 'train'")->capture_default_str();
  cmd->add_option("--backbone", c.backbone, "Diffusion backbone of every run (unet, transformer; default: the task's, "
                  "clothfold transformer, pusht unet)")->check(CLI::IsMember({"unet", "transformer"}));
  cmd->add_option("--set", c.sets, "Override one config value, KEY.PATH=VALUE (JSON, else a string), e.g. policy.sampler=ddim; repeatable "
                  "(then each --eval-* flag given replaces that value of train.eval)")->allow_extra_args(false);
  cmd->add_option("--steps", c.steps, "Optimizer steps per run (overrides the config)")->check(CLI::Range(int64_t{1}, int64_t{100000000}));
  cmd->add_option("--batch", c.batch, "Batch size (overrides the config)")->check(CLI::Range(1, 65536));
  cmd->add_option("--warmup-steps", c.warmup_steps, "LR warm-up steps (overrides the config; scale it with --steps)")
      ->check(CLI::Range(int64_t{0}, int64_t{100000000}));
  add_eval_override_flags(*cmd, c.eval);
  auto* ds = cmd->add_option("--dataset", c.dataset, "loom HDF5 dataset (from `loom import`)")->check(CLI::ExistingFile);
  auto* out = cmd->add_option("--out", c.out, "Study directory");
  cmd->add_option("--report-only", opt->report_only, "Only rebuild results.md and the plots of this study directory")
      ->excludes(ds)->excludes(out)->check(CLI::ExistingDirectory);
  return [opt] { run_study_command(*opt); };
}

}  // namespace loom::tools
