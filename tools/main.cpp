// loom: one CLI for importing data, simulating, training, evaluating, studies and profiling.
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <cstdio>
#include <exception>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "common/error.h"
#include "runtime/dist/communicator.h"
#include "runtime/threads.h"
#include "tools/command.h"

namespace {

using loom::tools::RunFn;

// The command table: one line per subcommand, in the order `loom --help` lists them.
std::map<const CLI::App*, RunFn> add_commands(CLI::App& root) {
  std::map<const CLI::App*, RunFn> runs;
  auto add = [&](RunFn run) { runs[root.get_subcommands({}).back()] = std::move(run); };
  add(loom::tools::add_info_command(root));
  add(loom::tools::add_import_command(root));
  add(loom::tools::add_dataset_command(root));
  add(loom::tools::add_replay_command(root));
  add(loom::tools::add_env_command(root));
  add(loom::tools::add_train_command(root));
  add(loom::tools::add_eval_command(root));
  add(loom::tools::add_study_command(root));
  add(loom::tools::add_profile_command(root));
  add(loom::tools::add_cloth_env_command(root));
  add(loom::tools::add_forward_command(root));
  add(loom::tools::add_demos_command(root));
  return runs;
}

std::string subcommand_names(const CLI::App& app) {
  std::string names;
  for (const CLI::App* sub : app.get_subcommands({})) names += (names.empty() ? "" : ", ") + sub->get_name();
  return names;
}

// In a job of several processes, each line names its rank (a command whose ranks would repeat
// each other's lines, as data-parallel `loom train`, quiets ranks past 0 itself).
void setup_logging(const std::string& level) {
  const auto& comm   = loom::runtime::dist::Communicator::world();
  auto        logger = spdlog::stderr_color_mt("loom");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern(comm.distributed() ? fmt::format("[%H:%M:%S.%e] [rank {}] [%^%l%$] %v", comm.rank())
                                         : std::string("[%H:%M:%S.%e] [%^%l%$] %v"));
  spdlog::set_level(spdlog::level::from_str(level));
}

std::string error_prefix() {
  const auto& comm = loom::runtime::dist::Communicator::world();
  return comm.distributed() ? fmt::format("loom: error (rank {} of {}): ", comm.rank(), comm.size()) : "loom: error: ";
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"loom: diffusion-policy imitation learning on CPUs (PushT, ClothFold, privileged "
               "information)",
               "loom"};
  app.require_subcommand(0, 1);  // "none given" is reported below, after unknown flags
  app.fallthrough();  // global flags may also follow the subcommand: `loom env pusht --threads 1`

  std::string log_level = "info";
  int         threads   = 0;
  app.add_option("--log-level", log_level, "Log verbosity on stderr")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "critical", "off"}))
      ->capture_default_str();
  app.add_option("--threads", threads, "Worker threads (0 = all cores)")
      ->check(CLI::Range(0, 1024))
      ->capture_default_str();
  const auto runs = add_commands(app);

  std::optional<loom::runtime::dist::MpiSession> mpi;  // MPI_Init when an MPI launcher started us
  int code = 0;
  try {
    mpi.emplace(&argc, &argv);
    app.parse(argc, argv);
    if (app.get_subcommands().empty())
      throw CLI::RequiredError("a subcommand (one of: " + subcommand_names(app) + ")");
    setup_logging(log_level);
    // Only these commands know how to share work between ranks; any other would run N times over
    // the same output files.
    const std::string cmd = app.get_subcommands().front()->get_name();
    if (loom::runtime::dist::Communicator::world().distributed() && cmd != "train" && cmd != "study" && cmd != "eval")
      loom::fail("`loom {}` runs in one process: start it without mpirun (train, study and eval run across ranks)", cmd);
    const loom::runtime::ThreadLimit limit(threads);
    runs.at(app.get_subcommands().front())();
  } catch (const CLI::CallForHelp&) {
    std::printf("%s", app.help().c_str());
  } catch (const CLI::CallForAllHelp&) {
    std::printf("%s", app.help("", CLI::AppFormatMode::All).c_str());
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() != 0) {
      // CLI11 quotes the offending value whole: cut, as every echoed value is
      std::fprintf(stderr, "%s%s (see loom --help)\n", error_prefix().c_str(),
                   loom::echo(e.what(), 4 * loom::kEchoMax).c_str());
      code = 2;
    }
  } catch (const loom::tools::ExitCode& e) {
    code = e.code;
  } catch (const loom::Error& e) {
    std::fprintf(stderr, "%s%s\n", error_prefix().c_str(), loom::escape_controls(e.what()).c_str());
    code = 1;
  } catch (const std::filesystem::filesystem_error& e) {
    // the environment, not loom: a read-only or full file system, a missing permission (what() names the path)
    std::fprintf(stderr, "%s%s\n", error_prefix().c_str(), loom::escape_controls(e.what()).c_str());
    code = 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "loom: internal error: %s\n", loom::escape_controls(e.what()).c_str());
    code = 3;
  }
  // A failed rank ends the whole job, so no other rank waits for it in a collective.
  if (code != 0) loom::runtime::dist::MpiSession::abort_job(code);
  return code;
}
