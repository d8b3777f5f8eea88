#include "runtime/train/run_dir.h"

#include <spdlog/spdlog.h>

#include <sstream>
#include <string>

#include "common/atomic_file.h"
#include "common/error.h"

namespace loom::runtime {

namespace fs = std::filesystem;

namespace {

// Drops metrics lines past `step` (a resumed run rewrites them identically).
void truncate_metrics(const fs::path& path, std::int64_t step) {
  if (!fs::exists(path)) return;
  std::ifstream     in(path);
  std::stringstream kept;
  std::string       line;
  while (std::getline(in, line)) {
    try {
      if (nlohmann::json::parse(line).at("step").get<std::int64_t>() <= step) kept << line << "\n";
    } catch (const std::exception&) {
      // a line cut by a kill: dropped
    }
  }
  write_file_atomically(path, kept.str());
}

}  // namespace

RunDir::RunDir(fs::path dir) : dir_(std::move(dir)) {
  ensure_output_dir(dir_, "run directory");
  // what a run killed mid-write left (a 70 MB checkpoint temporary each time)
  const int removed = remove_stale_temps_in(dir_) + remove_stale_temps_in(dir_ / "checkpoints");
  if (removed > 0) spdlog::info("{}: removed {} stale temporary files of a killed run", dir_.string(), removed);
}

void RunDir::write_config(const nlohmann::json& config) const {
  write_file_atomically(dir_ / "config.json", config.dump(2) + "\n");
}

void RunDir::open_metrics(std::int64_t resumed_from) {
  if (resumed_from > 0) {
    truncate_metrics(metrics_path(), resumed_from);
  } else {
    std::error_code ec;
    fs::remove(metrics_path(), ec);
  }
  metrics_.open(metrics_path(), std::ios::app);
  if (!metrics_) fail("cannot open {} for writing", metrics_path().string());
  if (resumed_from > 0) log({{"step", resumed_from}, {"resumed_from", resumed_from}});
}

void RunDir::log(const nlohmann::json& line) { metrics_ << line.dump() << "\n" << std::flush; }

}  // namespace loom::runtime
