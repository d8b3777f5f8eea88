// The study's report, rebuilt from the run directories alone: results.md (one row per regime and
// demonstration count: mean +- std over seeds of the final evaluation, the episodes' median and
// quartiles, failed episodes, the share of the scripted expert's score where the task has one; then
// privileged minus image paired by seed with a 95 % t interval) and PNG plots drawn by gnuplot from
// data files kept beside them (plots/*.dat, plots/plots.gp, so a figure can be restyled without
// rerunning anything):
//   score_vs_demos.png (with the expert's line), success_vs_demos.png (tasks with a success
//     criterion): log x, mean line and a +-std band per regime (the seed's Figures 2-3);
//   score_vs_steps.png: test mean score of the periodic evals vs optimizer steps, one line and
//     band per regime and demonstration count (the seed's Figure 1).
// std is the population standard deviation over seeds (numpy's default, ddof = 0). Labels come from
// the task's protocol (study.json names the task).
#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <nlohmann/json.hpp>
#include <sstream>

#include "common/atomic_file.h"
#include "common/error.h"
#include "runtime/eval/rollout.h"
#include "runtime/study/study.h"
#include "runtime/task/task.h"

extern char** environ;

namespace loom::runtime {

namespace fs = std::filesystem;

namespace {

struct RunResult {
  std::uint64_t                          seed = 0;
  double                                 test_score = 0, test_success = 0, train_score = 0;
  bool                                   has_train = false;  // the evaluation had train-seed episodes
  int                                    failed = 0;         // episodes whose env failed numerically
  std::vector<double>                    episode_scores;     // every test episode, in protocol order
  std::map<std::int64_t, double>         curve;  // periodic evals: step -> test_mean_score
};

using Results = std::map<std::string, std::map<std::int64_t, std::vector<RunResult>>>;  // regime -> demos -> runs

nlohmann::json read_json(const fs::path& p) {
  std::ifstream in(p);
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    fail("{}: not valid JSON ({})", p.string(), e.what());
  }
}

// "<prefix><integer>" -> the integer, or -1.
std::int64_t suffix_number(const std::string& name, const std::string& prefix) {
  if (name.rfind(prefix, 0) != 0 || name.size() == prefix.size()) return -1;
  const std::string digits = name.substr(prefix.size());
  if (digits.find_first_not_of("0123456789") != std::string::npos) return -1;
  return std::stoll(digits);
}

std::vector<fs::path> sorted_dirs(const fs::path& dir) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_directory()) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

// An eval.json's summary and per-episode test scores.
RunResult read_eval(const fs::path& file) {
  const auto j = read_json(file);
  RunResult  run;
  try {
    run.test_score   = j.at("test_mean_score").get<double>();
    run.test_success = j.at("test_success_rate").get<double>();
    run.train_score  = j.at("train_mean_score").get<double>();
    run.failed       = j.at("failed_episodes").get<int>();
    for (const auto& e : j.at("episodes")) {
      if (e.at("split").get<std::string>() == "test") run.episode_scores.push_back(e.at("score").get<double>());
      else run.has_train = true;
    }
  } catch (const nlohmann::json::exception& e) {
    fail("{}: {}", file.string(), e.what());
  }
  return run;
}

Results collect(const fs::path& out) {
  Results r;
  for (const auto& regime_dir : sorted_dirs(out)) {
    const std::string regime = regime_dir.filename().string();
    if (regime == "plots" || regime == "expert") continue;
    for (const auto& demos_dir : sorted_dirs(regime_dir)) {
      const auto n = suffix_number(demos_dir.filename().string(), "demos");
      if (n < 0) continue;
      for (const auto& seed_dir : sorted_dirs(demos_dir)) {
        const auto s = suffix_number(seed_dir.filename().string(), "seed");
        if (s < 0 || !fs::exists(seed_dir / "eval.json")) continue;
        RunResult run = read_eval(seed_dir / "eval.json");
        run.seed      = static_cast<std::uint64_t>(s);
        std::ifstream metrics(seed_dir / "metrics.jsonl");
        std::string   line;
        while (std::getline(metrics, line)) {
          try {
            const auto m = nlohmann::json::parse(line);
            if (m.contains("eval")) run.curve[m.at("step").get<std::int64_t>()] = m["eval"].at("test_mean_score").get<double>();
          } catch (const std::exception&) {
            // a line cut by a kill
          }
        }
        r[regime][n].push_back(run);
      }
    }
  }
  return r;
}

