// Shared by the train / eval / study CLI tests: the real PushT demonstrations as a loom HDF5
// dataset, imported once per build tree with `loom import` and reused.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace loom::test {

// <test tmp>/pusht_dataset/pusht.h5, imported from the shared Zarr on first use (atomically, so
// test binaries racing on it are safe).
std::filesystem::path pusht_dataset_h5();

// Writes dir/tiny.json: a 16/32/64 U-Net (DDIM 4 steps), batch 8, `steps` steps, checkpoints
// every 5, metrics every 5.
std::filesystem::path write_tiny_config(const std::filesystem::path& dir, int steps);

// The lines of run/metrics.jsonl, parsed.
std::vector<nlohmann::json> read_metrics(const std::filesystem::path& run);


}  // namespace loom::test
