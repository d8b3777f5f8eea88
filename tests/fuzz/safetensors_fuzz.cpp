// safetensors files (graph/safetensors.h) as `loom forward` and checkpoint loading read them: the
// header, every tensor's dtype, shape and offsets, then every value read back (so a span that
// points past the file is an ASan report, not a silent pass).
#include <cstdint>

#include "graph/safetensors.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const loom::fuzz::ScratchDir dir;
  const auto                   path = dir.write("in.safetensors", loom::fuzz::as_text(data, size));
  loom::fuzz::expect_loom_errors_only([&] {
    const auto file = loom::graph::read_safetensors(path);
    double     sum  = 0.0;
    for (const auto& t : file.tensors) {
      if (static_cast<std::int64_t>(t.data.size()) != t.shape.numel()) __builtin_trap();  // the reader's promise
      for (const float v : t.data) sum += static_cast<double>(v);
      if (file.find(t.name) != &t) __builtin_trap();
    }
    for (const auto& [key, value] : file.metadata) sum += static_cast<double>(key.size() + value.size());
    volatile double keep = sum;
    (void)keep;
  });
  return 0;
}
