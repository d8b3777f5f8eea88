// How a subcommand plugs into the one `loom` binary. Each tool lives in tools/<name>_command.cpp,
// defines add_<name>_command(), and is listed once in the command table in tools/main.cpp.
//
// add_<name>_command() declares the subcommand's flags (into an options struct the returned run
// function owns) and returns that run function; main calls it after parsing, logging and the
// thread limit are set up. A run function reports bad input by throwing loom::Error (printed on
// one line, exit 1). Results meant for machines go to files or stdout as JSON; logs go to stderr.
#pragma once

#include <CLI/CLI.hpp>

#include <functional>
#include <string>

namespace loom::tools {

using RunFn = std::function<void()>;

// Thrown by a command that finished but must exit non-zero without a further message
// (e.g. a check that failed and was already reported).
struct ExitCode {
  int code;
};

// A validator for a uint64 seed flag: decimal digits only, at most 2^64 - 1 (CLI11's own
// conversion wraps "-1" and takes "1e23" through a double).
inline CLI::Validator seed_u64() {
  return CLI::Validator(
      [](std::string& s) -> std::string {
        const bool digits = !s.empty() && s.find_first_not_of("0123456789") == std::string::npos;
        const bool fits   = digits && (s.size() < 20 || (s.size() == 20 && s <= "18446744073709551615"));
        return fits ? std::string() : "expected a whole number from 0 to 18446744073709551615, got '" + s + "'";
      },
      "UINT64");
}

RunFn add_info_command(CLI::App& root);
RunFn add_env_command(CLI::App& root);      // env pusht
RunFn add_profile_command(CLI::App& root);  // profile env (a group: profile model can join it)
RunFn add_import_command(CLI::App& root);
RunFn add_train_command(CLI::App& root);
RunFn add_eval_command(CLI::App& root);
RunFn add_study_command(CLI::App& root);
RunFn add_replay_command(CLI::App& root);
RunFn add_dataset_command(CLI::App& root);
RunFn add_cloth_env_command(CLI::App& root);     // `loom cloth` (ClothFold episodes)
RunFn add_env_clothfold_command(CLI::App& env);  // `loom env clothfold`: under the env group
RunFn add_demos_command(CLI::App& root);         // `loom demos --task clothfold`
RunFn add_forward_command(CLI::App& root);       // `loom forward` (any zoo model)

}  // namespace loom::tools
