// The actions CSVs of `loom env pusht --actions` and `loom env clothfold --actions`
// (tools/actions_csv.h, the commands' own parsers): the same input through both.
#include <cstdint>
#include <sstream>
#include <string>

#include "tools/actions_csv.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace loom;
  const std::string text(fuzz::as_text(data, size));
  fuzz::expect_loom_errors_only([&] {
    std::istringstream in(text);
    (void)tools::read_pusht_actions(in, "actions.csv", 1e6);  // PushT::kMaxAbsAction
  });
  fuzz::expect_loom_errors_only([&] {
    std::istringstream in(text);
    (void)tools::read_cloth_actions(in, "actions.csv", 100);  // the cpu preset's horizon
  });
  return 0;
}
