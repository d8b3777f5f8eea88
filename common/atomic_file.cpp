#include "common/atomic_file.h"

#include <fcntl.h>
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <regex>

#include "common/error.h"

namespace loom {

namespace fs = std::filesystem;

namespace {

void fsync_path(const fs::path& p) {
  const int fd = ::open(p.c_str(), O_RDONLY);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

// The writer's pid when `name` is a temporary of temp_path_beside, ".<stem>.tmp.<pid>.<n><ext>",
// for this stem and extension (any, when `any`); else 0.
pid_t temp_owner(const std::string& name, const std::string& stem, const std::string& ext, bool any) {
  static const std::regex pattern(R"(\.(.+)\.tmp\.([0-9]{1,9})\.[0-9]+(\.[^.]*)?)");
  std::smatch m;
  if (!std::regex_match(name, m, pattern)) return 0;
  if (!any && (m[1].str() != stem || m[3].str() != ext)) return 0;
  return static_cast<pid_t>(std::stol(m[2].str()));
}

bool process_gone(pid_t pid) { return ::kill(pid, 0) != 0 && errno == ESRCH; }

int remove_stale(const fs::path& dir, const std::string& stem, const std::string& ext, bool any) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return 0;
  int removed = 0;
  for (const auto& entry : fs::directory_iterator(dir, ec)) {
    if (!entry.is_regular_file(ec)) continue;
    const pid_t owner = temp_owner(entry.path().filename().string(), stem, ext, any);
    if (owner > 0 && owner != ::getpid() && process_gone(owner) && fs::remove(entry.path(), ec)) ++removed;
  }
  return removed;
}

}  // namespace

void ensure_output_dir(const fs::path& dir, const std::string& what) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) fail("{} {}: cannot create the directory ({})", what, dir.string(), ec.message());
  if (!fs::is_directory(dir)) fail("{} {}: not a directory", what, dir.string());
  if (::access(dir.c_str(), W_OK) != 0)
    fail("{} {}: the directory is not writable ({})", what, dir.string(), std::strerror(errno));
}

int remove_stale_temps_beside(const fs::path& path) {
  return remove_stale(path.parent_path().empty() ? fs::path(".") : path.parent_path(), path.stem().string(),
                      path.extension().string(), false);
}

int remove_stale_temps_in(const fs::path& dir) { return remove_stale(dir, "", "", true); }

fs::path temp_path_beside(const fs::path& path) {
  static std::atomic<unsigned> counter{0};
  return path.parent_path() /
         fmt::format(".{}.tmp.{}.{}{}", path.stem().string(), ::getpid(), counter++, path.extension().string());
}

void commit_temp_file(const fs::path& tmp, const fs::path& path) {
  fsync_path(tmp);
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) fail("cannot write {}: rename from {} failed: {}", path.string(), tmp.string(), ec.message());
  fsync_path(path.parent_path().empty() ? fs::path(".") : path.parent_path());
}

void write_atomically(const fs::path& path, const std::function<void(const fs::path&)>& write) {
  const fs::path dir = path.parent_path().empty() ? fs::path(".") : path.parent_path();
  if (!fs::is_directory(dir)) fail("cannot write {}: directory {} does not exist", path.string(), dir.string());
  const fs::path tmp = temp_path_beside(path);
  try {
    write(tmp);
    commit_temp_file(tmp, path);
  } catch (...) {
    std::error_code ec;
    fs::remove(tmp, ec);
    throw;
  }
}

void write_file_atomically(const fs::path& path, std::string_view contents) {
  write_atomically(path, [&](const fs::path& tmp) {
    std::ofstream out(tmp, std::ios::binary);
    if (!out) fail("cannot open {} for writing", tmp.string());
    out.write(contents.data(), static_cast<std::streamsize>(contents.size()));
    out.flush();
    if (!out) fail("write to {} failed", tmp.string());
  });
}

}  // namespace loom