struct MeanStd {
  double mean = 0, std = 0;
};

MeanStd mean_std(const std::vector<double>& v) {
  MeanStd m;
  for (double x : v) m.mean += x;
  m.mean /= static_cast<double>(v.size());
  for (double x : v) m.std += (x - m.mean) * (x - m.mean);
  m.std = std::sqrt(m.std / static_cast<double>(v.size()));
  return m;
}

template <typename F>
MeanStd over_seeds(const std::vector<RunResult>& runs, F field) {
  std::vector<double> v;
  for (const auto& r : runs) v.push_back(field(r));
  return mean_std(v);
}

std::string pm(const MeanStd& m) { return fmt::format("{:.3f} +- {:.3f}", m.mean, m.std); }

void run_gnuplot(const fs::path& script, const fs::path& log) {
  std::vector<std::string> args{"gnuplot", script.string()};
  std::vector<char*>       argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  pid_t pid = 0;
  const int rc = posix_spawnp(&pid, "gnuplot", &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  if (rc != 0) fail("cannot run gnuplot (tools/setup.sh installs it): {}", std::strerror(rc));
  int status = 0;
  waitpid(pid, &status, 0);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    std::ifstream     in(log);
    std::stringstream ss;
    ss << in.rdbuf();
    fail("gnuplot {} failed: {}", script.string(), ss.str());
  }
}

std::string quoted(const fs::path& p) { return fmt::format("'{}'", p.string()); }

// Student's t 0.975 quantile for df degrees of freedom (df >= 1; 1.96 past the table).
double t975(int df) {
  static constexpr double kT[] = {12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
                                  2.201,  2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
                                  2.080,  2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042};
  return df <= 30 ? kT[df - 1] : 1.96;
}

// What the report says about the task: its protocol's labels (study.json's task; PushT without one).
struct TaskLabels {
  std::string name = "pusht", score, success;
};

TaskLabels task_labels(const fs::path& out) {
  TaskLabels l;
  if (fs::exists(out / "study.json")) {
    const auto j = read_json(out / "study.json");
    if (j.contains("task") && j["task"].is_string()) l.name = j["task"].get<std::string>();
  }
  const Task& t = task(l.name);
  l.score       = t.protocol.score_label;
  l.success     = t.protocol.success_label;
  return l;
}

}  // namespace

