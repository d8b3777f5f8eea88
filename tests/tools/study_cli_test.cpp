// `loom study` with a tiny config: every run gets its directory, eval.json, periodic-eval
// checkpoints; results.md's numbers are the mean +- population std of the runs' eval.json values
// (recomputed here); the three PNGs exist; a rerun skips finished runs and finishes an interrupted
// one with the same result; --report-only rebuilds the same table.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "tests/test_util.h"
#include "tests/tools/train_cli_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

std::string pm(const std::vector<double>& v) {
  double m = 0, s = 0;
  for (double x : v) m += x;
  m /= static_cast<double>(v.size());
  for (double x : v) s += (x - m) * (x - m);
  return fmt::format("{:.3f} +- {:.3f}", m, std::sqrt(s / static_cast<double>(v.size())));
}

// numpy.percentile (linear) of v at q in [0, 100].
double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  const double      pos = q / 100.0 * static_cast<double>(v.size() - 1);
  const std::size_t lo  = static_cast<std::size_t>(pos);
  const std::size_t hi  = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

std::string median_quartiles(const std::vector<double>& v) {
  return fmt::format("{:.3f} [{:.3f}, {:.3f}] ({})", percentile(v, 50), percentile(v, 25), percentile(v, 75), v.size());
}

std::vector<std::string> table_rows(const std::string& md, const std::string& prefix = "| state |") {
  std::vector<std::string> rows;
  std::stringstream        ss(md);
  std::string              line;
  while (std::getline(ss, line))
    if (line.rfind(prefix, 0) == 0) rows.push_back(line);
  return rows;
}

int count(const std::string& s, const std::string& what) {
  int n = 0;
  for (auto p = s.find(what); p != std::string::npos; p = s.find(what, p + 1)) ++n;
  return n;
}

