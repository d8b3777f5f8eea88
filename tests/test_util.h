// Helpers shared by tests: run the loom binary, scratch directories.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace loom::test {

struct CommandResult {
  int         exit_code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};

// Runs the built `loom` binary with `args` (no shell), capturing stdout and stderr. `env` entries
// ("NAME=value") are added to the environment.
CommandResult run_loom(const std::vector<std::string>& args, const std::vector<std::string>& env = {});

// The whole file as bytes (empty if it cannot be read).
std::string slurp(const std::filesystem::path& p);

// A fresh, empty directory for one test under the build tree, named after the running test.
std::filesystem::path scratch_dir();

}  // namespace loom::test
