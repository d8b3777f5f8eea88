// The loom CLI's contract: help lists subcommands; bad flags and values fail with one clear line.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <algorithm>

#include "tests/test_util.h"

namespace loom {
namespace {

using test::run_loom;

int count_lines(const std::string& s) { return static_cast<int>(std::count(s.begin(), s.end(), '\n')); }

TEST(Cli, HelpListsSubcommandsAndGlobalFlags) {
  const auto r = run_loom({"--help"});
  EXPECT_EQ(r.exit_code, 0) << r.err;
  for (const char* word : {"info", "--log-level", "--threads"})
    EXPECT_NE(r.out.find(word), std::string::npos) << "missing " << word << " in:\n" << r.out;
}

TEST(Cli, SubcommandHelpWorks) {
  const auto r = run_loom({"info", "--help"});
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("info"), std::string::npos) << r.out;
}

TEST(Cli, UnknownFlagFailsWithOneLineNamingIt) {
  const auto r = run_loom({"--bogus"});
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.err.find("--bogus"), std::string::npos) << r.err;
  EXPECT_EQ(count_lines(r.err), 1) << r.err;
}

TEST(Cli, UnknownSubcommandFails) {
  const auto r = run_loom({"frobnicate"});
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.err.find("frobnicate"), std::string::npos) << r.err;
}

TEST(Cli, MissingSubcommandFails) {
  const auto r = run_loom({});
  EXPECT_NE(r.exit_code, 0);
  EXPECT_EQ(count_lines(r.err), 1) << r.err;
}

TEST(Cli, BadValueNamesTheFlag) {
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"--threads", "-3", "info"}, {"--threads", "two", "info"}, {"--log-level", "loud", "info"}}) {
    const auto r = run_loom(args);
    EXPECT_NE(r.exit_code, 0) << args[0] << " " << args[1];
    EXPECT_NE(r.err.find(args[0]), std::string::npos) << r.err;
    EXPECT_EQ(count_lines(r.err), 1) << r.err;
  }
}

// issue 29, item 4: an echoed value is cut and its control characters escaped, whether CLI11 or
// loom reports it (a 100 KB value gave a 100 KB line; an escape sequence reached the terminal)
TEST(Cli, ErrorLinesCapAndEscapeEchoedValues) {
  const std::string big(100000, 'x');
  for (const auto& args : std::vector<std::vector<std::string>>{{"--log-level", "\x1b[2Jloud\nline", "info"},
                                                                {"--log-level", big, "info"},
                                                                {"eval", "--checkpoint", "/dev/null", "--set", "\x1b" + big}}) {
    const auto r = run_loom(args);
    EXPECT_NE(r.exit_code, 0);
    EXPECT_EQ(count_lines(r.err), 1) << r.err.substr(0, 500);
    EXPECT_LT(r.err.size(), 600u) << r.err.substr(0, 500);
    EXPECT_EQ(r.err.find('\x1b'), std::string::npos) << r.err.substr(0, 500);
  }
}

TEST(Cli, InfoPrintsJsonWithThreadsAndSharedDir) {
  const auto r = run_loom({"--threads", "1", "info"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j.at("threads").get<int>(), 1);
  EXPECT_FALSE(j.at("shared_dir").is_null()) << j.dump();
  EXPECT_EQ(j.at("libraries").at("chipmunk").get<std::string>(), "7.0.3");
}

TEST(Cli, InfoReportsWhereItLookedWhenSharedIsMissing) {
  const auto r = run_loom({"info"}, {"LOOM_SHARED=/nonexistent/dir"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_TRUE(j.at("shared_dir").is_null());
  EXPECT_NE(j.at("shared_dir_error").get<std::string>().find("/nonexistent/dir"), std::string::npos);
}

}  // namespace
}  // namespace loom
