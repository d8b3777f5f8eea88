// loom's error type and the always-on CHECK used for broken invariants and bad input.
// Errors that reach a user name the file, field or flag and say what was expected.
#pragma once

#include <fmt/format.h>

#include <stdexcept>
#include <string>
#include <string_view>

namespace loom {

// Bad input or configuration (a file, a field, a flag): the CLI prints what() on one line.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A value from the input quoted into an error line: control characters escaped (\n, \x01, ...) and
// at most kEchoMax characters kept ("... (1048576 bytes)" marks the cut), so a 1 MB field or a
// terminal escape sequence in a file still gives one short, harmless line.
inline constexpr std::size_t kEchoMax = 80;
std::string echo(std::string_view value, std::size_t max = kEchoMax);
// Control characters escaped, nothing cut (the CLI's last guard on every error line).
std::string escape_controls(std::string_view text);

template <typename... Args>
[[noreturn]] void fail(fmt::format_string<Args...> format, Args&&... args) {
  throw Error(fmt::format(format, std::forward<Args>(args)...));
}

}  // namespace loom

// CHECK(cond, "fmt", args...): always on (not compiled out by NDEBUG); throws loom::Error.
#define LOOM_CHECK(cond, ...)                                                          \
  do {                                                                                 \
    if (!(cond)) [[unlikely]]                                                          \
      ::loom::fail("{}:{}: check '{}' failed: {}", __FILE__, __LINE__, #cond,          \
                   ::fmt::format(__VA_ARGS__));                                        \
  } while (0)