void write_study_report(const fs::path& out) {
  if (!fs::is_directory(out)) fail("{}: no such study directory", out.string());
  const Results r = collect(out);
  if (r.empty()) fail("{}: no finished runs (<regime>/demos<N>/seed<S>/eval.json)", out.string());
  const TaskLabels          labels = task_labels(out);
  const bool                with_success = !labels.success.empty();
  std::optional<RunResult>  expert;  // the task's scripted expert on the same episodes
  if (fs::exists(out / "expert" / "eval.json")) expert = read_eval(out / "expert" / "eval.json");
  bool with_train = false;
  for (const auto& [regime, by_demos] : r)
    for (const auto& [n, runs] : by_demos)
      for (const auto& run : runs) with_train |= run.has_train;
  const fs::path plots = out / "plots";
  fs::create_directories(plots);

  // Data files: one per regime for the demo-count plots, one per regime and count for the curves.
  std::vector<std::int64_t> all_demos;
  std::string               demo_plot_score, demo_plot_success, steps_plot;
  int                       color = 1, curve_color = 1;
  double                    ylo = 0, yhi = 1;  // the score axis: [0, 1] unless a band leaves it
  for (const auto& [regime, by_demos] : r) {
    std::ostringstream dat;
    dat << "# demos test_score_mean test_score_std test_success_mean test_success_std train_score_mean seeds\n";
    for (const auto& [n, runs] : by_demos) {
      all_demos.push_back(n);
      const auto s = over_seeds(runs, [](const RunResult& x) { return x.test_score; });
      const auto c = over_seeds(runs, [](const RunResult& x) { return x.test_success; });
      const auto t = over_seeds(runs, [](const RunResult& x) { return x.train_score; });
      ylo = std::min(ylo, s.mean - s.std);
      yhi = std::max(yhi, s.mean + s.std);
      dat << fmt::format("{} {:.6f} {:.6f} {:.6f} {:.6f} {:.6f} {}\n", n, s.mean, s.std, c.mean, c.std, t.mean, runs.size());

      // Score vs steps: steps every seed of this cell evaluated.
      std::map<std::int64_t, std::vector<double>> at;
      for (const auto& run : runs)
        for (const auto& [step, v] : run.curve) at[step].push_back(v);
      std::ostringstream cd;
      cd << "# step test_score_mean test_score_std seeds\n";
      int points = 0;
      for (const auto& [step, v] : at) {
        if (v.size() != runs.size()) continue;
        const auto m = mean_std(v);
        cd << fmt::format("{} {:.6f} {:.6f} {}\n", step, m.mean, m.std, v.size());
        ++points;
      }
      if (points > 0) {
        const fs::path f = plots / fmt::format("steps_{}_demos{}.dat", regime, n);
        write_file_atomically(f, cd.str());
        steps_plot += fmt::format("{}{} using 1:($2-$3):($2+$3) with filledcurves fs transparent solid 0.15 noborder "
                                  "lc {} notitle, {} using 1:2 with linespoints lw 2 pt 7 ps 0.6 lc {} title '{}, {} demos'",
                                  steps_plot.empty() ? "" : ", \\\n  ", quoted(f), curve_color, quoted(f), curve_color,
                                  regime, n);
        ++curve_color;
      }
    }
    const fs::path f = plots / fmt::format("demos_{}.dat", regime);
    write_file_atomically(f, dat.str());
    const auto& regime_name = regime;  // clang 14 cannot capture a structured binding
    auto        band        = [&](int mean_col, int std_col) {
      return fmt::format("{} using 1:(${}-${}):(${}+${}) with filledcurves fs transparent solid 0.2 noborder lc {} notitle, "
                         "{} using 1:{} with linespoints lw 2 pt 7 lc {} title '{}'",
                         quoted(f), mean_col, std_col, mean_col, std_col, color, quoted(f), mean_col, color, regime_name);
    };
    demo_plot_score += fmt::format("{}{}", demo_plot_score.empty() ? "" : ", \\\n  ", band(2, 3));
    demo_plot_success += fmt::format("{}{}", demo_plot_success.empty() ? "" : ", \\\n  ", band(4, 5));
    ++color;
  }
  if (expert) {
    demo_plot_score += fmt::format(", \\\n  {:.6f} with lines dt 2 lw 2 lc 'black' title 'scripted expert ({:.3f})'",
                                   expert->test_score, expert->test_score);
    ylo = std::min(ylo, expert->test_score);
  }
  ylo = std::floor(ylo * 10.0) / 10.0;
  yhi = std::ceil(yhi * 10.0) / 10.0;
  std::sort(all_demos.begin(), all_demos.end());
  all_demos.erase(std::unique(all_demos.begin(), all_demos.end()), all_demos.end());
  std::string xtics;
  for (auto n : all_demos) xtics += fmt::format("{}'{}' {}", xtics.empty() ? "" : ", ", n, n);

  // One gnuplot script; each PNG goes to a temporary path and is renamed into place afterwards.
  std::vector<std::string> names{"score_vs_demos.png"};
  if (with_success) names.push_back("success_vs_demos.png");
  if (!steps_plot.empty()) names.push_back("score_vs_steps.png");
  std::vector<fs::path> tmp;
  for (const auto& n : names) tmp.push_back(temp_path_beside(plots / n));
  const double xmin = static_cast<double>(all_demos.front()) / 1.25, xmax = static_cast<double>(all_demos.back()) * 1.25;
  std::ostringstream gp;
  std::size_t        k = 0;
  gp << "set terminal pngcairo size 900,600 font 'Sans,12'\n"
     << "set grid\nset key top left\nset yrange [" << ylo << ":" << yhi << "]\n"
     << "set logscale x\nset xrange [" << xmin << ":" << xmax << "]\nset xtics (" << xtics << ")\n"
     << "set xlabel 'number of demonstrations (log scale)'\n"
     << "set output " << quoted(tmp[k++]) << "\nset ylabel 'test mean score (" << labels.score << ")'\n"
     << "set title '" << labels.name << ": test mean score vs demonstrations (mean +- std over seeds)'\n"
     << "plot " << demo_plot_score << "\n";
  if (with_success)
    gp << "set yrange [0:1]\nset output " << quoted(tmp[k++]) << "\nset ylabel 'test success rate (" << labels.success << ")'\n"
       << "set title '" << labels.name << ": test success vs demonstrations (mean +- std over seeds)'\n"
       << "plot " << demo_plot_success << "\n";
  if (!steps_plot.empty())
    gp << "unset logscale x\nset xrange [*:*]\nset yrange [*:*]\nset xtics autofreq\nset key bottom right\n"
       << "set xlabel 'optimizer steps'\nset ylabel 'test mean score (periodic eval, EMA weights)'\n"
       << "set title '" << labels.name << ": test mean score vs training steps (mean +- std over seeds)'\n"
       << "set output " << quoted(tmp[k++]) << "\nplot " << steps_plot << "\n";
  const fs::path script = plots / "plots.gp";
  write_file_atomically(script, gp.str());
  try {
    run_gnuplot(script, plots / "gnuplot.log");
  } catch (...) {
    std::error_code ec;
    for (const auto& t : tmp) fs::remove(t, ec);
    throw;
  }
  for (std::size_t i = 0; i < names.size(); ++i) commit_temp_file(tmp[i], plots / names[i]);

  // The table.
  std::ostringstream md;
  md << "# Sample-efficiency study: " << out.filename().string() << " (" << labels.name << ")\n\n"
     << "Final evaluation (eval.json) of every run `<regime>/demos<N>/seed<S>/`: the EMA weights after the last\n"
     << "optimizer step. Score: " << labels.score << (with_success ? "; success: " + labels.success : std::string()) << ".\n"
     << "Mean +- std over seeds (population std) of each run's mean score; median [25th, 75th percentile] of every\n"
     << "test episode of every seed (numpy's linear interpolation); failed: episodes whose env failed numerically\n"
     << "(scored at their last good state)" << (expert ? "; of expert: the mean over the expert's mean on the same episodes" : "")
     << ".\n\n";
  md << "| regime | demos | seeds | test mean score |" << (with_success ? " test success |" : "")
     << (with_train ? " train mean score |" : "") << " episodes: median [p25, p75] | failed |" << (expert ? " of expert |" : "")
     << "\n|---|---|---|---|" << (with_success ? "---|" : "") << (with_train ? "---|" : "") << "---|---|" << (expert ? "---|" : "")
     << "\n";
  auto episode_cell = [](const std::vector<const RunResult*>& runs) {
    std::vector<double> all;
    for (const auto* x : runs) all.insert(all.end(), x->episode_scores.begin(), x->episode_scores.end());
    const auto st = ScoreStats::of(all);
    return fmt::format("{:.3f} [{:.3f}, {:.3f}] ({})", st.median, st.p25, st.p75, st.n);
  };
  for (const auto& [regime, by_demos] : r)
    for (const auto& [n, runs] : by_demos) {
      std::string              seeds;
      int                      failed = 0;
      std::vector<const RunResult*> ptrs;
      for (const auto& x : runs) {
        seeds += fmt::format("{}{}", seeds.empty() ? "" : ",", x.seed);
        failed += x.failed;
        ptrs.push_back(&x);
      }
      const auto score = over_seeds(runs, [](const RunResult& x) { return x.test_score; });
      md << "| " << regime << " | " << n << " | " << seeds << " | " << pm(score) << " | ";
      if (with_success) md << pm(over_seeds(runs, [](const RunResult& x) { return x.test_success; })) << " | ";
      if (with_train) md << pm(over_seeds(runs, [](const RunResult& x) { return x.train_score; })) << " | ";
      md << episode_cell(ptrs) << " | " << failed << " |";
      if (expert) md << (expert->test_score > 0 ? fmt::format(" {:.1f} % |", 100.0 * score.mean / expert->test_score) : " - |");
      md << "\n";
    }
  if (expert)
    md << "| scripted expert | | | " << fmt::format("{:.3f}", expert->test_score) << " | "
       << (with_success ? fmt::format("{:.3f} | ", expert->test_success) : "") << (with_train ? fmt::format("{:.3f} | ", expert->train_score) : "")
       << episode_cell({&*expert}) << " | " << expert->failed << " |" << " 100.0 % |\n";

  // Privileged vs image: the paired difference at each demonstration count, over the seeds both
  // regimes ran (same seed: same demonstrations, same evaluation episodes, same initialization
  // stream), with a 95 % t interval over those seeds (sample std).
  if (r.count("privileged") && r.count("image")) {
    md << "\nPrivileged minus image, paired by training seed: mean difference of the runs' test mean scores, "
       << "95 % t interval over seeds (sample std, n - 1 degrees of freedom).\n\n"
       << "| demos | seeds | privileged - image | 95 % interval |\n|---|---|---|---|\n";
    for (const auto& [n, priv] : r.at("privileged")) {
      if (!r.at("image").count(n)) continue;
      std::vector<double> d;
      std::string         seeds;
      for (const auto& p : priv)
        for (const auto& i : r.at("image").at(n))
          if (i.seed == p.seed) {
            d.push_back(p.test_score - i.test_score);
            seeds += fmt::format("{}{}", seeds.empty() ? "" : ",", p.seed);
          }
      if (d.empty()) continue;
      double mean = 0, ss = 0;
      for (double x : d) mean += x;
      mean /= static_cast<double>(d.size());
      for (double x : d) ss += (x - mean) * (x - mean);
      std::string interval = "(one seed)";
      if (d.size() > 1) {
        const double half = t975(static_cast<int>(d.size()) - 1) * std::sqrt(ss / static_cast<double>(d.size() - 1)) /
                            std::sqrt(static_cast<double>(d.size()));
        interval = fmt::format("[{:+.3f}, {:+.3f}]", mean - half, mean + half);
      }
      md << fmt::format("| {} | {} | {:+.3f} | {} |\n", n, seeds, mean, interval);
    }
  }
  md << "\nPlots: [score vs demonstrations](plots/score_vs_demos.png)";
  if (with_success) md << ", [success vs demonstrations](plots/success_vs_demos.png)";
  if (!steps_plot.empty()) md << ", [score vs training steps](plots/score_vs_steps.png)";
  else md << " (no periodic evaluations, so no score-vs-steps plot)";
  md << ".\n";
  if (fs::exists(out / "study.json")) md << "\nStudy settings: `study.json`.\n";
  write_file_atomically(out / "results.md", md.str());
}

}  // namespace loom::runtime
