// What every fuzz target shares: the input as a file (the loaders read paths), in a directory of
// this process's own that is emptied after every input, and the rule that a loom::Error (a
// documented rejection of bad input) is the expected outcome. Anything else escaping, a sanitizer
// report, a timeout or running out of memory is a finding.
#pragma once

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>

#include "common/error.h"

namespace loom::fuzz {

// /dev/shm when it is there (no disk traffic for thousands of files a second), else $TMPDIR.
inline const std::filesystem::path& scratch_root() {
  static const std::filesystem::path root = [] {
    namespace fs = std::filesystem;
    fs::path base = fs::is_directory("/dev/shm") ? fs::path("/dev/shm") : fs::temp_directory_path();
    fs::path dir  = base / ("loom_fuzz." + std::to_string(::getpid()));
    fs::create_directories(dir);
    return dir;
  }();
  return root;
}

// A fresh, empty directory for one input; removed (with everything in it) when it goes out of scope.
class ScratchDir {
 public:
  ScratchDir() : path_(scratch_root() / "input") {
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~ScratchDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  ScratchDir(const ScratchDir&)            = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;
  const std::filesystem::path& path() const { return path_; }

  std::filesystem::path write(const std::string& name, std::string_view bytes) const {
    const auto p = path_ / name;
    std::filesystem::create_directories(p.parent_path());
    std::ofstream(p, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    return p;
  }

 private:
  std::filesystem::path path_;
};

// Runs f; a loom::Error is the documented outcome of bad input and ends the input quietly.
template <typename F>
void expect_loom_errors_only(F&& f) {
  try {
    f();
  } catch (const loom::Error&) {
  }
}

inline std::string_view as_text(const std::uint8_t* data, std::size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

}  // namespace loom::fuzz
