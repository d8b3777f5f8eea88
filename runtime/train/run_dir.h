// A training run's directory, the same for every method: config.json (the full resolved config,
// written atomically), metrics.jsonl (one JSON object per line, "step" in each), and atomic
// checkpoints. Resuming truncates metrics past the checkpoint's step, so a run killed anywhere and
// resumed writes exactly the lines an uninterrupted run writes. Opening a run directory removes the
// temporaries a killed run left in it and in checkpoints/ (common/atomic_file.h).
#pragma once

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

namespace loom::runtime {

// <dir>/checkpoint.safetensors, the run's latest checkpoint.
inline std::filesystem::path run_checkpoint_path(const std::filesystem::path& dir) {
  return dir / "checkpoint.safetensors";
}

class RunDir {
 public:
  explicit RunDir(std::filesystem::path dir);

  const std::filesystem::path& path() const { return dir_; }
  std::filesystem::path checkpoint() const { return run_checkpoint_path(dir_); }
  std::filesystem::path metrics_path() const { return dir_ / "metrics.jsonl"; }
  bool                  has_checkpoint() const { return std::filesystem::exists(checkpoint()); }

  void write_config(const nlohmann::json& config) const;
  // Starts metrics.jsonl: a fresh run (resumed_from = 0) removes it; a resumed one keeps the lines
  // with step <= resumed_from and appends {"step": N, "resumed_from": N}.
  void open_metrics(std::int64_t resumed_from);
  void log(const nlohmann::json& line);  // one line, flushed

 private:
  std::filesystem::path dir_;
  std::ofstream         metrics_;
};

}  // namespace loom::runtime
