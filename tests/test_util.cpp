#include "tests/test_util.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <sstream>
#include <thread>

extern char** environ;

namespace loom::test {

namespace fs = std::filesystem;

std::string slurp(const fs::path& p) {
  std::ifstream     in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

fs::path scratch_dir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::string name =
      info ? std::string(info->test_suite_name()) + "." + info->name() : std::string("no_test");
  const fs::path dir = fs::path(LOOM_TEST_TMP) / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

Spawned spawn_program(const std::string& program, const std::vector<std::string>& args,
                      const std::vector<std::string>& env) {
  static int     counter = 0;
  const fs::path dir = fs::path(LOOM_TEST_TMP) / ("run_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
  fs::create_directories(dir);
  Spawned sp;
  sp.out_path = dir / "stdout";
  sp.err_path = dir / "stderr";

  std::vector<std::string> argv_s{program};
  argv_s.insert(argv_s.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : argv_s) argv.push_back(a.data());
  argv.push_back(nullptr);

  std::vector<std::string> env_s;
  for (char** e = environ; *e != nullptr; ++e) env_s.emplace_back(*e);
  env_s.insert(env_s.end(), env.begin(), env.end());
  std::vector<char*> envp;
  for (auto& e : env_s) envp.push_back(e.data());
  envp.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_addopen(&actions, 1, sp.out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&actions, 2, sp.err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  if (posix_spawn(&sp.pid, program.c_str(), &actions, nullptr, argv.data(), envp.data()) != 0) sp.pid = -1;
  posix_spawn_file_actions_destroy(&actions);
  return sp;
}

CommandResult wait_program(Spawned& sp, double timeout_s) {
  CommandResult r;
  if (sp.pid <= 0) {
    r.err = "could not start the program";
    return r;
  }
  int        status   = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  for (;;) {
    const pid_t done = waitpid(sp.pid, &status, timeout_s > 0 ? WNOHANG : 0);
    if (done == sp.pid) break;
    if (std::chrono::steady_clock::now() > deadline) {
      kill(sp.pid, SIGKILL);
      waitpid(sp.pid, &status, 0);
      r.timed_out = true;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  sp.pid      = -1;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  r.out       = slurp(sp.out_path);
  r.err       = slurp(sp.err_path);
  std::error_code ec;
  fs::remove_all(sp.out_path.parent_path(), ec);  // one directory per call: removed once read
  return r;
}

CommandResult run_program(const std::string& program, const std::vector<std::string>& args,
                          const std::vector<std::string>& env) {
  Spawned sp = spawn_program(program, args, env);
  if (sp.pid <= 0) {
    CommandResult r;
    r.err = "could not start " + program;
    return r;
  }
  return wait_program(sp, 0);
}

CommandResult run_loom(const std::vector<std::string>& args, const std::vector<std::string>& env) {
  return run_program(LOOM_BINARY, args, env);
}

CommandResult run_loom_with_file_limit(const std::vector<std::string>& args, std::uint64_t max_file_bytes) {
  // The child inherits the limit and the ignored signal through posix_spawn and exec; the parent's
  // own are restored right after.
  rlimit saved{};
  getrlimit(RLIMIT_FSIZE, &saved);
  rlimit limited = saved;
  limited.rlim_cur = max_file_bytes;
  struct sigaction ignore {}, old_action{};
  ignore.sa_handler = SIG_IGN;
  sigaction(SIGXFSZ, &ignore, &old_action);
  setrlimit(RLIMIT_FSIZE, &limited);
  CommandResult r = run_loom(args);
  setrlimit(RLIMIT_FSIZE, &saved);
  sigaction(SIGXFSZ, &old_action, nullptr);
  return r;
}

}  // namespace loom::test