TEST(StudyCli, RunsSkipsResumesAndReports) {
  const fs::path dir = test::scratch_dir();
  const fs::path out = dir / "study";
  const std::vector<std::string> args{
      "study", "--task", "pusht", "--regimes", "state", "--demos", "10,25", "--seeds", "0,1", "--config",
      test::write_tiny_config(dir, 6).string(), "--steps", "6", "--eval-every", "3", "--eval-episodes", "2",
      "--eval-train-episodes", "1", "--eval-max-steps", "16", "--eval-sampler", "ddim", "--eval-inference-steps", "2",
      "--dataset", test::pusht_dataset_h5().string(), "--out", out.string(), "--threads", "2"};
  const auto r = run_loom(args);
  ASSERT_EQ(r.exit_code, 0) << r.err;

  std::map<std::string, nlohmann::json> evals;
  for (int n : {10, 25})
    for (int s : {0, 1}) {
      const fs::path run = out / "state" / ("demos" + std::to_string(n)) / ("seed" + std::to_string(s));
      for (const char* f : {"eval.json", "config.json", "metrics.jsonl", "checkpoint.safetensors", "best.safetensors",
                            "checkpoints/step_3.safetensors", "checkpoints/step_6.safetensors"})
        EXPECT_TRUE(fs::exists(run / f)) << run / f;
      const auto cfg = nlohmann::json::parse(test::slurp(run / "config.json"));
      EXPECT_EQ(cfg.at("episodes").get<int>(), n);
      EXPECT_EQ(cfg.at("train").at("seed").get<int>(), s);
      evals[run.string()] = nlohmann::json::parse(test::slurp(run / "eval.json"));
      EXPECT_EQ(evals[run.string()].at("episodes").size(), 3u);
    }
  for (const char* png : {"score_vs_demos.png", "success_vs_demos.png", "score_vs_steps.png"}) {
    const std::string bytes = test::slurp(out / "plots" / png);
    ASSERT_GT(bytes.size(), 1000u) << png;
    EXPECT_EQ(bytes.substr(1, 3), "PNG") << png;
  }

  // The table: one row per demo count, numbers recomputed from eval.json.
  const std::string md   = test::slurp(out / "results.md");
  const auto        rows = table_rows(md);
  ASSERT_EQ(rows.size(), 2u) << md;
  for (std::size_t i = 0; i < 2; ++i) {
    const int           n = i == 0 ? 10 : 25;
    std::vector<double> score, success, train, episodes;
    int                 failed = 0;
    for (int s : {0, 1}) {
      const auto& e = evals[(out / "state" / ("demos" + std::to_string(n)) / ("seed" + std::to_string(s))).string()];
      score.push_back(e.at("test_mean_score").get<double>());
      success.push_back(e.at("test_success_rate").get<double>());
      train.push_back(e.at("train_mean_score").get<double>());
      failed += e.at("failed_episodes").get<int>();
      for (const auto& ep : e.at("episodes"))
        if (ep.at("split") == "test") episodes.push_back(ep.at("score").get<double>());
    }
    EXPECT_EQ(rows[i], fmt::format("| state | {} | 0,1 | {} | {} | {} | {} | {} |", n, pm(score), pm(success), pm(train),
                                   median_quartiles(episodes), failed));
  }

  // Interrupt one run after training (its eval.json lost), then rerun: three skipped, one finished
  // again with the same evaluation.
  const fs::path  victim = out / "state/demos25/seed1";
  nlohmann::json  before = evals[victim.string()];
  fs::remove(victim / "eval.json");
  const auto ckpt_time = fs::last_write_time(out / "state/demos10/seed0/checkpoint.safetensors");
  const auto again     = run_loom(args);
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_EQ(count(again.err, "finished, skipped"), 3) << again.err;
  EXPECT_EQ(fs::last_write_time(out / "state/demos10/seed0/checkpoint.safetensors"), ckpt_time);
  auto after = nlohmann::json::parse(test::slurp(victim / "eval.json"));
  before.erase("seconds");
  after.erase("seconds");
  EXPECT_EQ(after, before);
  EXPECT_EQ(test::slurp(out / "results.md"), md);

  // --report-only rebuilds the table and the plots from the directories.
  fs::remove(out / "results.md");
  fs::remove_all(out / "plots");
  const auto rep = run_loom({"study", "--report-only", out.string()});
  ASSERT_EQ(rep.exit_code, 0) << rep.err;
  EXPECT_EQ(test::slurp(out / "results.md"), md);
  EXPECT_TRUE(fs::exists(out / "plots/score_vs_steps.png"));

  // Bad input names the flag.
  auto bad = args;
  bad[6]   = "10,x";
  const auto b = run_loom(bad);
  EXPECT_EQ(b.exit_code, 1);
  EXPECT_NE(b.err.find("--demos: 'x' is not an integer"), std::string::npos) << b.err;

  // --backbone reaches every run's config: one the config does not have is refused before any run.
  auto other = args;
  other.insert(other.end(), {"--backbone", "transformer"});
  other[other.size() - 5] = (dir / "study_transformer").string();  // --out
  ASSERT_EQ(other[other.size() - 6], "--out");
  const auto t = run_loom(other);
  EXPECT_EQ(t.exit_code, 1);
  EXPECT_NE(t.err.find("--backbone transformer but the config"), std::string::npos) << t.err;
  EXPECT_FALSE(fs::exists(dir / "study_transformer" / "state"));
  EXPECT_EQ(nlohmann::json::parse(test::slurp(out / "study.json")).at("backbone"), "");
}

}  // namespace
}  // namespace loom

