// JSON config files on the whole path a user's `--config FILE --set ...` takes: config::parse
// (duplicate keys, nesting), the typed field tables and their checks, and the --set assignments,
// for the two run configs the CLI reads from files:
//  - `loom train` / `loom study`: runtime::resolve_train_config ({"policy", "train"});
//  - `loom env clothfold` / `loom demos` / loom_cloth_bench: resolve_cloth_config ({"env", "expert"}).
// Input: the file's text, then optionally a NUL byte and NUL-separated --set assignments (at most
// kMaxSets; the rest is ignored), so the fuzzer can grow both halves.
#include <cstdint>
#include <string>
#include <vector>

#include "envs/cloth/cloth_config.h"
#include "runtime/train/run_config.h"
#include "tests/fuzz/fuzz_util.h"

namespace {
constexpr std::size_t kMaxSets = 4;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace loom;
  const std::string_view   input = fuzz::as_text(data, size);
  const std::size_t        nul   = input.find('\0');
  std::vector<std::string> sets;
  if (nul != std::string_view::npos) {
    std::string_view rest = input.substr(nul + 1);
    while (!rest.empty() && sets.size() < kMaxSets) {
      const std::size_t end = rest.find('\0');
      sets.emplace_back(rest.substr(0, end));
      rest = end == std::string_view::npos ? std::string_view{} : rest.substr(end + 1);
    }
  }
  const fuzz::ScratchDir dir;
  const std::string      file = dir.write("config.json", input.substr(0, nul)).string();
  // a file's config carries its own regime and backbone: the regime argument only picks presets
  fuzz::expect_loom_errors_only([&] { (void)runtime::resolve_train_config(file, "state", "", sets); });
  fuzz::expect_loom_errors_only([&] { (void)envs::cloth::resolve_cloth_config(file, "cpu", "", sets); });
  return 0;
}
