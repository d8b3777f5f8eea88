// Diffusion Policy's Zarr v2 stores (envs/dataset/zarr.h) as `loom import` converts them
// (envs::import_zarr: every array's .zarray, its Blosc chunks, episode_ends, the split, the HDF5
// written at the end). A store is a directory, so the input is an archive of its files:
//   entry = path bytes, '\0', length (4 bytes, little-endian), that many bytes (fewer at the end)
// Paths are relative, '/'-separated names of [A-Za-z0-9._-] (not "." or ".."), at most
// kMaxDepth deep; other entries are skipped. fuzz_seeds writes seeds in this form.
#include <algorithm>
#include <cctype>
#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>

#include "envs/dataset/zarr_import.h"
#include "tests/fuzz/fuzz_util.h"

namespace {

constexpr int         kMaxDepth   = 4;
constexpr std::size_t kMaxEntries = 64;

bool safe_relative_path(std::string_view p) {
  if (p.empty() || p.size() > 200) return false;
  int depth = 0;
  for (std::size_t start = 0; start <= p.size();) {
    const std::size_t      slash = std::min(p.find('/', start), p.size());
    const std::string_view part  = p.substr(start, slash - start);
    if (part.empty() || part == "." || part == ".." || ++depth > kMaxDepth) return false;
    for (const char c : part)
      if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-')) return false;
    start = slash + 1;
  }
  return true;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace loom;
  const fuzz::ScratchDir dir;
  std::string_view       in = fuzz::as_text(data, size);
  for (std::size_t n = 0; !in.empty() && n < kMaxEntries; ++n) {
    const std::size_t nul = in.find('\0');
    if (nul == std::string_view::npos || in.size() - nul - 1 < 4) break;
    const std::string_view name = in.substr(0, nul);
    std::uint32_t          len  = 0;
    std::memcpy(&len, in.data() + nul + 1, 4);  // x86: little-endian
    in                          = in.substr(nul + 5);
    const std::string_view body = in.substr(0, std::min<std::size_t>(len, in.size()));
    in.remove_prefix(body.size());
    // a file where a directory is needed (or the reverse) is the fuzzer's own conflict: skip it
    std::error_code ec;
    if (safe_relative_path(name) && !std::filesystem::exists(dir.path() / "store" / name, ec))
      try {
        dir.write("store/" + std::string(name), body);
      } catch (const std::filesystem::filesystem_error&) {
      }
  }
  fuzz::expect_loom_errors_only([&] {
    envs::ZarrImportConfig config;
    config.write.deflate_level = 1;  // the output is discarded: spend the time on reading
    (void)envs::import_zarr(dir.path() / "store", dir.path() / "out.h5", config);
  });
  return 0;
}