namespace loom {
namespace {

// The report alone, from hand-made run directories of a ClothFold study: the score column is the
// mean +- population std over seeds, the episode column pools every seed's test episodes, "of
// expert" divides by the expert's mean, there is no success or train column (ClothFold has
// neither), and privileged - image is paired by seed with a 95 % t interval (t(2) = 4.303).
TEST(StudyReport, ClothFoldTableHasTheExpertAndThePairedDifference) {
  const fs::path out = test::scratch_dir() / "study";
  fs::create_directories(out);
  auto eval_json = [&](const fs::path& dir, const std::vector<double>& scores, int failed) {
    nlohmann::json eps = nlohmann::json::array();
    double         sum = 0;
    for (std::size_t k = 0; k < scores.size(); ++k) {
      eps.push_back({{"seed", k}, {"split", "test"}, {"score", scores[k]}, {"success", false}, {"steps", 100}});
      sum += scores[k];
    }
    fs::create_directories(dir);
    nlohmann::json j = {{"test_mean_score", sum / static_cast<double>(scores.size())}, {"test_success_rate", 0.0},
                        {"train_mean_score", 0.0}, {"train_success_rate", 0.0}, {"failed_episodes", failed},
                        {"episodes", eps}};
    std::ofstream(dir / "eval.json") << j.dump(2);
  };
  std::ofstream(out / "study.json") << nlohmann::json({{"task", "clothfold"}}).dump();
  const std::map<std::string, std::vector<std::vector<double>>> scores = {
      {"image", {{0.1, 0.3}, {0.2, 0.4}, {0.5, 0.1}}},
      {"privileged", {{0.3, 0.5}, {0.2, 0.6}, {0.4, 0.4}}},
  };
  for (const auto& [regime, by_seed] : scores)
    for (std::size_t s = 0; s < by_seed.size(); ++s)
      eval_json(out / regime / "demos8" / ("seed" + std::to_string(s)), by_seed[s], regime == "image" ? 1 : 0);
  eval_json(out / "expert", {0.6, 0.8}, 0);
  const auto rep = run_loom({"study", "--report-only", out.string()});
  ASSERT_EQ(rep.exit_code, 0) << rep.err;
  const std::string md = test::slurp(out / "results.md");

  std::map<std::string, std::vector<double>> means;
  for (const auto& [regime, by_seed] : scores) {
    std::vector<double> all;
    for (const auto& v : by_seed) {
      means[regime].push_back((v[0] + v[1]) / 2);
      all.insert(all.end(), v.begin(), v.end());
    }
    double m = 0;
    for (double x : means[regime]) m += x;
    m /= 3;
    const auto rows = table_rows(md, "| " + regime + " |");
    ASSERT_EQ(rows.size(), 1u) << md;
    EXPECT_EQ(rows[0], fmt::format("| {} | 8 | 0,1,2 | {} | {} | {} | {:.1f} % |", regime, pm(means[regime]),
                                   median_quartiles(all), regime == "image" ? 3 : 0, 100 * m / 0.7))
        << md;
  }
  EXPECT_NE(md.find("| scripted expert | | | 0.700 | " + median_quartiles({0.6, 0.8}) + " | 0 | 100.0 % |"), std::string::npos) << md;
  EXPECT_EQ(md.find("success"), std::string::npos) << md;

  std::vector<double> d;
  for (int s = 0; s < 3; ++s) d.push_back(means["privileged"][s] - means["image"][s]);
  const double mean = (d[0] + d[1] + d[2]) / 3;
  double       ss   = 0;
  for (double x : d) ss += (x - mean) * (x - mean);
  const double half = 4.303 * std::sqrt(ss / 2) / std::sqrt(3.0);
  const auto   diff = table_rows(md, "| 8 |");
  ASSERT_EQ(diff.size(), 1u) << md;
  EXPECT_EQ(diff[0], fmt::format("| 8 | 0,1,2 | {:+.3f} | [{:+.3f}, {:+.3f}] |", mean, mean - half, mean + half)) << md;
  const std::string png = test::slurp(out / "plots" / "score_vs_demos.png");
  EXPECT_EQ(png.substr(1, 3), "PNG");
  EXPECT_FALSE(fs::exists(out / "plots" / "success_vs_demos.png"));
  EXPECT_NE(test::slurp(out / "plots" / "plots.gp").find("scripted expert (0.700)"), std::string::npos);
}

}  // namespace
}  // namespace loom
