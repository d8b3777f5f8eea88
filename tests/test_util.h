// Helpers shared by tests: run the loom binary, scratch directories.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace loom::test {

struct CommandResult {
  int         exit_code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
  bool        timed_out = false;
};

// Runs the built `loom` binary with `args` (no shell), capturing stdout and stderr. `env` entries
// ("NAME=value") are added to the environment.
CommandResult run_loom(const std::vector<std::string>& args, const std::vector<std::string>& env = {});

// The same for any program (a path), e.g. mpiexec launching loom.
CommandResult run_program(const std::string& program, const std::vector<std::string>& args,
                          const std::vector<std::string>& env = {});

// A program started in the background (stdin /dev/null, stdout and stderr to files), and waiting
// for it: killed (SIGKILL) after timeout_s seconds if it has not ended (timeout_s 0: no limit).
struct Spawned {
  int                   pid = -1;
  std::filesystem::path out_path, err_path;
};
Spawned       spawn_program(const std::string& program, const std::vector<std::string>& args,
                            const std::vector<std::string>& env = {});
CommandResult wait_program(Spawned& sp, double timeout_s);

// As run_loom, with every file the child writes limited to max_file_bytes (RLIMIT_FSIZE, SIGXFSZ
// ignored): a write past it fails with EFBIG, as on a full disk. Its stdout/stderr files too.
CommandResult run_loom_with_file_limit(const std::vector<std::string>& args, std::uint64_t max_file_bytes);

// The whole file as bytes (empty if it cannot be read).
std::string slurp(const std::filesystem::path& p);

// A fresh, empty directory for one test under the build tree, named after the running test.
std::filesystem::path scratch_dir();

}  // namespace loom::test
